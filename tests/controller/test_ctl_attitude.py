"""Force → attitude setpoint: direction, yaw, tilt and thrust limits, zero and downward demands."""

from __future__ import annotations

import math

import numpy as np

from controller.attitude import ForceToAttitude
from uam.config.controller import ControlLimits
from uam.frames import quat_rotate, quat_to_rotmat

LIMITS = ControlLimits()  # 35°, 2..85 N


def tilt_deg(q) -> float:
    z = quat_rotate(q, (0.0, 0.0, 1.0))
    return math.degrees(math.acos(max(-1.0, min(1.0, z[2]))))


def test_unsaturated_demand_gives_body_z_along_force_and_exact_thrust_and_yaw():
    f2a = ForceToAttitude(LIMITS)
    rng = np.random.default_rng(0)
    for _ in range(500):
        u = (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(40, 60))
        yaw = rng.uniform(-math.pi, math.pi)
        cmd = f2a(u, yaw)
        assert not (cmd.tilt_saturated or cmd.thrust_saturated)
        z = np.array(quat_rotate(cmd.q_enu_flu_wxyz, (0.0, 0.0, 1.0)))
        assert np.allclose(z * cmd.thrust_n, u, atol=1e-9)
        r = quat_to_rotmat(cmd.q_enu_flu_wxyz)
        heading = math.atan2(r[1, 0], r[0, 0])  # heading of body x in the horizontal plane
        assert abs(math.remainder(heading - yaw, 2 * math.pi)) < 1e-9


def test_given_large_horizontal_demand_when_mapped_then_tilt_is_limited_and_vertical_kept():
    f2a = ForceToAttitude(LIMITS)
    cmd = f2a((200.0, -150.0, 47.53), 0.3)
    assert cmd.tilt_saturated
    assert tilt_deg(cmd.q_enu_flu_wxyz) <= LIMITS.max_tilt_deg + 1e-9
    assert abs(cmd.force_enu_n[2] - 47.53) < 1e-9  # altitude priority
    # direction of the horizontal part is kept
    assert abs(math.atan2(cmd.force_enu_n[1], cmd.force_enu_n[0]) - math.atan2(-150.0, 200.0)) < 1e-12


def test_given_demand_above_max_thrust_when_mapped_then_thrust_is_capped_horizontal_first():
    f2a = ForceToAttitude(LIMITS)
    cmd = f2a((40.0, 0.0, 80.0), 0.0)
    assert cmd.thrust_saturated and cmd.thrust_n <= LIMITS.max_thrust_n + 1e-9
    assert abs(cmd.force_enu_n[2] - 80.0) < 1e-9
    cmd = f2a((0.0, 0.0, 500.0), 0.0)
    assert cmd.thrust_saturated and abs(cmd.thrust_n - LIMITS.max_thrust_n) < 1e-9
    assert tilt_deg(cmd.q_enu_flu_wxyz) < 1e-6


def test_given_zero_thrust_demand_when_mapped_then_level_minimum_thrust_no_nan():
    f2a = ForceToAttitude(LIMITS)
    cmd = f2a((0.0, 0.0, 0.0), 1.0)
    values = (*cmd.q_enu_flu_wxyz, cmd.thrust_n, *cmd.force_enu_n)
    assert all(math.isfinite(v) for v in values)
    assert cmd.thrust_saturated
    assert abs(cmd.thrust_n - LIMITS.min_thrust_n) < 1e-9
    assert tilt_deg(cmd.q_enu_flu_wxyz) < 1e-6


def test_given_downward_demand_when_mapped_then_upright_within_tilt_at_min_thrust():
    f2a = ForceToAttitude(LIMITS)
    for u in [(0.0, 0.0, -30.0), (5.0, -3.0, -100.0), (100.0, 0.0, -1.0)]:
        cmd = f2a(u, 0.0)
        assert cmd.thrust_saturated
        assert tilt_deg(cmd.q_enu_flu_wxyz) <= LIMITS.max_tilt_deg + 1e-9
        assert LIMITS.min_thrust_n - 1e-9 <= cmd.thrust_n <= LIMITS.max_thrust_n
        assert cmd.force_enu_n[2] > 0.0


def test_zero_min_thrust_still_gives_a_defined_attitude():
    f2a = ForceToAttitude(ControlLimits(min_thrust_n=0.0))
    cmd = f2a((0.0, 0.0, 0.0), 0.0)
    assert all(math.isfinite(v) for v in cmd.q_enu_flu_wxyz) and cmd.thrust_n >= 0.0
