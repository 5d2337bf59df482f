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
    i_limit: Vec3 = (0.3, 0.3, 0.3)  # rad/s of integrated error x gain limit (rad/s^2 / gain)


class RateController:
    def __init__(self, inertia: Vec3, gains: RateGains | None = None) -> None:
        self.j = inertia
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
                lim = g.i_limit[i] * g.p[i] / max(g.i[i], 1e-6)
                self._int[i] = vec.clamp(self._int[i] + err[i] * dt, -lim, lim)
            out.append(acc * self.j[i])
        return (out[0], out[1], out[2])
