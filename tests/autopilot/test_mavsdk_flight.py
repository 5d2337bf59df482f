"""Acceptance: MAVSDK-Python flies the SITL autopilot over real UDP (position source: simulated GPS).

MAVSDK is a declared dependency (pyproject.toml): imported, never skipped. Waits are on
MAVSDK's telemetry getters (the latest value the autopilot sent), polled: see wait_until.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude, PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState

from tests.autopilot.sitl_proc import SitlProcess


async def wait_until(getter, pred, timeout: float, what: str):
    """The first value of a MAVSDK telemetry getter (``tel.flight_mode``: the latest value the
    autopilot sent) that satisfies pred, polled; AssertionError naming ``what`` after ``timeout`` s
    (a failure bound, not a measurement).

    Polled, not a ``subscribe_*`` stream: a stream opened after an action (takeoff) starts with the
    value MAVSDK had cached and then reports changes only, so a mode reached before the stream was
    live on MAVSDK's side is never reported (seen: 'TAKEOFF' missed, 1 of 2 fresh-clone runs).
    A getter returns what MAVSDK holds now, whenever it is called."""
    deadline = time.monotonic() + timeout
    last = None
    while True:
        last = await getter()
        if pred(last):
            return last
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}; last value {last!r}")
        await asyncio.sleep(0.02)  # not a wait: the polling period of a getter (MAVSDK raises no event for a value)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_mavsdk_takeoff_offboard_position_attitude_land() -> None:
    sp = SitlProcess(None, ["sitl.position_source=gps"])
    timings: dict[str, float] = {}
    try:
        asyncio.run(_fly(sp, timings))
    finally:
        err = sp.stop()
    print("timings", timings)
    assert "Traceback" not in err, err[-3000:]


async def _fly(sp: SitlProcess, timings: dict[str, float]) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        t0 = time.monotonic()
        await m.add_any_connection(f"udpin://0.0.0.0:{sp.port('api')}")
        system = await m.first_autopilot(timeout_s=20.0)
        assert system is not None, "no autopilot discovered"
        timings["connect_s"] = time.monotonic() - t0
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await wait_until(tel.health_all_ok, bool, 20.0, "health all OK")
        timings["health_ok_s"] = time.monotonic() - t0
        h = await tel.health()
        assert h.is_local_position_ok and h.is_global_position_ok and h.is_home_position_ok and h.is_armable

        await act.set_takeoff_altitude(1.0)
        assert abs(await act.get_takeoff_altitude() - 1.0) < 1e-6
        assert not await tel.armed()
        t = time.perf_counter()
        await act.arm()
        timings["arm_call_ms"] = (time.perf_counter() - t) * 1e3
        await wait_until(tel.armed, bool, 10.0, "armed")

        await act.takeoff()
        await wait_until(tel.flight_mode, lambda f: f == FlightMode.TAKEOFF, 10.0, "TAKEOFF mode")
        await wait_until(tel.in_air, bool, 10.0, "in air")
        pos = await wait_until(tel.position, lambda p: p.relative_altitude_m > 0.7, 15.0, "climb to ~1 m")
        await wait_until(tel.flight_mode, lambda f: f == FlightMode.HOLD, 10.0, "HOLD after takeoff")
        await asyncio.sleep(2.0)  # not a wait: 2 s in hold before checking that it holds about 1 m
        pv = await tel.position_velocity_ned()
        alt = -pv.position.down_m
        assert 0.6 < (await tel.position()).relative_altitude_m < 1.5, "not holding about 1 m"
        n0, e0, d0 = pv.position.north_m, pv.position.east_m, pv.position.down_m

        # Offboard position: 1 m north of where it hovers.
        await off.set_position_ned(PositionNedYaw(n0, e0, d0, 0.0))
        await off.start()
        await wait_until(tel.flight_mode, lambda f: f == FlightMode.OFFBOARD, 10.0, "OFFBOARD")
        await off.set_position_ned(PositionNedYaw(n0 + 1.0, e0, d0, 0.0))
        await wait_until(tel.position_velocity_ned,
                         lambda p: math.hypot(p.position.north_m - (n0 + 1.0), p.position.east_m - e0) < 0.3
                         and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.3,
                         15.0, "arrive 1 m north")
        await asyncio.sleep(1.0)  # not a wait: it stays there for 1 s
        moved = (await tel.position_velocity_ned()).position
        assert math.hypot(moved.north_m - n0, moved.east_m - e0) > 0.7

        # Attitude setpoints: level, hover thrust, 2 s.
        param = ParamAsync(system)
        hover = await param.get_param_float("MPC_THR_HOVER")
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, hover))
        t_att = time.monotonic()
        while time.monotonic() - t_att < 2.0:
            assert await tel.flight_mode() == FlightMode.OFFBOARD
            assert await tel.in_air()
            e = await tel.attitude_euler()
            assert abs(e.roll_deg) < 5.0 and abs(e.pitch_deg) < 5.0
            await asyncio.sleep(0.1)  # not a wait: samples the 2 s attitude window at 10 Hz
        assert (await tel.position()).relative_altitude_m > 0.2, "fell during hover-thrust attitude offboard"

        await off.stop()
        await wait_until(tel.flight_mode, lambda f: f == FlightMode.HOLD, 10.0, "HOLD after offboard stop")
        await act.land()
        await wait_until(tel.flight_mode, lambda f: f == FlightMode.LAND, 10.0, "LAND")
        await wait_until(tel.landed_state, lambda s: s == LandedState.LANDING, 10.0, "landed state LANDING")
        await wait_until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 20.0, "on ground")
        await wait_until(tel.in_air, lambda v: not v, 10.0, "not in air")
        await wait_until(tel.armed, lambda v: not v, 15.0, "auto disarm")
