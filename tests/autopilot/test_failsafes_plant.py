"""Commander failsafes, closed loop with the test plant in lockstep (sim time), no sockets.

Variants the process tests (test_failsafes.py) do not cover: every offboard-loss action with exact sim-time
timings (land, hold after 0.5 s, RTL back home), the stream-before-switch rule, the geofence, setpoints
refused at the handler, lockstep determinism."""

from __future__ import annotations

import math

import pytest

from sitl.autopilot import commander as cm
from sitl.autopilot.navigator import OffboardSetpoint
from tests.autopilot.harness import Loop


def _airborne(cfg, alt: float = 1.5, **kw) -> Loop:
    loop = Loop(cfg, **kw)
    loop.run(1.0)
    ap, c = loop.ap, loop.ap.commander
    assert c.request_arm(True, False, ap.inputs()) == cm.ACCEPTED
    assert c.request_takeoff(alt, ap.inputs()) == cm.ACCEPTED
    assert loop.run(10.0, until=lambda l: l.ap.commander.mode == cm.AUTO_LOITER and not l.ap.commander.landed)
    loop.run(1.0)
    return loop


def _stream(loop: Loop, make, seconds: float, hz: float = 20.0) -> None:
    end = loop.plant.t_us + int(seconds * 1e6)
    period = 1.0 / hz
    while loop.plant.t_us < end:
        loop.ap.set_offboard(make())
        loop.run(period)


def _offboard(loop: Loop) -> tuple[float, float, float]:
    ap = loop.ap
    p = tuple(float(x) for x in ap.est.pos)
    _stream(loop, lambda: OffboardSetpoint("position", ap.t_us, pos=p, yaw=0.0), 0.5)
    assert ap.commander.request_mode(cm.OFFBOARD, ap.inputs()) == cm.ACCEPTED
    return p


@pytest.mark.parametrize("loss_t,action,expect", [(1.0, 4, cm.AUTO_LAND), (0.5, 5, cm.AUTO_LOITER), (1.0, 3, cm.AUTO_RTL)])
def test_offboard_loss_hold_then_action(cfg_factory, loss_t, action, expect) -> None:
    loop = _airborne(cfg_factory("sitl.position_source=gps"))
    ap, c = loop.ap, loop.ap.commander
    assert ap.params.set("COM_OF_LOSS_T", loss_t)[0]
    assert ap.params.set("COM_OBL_RC_ACT", action)[0]
    assert ap.params.set("COM_FAIL_ACT_T", 1.0)[0]
    p = _offboard(loop)
    _stream(loop, lambda: OffboardSetpoint("position", ap.t_us, pos=(p[0] + 0.5, p[1], p[2]), yaw=0.0), 2.0)
    assert c.mode == cm.OFFBOARD
    t_last = ap.offboard_t_us
    assert loop.run(loss_t + 0.5, until=lambda l: l.ap.commander.mode != cm.OFFBOARD)
    t_hold = (ap.t_us - t_last) * 1e-6
    assert c.mode == cm.AUTO_LOITER
    assert loss_t < t_hold <= loss_t + 0.1, t_hold
    assert c.failsafe == "offboard signal lost"
    if expect != cm.AUTO_LOITER:
        assert loop.run(1.2, until=lambda l: l.ap.commander.mode == expect)
        t_act = (ap.t_us - t_last) * 1e-6
        assert loss_t + 1.0 <= t_act <= loss_t + 1.1, t_act
    else:
        loop.run(2.0)
        assert c.mode == cm.AUTO_LOITER
    if expect in (cm.AUTO_LAND, cm.AUTO_RTL):
        assert loop.run(40.0, until=lambda l: not l.ap.commander.armed), "no landing + auto disarm"
        assert loop.plant.touchdowns and abs(loop.plant.touchdowns[0]) < 1.0, loop.plant.touchdowns
    if expect == cm.AUTO_RTL:
        assert math.hypot(loop.plant.p[0], loop.plant.p[1]) < 0.5  # back home


def test_offboard_needs_stream_before_switch(cfg_factory) -> None:
    loop = _airborne(cfg_factory("sitl.position_source=gps"))
    ap, c = loop.ap, loop.ap.commander
    assert c.request_mode(cm.OFFBOARD, ap.inputs()) == cm.DENIED
    ap.set_offboard(OffboardSetpoint("position", ap.t_us, pos=(0.0, 0.0, -1.5), yaw=0.0))
    loop.run(0.6)  # older than 0.5 s: under 2 Hz
    assert c.request_mode(cm.OFFBOARD, ap.inputs()) == cm.DENIED
    ap.set_offboard(OffboardSetpoint("position", ap.t_us, pos=(0.0, 0.0, -1.5), yaw=0.0))
    assert c.request_mode(cm.OFFBOARD, ap.inputs()) == cm.ACCEPTED


def test_vision_loss_lands_softly(cfg_factory) -> None:
    loop = _airborne(cfg_factory("sitl.position_source=vision"), alt=2.0)
    ap, c = loop.ap, loop.ap.commander
    assert ap.est.source == "vision" and ap.est.pos_valid()
    loop.vision = False  # mocap stops
    t0 = ap.t_us
    assert loop.run(1.0, until=lambda l: l.ap.commander.mode == cm.AUTO_LAND)
    assert (ap.t_us - t0) * 1e-6 <= ap.params["COM_POS_FS_DELAY"] + 0.1
    assert c.failsafe == "position lost"
    assert loop.run(30.0, until=lambda l: l.plant.on_ground and l.ap.commander.landed)
    assert abs(loop.plant.touchdowns[0]) < 1.0, loop.plant.touchdowns
    assert loop.run(5.0, until=lambda l: not l.ap.commander.armed)


