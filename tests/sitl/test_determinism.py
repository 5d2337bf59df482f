"""Same seed + config -> bit-identical trajectories; another seed -> different noise."""

from __future__ import annotations

from sitl.rng import stream
from sitl.runner import SitlRunner, SitlSinks
from sitl.interfaces import MotorCommand
from uam.config import config_from_mapping


def _trajectory(seed: int):
    cfg = config_from_mapping({"scenario": {"seed": seed, "initial_pos_enu_m": [0, 0, 3.0], "gust_std_mps": 0.5,
                                            "mocap_dropout_prob": 0.05}})
    out = []
    runner = SitlRunner(cfg, sinks=SitlSinks(mocap=out.append))
    try:
        runner.world.spin_up_motors(runner.world.hover_command())
        runner.set_motor_command(MotorCommand(0, runner.world.hover_command()))
        runner.world.command_arm(0, (0.8, -0.4, 0.3))
        runner.step(2_000_000)
        truth = runner.world.truth()
    finally:
        runner.close()
    return out, truth


def test_same_seed_same_config_is_bit_identical():
    a, ta = _trajectory(7)
    b, tb = _trajectory(7)
    assert len(a) == len(b) > 150
    assert a == b  # msgspec structs compare field by field, floats exactly (NaN dropouts aside: same positions)
    assert ta == tb


def test_different_seed_gives_different_noise():
    a, ta = _trajectory(7)
    c, tc = _trajectory(8)
    assert [s.pos_enu_m for s in a if s.valid][:50] != [s.pos_enu_m for s in c if s.valid][:50]
    assert ta.pos_ned_m != tc.pos_ned_m


def test_streams_are_independent_by_name():
    x = stream(0, "mocap.position").standard_normal(5).tolist()
    stream(0, "something.new").standard_normal(100)
    assert stream(0, "mocap.position").standard_normal(5).tolist() == x
    assert stream(1, "mocap.position").standard_normal(5).tolist() != x
