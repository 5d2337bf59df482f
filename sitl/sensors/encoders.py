"""Joint encoders like Dynamixel: positions in ticks (arms.encoder_ticks_per_rev), velocities in
0.229 rev/min units (the XM series' "present velocity" unit), published as JointState."""

from __future__ import annotations

import math

from bridge.msgs.types import ArmJointState, JointState
from sitl.manipulator.arms import DualArm

VELOCITY_UNIT_RADPS = 0.229 * 2.0 * math.pi / 60.0


class JointEncoders:
    def __init__(self, ticks_per_rev: int) -> None:
        self.rad_per_tick = 2.0 * math.pi / ticks_per_rev
        self.seq = 0

    def quantize_pos(self, q: float) -> float:
        return round(q / self.rad_per_tick) * self.rad_per_tick

    @staticmethod
    def quantize_vel(v: float) -> float:
        return round(v / VELOCITY_UNIT_RADPS) * VELOCITY_UNIT_RADPS

    def measure(self, t_us: int, arms: DualArm) -> JointState:
        qp, qv = self.quantize_pos, self.quantize_vel
        q, v = arms.q, arms.v

        def arm(side: int) -> ArmJointState:
            b = 3 * side
            return ArmJointState(
                joint_pos_rad=(qp(q[b]), qp(q[b + 1]), qp(q[b + 2])),
                joint_vel_radps=(qv(v[b]), qv(v[b + 1]), qv(v[b + 2])),
                claw_pos_rad=qp(arms.claw[side]),
                claw_vel_radps=qv(arms.claw_v[side]),
            )

        seq = self.seq
        self.seq += 1
        return JointState(t_us=t_us, seq=seq, right=arm(0), left=arm(1))
