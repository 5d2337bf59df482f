"""Mean wind + gusts: a first-order Dryden-form (Gauss-Markov) process per world axis.

Dryden's longitudinal gust filter is first order, H(s) = sigma sqrt(2 tau) / (1 + tau s)
with tau = L/V; at lab scale there is no meaningful mean airspeed to form L/V, so
the correlation time tau is configured directly (scenario.gust_time_constant_s).
Discretised exactly: x' = a x + sigma sqrt(1 - a^2) w, a = exp(-dt/tau), so the
stationary std is exactly scenario.gust_std_mps at any step size. The process
starts in its stationary distribution. The wind acts through the airframe's
friction F_f(v - wind), i.e. as aerodynamic drag.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.rng import NormalBlocks


class GustModel:
    def __init__(self, mean_enu_mps, std_mps: float, time_constant_s: float, dt_s: float, rng: np.random.Generator) -> None:
        self.mean = tuple(float(c) for c in mean_enu_mps)
        self.std = float(std_mps)
        self.a = math.exp(-dt_s / time_constant_s)
        self.b = self.std * math.sqrt(1.0 - self.a * self.a)
        self._noise = NormalBlocks(rng, 3)
        first = self._noise.next()
        self.gust = [self.std * first[0], self.std * first[1], self.std * first[2]]

    @property
    def active(self) -> bool:
        return self.std > 0.0 or any(c != 0.0 for c in self.mean)

    def step(self) -> tuple[float, float, float]:
        """Advance one physics step; return the wind (ENU, m/s)."""
        g = self.gust
        if self.std > 0.0:
            w = self._noise.next()
            a, b = self.a, self.b
            g[0] = a * g[0] + b * w[0]
            g[1] = a * g[1] + b * w[1]
            g[2] = a * g[2] + b * w[2]
        m = self.mean
        return (m[0] + g[0], m[1] + g[1], m[2] + g[2])
