"""Zenoh plumbing shared by every process: sessions, typed publishers, mailboxes, services.

Rules this module enforces (lessons from zenoh-python, see ../shared/notes):

* Callbacks never do work. A subscriber or queryable callback only copies the
  payload into a Mailbox (thread-safe) and wakes the owner's loop; decoding
  and everything else runs on the owner's own thread.
* Every decode failure is counted (Mailbox.decode_errors) and logged once per
  kind, never raised into Zenoh's threads.
* Sessions are closed: use ``with open_session(cfg) as session:``; a session
  left open with live callbacks hangs interpreter exit.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

import zenoh

from bridge.msgs import Message, MessageDecodeError, ServiceReply, ServiceResult, decode, encode
from uam.config.links import ZenohConfig

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)


def zenoh_config_dict(cfg: ZenohConfig) -> dict[str, Any]:
    """The zenoh JSON config for one of our ZenohConfig sections."""
    return {
        "mode": cfg.mode,
        "listen": {"endpoints": list(cfg.listen)},
        "connect": {"endpoints": list(cfg.connect)},
        "scouting": {
            "multicast": {"enabled": cfg.multicast_scouting},
            "gossip": {"enabled": cfg.gossip_scouting},
        },
    }


def make_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    if cfg.config_file:
        return zenoh.Config.from_file(cfg.config_file)
    return zenoh.Config.from_json5(json.dumps(zenoh_config_dict(cfg)))


@contextmanager
def open_session(cfg: ZenohConfig) -> Iterator[zenoh.Session]:
    """Open a session and always close it, even on exceptions."""
    session = zenoh.open(make_zenoh_config(cfg))
    try:
        yield session
    finally:
        session.close()


class TypedPublisher(Generic[M]):
    """Publishes one message type on one key; encodes on the caller's thread."""

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[M]) -> None:
        self.key = key
        self.msg_type = msg_type
        self._pub = session.declare_publisher(key)
        self.sent = 0

    def put(self, msg: M) -> None:
        if type(msg) is not self.msg_type:
            raise TypeError(f"{self.key} carries {self.msg_type.__name__}, not {type(msg).__name__}")
        self._pub.put(encode(msg))
        self.sent += 1

    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


class Mailbox(Generic[M]):
    """A subscriber whose callback only copies bytes; the owner decodes in its own loop.

    ``capacity`` bounds the queue: when full, the oldest sample is dropped and
    counted (a slow consumer must not grow memory). ``capacity=1`` keeps the
    latest sample only.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        msg_type: type[M],
        capacity: int = 64,
        wakeup: threading.Event | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.key = key
        self.msg_type = msg_type
        self._items: collections.deque[bytes] = collections.deque(maxlen=capacity)
        self._lock = threading.Lock()
        self._wakeup = wakeup or threading.Event()
        self.received = 0
        self.overflowed = 0
        self.decode_errors = 0
        self._logged_kinds: set[str] = set()
        self._sub = session.declare_subscriber(key, self._on_sample)

    @property
    def wakeup(self) -> threading.Event:
        return self._wakeup

    def _on_sample(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()  # copy out of Zenoh's buffer, nothing else
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.overflowed += 1
            self._items.append(data)
            self.received += 1
        self._wakeup.set()

    def drain(self) -> list[M]:
        """Every valid message received since the last drain, oldest first."""
        with self._lock:
            raw = list(self._items)
            self._items.clear()
        out: list[M] = []
        for data in raw:
            try:
                out.append(decode(self.msg_type, data))
            except MessageDecodeError as exc:
                self.decode_errors += 1
                kind = exc.reason.split(":")[0][:60]
                if kind not in self._logged_kinds:  # log each kind once, count all
                    self._logged_kinds.add(kind)
                    log.warning("%s: dropped payload: %s", self.key, exc)
        return out

    def latest(self) -> M | None:
        msgs = self.drain()
        return msgs[-1] if msgs else None

    def undeclare(self) -> None:
        self._sub.undeclare()


class ServiceServer(Generic[M]):
    """A queryable whose callback only queues the query; ``serve_pending`` answers on the owner's thread.

    Every query gets exactly one reply: the handler's ServiceReply, or an ERROR
    reply when the request does not decode or the handler raises.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_type: type[M],
        handler: Callable[[M], ServiceReply],
        wakeup: threading.Event | None = None,
    ) -> None:
        self.key = key
        self.request_type = request_type
        self._handler = handler
        self._queries: collections.deque[zenoh.Query] = collections.deque()
        self._lock = threading.Lock()
        self._wakeup = wakeup or threading.Event()
        self.served = 0
        self.bad_requests = 0
        self._queryable = session.declare_queryable(key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            self._queries.append(query)
        self._wakeup.set()

    def serve_pending(self, t_us: int = 0) -> int:
        with self._lock:
            pending = list(self._queries)
            self._queries.clear()
        for query in pending:
            reply = self._answer(query, t_us)
            query.reply(query.key_expr, encode(reply))
            self.served += 1
        return len(pending)

    def _answer(self, query: zenoh.Query, t_us: int) -> ServiceReply:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = decode(self.request_type, payload)
        except MessageDecodeError as exc:
            self.bad_requests += 1
            return ServiceReply(t_us=t_us, seq=self.served, result=ServiceResult.ERROR, reason=str(exc))
        try:
            return self._handler(request)
        except Exception as exc:  # a handler bug must still answer, and be visible
            log.exception("%s: handler failed", self.key)
            return ServiceReply(t_us=t_us, seq=self.served, result=ServiceResult.ERROR, reason=f"handler failed: {exc}")

    def undeclare(self) -> None:
        self._queryable.undeclare()


def call_service(session: zenoh.Session, key: str, request: Message, timeout_s: float) -> ServiceReply:
    """Send one request; return the reply, or a TIMEOUT/ERROR reply (never raises for the remote's faults)."""
    t0 = time.monotonic()
    replies = session.get(key, payload=encode(request), timeout=timeout_s)
    for reply in replies:
        if reply.ok is None:
            return ServiceReply(t_us=0, seq=0, result=ServiceResult.ERROR, reason=f"{key}: error reply {reply.err}")
        try:
            return decode(ServiceReply, reply.ok.payload.to_bytes())
        except MessageDecodeError as exc:
            return ServiceReply(t_us=0, seq=0, result=ServiceResult.ERROR, reason=f"{key}: {exc}")
    waited = time.monotonic() - t0
    if waited + 0.05 < timeout_s:
        reason = f"{key}: no service answered (nothing serves this key)"
    else:
        reason = f"{key}: no reply within {timeout_s:.2f} s"
    return ServiceReply(t_us=0, seq=0, result=ServiceResult.TIMEOUT, reason=reason)