FENCE_X_M = 1.0
# The breach is decided on the estimate, once per IMU sample (sitl.imu_rate_hz 250: every 4 ms); the
# estimate (GPS fixes at 10 Hz, no noise here, IMU prediction between them) lagged the truth by 1.4 mm.
# Measured (this test, 2026-12-18): the truth crossed x = 1 m at 2.06 m/s and the switch to hold came
# 2.0 ms later (x = 1.0045 m one 1 ms physics step after it). Bound: 10 ms at the speed of the
# crossing (2 cm here): one commander period plus 6 ms of estimator lag.
DETECTION_LATENCY_MAX_S = 0.010
# The hold point is PX4's hold with braking distance (navigator.py): position + 0.3 s x velocity at
# the switch, 0.62 m past the fence here. The vehicle overshoots it (max x 2.27 m, braking from
# 2.06 m/s) and is back at it 6 s after the breach, settled 8 s after it: measured 8-15 s after it
# in 1 s windows, mean within 4 mm of the hold point, std 0.2-1.1 mm (no noise in this plant).
# Bounds over 8-11 s: 1 cm and 5 mm.
BRAKING_S = 0.3
SETTLE_S = 8.0
HOLD_OFFSET_MAX_M = 0.01
HOLD_STD_MAX_M = 0.005


def test_geofence_breach_holds_at_the_fence(cfg_factory) -> None:
    cfg = cfg_factory("sitl.position_source=gps", "sitl.geofence.box_min_ned_m=[-5,-5,-10]",
                      f"sitl.geofence.box_max_ned_m=[{FENCE_X_M},5,1]")
    loop = _airborne(cfg)
    ap, c = loop.ap, loop.ap.commander
    p = _offboard(loop)
    toward = lambda: OffboardSetpoint("position", ap.t_us, pos=(3.0, p[1], p[2]), yaw=0.0)  # noqa: E731
    # towards x = 3 m in offboard, setpoints at 20 Hz, one physics step (1 ms) at a time until the breach
    t_end = loop.t + 6.0
    while c.mode == cm.OFFBOARD and loop.t < t_end:
        if loop.n % 50 == 0:
            ap.set_offboard(toward())
        loop.step()
    x_switch, v_switch = float(loop.plant.p[0]), float(loop.plant.vel[0])
    assert c.mode == cm.AUTO_LOITER and c.failsafe == "geofence breached", (c.mode, x_switch)
    assert v_switch > 1.0, v_switch  # flying at the fence, not creeping: the latency bound means something
    assert FENCE_X_M <= x_switch <= FENCE_X_M + v_switch * DETECTION_LATENCY_MAX_S, (x_switch, v_switch)
    hold_x = ap.nav._hold[0]
    assert hold_x == pytest.approx(x_switch + BRAKING_S * v_switch, abs=0.01), (hold_x, x_switch, v_switch)
    _stream(loop, toward, SETTLE_S)  # the offboard stream goes on: a hold after a breach does not return to it
    xs: list[float] = []
    for _ in range(300):  # 3 s, every 10 ms
        loop.run(0.01)
        xs.append(float(loop.plant.p[0]))
    mean = sum(xs) / len(xs)
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert c.mode == cm.AUTO_LOITER
    assert abs(mean - hold_x) < HOLD_OFFSET_MAX_M and std < HOLD_STD_MAX_M, (mean, std, hold_x)


def test_invalid_setpoints_rejected_state_kept(cfg_factory) -> None:
    """Non-finite / out-of-range offboard setpoints through the protocol handler are counted and ignored."""
    from pymavlink.dialects.v20 import common as m

    loop = _airborne(cfg_factory("sitl.position_source=gps"))
    ap = loop.ap
    p = _offboard(loop)
    good = ap.offboard

    class FakeLink:
        name = "api"

        def send(self, msg):
            pass

    bad_msgs = [
        m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5),
        m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.5),
        m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.inf),
        m.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 1e3, 0, 0, 0.5),
        m.MAVLink_set_attitude_target_message(0, 1, 1, 7, [2.0, 0, 0, 0], 0, 0, 0, 0.5),
        m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x9F8, math.nan, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0),
        m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x9C7, 0, 0, 0, 1e6, 0, 0, 0, 0, 0, 0, 0),
        m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x9F8, 0, 0, -1, 0, 0, 0, 0, 0, 0, math.inf, 0),
        m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 8, 0x9F8, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
    before = sum(ap.protocol.rejected.values())
    for msg in bad_msgs:
        ap.protocol.handle(FakeLink(), msg, None)
        assert ap.offboard is good
    assert sum(ap.protocol.rejected.values()) - before == len(bad_msgs)  # each one refused...
    assert not ap.protocol.exceptions  # ...by a check, not by a handler raising
    loop.run(0.5)
    assert ap.commander.mode == cm.OFFBOARD
    assert math.dist(tuple(loop.plant.p), p) < 0.3


def test_lockstep_is_deterministic(cfg_factory) -> None:
    def run():
        loop = _airborne(cfg_factory("sitl.position_source=gps"), gps_noise_m=0.3, gps_vert_noise_m=0.5, seed=3)
        log = []
        for _ in range(50):
            loop.run(0.02)
            log.append((loop.ap.motors, tuple(loop.ap.est.pos)))
        return log

    assert run() == run()
