"""Servo dynamics (velocity and torque limits) and bad commands dropped, never a crash."""

from __future__ import annotations

import math

from bridge.msgs.types import ArmJointCommand, GripperCommand, JointCommand
from sitl.manipulator.arms import DualArm
from sitl.runner import SitlRunner
from tests.sitl.conftest import quiet_cfg
from uam.config import UamConfig

ARMS = UamConfig().arms


def _run(arms, steps):
    vmax = amax = 0.0
    prev_v = arms.v[0]
    for _ in range(steps):
        arms.step()
        vmax = max(vmax, abs(arms.v[0]))
        amax = max(amax, abs(arms.v[0] - prev_v) / arms.dt)
        prev_v = arms.v[0]
    return vmax, amax


def test_servo_respects_the_commanded_velocity_and_reaches_the_target():
    arms = DualArm(ARMS, 0.001, 9.8)
    arms.command_arm(0, (1.0, 0.0, 0.0), max_vel_radps=1.0)
    vmax, _ = _run(arms, 1500)
    assert vmax <= 1.0 + 1e-12 and vmax > 0.99
    assert arms.q[0] == 1.0 and arms.v[0] == 0.0


def test_servo_acceleration_is_torque_limited():
    arms = DualArm(ARMS, 0.001, 9.8)
    arms.command_arm(0, (1.0, 0.0, 0.0))
    _, amax = _run(arms, 50)
    # Inertia the shoulder drives with the arm straight (q2 = 0): both segments about the shoulder.
    inertia = arms.JA + arms.mB * arms.l1**2 + 2 * arms.l1 * arms.muB + arms.JB
    assert amax <= ARMS.shoulder_pitch.stall_torque_nm / inertia * 1.0001
    assert amax > 0.5 * ARMS.shoulder_pitch.stall_torque_nm / inertia


def test_joint_targets_are_clamped_to_the_limits():
    arms = DualArm(ARMS, 0.001, 9.8)
    assert arms.command_arm(1, (10.0, 0.0, 0.0)) is True
    assert arms.target[3] == ARMS.joint_max_rad[0]


def test_nan_joint_command_is_dropped_and_counted():
    runner = SitlRunner(quiet_cfg())
    try:
        bad = JointCommand(t_us=0, seq=1, right=ArmJointCommand((math.nan, 0.0, 0.0)), left=ArmJointCommand((0.0, 0.0, 0.0)))
        assert runner.handle_joint_command(bad) is False
        assert runner.rejected_commands == 1 and runner.world.arms.target == [0.0] * 6
        good = JointCommand(t_us=0, seq=2, right=ArmJointCommand((0.5, 0.0, 0.0), 2.0), left=ArmJointCommand((0.0, 0.0, 0.0)))
        assert runner.handle_joint_command(good) is True and runner.world.arms.target[0] == 0.5
        runner.handle_gripper_command(GripperCommand(t_us=0, seq=3, right_claw_closed=True, left_claw_closed=False))
        runner.step(500_000)
        assert runner.world.arms.claw_closed(0) and not runner.world.arms.claw_closed(1)
        assert runner.world.set_motors((math.nan, 0.0, 0.0, 0.0)) is False
    finally:
        runner.close()
