"""The one place that says which processes make up a stack and with which arguments.

``uam fly`` starts exactly these commands as separate processes; the compose
files (docker/) are checked against the same function, so there is a single
source of truth for every process's command line.

Embedded Zenoh topology (the default, no router): every process is a peer
listening on its own loopback port; all connect to the sitl's port and gossip
scouting (on in config) lets them find each other and connect pairwise
(measured in ../shared/notes/jsbsim-zenoh.md: with gossip off, peers that
only know a hub see nothing of each other).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field

from uam.supervisor import ChildSpec

PROCESSES = ("sitl", "bridge", "controller", "mission")
# Per-mission settings every process of the stack gets (before the user's --set, which win).
# The rod's start stand is at the origin: the grasp mission takes off 1 m west of it.
MISSION_OVERRIDES: dict[str, tuple[str, ...]] = {
    "grasp": ("scenario.initial_pos_enu_m=[-1.0,0.0,0.0]",),
}
# Who the sitl waits for at every tick in lockstep, and whom the bridge waits for before it acks.
LOCKSTEP_SITL_WAITS_FOR = ("bridge", "mission")
LOCKSTEP_BRIDGE_WAITS_FOR = ("controller",)


@dataclass(frozen=True)
class StackOptions:
    mission: str
    controller: str = "dnn-rise"
    config_path: str | None = None
    overrides: tuple[str, ...] = ()
    instance: int = 0
    pacing: str = "lockstep"
    speed: float = 1.0
    out_dir: str = "out"
    # name -> Zenoh endpoints; empty: no zenoh overrides (the config's zenoh section is used)
    zenoh_listen: dict[str, str] = field(default_factory=dict)
    zenoh_connect: tuple[str, ...] = ()
    zenoh_mode: str | None = None
    python: str = sys.executable


def uam_command(python: str) -> list[str]:
    """How a child runs ``uam``: the same interpreter, so the same environment."""
    return [python, "-m", "uam.cli"]


def process_args(name: str, opts: StackOptions) -> list[str]:
    """The ``uam ...`` arguments of one process (without the interpreter)."""
    common: list[str] = []
    if opts.config_path:
        common += ["--config", opts.config_path]
    for override in (*MISSION_OVERRIDES.get(opts.mission, ()), *opts.overrides):
        common += ["--set", override]
    if opts.zenoh_mode:
        common += ["--set", f"zenoh.mode={opts.zenoh_mode}"]
    if name in opts.zenoh_listen:
        common += ["--set", f"zenoh.listen=[{opts.zenoh_listen[name]}]"]
    if opts.zenoh_connect:
        connect = [e for e in opts.zenoh_connect if e != opts.zenoh_listen.get(name)]
        common += ["--set", f"zenoh.connect=[{','.join(connect)}]"]
    common += ["--instance", str(opts.instance), "--pacing", opts.pacing, "--speed", f"{opts.speed:g}"]
    if name == "sitl":
        extra = ["--lockstep-wait", ",".join(LOCKSTEP_SITL_WAITS_FOR)] if opts.pacing == "lockstep" else []
        return ["sitl", *common, *extra]
    if name == "bridge":
        extra = ["--lockstep-after", ",".join(LOCKSTEP_BRIDGE_WAITS_FOR)] if opts.pacing == "lockstep" else []
        return ["bridge", *common, *extra]
    if name == "controller":
        return ["controller", *common, "--controller", opts.controller]
    if name == "mission":
        return ["mission", opts.mission, *common, "--out", opts.out_dir]
    raise ValueError(f"unknown process {name!r}; the stack is {', '.join(PROCESSES)}")


def stack_children(opts: StackOptions, names: Sequence[str] = PROCESSES) -> list[ChildSpec]:
    return [ChildSpec(name, tuple(uam_command(opts.python) + process_args(name, opts))) for name in names]


def embedded_topology(ports: dict[str, int]) -> tuple[dict[str, str], tuple[str, ...]]:
    """Listen endpoint per process and the hub (sitl) to connect to, on loopback."""
    listen = {name: f"tcp/127.0.0.1:{port}" for name, port in ports.items()}
    return listen, (listen["sitl"],)
