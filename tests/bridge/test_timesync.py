"""TIMESYNC between `uam bridge` and the fake FCU (whose clock is its monotonic clock + 5 s):
the estimate the bridge publishes, and samples refused for their round trip."""

from __future__ import annotations

from bridge.msgs import TimesyncEstimate
from tests.bridge.conftest import K, Collector, bridge_status, wait_connected

FAKE_FCU_OFFSET_NS = 5_000_000_000  # tests/bridge/fake_fcu.py answers with monotonic_ns() + 5 s


def test_timesync_offset_within_half_the_round_trip(stack):
    # RTT refusal off (1 s): which samples count must not depend on the machine's load.
    s = stack("bridge.timesync_max_rtt_ms=1000", "bridge.timesync_rate_hz=10")
    sess = s["session"]
    wait_connected(sess)
    ts = Collector(sess, K.fcu_timesync, TimesyncEstimate).wait(lambda m: m.samples_accepted >= 3)
    # The FCU stamps its answer between our request (ts1) and the reply's arrival: each sample's
    # offset is within half its round trip of the true one, and so is the smoothed estimate (it
    # averages offset and RTT with the same weights). A bound from the mechanism, not the clock.
    assert ts.rtt_us > 0
    err_ns = abs(ts.offset_ns - FAKE_FCU_OFFSET_NS)
    assert err_ns <= ts.rtt_us * 1e3 / 2 + 1_000, (ts.offset_ns, ts.rtt_us)  # + 1 us: integer ns of the stamps


def test_timesync_samples_over_the_rtt_bound_refused(stack):
    s = stack("bridge.timesync_max_rtt_ms=0.001", "bridge.timesync_rate_hz=10")  # no loopback RTT is < 1 us
    sess = s["session"]
    wait_connected(sess)
    estimates = Collector(sess, K.fcu_timesync, TimesyncEstimate)
    c = bridge_status(sess, lambda c: c["timesync_rejected"] >= 5, what="5 TIMESYNC replies refused")
    assert c["timesync_accepted"] == 0
    # the status came on the same ordered Zenoh path after any estimate would have
    assert estimates.snapshot() == []
