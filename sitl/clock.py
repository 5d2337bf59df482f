"""Sim-clock helpers: integer-µs tickers for sensor rates, and wall-clock pacing for the process.

Tickers are pure (sim time only). Pacer is the one place in sitl that reads the
wall clock, and only the process runner uses it: physics never does.
"""

from __future__ import annotations

import time

from bridge.msgs.types import Pacing


def period_us(rate_hz: float) -> int:
    return max(1, int(round(1e6 / rate_hz)))


class Ticker:
    """Fires at first_us, first_us + period_us, ... on the sim clock (integer µs: no drift)."""

    def __init__(self, rate_hz: float, first_us: int = 0) -> None:
        self.period_us = period_us(rate_hz)
        self.next_us = first_us

    def due(self, t_us: int) -> bool:
        if t_us >= self.next_us:
            self.next_us += self.period_us
            if self.next_us <= t_us:  # a rate above the physics rate: catch up, never burst
                self.next_us = t_us + self.period_us
            return True
        return False


class Pacer:
    """lockstep: no waiting (as fast as possible); realtime: sim time tracks wall time x speed."""

    def __init__(self, pacing: Pacing, speed: float = 1.0) -> None:
        if speed <= 0.0:
            raise ValueError(f"speed factor must be > 0, got {speed}")
        self.pacing = pacing
        self.speed = speed
        self._wall0 = time.monotonic()
        self._sim0_us = 0
        self.late_s = 0.0  # how far behind the wall clock the sim has fallen (realtime)

    def restart(self, sim_t_us: int) -> None:
        self._wall0 = time.monotonic()
        self._sim0_us = sim_t_us

    def wait_until(self, sim_t_us: int) -> None:
        if self.pacing != Pacing.REALTIME:
            return
        target = self._wall0 + (sim_t_us - self._sim0_us) * 1e-6 / self.speed
        delay = target - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
            self.late_s = 0.0
        else:
            self.late_s = -delay
