"""The one wait helper of the test suite: wait for an event, never sleep for one.

- ``wait_until(pred, timeout_s, what)``: polls ``pred`` until it returns something truthy
  and returns that; on timeout raises AssertionError naming ``what`` (and ``detail()``).
  The timeout is a bound for a *failure*, never a measurement: a pass does not depend on it,
  so it is generous (seconds) and loaded machines only make a pass slower.
- ``wait_matched(publisher)``: Zenoh has no late-joiner delivery; a put before the remote
  subscriber is known is lost. Wait on the publisher's matching status instead of sleeping.
- A negative ("X never arrived") is checked after a *marker* that travels the same ordered
  path behind X has arrived, not after a sleep.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")
POLL_S = 0.005


def wait_until(pred: Callable[[], T], timeout_s: float = 10.0, what: str = "condition",
               detail: Callable[[], Any] | None = None, poll_s: float = POLL_S) -> T:
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            extra = ""
            if detail is not None:
                try:
                    extra = f": {detail()}"
                except Exception as exc:  # noqa: BLE001 - the message must still come out
                    extra = f" (detail failed: {exc!r})"
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}{extra}")
        time.sleep(poll_s)


def wait_matched(publisher: Any, timeout_s: float = 10.0, what: str = "a matching subscriber") -> None:
    """Until a (zenoh.Publisher or uam.transport.TypedPublisher) has a matching remote subscriber."""
    pub = getattr(publisher, "_pub", publisher)
    wait_until(lambda: pub.matching_status.matching, timeout_s, what)


def wait_queryable(session: Any, key: str, timeout_s: float = 10.0) -> None:
    """Until a queryable on ``key`` is known to this session (a Zenoh querier's matching status),
    without sending a query: a get() before that returns no reply at once."""
    querier = session.declare_querier(key)
    try:
        wait_until(lambda: querier.matching_status.matching, timeout_s, f"a queryable on {key}")
    finally:
        querier.undeclare()
