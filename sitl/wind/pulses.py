"""External force pulses from scenario.force_pulses (world ENU), as a function of sim time."""

from __future__ import annotations

from uam.config.scenario import ForcePulse


class ForcePulses:
    def __init__(self, pulses: tuple[ForcePulse, ...]) -> None:
        # Integer µs edges so that a pulse covers exactly round(duration / dt) physics steps.
        self._pulses = [
            (round(p.t_start_s * 1e6), round((p.t_start_s + p.duration_s) * 1e6), tuple(p.force_enu_n)) for p in pulses
        ]

    def __bool__(self) -> bool:
        return bool(self._pulses)

    def force_enu_n(self, t_us: int) -> tuple[float, float, float]:
        fx = fy = fz = 0.0
        for t0, t1, f in self._pulses:
            if t0 <= t_us < t1:
                fx += f[0]
                fy += f[1]
                fz += f[2]
        return (fx, fy, fz)
