"""Setpoint stream watchdog and rate meter (pure; time is passed in, seconds).

The bridge forwards each setpoint once, on receipt, and never repeats one.
When setpoints stop for longer than ``timeout_s`` the watchdog trips once
(the node publishes a BridgeEvent); the FCU's own offboard-loss failsafe
(PX4 COM_OF_LOSS_T) then acts. The first fresh setpoint clears it.
"""

from __future__ import annotations

import collections


class SetpointWatchdog:
    def __init__(self, timeout_s: float, rate_window_s: float = 1.0) -> None:
        if timeout_s <= 0:
            raise ValueError("timeout_s must be > 0")
        self.timeout_s = timeout_s
        self.rate_window_s = rate_window_s
        self._times: collections.deque[float] = collections.deque()
        self.last_s: float | None = None
        self.tripped = False
        self.trips = 0

    def on_setpoint(self, now_s: float) -> str | None:
        """Record a forwarded setpoint; returns "resumed" if this clears a trip."""
        self.last_s = now_s
        self._times.append(now_s)
        self._prune(now_s)
        if self.tripped:
            self.tripped = False
            return "resumed"
        return None

    def check(self, now_s: float) -> str | None:
        """Returns "timeout" once when the stream has stopped for longer than timeout_s."""
        if self.last_s is not None and not self.tripped and now_s - self.last_s > self.timeout_s:
            self.tripped = True
            self.trips += 1
            return "timeout"
        return None

    def deadline(self) -> float | None:
        """When check() could next trip (for the owner's select timeout)."""
        if self.last_s is None or self.tripped:
            return None
        return self.last_s + self.timeout_s

    def rate_hz(self, now_s: float) -> float:
        self._prune(now_s)
        return len(self._times) / self.rate_window_s

    def is_streaming(self, now_s: float, min_rate_hz: float) -> bool:
        """PX4's rule for entering OFFBOARD: setpoints already streaming faster than min_rate_hz."""
        if self.last_s is None or self.tripped or now_s - self.last_s > self.timeout_s:
            return False
        return self.rate_hz(now_s) > min_rate_hz

    def _prune(self, now_s: float) -> None:
        while self._times and self._times[0] < now_s - self.rate_window_s:
            self._times.popleft()
