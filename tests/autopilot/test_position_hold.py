"""Position hold of the autopilot on the SITL world (JSBSim, in-process, lockstep on sim time).

The truth comes from the world (sitl.world.World.truth), never from the autopilot.
GPS noise is switched off where a test measures the controller, not the sensor.
"""

from __future__ import annotations

import math

import pytest

from sitl.autopilot import commander as cm
from sitl.autopilot.autopilot import Autopilot
from sitl.autopilot.navigator import OffboardSetpoint
from sitl.runner import SitlRunner, SitlSinks
from uam.frames import quat_to_euler_zyx, wrap_pi, yaw_enu_to_ned

NO_GPS_NOISE = ("scenario.gps_vert_noise_m=0", "scenario.gps_noise_m=0", "scenario.gps_vel_noise_mps=0")

# Measured 2026-12-18 on 12eeaa4 (these tests' scenarios in-process; the hold after takeoff also at
# ENU yaw 2.0 and -1.0): horizontal excursion 0.186-0.192 m, heading error 0.037-0.038 deg, final
# heading error <= 0.016 deg. With the NED-yaw-0 bug: 16 m at 45 deg tilt, a 90 deg heading error.
HORIZONTAL_EXCURSION_MAX_M = 0.30
HEADING_ERROR_MAX_DEG = 0.5
# Sag after attitude offboard, max |z - z at the switch| over 5 s of hold: 2.8 cm (mass 1.1), 4.1 cm
# (0.9), 3.1 / 4.1 cm at 1.05 / 0.95 (docs/autopilot.md still says 1-2 cm). Integrator reset at every
# attitude setpoint (the bug): 11-16 cm.
SAG_MAX_M = 0.05
# Default GPS noise, 20 s of hold 15 s after takeoff, seeds 0-5: z std 0.025-0.057 m (docs/autopilot.md:
# 2.5-6 cm), seed 3 0.057 and seed 4 0.032; with the old height gain (0.35/s) seed 3 gave 0.10 m.
# Hold height 1.19-1.89 m for 1.5 m (home from the fixes averaged at rest: 3 sigma of that average is 0.5 m).
Z_STD_MAX_M = 0.08
HOLD_HEIGHT_TOLERANCE_M = 0.5


class World:
    def __init__(self, cfg) -> None:
        self.ap = Autopilot(cfg, open_links=False)
        self.r = SitlRunner(cfg, self.ap, SitlSinks())

    def run(self, seconds: float, each=None) -> None:
        end = self.r.t_us + int(seconds * 1e6)
        while self.r.t_us < end:
            self.r.step(self.r.t_us + 10_000)
            if each is not None:
                each()

    def truth(self):
        return self.r.world.truth()

    def takeoff(self, alt: float = 1.5) -> None:
        self.run(2.0)
        ap, c = self.ap, self.ap.commander
        assert c.request_arm(True, False, ap.inputs()) == cm.ACCEPTED
        assert c.request_takeoff(alt, ap.inputs()) == cm.ACCEPTED
        self.run(4.0)
        assert c.mode == cm.AUTO_LOITER and not c.landed

    def close(self) -> None:
        self.r.close()
        self.ap.close()


@pytest.mark.parametrize("yaw_enu", [0.0, 1.0, -2.5])
def test_gps_hold_after_takeoff_stays_put_with_the_true_heading(cfg_factory, yaw_enu) -> None:
    """No magnetometer: the heading at boot must be the vehicle's (ENU yaw 0 is NED yaw 90 deg). With NED yaw 0
    assumed, the hold after takeoff spiralled out to 16 m at 45 deg tilt before the heading converged."""
    w = World(cfg_factory("sitl.position_source=gps", f"scenario.initial_yaw_enu_rad={yaw_enu}", *NO_GPS_NOISE))
    try:
        w.takeoff()
        worst = [0.0, 0.0]

        def each() -> None:
            t = w.truth()
            worst[0] = max(worst[0], math.hypot(t.pos_ned_m[0], t.pos_ned_m[1]))
            worst[1] = max(worst[1], abs(wrap_pi(w.ap.est.yaw() - quat_to_euler_zyx(t.q_ned_frd)[2])))

        w.run(8.0, each)
        assert worst[0] < HORIZONTAL_EXCURSION_MAX_M, f"horizontal excursion {worst[0]:.3f} m"
        assert math.degrees(worst[1]) < HEADING_ERROR_MAX_DEG, f"heading error {math.degrees(worst[1]):.3f} deg"
        final = abs(wrap_pi(quat_to_euler_zyx(w.truth().q_ned_frd)[2] - yaw_enu_to_ned(yaw_enu)))
        assert math.degrees(final) < HEADING_ERROR_MAX_DEG, f"final heading off by {math.degrees(final):.3f} deg"
    finally:
        w.close()


