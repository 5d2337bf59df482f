"""Airframe on JSBSim: hover, free fall, injected force, legs, mass from config."""

from __future__ import annotations

import math

from sitl.vehicle import airframe
from tests.sitl.conftest import NO_DRAG, quiet_cfg


def _alt(world) -> float:
    return -world.truth().pos_ned_m[2]


def test_mass_is_the_papers_and_thrust_to_weight_about_two(make_world):
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": [0, 0, 2.0]}))
    m = world.total_mass_kg()
    t_over_w = world.cfg.vehicle.max_total_thrust_n / (m * world.g)
    assert abs(m - 4.85) < 1e-6, m
    assert 1.9 < t_over_w < 2.1, t_over_w
    assert abs(world.vehicle.gravity_mps2() - 9.8) < 1e-4


def test_mass_scale_scales_the_true_mass(make_world):
    world = make_world(quiet_cfg(scenario={"mass_scale": 1.15, "initial_pos_enu_m": [0, 0, 2.0]}))
    assert abs(world.total_mass_kg() - 1.15 * 4.85) < 1e-6


def test_hover_command_holds_altitude_within_1cm_for_10s(make_world):
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": [0, 0, 2.0]}))
    world.spin_up_motors(world.hover_command())
    z0 = _alt(world)
    worst = 0.0
    for _ in range(10):
        for _ in range(1000):
            world.step_once()
        worst = max(worst, abs(_alt(world) - z0))
    assert worst < 0.01, f"altitude moved {worst:.4f} m in 10 s"


def test_free_fall_with_motors_off_matches_g(make_world):
    world = make_world(quiet_cfg(vehicle=NO_DRAG, scenario={"initial_pos_enu_m": [0, 0, 20.0]}))
    z0 = _alt(world)
    for _ in range(1000):
        world.step_once()
    dz = z0 - _alt(world)
    g_meas = 2.0 * dz / 1.0**2
    assert abs(g_meas - 9.8) / 9.8 < 1e-3, g_meas
    assert abs(-world.truth().vel_ned_mps[2] + 9.8) < 0.01


def test_injected_force_gives_f_over_m_within_1_percent(make_world):
    f = 6.0
    cfg = quiet_cfg(
        vehicle=NO_DRAG,
        scenario={"initial_pos_enu_m": [0, 0, 5.0], "force_pulses": [{"t_start_s": 0.1, "duration_s": 0.5, "force_enu_n": [0.0, 0.0, f]}]},
    )
    world = make_world(cfg)
    world.spin_up_motors(world.hover_command())
    for _ in range(100):
        world.step_once()
    v0 = -world.truth().vel_ned_mps[2]
    for _ in range(500):
        world.step_once()
    a = (-world.truth().vel_ned_mps[2] - v0) / 0.5
    expected = f / world.total_mass_kg()
    assert abs(a - expected) / expected < 0.01, (a, expected)


def test_sits_on_the_legs_then_takes_off_and_lands(make_world):
    world = make_world(quiet_cfg())
    for _ in range(1000):
        world.step_once()
    rest = _alt(world)
    assert world.truth().on_ground and abs(rest - world.cfg.vehicle.gear.leg_height_m) < 0.02, rest
    hover = world.hover_command()
    world.set_motors(tuple(min(1.0, 1.1 * c) for c in hover))  # ~20 % more thrust than weight
    for _ in range(1500):
        world.step_once()
    assert not world.truth().on_ground and _alt(world) > rest + 0.3
    world.set_motors(tuple(0.9 * c for c in hover))
    for _ in range(4000):
        world.step_once()
        if world.truth().on_ground:
            break
    assert world.truth().on_ground


def test_friction_matches_config_at_terminal_velocity(make_world):
    """Falling with motors off reaches the speed where F_f(v) = weight (paper's linear+quadratic F_f)."""
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": [0, 0, 500.0]}))
    for _ in range(20000):
        world.step_once()
    v = -world.truth().vel_ned_mps[2]
    lin, quad = world.cfg.vehicle.drag.linear_n_per_mps[2], world.cfg.vehicle.drag.quadratic_n_per_mps2[2]
    w = world.total_mass_kg() * 9.8
    v_term = (-lin + math.sqrt(lin * lin + 4 * quad * w)) / (2 * quad)
    assert abs(abs(v) - v_term) / v_term < 0.01, (v, v_term)


def test_airframe_xml_is_generated_from_config():
    from uam.config import UamConfig

    cfg = UamConfig()
    xml = airframe.airframe_xml(cfg.vehicle, cfg.arms, 1.0, [(0.0, 0.0, 0.0)] * 8, [0.1] * 8)
    assert "uam_quad" in xml and xml.count("<pointmass") == airframe.N_POINT_MASSES and xml.count('type="BOGEY"') == 4
