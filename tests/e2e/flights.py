"""Running `uam fly` / `uam compare` as a user does, and reading what they wrote (result.json,
compare.json, the bridge's exit counters in logs/bridge.log). Every run gets its own reserved
MAVLink instance (tests/support/ports.py) and free Zenoh ports (picked by `uam fly`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.support.ports import free_instance

# Shortened phases (the full-length figures are in docs/results.md): hover 1 s after each phase
# change, 2 s to the reference's start point.
SHORT = ("--set", "mission.settle_s=1.0", "--set", "mission.approach_s=2.0")
# What in a result depends on the wall clock: its wall time, and how the stack ended after the
# flight. The sitl's 5 s wall-clock ack guard ends it with exit 3 when the mission is still drawing
# its plots after the last tick, and the supervisor then stops the mission (exit -15): measured in
# 2 of 18 flights at load 12-15, result.json written and the flown result identical.
WALL_CLOCK_KEYS = ("wall_time_s", "real_time_factor", "stack_exit_codes", "stack_stop")


def uam(*args: str) -> list[str]:
    return [sys.executable, "-m", "uam.cli", *args]


def fly(tmp: Path, mission: str, *extra: str, timeout: float = 300.0, short: bool = True
        ) -> tuple[dict, subprocess.CompletedProcess]:
    """`uam fly MISSION` into tmp/run; with ``short`` the shortened phases first (``extra`` may override them)."""
    out = tmp / "run"
    cmd = uam("fly", mission, "--out", str(out), "--instance", str(free_instance()), "--timeout", str(timeout - 20),
              *(SHORT if short else ()), *extra)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert (out / "result.json").exists(), (proc.returncode, proc.stderr[-3000:])
    return json.loads((out / "result.json").read_text()), proc


def compare(out: Path, mission: str, *extra: str, timeout: float = 400.0) -> tuple[dict, subprocess.CompletedProcess]:
    """`uam compare MISSION` (DNN-RISE, PD and RISE alone, one `uam fly` each) into out."""
    cmd = uam("compare", mission, "--out", str(out), "--instance", str(free_instance()), "--timeout", "180",
              *SHORT, *extra)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert (out / "compare.json").exists(), (proc.returncode, proc.stderr[-3000:])
    return json.loads((out / "compare.json").read_text()), proc


def without_wall_clock(doc: dict) -> dict:
    """A result (or each result of a compare.json) without what depends on the wall clock."""
    if "mission" in doc:
        return {k: v for k, v in doc.items() if k not in WALL_CLOCK_KEYS}
    return {k: without_wall_clock(v) if isinstance(v, dict) and "mission" in v else v for k, v in doc.items()}


def bridge_exit_counters(run_dir: Path) -> dict[str, int]:
    """The counters `uam bridge` prints when it stops (uam/commands/bridge_cmd.py), from logs/bridge.log.

    A counter that never counted is absent (a Counter): read them with ``.get(name, 0)``."""
    log = (run_dir / "logs" / "bridge.log").read_text(errors="replace")
    lines = [line for line in log.splitlines() if line.startswith('{"bridge": "exit"')]
    assert len(lines) == 1, f"expected one exit line of the bridge, found {len(lines)}:\n{log[-2000:]}"
    return json.loads(lines[0])["counters"]
