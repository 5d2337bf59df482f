"""Rod payload: grasp at the grasp points, miss 5 cm off, release onto a stand, placement error."""

from __future__ import annotations

import math

from sitl.payload.rod import Rod, RodState
from tests.sitl.conftest import quiet_cfg
from uam.config import UamConfig

# With the arms hanging (q = 0) the claws are at body (0.05, -+0.12, -0.45): a vehicle at yaw 0
# (body x = east, y = north) at (-0.05, 0, 0.75) puts them on the rod's grasp points (0, -+0.12, 0.30).
AT_GRASP = [-0.05, 0.0, 0.75]


def _close_claws_and_wait(world, steps=600, stop_when_held=False):
    world.command_claws(True, True)
    for _ in range(steps):
        world.step_once()
        if stop_when_held and world.rod.state == RodState.HELD:
            return


def test_grasp_at_grasp_points_succeeds_and_adds_the_payload_mass(make_world):
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": AT_GRASP, "payload_mass_kg": 0.3}))
    world.spin_up_motors(world.hover_command())
    m0 = world.total_mass_kg()
    _close_claws_and_wait(world)
    assert world.rod.state == RodState.HELD and world.rod.grasped
    assert abs(world.total_mass_kg() - m0 - 0.3) < 1e-6
    assert [e for _, e in world.events] == ["grasp"]


def test_grasp_5cm_off_misses_and_adds_no_mass(make_world):
    off = [AT_GRASP[0] + 0.05, AT_GRASP[1], AT_GRASP[2]]
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": off}))
    world.spin_up_motors(world.hover_command())
    m0 = world.total_mass_kg()
    _close_claws_and_wait(world)
    assert world.rod.state == RodState.RESTING and world.rod.grasp_misses == 1 and not world.rod.grasped
    assert abs(world.total_mass_kg() - m0) < 1e-9
    assert abs(world.rod.last_miss_m - 0.05) < 0.005


def test_grasp_does_not_jump_the_body(make_world):
    world = make_world(quiet_cfg(scenario={"initial_pos_enu_m": AT_GRASP}))
    world.spin_up_motors(world.hover_command())
    before = world.truth().pos_ned_m
    _close_claws_and_wait(world, steps=301)
    after = world.truth().pos_ned_m
    assert world.rod.state == RodState.HELD
    assert math.dist(before, after) < 0.003, math.dist(before, after)


def test_held_rod_moves_with_the_vehicle_and_release_puts_it_on_the_target_stand(make_world):
    # The target stand 10 cm above the start stand; the vehicle lifts the rod onto it.
    cfg = quiet_cfg(scenario={"initial_pos_enu_m": AT_GRASP}, payload={"target_stand_enu_m": [0.0, 0.0, 0.40]})
    world = make_world(cfg)
    world.spin_up_motors(world.hover_command())
    _close_claws_and_wait(world, stop_when_held=True)
    assert world.rod.state == RodState.HELD
    hover = world.hover_command()  # at once: now with the rod's weight, balanced about the new CG
    world.set_motors(tuple(1.05 * c for c in hover))  # about 10 % more thrust: a straight climb
    for _ in range(400):
        world.step_once()
    world.set_motors(hover)
    for _ in range(200):
        world.step_once()
    assert world.rod.state == RodState.HELD
    world.command_claws(False, False)
    for _ in range(1000):
        world.step_once()
    rod = world.rod
    assert rod.state == RodState.RESTING, rod.state
    assert rod.support == "target_stand" and rod.delivered
    err = rod.placement_error_m()
    assert err < 0.02, err
    assert abs(err - math.dist(rod.centre_enu, cfg.payload.target_stand_enu_m)) < 1e-12


def test_rod_dropped_off_the_stands_falls_to_the_floor_and_reports_its_error():
    cfg = UamConfig().payload
    rod = Rod(cfg, 0.3, 9.8)
    rod.attach((0.0, 0.0, -0.4), (0.0, 1.0, 0.0), (0.05, -0.12, -0.45), (0.05, 0.12, -0.45))
    rod.release((3.0, 3.0, 1.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0))
    for _ in range(2000):
        rod.step(0.001)
    assert rod.state == RodState.RESTING and rod.support == "floor" and not rod.delivered
    expected = math.dist((3.0, 3.0, cfg.radius_m), cfg.target_stand_enu_m)
    assert abs(rod.placement_error_m() - expected) < 1e-9
