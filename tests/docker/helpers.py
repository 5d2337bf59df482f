"""Shared by tests/docker: the compose topology run natively (loopback, free ports, --instance)."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from uam.stack import PROCESSES, ComposeTopology, compose_process_args, uam_command
from uam.supervisor import ChildSpec

REPO = Path(__file__).resolve().parents[2]
ZENOH_DIR = REPO / "config" / "zenoh"
ROUTER_SCRIPT = Path(__file__).resolve().parent / "zenoh_router.py"
WAIT_UDP_SCRIPT = Path(__file__).resolve().parent / "wait_udp.py"
COMPOSE_ROUTER_ENDPOINT = "tcp/zenoh:7447"  # what config/zenoh/client.json5 connects to in compose

# A shortened figure-eight: 10 s of reference, metrics over [3, 10] s.
SHORT_FIGURE8 = (
    "mission.tracking_duration_s=10",
    "mission.tracking_window_s=[3,10]",
    "mission.settle_s=1",
    "mission.approach_s=2",
)
# DNN-RISE's tracking error bounds for SHORT_FIGURE8, per axis, in metres. Measured with `uam fly`
# (the compose topology flies the same lockstep run: seed 0 gave the same digits through the router),
#   for s in 0 1 2 3 4; do bash scripts/uam fly figure8 --seed $s --controller {dnn-rise,pd} \
#     --set mission.settle_s=1 --set mission.approach_s=2 --set mission.tracking_duration_s=10 \
#     --set "mission.tracking_window_s=[3,10]"; done          (2026-12-18, on 12eeaa4)
#   DNN-RISE max x/y/z 0.115-0.216 / 0.127-0.149 / 0.025-0.035, mean 0.066-0.088 / 0.049-0.071 / 0.0065-0.0084
#   PD       max x/y/z 0.296-0.311 / 0.009-0.021 / 0.105-0.112, mean 0.183-0.193 / 0.005-0.010 / 0.061-0.066
# Each bound sits 15-80 % above DNN-RISE's spread over the seeds and, along x and z (where the arms
# disturb the vehicle, docs/results.md), clearly below PD's figures: a PD-like flight fails. Along y
# PD is better (RISE's limit cycle, docs/results.md), so y only bounds the limit cycle.
MAX_ERROR_M = {"x": 0.25, "y": 0.20, "z": 0.06}
MEAN_ERROR_M = {"x": 0.12, "y": 0.10, "z": 0.015}


def client_config_file(tmp: Path, endpoint: str) -> Path:
    """config/zenoh/client.json5 as committed, with only the router's address replaced."""
    text = (ZENOH_DIR / "client.json5").read_text()
    assert text.count(f'"{COMPOSE_ROUTER_ENDPOINT}"') == 1, "client.json5 must name the compose router exactly once"
    path = tmp / f"client-{endpoint.replace('/', '_').replace(':', '_')}.json5"
    path.write_text(text.replace(f'"{COMPOSE_ROUTER_ENDPOINT}"', json.dumps(endpoint)))
    return path


def router_spec(name: str, config: str, listen: Sequence[str], connect: Sequence[str] | None, report: Path,
                prefix: Sequence[str] = ()) -> ChildSpec:
    argv = [*prefix, sys.executable, str(ROUTER_SCRIPT), "--config", str(ZENOH_DIR / config), "--report", str(report)]
    for ep in listen:
        argv += ["--listen", ep]
    for ep in connect or ():
        argv += ["--connect", ep]
    return ChildSpec(name, tuple(argv))


def stack_specs(mission: str, topo: ComposeTopology, overrides: Sequence[str] = (),
                prefixes: dict[str, Sequence[str]] | None = None) -> list[ChildSpec]:
    """One ChildSpec per process: the compose service's command, run by this interpreter.

    The bridge starts once the sitl's onboard port is bound, as compose's
    ``depends_on: sitl: condition: service_healthy`` (see uam/compose.py).
    """
    from uam.compose import onboard_port

    prefixes = {name: tuple(p) for name, p in (prefixes or {}).items()}
    prefixes["bridge"] = (*prefixes.get("bridge", ()), sys.executable, str(WAIT_UDP_SCRIPT), str(onboard_port(topo)), "--")
    return [ChildSpec(name, (*prefixes.get(name, ()), *uam_command(sys.executable),
                             *compose_process_args(name, mission, topo, overrides=overrides)))
            for name in PROCESSES]


def rx_grace_used(logs: Path) -> str:
    """The sitl's count of ticks that waited out the 50 ms rx grace (docs/lockstep.md step 7)."""
    import re

    m = re.search(r"lockstep rx grace used (\d+)", tail(logs / "sitl.log", 20000))
    return m.group(1) if m else "?"


def read_report(path: Path) -> dict[str, str]:
    return json.loads(path.read_text())["transports"] if path.exists() else {}


def tail(path: Path, n: int = 3000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else f"({path.name} missing)"


def assert_short_figure8(result: dict, logs: Path) -> None:
    context = {name: tail(logs / f"{name}.log", 1500) for name in PROCESSES} if result.get("status") != "complete" else {}
    assert result["status"] == "complete", (result, context)
    assert result["mission"] == "figure8" and result["pacing"] == "lockstep"
    tr = result["tracking"]
    assert tr["samples"] >= 600, tr  # 7 s window of 100 Hz mocap
    over = {f"{kind} {a}": (tr[f"{kind}_m"][a], bound[a]) for kind, bound in (("max", MAX_ERROR_M), ("mean", MEAN_ERROR_M))
            for a in "xyz" if not tr[f"{kind}_m"][a] < bound[a]}
    assert not over, (over, tr)  # (measured, bound) per axis over its bound
