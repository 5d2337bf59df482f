"""uam/transport.py additions used by the bridge: SelectableEvent and DeferredServiceServer."""

import collections
import select
import threading
import time

from bridge.msgs import ArmRequest, ServiceReply, ServiceResult
from tests.support.ports import free_port
from tests.support.wait import wait_queryable, wait_until
from uam.config.links import ZenohConfig
from uam.transport import (
    DeferredServiceServer,
    SelectableEvent,
    call_service,
    open_session,
)


def test_selectable_event_never_loses_a_wakeup():
    """A producer thread appends then set()s; a select() consumer clear()s then drains.
    Every item must be seen without waiting for a timeout (the lost-wakeup race)."""
    ev = SelectableEvent()
    items: collections.deque[int] = collections.deque()
    n = 20000
    seen = 0
    stalls = 0

    def produce():
        for i in range(n):
            items.append(i)
            ev.set()
            if i % 64 == 0:
                time.sleep(0)  # not a wait: yield the GIL so that the consumer interleaves

    th = threading.Thread(target=produce)
    th.start()
    deadline = time.monotonic() + 30
    while seen < n and time.monotonic() < deadline:
        # 2 s without a wakeup while items wait is a lost wakeup (the producer appends and sets
        # back to back: only a lost set(), not a slow machine, leaves items unannounced that long)
        r, _, _ = select.select([ev.fileno()], [], [], 2.0)
        if not r:
            if items:
                stalls += 1
            continue
        ev.clear()
        while items:
            items.popleft()
            seen += 1
    th.join()
    ev.close()
    assert seen == n and stalls == 0


def test_deferred_service_replies_later_and_never_silent():
    port = free_port()
    cfg_a = ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{port}",))
    cfg_b = ZenohConfig(mode="peer", connect=(f"tcp/127.0.0.1:{port}",))
    with open_session(cfg_a) as a, open_session(cfg_b) as b:
        held = []
        ev = SelectableEvent()
        srv = DeferredServiceServer(a, "test/deferred", ArmRequest, lambda req, p: held.append((req, p)), ev)
        stop = threading.Event()

        def loop():
            while not stop.is_set():
                select.select([ev.fileno()], [], [], 0.05)
                ev.clear()
                srv.serve_pending()
                for req, p in list(held):
                    if req.arm:  # answer "arm" after a delay, keep "disarm" open until shutdown
                        time.sleep(0.2)  # not a wait: the reply comes later, as after an FCU round trip
                        p.reply(ServiceReply(t_us=0, seq=0, result=ServiceResult.OK, reason="later"))
                        held.remove((req, p))

        th = threading.Thread(target=loop)
        th.start()
        wait_queryable(b, "test/deferred")
        try:
            r = call_service(b, "test/deferred", ArmRequest(t_us=0, seq=0, arm=True), 3)
            assert r.result is ServiceResult.OK and r.reason == "later"
            bad = list(b.get("test/deferred", payload=b"junk", timeout=3))
            assert bad and bad[0].ok is not None
            out = {}
            t = threading.Thread(target=lambda: out.update(r=call_service(b, "test/deferred", ArmRequest(t_us=0, seq=0, arm=False), 5)))
            t.start()
            wait_until(lambda: srv.open_requests == 1, 10, "the disarm request held open")
        finally:
            stop.set()
            th.join()
        srv.fail_pending("shutting down")
        t.join()
        assert out["r"].result is ServiceResult.ERROR and out["r"].reason == "shutting down"
        assert srv.bad_requests == 1 and srv.open_requests == 0
        srv.undeclare()
        ev.close()
