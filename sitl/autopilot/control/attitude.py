"""Quaternion attitude control (PX4 AttitudeControl): attitude error -> body-rate setpoint.

Roll/pitch are prioritized over yaw: the reduced attitude (thrust axis) error is
corrected first and the yaw error is blended in with weight yaw_p / roll_p, as in
PX4's mc_att_control.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from uam.frames import quat_conjugate, quat_multiply, quat_normalize, quat_rotate

from sitl.autopilot import vec
from sitl.autopilot.vec import Vec3


class AttitudeController:
    def __init__(self, roll_p: float = 6.5, pitch_p: float = 6.5, yaw_p: float = 2.8,
                 rate_max: Vec3 = (3.84, 3.84, 3.49)) -> None:
        self.p = (roll_p, pitch_p, yaw_p)
        self.rate_max = rate_max

    def update(self, q: Sequence[float], q_sp: Sequence[float], yaw_rate_ff: float = 0.0) -> Vec3:
        """Body rate setpoint (FRD, rad/s) to drive attitude q to q_sp (both NED<-FRD)."""
        q = quat_normalize(q)
        q_sp = quat_normalize(q_sp)
        e_z = quat_rotate(q, (0.0, 0.0, 1.0))
        e_z_d = quat_rotate(q_sp, (0.0, 0.0, 1.0))
        # Reduced attitude: shortest rotation from e_z to e_z_d (world frame).
        c = vec.dot(e_z, e_z_d)
        axis = vec.cross(e_z, e_z_d)
        if c < -0.99999:
            qd_red = (0.0, 1.0, 0.0, 0.0)
        else:
            qd_red = quat_normalize((1.0 + c, axis[0], axis[1], axis[2]))
        qd_red = quat_multiply(qd_red, q)  # world rotation applied to current attitude
        # Yaw part left between qd_red and q_sp, blended by the yaw weight.
        q_mix = quat_multiply(quat_conjugate(qd_red), q_sp)
        q_mix = quat_normalize(q_mix)
        w = self.p[2] / self.p[0] if self.p[0] > 0 else 0.0
        w = vec.clamp(w, 0.0, 1.0)
        ang_w = vec.clamp(q_mix[0], -1.0, 1.0)
        ang_z = vec.clamp(q_mix[3], -1.0, 1.0)
        q_yaw = (math.cos(w * math.acos(ang_w)), 0.0, 0.0, math.sin(w * math.asin(ang_z)))
        qd = quat_multiply(qd_red, q_yaw)
        qe = quat_normalize(quat_multiply(quat_conjugate(q), qd))
        s = 2.0 if qe[0] >= 0 else -2.0
        e = (s * qe[1], s * qe[2], s * qe[3])
        rate = [e[0] * self.p[0], e[1] * self.p[1], e[2] * self.p[0]]  # yaw weight already applied
        # Yaw-rate feed-forward about the world z axis, expressed in body.
        if yaw_rate_ff != 0.0:
            ez_body = quat_rotate(quat_conjugate(q), (0.0, 0.0, 1.0))
            rate = [rate[i] + ez_body[i] * yaw_rate_ff for i in range(3)]
        return tuple(vec.clamp(rate[i], -self.rate_max[i], self.rate_max[i]) for i in range(3))  # type: ignore[return-value]
