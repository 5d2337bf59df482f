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

    def step_block_ned(self, scale: float = 1.0) -> tuple[list[float], list[float], list[float]]:
        """Several steps at once (the rest of the current noise block): the winds ``step()`` would
        return, as NED components times ``scale`` (e.g. ft per m): lists (north, east, down).

        Exactly the numbers of repeated ``step()`` calls: the same recursion in the same order, only
        without a call per step (the world's hot path)."""
        m0, m1, m2 = self.mean
        g = self.gust
        if self.std > 0.0:
            flat = self._noise.take_rest_flat()
            a, b = self.a, self.b
            g0, g1, g2 = g
            n, e, d = [], [], []
            an, ae, ad = n.append, e.append, d.append
            it = iter(flat)
            for w0, w1, w2 in zip(it, it, it):
                g0 = a * g0 + b * w0
                g1 = a * g1 + b * w1
                g2 = a * g2 + b * w2
                an((m1 + g1) * scale)
                ae((m0 + g0) * scale)
                ad(-(m2 + g2) * scale)
            g[0], g[1], g[2] = g0, g1, g2
            return n, e, d
        k = 64
        return [(m1 + g[1]) * scale] * k, [(m0 + g[0]) * scale] * k, [-(m2 + g[2]) * scale] * k