@pytest.mark.parametrize("mass_scale", [1.1, 0.9])
def test_hold_after_attitude_offboard_does_not_sag(cfg_factory, mass_scale) -> None:
    """Attitude offboard at the thrust that held the vehicle, then the setpoints stop -> hold.

    PX4 keeps the velocity integrators while position control is off and estimates the hover thrust
    (mc_hover_thrust_estimator) so the hold starts with the right thrust. Resetting the integrator at every
    attitude setpoint (as before) made the hold sag by 13-14 cm with a 10 % mass mismatch and recover in ~4 s."""
    w = World(cfg_factory("sitl.position_source=gps", f"scenario.mass_scale={mass_scale}", *NO_GPS_NOISE))
    ap, c = w.ap, w.ap.commander
    try:
        w.takeoff()
        w.run(2.0)
        thrusts: list[float] = []
        w.run(1.0, lambda: thrusts.append(ap.thrust_sp))  # what ATTITUDE_TARGET reports to a client
        hover = sum(thrusts) / len(thrusts)
        assert ap.hte.valid and ap.hte.hover == pytest.approx(hover, abs=0.01), (ap.hte.hover, hover)

        def stream() -> None:
            ap.set_offboard(OffboardSetpoint("attitude", ap.t_us, q=(1.0, 0.0, 0.0, 0.0), thrust=hover))

        w.run(0.5, stream)
        assert c.request_mode(cm.OFFBOARD, ap.inputs()) == cm.ACCEPTED
        w.run(2.0, stream)
        z: list[float] = []
        modes: list = []

        def each() -> None:
            modes.append(c.mode)
            z.append(w.truth().pos_ned_m[2])

        w.run(6.5, each)
        i = next(k for k, m in enumerate(modes) if m != cm.OFFBOARD)
        assert modes[i] == cm.AUTO_LOITER and c.failsafe == "offboard signal lost"
        after = z[i:i + 500]  # 5 s of hold
        dev = max(abs(x - z[i]) for x in after)
        assert dev < SAG_MAX_M, f"z excursion {dev:.3f} m after the switch to hold"
    finally:
        w.close()


@pytest.mark.parametrize("seed", [3, 4])
def test_gps_hold_height_and_wander_with_gps_noise(cfg_factory, seed) -> None:
    """Default GPS noise (0.5 m height, white at 10 Hz). Armed 1 s after boot (as the process tests do):
    home is set on arming from fixes averaged at rest, so the hold is at the takeoff height within 3 sigma of
    that average (0.5 m); the vertical observer leans on the GPS velocity, so the hold wanders little.
    Before: home from the first fix and height gain 0.35/s: seed 3 held at 2.04 m, seed 4 at -0.22 m (on the
    ground), z std over 20 s 0.10 m (seed 3)."""
    w = World(cfg_factory("sitl.position_source=gps", f"scenario.seed={seed}"))
    try:
        w.run(1.0)
        z_rest = w.truth().pos_ned_m[2]
        ap, c = w.ap, w.ap.commander
        assert c.request_arm(True, False, ap.inputs()) == cm.ACCEPTED
        assert c.request_takeoff(1.5, ap.inputs()) == cm.ACCEPTED
        w.run(15.0)
        zs: list[float] = []
        w.run(20.0, lambda: zs.append(w.truth().pos_ned_m[2]))
        mean = sum(zs) / len(zs)
        std = math.sqrt(sum((z - mean) ** 2 for z in zs) / len(zs))
        assert c.mode == cm.AUTO_LOITER and not c.landed
        assert abs((z_rest - mean) - 1.5) < HOLD_HEIGHT_TOLERANCE_M, f"holds at {z_rest - mean:.2f} m for a 1.5 m takeoff"
        assert std < Z_STD_MAX_M, f"z std {std:.3f} m"
    finally:
        w.close()
