"""Waits in the autopilot's sim time, for the tests against a real `uam sitl` process.

``MavClient.t_ms`` is the newest time_boot_ms the client has received. Waiting for it to pass
a value is waiting on an event (telemetry sent after that sim time), not on the wall clock,
so a loaded machine only makes a pass slower. A negative ("the mode never changed") is read
from every HEARTBEAT received up to such a later stamp: the autopilot sent them in order on
the same link.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from tests.support.mav import PX4_MODES, MavClient
from tests.support.wait import wait_until


def fly_for(c: MavClient, seconds: float) -> int:
    """Until ``seconds`` of sim time have passed on the client's stamps; returns the stamp reached (ms)."""
    assert c.t_ms is not None, "no time-stamped telemetry yet"
    end_ms = c.t_ms + round(seconds * 1e3)
    wait_until(lambda: c.t_ms >= end_ms, seconds * 5 + 20.0, f"{seconds} s of sim time", detail=lambda: c.t_ms)
    return c.t_ms


def mode_name(hb) -> str:
    return PX4_MODES.get(hb.custom_mode, hex(hb.custom_mode))


def modes_since(c: MavClient, since: int) -> list[tuple[str, bool]]:
    """(mode, armed) of every autopilot HEARTBEAT after the mark ``since``."""
    return [(mode_name(h), bool(h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
            for h in c.messages_since(since, "HEARTBEAT") if h.get_srcComponent() == 1]
