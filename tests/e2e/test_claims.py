"""Claims of docs/results.md, docs/lockstep.md and docs/bridge.md, flown through the whole stack
(`uam fly` / `uam compare`: sitl, bridge, controller and mission as four processes)."""

from __future__ import annotations

import pytest

from tests.e2e.flights import bridge_exit_counters, compare, fly, without_wall_clock

pytestmark = pytest.mark.slow

# docs/results.md, Experiment 3 (2026-12-17, final estimator): seeds 0-4 all complete, placement
# error 0.8-2.8 cm (earlier tables 1.2-2.5 cm; seeds 5-9 1.8-2.4 cm). Seed 0 flown again here on
# 12eeaa4 (2026-12-18): complete, 1.64 cm, 16 s of wall time. The bound is the documented worst
# plus 1.2 cm; "delivered" alone would accept 10 cm (the target stand's radius), PD's sag gives 29 cm.
PLACEMENT_ERROR_MAX_M = 0.04


def test_grasp_flown_end_to_end_delivers_the_rod_within_the_documented_placement_error(tmp_path):
    # As documented: the default config (the grasp's own phases; shortened settle and approach,
    # tried once, ended `aborted`: the claim is about this mission as it is flown).
    result, proc = fly(tmp_path, "grasp", "--seed", "0", timeout=240, short=False)
    assert result["status"] == "complete", (result, proc.stderr[-2000:])
    assert result["controller"] == "dnn-rise" and result["pacing"] == "lockstep"
    g = result["grasp"]
    assert g["grasped"] is True and g["delivered"] is True, g
    assert g["placement_error_m"] < PLACEMENT_ERROR_MAX_M, g


# docs/lockstep.md, docs/results.md: lockstep runs are repeatable to the last digit, `uam compare`
# included. A figure-eight, so that the mission streams arm commands every tick and engages the
# controller while the chain runs; shortened to 4 s of reference (the claim is not about its length).
COMPARE_SHORT = ("--set", "mission.tracking_duration_s=4", "--set", "mission.tracking_window_s=[1,4]", "--seed", "3")


def test_uam_compare_twice_gives_the_same_compare_json_except_wall_clock_figures(tmp_path):
    a, pa = compare(tmp_path / "a", "figure8", *COMPARE_SHORT)
    assert pa.returncode == 0, pa.stdout[-3000:]
    b, pb = compare(tmp_path / "b", "figure8", *COMPARE_SHORT)
    assert pb.returncode == 0, pb.stdout[-3000:]
    assert set(a) == {"dnn-rise", "pd", "rise", "reduced_pct"}
    assert all(a[k]["status"] == "complete" for k in ("dnn-rise", "pd", "rise")), a
    same = {k: without_wall_clock(a)[k] == without_wall_clock(b)[k] for k in a}
    assert all(same.values()), (same, {k: (a[k].get("tracking"), b[k].get("tracking")) for k in a if not same[k]})
    # ... and the comparison can see a difference: another seed, other noise, other errors
    c, _ = fly(tmp_path / "c", "figure8", *COMPARE_SHORT[:4], "--seed", "4")
    assert c["status"] == "complete" and c["tracking"] != a["dnn-rise"]["tracking"]


# docs/bridge.md ("Why it is on now"): realtime `uam fly takeoff` with the fast path, 0 stale
# setpoints and 0 watchdog timeouts. Measured here (2026-12-18, 12eeaa4, load 10-12 from other
# work on the 2 cores): 3 of 3 runs 0 and 0, 1519-1632 setpoints forwarded, 21-23 s of wall time.
def test_realtime_takeoff_has_no_stale_setpoints_and_no_watchdog_timeouts(tmp_path):
    result, proc = fly(tmp_path, "takeoff", "--pacing", "realtime", "--set", "mission.tracking_window_s=[1,6]")
    assert result["status"] == "complete", (result, proc.stderr[-2000:])
    assert result["pacing"] == "realtime"
    c = bridge_exit_counters(tmp_path / "run")
    assert c["setpoint_forwarded"] > 1000, c  # about 15 s of 100 Hz setpoints: the claim is not vacuous
    assert c["zenoh_fast_path"] > 0, c  # the claim is about the fast path (on by default), and it was used
    dropped = {k: c.get(k, 0) for k in ("setpoint_stale", "setpoint_timeouts")}  # absent: never counted
    assert dropped == {"setpoint_stale": 0, "setpoint_timeouts": 0}, (dropped, c)
