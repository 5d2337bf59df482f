"""The MAVLink test client: a pymavlink peer of a running `uam sitl` (or bridge), with the autopilot's sim time.

Every message is stamped on arrival with ``t_ms``: the autopilot's sim time
(time_boot_ms of the newest time-stamped telemetry received so far), so tests
can check sim-time timings over real sockets. ``state`` tracks the last
HEARTBEAT (mode, armed) and EXTENDED_SYS_STATE.
"""

from __future__ import annotations

import math
import select
import struct
import threading
import time
from collections import deque
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

PX4_MODES = {  # custom_mode -> name (main << 16 | sub << 24)
    (4 << 16) | (3 << 24): "AUTO.LOITER", (4 << 16) | (2 << 24): "AUTO.TAKEOFF", (4 << 16) | (6 << 24): "AUTO.LAND",
    (4 << 16) | (5 << 24): "AUTO.RTL", 6 << 16: "OFFBOARD", 3 << 16: "POSCTL", 1 << 16: "MANUAL",
}
_STAMPED = {"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME",
            "ATTITUDE_TARGET"}


def int_bits(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def float_bits(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


class MavClient:
    """Listens on ``port`` (udpin, as MAVSDK on 14540) or sends to the autopilot's port (udpout).

    A reader thread drains the socket all the time (so the kernel buffer never overflows while a
    test sleeps) and keeps the last ``keep`` messages, each with its sim-time stamp."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190, mode: str = "udpin", keep: int = 20000,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:
        url = f"udpin:127.0.0.1:{port}" if mode == "udpin" else f"udpout:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, dialect="common")
        self.mav = self.conn.mav
        if signing_key is not None:
            # pymavlink signs what we send and checks what we receive (unsigned frames are then dropped)
            self.conn.setup_signing(signing_key, sign_outgoing=True, link_id=link_id)
        self.t_ms: int | None = None  # autopilot sim time, ms
        self.custom_mode: int | None = None
        self.armed: bool | None = None
        self.landed_state: int | None = None
        self.log: deque = deque(maxlen=keep)  # (t_ms, wall, msg)
        self._cv = threading.Condition()
        self._seq = 0
        self._stop = threading.Event()
        self._io = threading.Lock()
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ reading
    def _reader(self) -> None:
        sock = self.conn.port
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([sock], [], [], 0.05)
                if not readable:
                    continue
                with self._io:
                    m = self.conn.recv_match(blocking=False)
            except Exception:  # noqa: BLE001 - a closed socket at shutdown
                if self._stop.is_set():
                    return
                continue
            while m is not None:
                self._on_message(m)
                with self._io:
                    m = self.conn.recv_match(blocking=False)

    def _on_message(self, m) -> None:
        if True:
            t = m.get_type()
            if t == "BAD_DATA":
                return
            if t in _STAMPED and hasattr(m, "time_boot_ms"):
                self.t_ms = m.time_boot_ms
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.custom_mode, self.armed = m.custom_mode, bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            with self._cv:
                self.log.append((self.t_ms, time.monotonic(), m))
                self._seq += 1
                self._cv.notify_all()

    @property
    def mode(self) -> str | None:
        return None if self.custom_mode is None else PX4_MODES.get(self.custom_mode, hex(self.custom_mode))

    def mark(self) -> int:
        """A position in the message stream: recv(..., since=mark) only looks at later messages."""
        with self._cv:
            return self._seq

    def messages_since(self, since: int, mtype: str | None = None) -> list:
        """Every message (of mtype) received after the mark ``since`` (as far as the log reaches back)."""
        with self._cv:
            n_new = self._seq - since
            items = list(self.log)[-min(n_new, len(self.log)):] if n_new > 0 else []
        return [m for _, _, m in items if mtype is None or m.get_type() == mtype]

    def recv(self, mtype: str | set[str], timeout: float = 2.0, cond: Callable | None = None, since: int | None = None):
        """The first message of mtype (satisfying cond) after ``since`` (default: now), or None after timeout (wall s)."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        start = self.mark() if since is None else since
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                n_new = self._seq - start
                if n_new > 0:
                    items = list(self.log)[-min(n_new, len(self.log)):]
                    for k, (_, _, m) in enumerate(items):
                        if m.get_type() in types and (cond is None or cond(m)):
                            return m
                    start = self._seq
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cv.wait(min(left, 0.05))

    def collect(self, mtype: str, seconds: float, cond: Callable | None = None) -> list[tuple[int, object]]:
        """(t_ms, msg) of every mtype message arriving in the next ``seconds`` of wall time."""
        start = self.mark()
        time.sleep(seconds)
        with self._cv:
            n_new = self._seq - start
            items = list(self.log)[-min(n_new, len(self.log)):] if n_new > 0 else []
        return [(t, m) for t, _, m in items if m.get_type() == mtype and (cond is None or cond(m))]

    def wait(self, pred: Callable[[MavClient], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred(self):
                return
            time.sleep(0.01)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; mode {self.mode}, armed {self.armed}, "
                             f"landed_state {self.landed_state}, t_ms {self.t_ms}")

    # ------------------------------------------------------------ sending
    def send(self, msg) -> None:
        with self._io:
            self.mav.send(msg)

    def raw(self, data: bytes) -> None:
        with self._io:
            self.conn.write(data)

    def command(self, cmd: int, *params: float, timeout: float = 1.0):
        p = list(params) + [0.0] * (7 - len(params))
        since = self.mark()
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return self.recv("COMMAND_ACK", timeout, cond=lambda a: a.command == cmd, since=since)

    def heartbeat(self) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def set_param(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32, timeout: float = 1.0):
        since = self.mark()
        wire = float_bits(int(value)) if ptype == M.MAV_PARAM_TYPE_INT32 else value
        self.send(M.MAVLink_param_set_message(1, 1, name.encode(), wire, ptype))
        return self.recv("PARAM_VALUE", timeout, cond=lambda m: m.param_id == name, since=since)

    def read_param(self, name: str, timeout: float = 1.0):
        since = self.mark()
        self.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        m = self.recv("PARAM_VALUE", timeout, cond=lambda m: m.param_id == name, since=since)
        if m is None:
            return None
        return int_bits(m.param_value) if m.param_type == M.MAV_PARAM_TYPE_INT32 else m.param_value

    def sys_status(self, timeout: float = 2.0):
        return self.recv("SYS_STATUS", timeout)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def local_position(c: MavClient, timeout: float = 1.0):
    return c.recv("LOCAL_POSITION_NED", timeout)


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)
