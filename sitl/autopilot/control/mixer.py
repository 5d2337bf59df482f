"""Quad-X control allocation (PX4 motor order) with the airframe's thrust curve.

Motors (body FRD, d = arm length / sqrt 2): 1 front-right CCW (+d, +d),
2 rear-left CCW (-d, -d), 3 front-left CW (+d, -d), 4 rear-right CW (-d, +d).
A CCW rotor's drag torque yaws the body clockwise seen from above, i.e. +yaw in
FRD. Roll/pitch have priority over yaw; collective thrust is shifted before the
attitude torque is reduced. Per-motor relative thrust r in 0..1 maps to the
normalized command u with PX4's THR_MDL_FAC curve r = f u^2 + (1 - f) u.
"""

from __future__ import annotations

import math

from sitl.autopilot.vec import Vec3

_X = (1.0, -1.0, 1.0, -1.0)
_Y = (1.0, -1.0, -1.0, 1.0)
_S = (1.0, 1.0, -1.0, -1.0)


class QuadXMixer:
    def __init__(self, max_thrust_per_motor_n: float, arm_length_m: float, yaw_moment_per_thrust_m: float,
                 thrust_model_factor: float) -> None:
        self.fmax = max_thrust_per_motor_n
        self.d = arm_length_m / math.sqrt(2.0)
        self.k = yaw_moment_per_thrust_m
        self.fac = thrust_model_factor
        self.saturated: tuple[bool, bool, bool] = (False, False, False)

    def max_torque_nm(self) -> Vec3:
        """Full torque authority per axis (roll, pitch, yaw; body FRD) at zero collective margin."""
        return (2.0 * self.fmax * self.d, 2.0 * self.fmax * self.d, 2.0 * self.fmax * self.k)

    def _alloc(self, collective_n: float, torque: Vec3) -> list[float]:
        d, k = self.d, self.k
        c = collective_n / 4.0
        return [
            c - torque[0] * _Y[i] / (4.0 * d) + torque[1] * _X[i] / (4.0 * d) + torque[2] * _S[i] / (4.0 * k)
            for i in range(4)
        ]

    def mix(self, thrust_norm: float, torque: Vec3) -> tuple[float, float, float, float]:
        """Normalized collective thrust (0..1 of 4 x max) and body torque (N m) -> motor commands 0..1."""
        fmax = self.fmax
        collective = max(0.0, min(1.0, thrust_norm)) * 4.0 * fmax
        sat = [False, False, False]
        f = self._alloc(collective, torque)
        if max(f) > fmax or min(f) < 0.0:
            # 1. drop yaw as far as needed
            f_ry = self._alloc(collective, (torque[0], torque[1], 0.0))
            yaw_part = [f[i] - f_ry[i] for i in range(4)]
            s = 1.0
            for i in range(4):
                if yaw_part[i] > 1e-12 and f[i] > fmax:
                    s = min(s, max(0.0, (fmax - f_ry[i]) / yaw_part[i]))
                elif yaw_part[i] < -1e-12 and f[i] < 0.0:
                    s = min(s, max(0.0, -f_ry[i] / yaw_part[i]))
            if s < 1.0:
                sat[2] = True
            f = [f_ry[i] + s * yaw_part[i] for i in range(4)]
        if max(f) > fmax or min(f) < 0.0:
            # 2. shift collective, 3. scale roll/pitch torque if the spread does not fit
            spread = max(f) - min(f)
            if spread > fmax:
                sat[0] = sat[1] = True
                mean = sum(f) / 4.0
                sc = fmax / spread
                f = [mean + (x - mean) * sc for x in f]
            lo, hi = min(f), max(f)
            if hi > fmax:
                f = [x - (hi - fmax) for x in f]
            elif lo < 0.0:
                f = [x - lo for x in f]
        out = []
        fac = self.fac
        for x in f:
            r = max(0.0, min(1.0, x / fmax))
            if fac > 1e-6:
                u = (-(1.0 - fac) + math.sqrt((1.0 - fac) ** 2 + 4.0 * fac * r)) / (2.0 * fac)
            else:
                u = r
            out.append(max(0.0, min(1.0, u)))
        self.saturated = (sat[0], sat[1], sat[2])
        return (out[0], out[1], out[2], out[3])

    def thrust_of(self, u: float) -> float:
        """Per-motor thrust (N) of command u (for plants and tests)."""
        u = max(0.0, min(1.0, u))
        return self.fmax * (self.fac * u * u + (1.0 - self.fac) * u)
