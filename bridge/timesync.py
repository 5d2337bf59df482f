"""TIMESYNC estimator (pure): offset of the FCU clock from ours and the round trip.

Our request: TIMESYNC(tc1=0, ts1=t_local_ns). The FCU answers
TIMESYNC(tc1=t_fcu_ns, ts1=our ts1). With the reply received at ``now``:
rtt = now - ts1; offset = tc1 - (ts1 + now) / 2 (FCU minus local, ns).

Samples with rtt above ``max_rtt_ns`` (or negative) are rejected and counted.
Accepted offsets are smoothed exponentially; if the offset jumps by more than
``reset_ns`` for ``reset_count`` accepted samples in a row (the FCU rebooted)
the estimate restarts from the new value.
"""

from __future__ import annotations


class TimesyncEstimator:
    def __init__(self, max_rtt_ns: int = 10_000_000, alpha: float = 0.1, reset_ns: int = 100_000_000,
                 reset_count: int = 3) -> None:
        self.max_rtt_ns = max_rtt_ns
        self.alpha = alpha
        self.reset_ns = reset_ns
        self.reset_count = reset_count
        self.offset_ns: float | None = None
        self.rtt_ns: float | None = None
        self.accepted = 0
        self.rejected = 0
        self.resets = 0
        self._jumps = 0

    def on_reply(self, now_ns: int, ts1: int, tc1: int) -> bool:
        """One reply to our request; True when accepted."""
        rtt = now_ns - ts1
        if rtt < 0 or rtt > self.max_rtt_ns or tc1 <= 0:
            self.rejected += 1
            return False
        offset = tc1 - (ts1 + now_ns) / 2.0
        if self.offset_ns is None:
            self.offset_ns, self.rtt_ns = offset, float(rtt)
        elif abs(offset - self.offset_ns) > self.reset_ns:
            self._jumps += 1
            if self._jumps < self.reset_count:
                self.rejected += 1
                return False
            self.offset_ns, self.rtt_ns = offset, float(rtt)
            self.resets += 1
            self._jumps = 0
        else:
            self._jumps = 0
            self.offset_ns += self.alpha * (offset - self.offset_ns)
            self.rtt_ns += self.alpha * (rtt - self.rtt_ns)
        self.accepted += 1
        return True

    def fcu_to_local_ns(self, t_fcu_ns: int) -> int | None:
        return None if self.offset_ns is None else int(t_fcu_ns - self.offset_ns)
