"""docs/bridge.md: "Each setpoint is forwarded once; if several queued, all are checked and only
the newest valid one is sent" -- `uam bridge` as a real process, the fake FCU over real UDP.

A backlog needs the bridge's loop to be busy while setpoints arrive. A burst published in one go
is not enough: how many loop wake-ups it meets depends on thread scheduling (measured: 0 or 1 of
a 20-setpoint burst forwarded besides a marker sent behind it, varying between tries). So the
test holds the loop, deterministically, where it really blocks: its stderr. The bridge logs
through a FIFO this test reads; with the FIFO full, the log line a stale setpoint causes blocks
the loop thread in write(2) (seen in /proc/PID/syscall) while Zenoh's thread goes on queueing.
With the fast path off every setpoint goes through that queue (bridge/inbox.py).

Knowing the burst is queued before the loop is let go: the bridge's Zenoh session runs as a
router for this test, and the test's two sessions are clients of it. A marker published behind
the burst on another key reaches the second client only through the bridge's router, which
handles one link's messages in order and runs the bridge's subscriber callbacks (indirect=False:
on Zenoh's thread, bridge/inbox.py) before it routes the next message. The marker's arrival
therefore means every setpoint of the burst is in the bridge's queue.
"""

from __future__ import annotations

import math
import os
import platform
import select
import threading
from pathlib import Path

import pytest

from bridge.msgs import AttitudeSetpoint, ControllerKind, FcuState, Keys, encode
from tests.bridge.conftest import BRIDGE, PY, Collector, Proc, start_fake_fcu
from tests.support.ports import free_port
from tests.support.wait import wait_matched, wait_until
from uam import frames
from uam.config import UamConfig
from uam.config.links import ZenohConfig
from uam.transport import open_session

K = Keys("uam1")
Q_ENU = frames.euler_zyx_to_quat(0.05, -0.1, 0.7)
TO_NORMALIZED = UamConfig().vehicle.thrust_n_to_normalized
MARKER_KEY = "uam-test/setpoint-queue/marker"  # the bridge does not subscribe to it
# fd 2 of the bridge becomes the FIFO (opened blocking, as a pipe to a terminal or a log collector is)
STDERR_TO_FIFO = "import os, sys; os.dup2(os.open(sys.argv[1], os.O_WRONLY), 2); os.execv(sys.argv[2], sys.argv[2:])"
SYS_WRITE = {"x86_64": 1, "aarch64": 64}  # write(2)'s number, the first field of /proc/PID/syscall


def setpoint(seq: int, t_us: int, thrust_n: float) -> AttitudeSetpoint:
    return AttitudeSetpoint(t_us=t_us, seq=seq, q_enu_flu_wxyz=Q_ENU, thrust_n=thrust_n,
                            controller=ControllerKind.EXTERNAL)


class StderrFifo:
    """The bridge's stderr: read all the time, except while ``held()`` keeps it full."""

    def __init__(self, path: Path) -> None:
        os.mkfifo(path)
        self.path = path
        self._r = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # before the bridge opens it for writing
        self._filler = os.open(path, os.O_WRONLY | os.O_NONBLOCK)  # our own file description: non-blocking
        self.text: list[str] = []
        self._reading = threading.Lock()
        self._stop = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop:
            readable, _, _ = select.select([self._r], [], [], 0.1)
            if not readable:
                continue
            with self._reading:
                try:
                    data = os.read(self._r, 65536)
                except BlockingIOError:
                    continue
            self.text.append(data.decode(errors="replace").replace("x" * 64, ""))

    def hold_full(self) -> None:
        """Stop reading and fill the FIFO: the bridge's next write to stderr blocks."""
        self._reading.acquire()
        try:
            while True:
                os.write(self._filler, b"x" * 64)
        except BlockingIOError:
            pass

    def release(self) -> None:
        self._reading.release()

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        os.close(self._filler)
        os.close(self._r)


def blocked_writing_stderr(pid: int) -> bool:
    """The bridge's main thread (its select loop) is inside write(2, ...)."""
    nr = SYS_WRITE.get(platform.machine())
    assert nr is not None, f"write(2)'s syscall number on {platform.machine()} is not in SYS_WRITE"
    fields = Path(f"/proc/{pid}/syscall").read_text().split()
    return len(fields) >= 2 and fields[0] == str(nr) and int(fields[1], 16) == 2


def client(port: int):
    return open_session(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))


