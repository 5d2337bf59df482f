"""Force → attitude setpoint: body z along U_c, yaw from the reference, thrust in newtons.

Limits, applied in this order (vertical priority, as PX4's position control):

1. Floor on the vertical component: rotors only push along +z_body, so a
   demand with U_z below min_thrust·cos(max_tilt) (falling faster than
   gravity, or zero) is raised to it. The attitude stays defined and upright.
2. Tilt: the horizontal part is scaled down so the tilt from vertical is at
   most max_tilt_deg.
3. Thrust magnitude: above max_thrust_n the horizontal part gives way first
   (altitude is kept while possible); below min_thrust_n the whole vector is
   scaled up.

The attitude is PX4's body-z-plus-yaw construction (written for ENU/FLU):
y_c = (−sin ψ, cos ψ, 0), x_b = y_c × z_b / ‖·‖, y_b = z_b × x_b, so the
heading of x_b in the horizontal plane is exactly ψ. Within the tilt limit
(≤ 80° by config) z_b is never parallel to y_c.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from uam.config.controller import ControlLimits
from uam.frames import rotmat_to_quat

Vec3 = tuple[float, float, float]
# Keeps the direction defined when min_thrust_n = 0 and the demand is zero.
_MIN_VERTICAL_N = 1e-6


class AttitudeCommand(NamedTuple):
    q_enu_flu_wxyz: tuple[float, float, float, float]
    thrust_n: float
    force_enu_n: Vec3  # the force this setpoint produces: thrust_n · z_b
    tilt_saturated: bool
    thrust_saturated: bool


class ForceToAttitude:
    def __init__(self, limits: ControlLimits) -> None:
        self.max_tilt_rad = math.radians(limits.max_tilt_deg)
        self.tan_tilt = math.tan(self.max_tilt_rad)
        self.min_thrust_n = limits.min_thrust_n
        self.max_thrust_n = limits.max_thrust_n
        self.min_vertical_n = max(limits.min_thrust_n * math.cos(self.max_tilt_rad), _MIN_VERTICAL_N)

    def limit(self, u_c: Vec3) -> tuple[Vec3, bool, bool]:
        """(achievable force, tilt_saturated, thrust_saturated)."""
        ux, uy, uz = u_c
        tilt_sat = thrust_sat = False
        if uz < self.min_vertical_n:
            uz = self.min_vertical_n
            thrust_sat = True
        h = math.hypot(ux, uy)
        h_max = uz * self.tan_tilt
        if h > h_max:
            s = h_max / h
            ux, uy, h = ux * s, uy * s, h_max
            tilt_sat = True
        t2 = h * h + uz * uz
        tmax = self.max_thrust_n
        if t2 > tmax * tmax:
            thrust_sat = True
            if uz >= tmax:
                ux = uy = 0.0
                uz = tmax
            else:
                h_room = math.sqrt(tmax * tmax - uz * uz)
                s = h_room / h
                ux, uy = ux * s, uy * s
        elif t2 < self.min_thrust_n * self.min_thrust_n:
            thrust_sat = True
            s = self.min_thrust_n / math.sqrt(t2)
            ux, uy, uz = ux * s, uy * s, uz * s
        return (ux, uy, uz), tilt_sat, thrust_sat

    def __call__(self, u_c: Vec3, yaw_enu_rad: float) -> AttitudeCommand:
        (fx, fy, fz), tilt_sat, thrust_sat = self.limit(u_c)
        thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
        inv = 1.0 / thrust
        zx, zy, zz = fx * inv, fy * inv, fz * inv
        ycx, ycy = -math.sin(yaw_enu_rad), math.cos(yaw_enu_rad)  # y_c = (−sin ψ, cos ψ, 0)
        # x_b = y_c × z_b, normalised
        xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx
        n = 1.0 / math.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx * n, xy * n, xz * n
        # y_b = z_b × x_b
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
        q = rotmat_to_quat([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])
        return AttitudeCommand(q, thrust, (fx, fy, fz), tilt_sat, thrust_sat)
