"""Body-rate PID (PX4 RateControl) in physical units: angular-acceleration gains x inertia = torque."""

from __future__ import annotations

from dataclasses import dataclass

from sitl.autopilot import vec
from sitl.autopilot.vec import Vec3


@dataclass(slots=True)
class RateGains:
    p: Vec3 = (20.0, 20.0, 8.0)  # (rad/s^2) per (rad/s)
    i: Vec3 = (10.0, 10.0, 4.0)
    d: Vec3 = (0.4, 0.4, 0.0)
    # PX4 MC_RR_INT_LIM / MC_PR_INT_LIM / MC_YR_INT_LIM: the integral's share of the
    # axis' full torque authority (0.3 = 30 %). It was once a limit on i x integral
    # in rad/s^2 (0.3 x P = 6 rad/s^2 = 0.45 N m at this inertia), too small to hold
    # the 1.3 N m gravity torque of the arms swung forward: the vehicle kept a 7 deg
    # pitch error whenever the arms moved (measured in uam fly figure8 --controller pd).
    i_limit: Vec3 = (0.3, 0.3, 0.3)


class RateController:
    def __init__(self, inertia: Vec3, max_torque_nm: Vec3, gains: RateGains | None = None) -> None:
        self.j = inertia
        self.max_torque_nm = max_torque_nm
        self.g = gains or RateGains()
        self._int = [0.0, 0.0, 0.0]
        self._prev: Vec3 | None = None

    def reset(self) -> None:
        self._int = [0.0, 0.0, 0.0]
        self._prev = None

    def update(self, dt: float, rate: Vec3, rate_sp: Vec3, integrate: bool, saturated: tuple[bool, bool, bool]) -> Vec3:
        """Torque (N m, body FRD)."""
        g = self.g
        err = vec.sub(rate_sp, rate)
        if self._prev is None or dt <= 0.0:
            drate = vec.ZERO
        else:
            drate = vec.scale(vec.sub(rate, self._prev), 1.0 / dt)
        self._prev = rate
        out = []
        for i in range(3):
            acc = g.p[i] * err[i] + g.i[i] * self._int[i] - g.d[i] * drate[i]
            if integrate and dt > 0.0 and not saturated[i]:
                # |i x integral x J| <= i_limit x full torque of this axis
                lim = g.i_limit[i] * self.max_torque_nm[i] / (max(g.i[i], 1e-6) * self.j[i])
                self._int[i] = vec.clamp(self._int[i] + err[i] * dt, -lim, lim)
            out.append(acc * self.j[i])
        return (out[0], out[1], out[2])