def test_of_several_queued_setpoints_only_the_newest_valid_one_is_sent(tmp_path):
    fcu, fready = start_fake_fcu()
    fifo = StderrFifo(tmp_path / "bridge-stderr")
    zport = free_port()
    argv = [PY, "-c", STDERR_TO_FIFO, str(fifo.path), *BRIDGE,
            "--set", f"bridge.fcu_url=udp://127.0.0.1:0@127.0.0.1:{fready['port']}",
            "--set", f"zenoh.listen=[tcp/127.0.0.1:{zport}]", "--set", "zenoh.mode=router",
            "--set", "bridge.zenoh_fast_path=false"]
    bridge = Proc(argv, "bridge")
    held = False
    try:
        bridge.wait_for(lambda o: o.get("bridge") == "ready", 15, "ready line")
        with client(zport) as sess, client(zport) as watcher:
            Collector(sess, K.fcu_state, FcuState).wait(lambda m: m.connected, 10)
            pub = sess.declare_publisher(K.setpoint_attitude)
            marker_pub = sess.declare_publisher(MARKER_KEY)
            markers: list[bytes] = []
            watcher.declare_subscriber(MARKER_KEY, lambda s: markers.append(s.payload.to_bytes()))
            wait_matched(pub, what="the bridge's setpoint subscriber")
            wait_matched(marker_pub, what="the marker's subscriber behind the bridge's router")

            t0_us = 5_000_000
            pub.put(encode(setpoint(0, t0_us, 30.0)))  # forwarded: the last forwarded t_us is now t0
            wait_until(lambda: fcu.seen(lambda o: o.get("rx") == "SET_ATTITUDE_TARGET"), 10, "the first setpoint")

            fifo.hold_full()
            held = True
            pub.put(encode(setpoint(1, t0_us - 1, 31.0)))  # stale: its warning blocks the loop on stderr
            wait_until(lambda: blocked_writing_stderr(bridge.p.pid), 10, "the bridge's loop blocked on stderr",
                       detail=lambda: Path(f"/proc/{bridge.p.pid}/syscall").read_text())
            burst = [setpoint(2 + k, t0_us + 1 + k, 32.0 + k) for k in range(5)]  # valid, each newer
            burst.append(setpoint(7, t0_us + 10, math.nan))  # newer still, but not valid
            burst.append(setpoint(8, t0_us + 3, 40.0))  # older than the newest valid one: stale
            for sp in burst:
                pub.put(encode(sp))
            marker_pub.put(b"behind the burst")
            wait_until(lambda: markers, 10, "the marker routed through the bridge")
            assert blocked_writing_stderr(bridge.p.pid), "the loop must still be held: the burst is one backlog"
            fifo.release()
            held = False

            sent = lambda: [o["thrust"] for o in fcu.seen(lambda o: o.get("rx") == "SET_ATTITUDE_TARGET")]  # noqa: E731
            wait_until(lambda: len(sent()) >= 2, 10, "a setpoint from the backlog")
            # The end marker, on the setpoints' own path, only now: published earlier it could join
            # the backlog (and, the newest, be the one sent). Whatever the backlog's drain sends
            # reaches the FCU before it.
            pub.put(encode(setpoint(9, t0_us + 100, 45.0)))
            wait_until(lambda: len(sent()) >= 2 and sent()[-1] == pytest.approx(TO_NORMALIZED(45.0), abs=1e-6), 10,
                       "the end marker", detail=sent)
        forwarded = sent()
        # the FCU's thrust is a float32: equal to 1e-6, where neighbouring setpoints differ by 0.01
        assert forwarded == pytest.approx([TO_NORMALIZED(30.0), TO_NORMALIZED(36.0), TO_NORMALIZED(45.0)], abs=1e-6), (
            forwarded, [TO_NORMALIZED(sp.thrust_n) for sp in burst])
        assert bridge.stop() == 0
        exit_line = next(o for o in bridge.all if o.get("bridge") == "exit")
        c = exit_line["counters"]
        # every setpoint accounted for: 3 sent, 4 superseded, 1 not valid, 2 stale (the trigger and #8)
        assert (c.get("setpoint_forwarded"), c.get("setpoint_superseded"), c.get("setpoint_nonfinite"),
                c.get("setpoint_stale")) == (3, 4, 1, 2), c
    finally:
        if held:
            fifo.release()
        bridge.stop()
        fcu.stop()
        fifo.close()
