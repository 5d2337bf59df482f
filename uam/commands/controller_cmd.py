"""``uam controller``: DNN-RISE (or RISE, or the PD baseline) as a process on Zenoh.

See controller/node.py for what it subscribes, publishes and serves.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from uam.commands.common import (
    add_config_arguments,
    add_process_arguments,
    config_from_args,
    stop_event_on_signals,
)
from uam.config import UamConfig

log = logging.getLogger("uam.controller")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    add_process_arguments(parser)
    parser.add_argument("--controller", choices=("dnn-rise", "rise", "pd"), default=None,
                        help="control law (default: config controller.kind)")
    parser.add_argument("--lockstep-follow", default="", metavar="NODES",
                        help="lockstep: handle tick t_k only once these nodes acked t_k-1 (docs/lockstep.md)")


def main(cfg: UamConfig, kind: str, instance: int, lockstep: bool, stop: threading.Event,
         follow: tuple[str, ...] = ()) -> int:
    """Run the node until ``stop`` is set (callable from tests)."""
    from bridge.msgs import Keys, vehicle_name_for_instance
    from controller.node import ControllerNode
    from uam.transport import open_session

    keys = Keys(vehicle_name_for_instance(cfg.vehicle.name, instance))
    with open_session(cfg.zenoh) as session:
        node = ControllerNode(session, cfg, keys, kind, lockstep, follow)
        log.info("controller %s on %s (%s)", kind, keys.prefix, "lockstep" if lockstep else "realtime")
        try:
            while not stop.is_set():
                node.spin_once(0.1)
        finally:
            c = node.counters
            log.info("setpoints %d, refused %d, invalid %d, stale mocap %d, stale joints %d, decode errors %d, "
                     "input exceptions %d", c.setpoints, c.refused, c.skipped_invalid, c.skipped_stale_mocap,
                     c.skipped_stale_joints, node.decode_errors(), c.exceptions)
            node.close()
    return 0


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = config_from_args(args)
    if cfg is None:
        return 2
    if args.instance < 0:
        print("uam controller: --instance must be >= 0", file=sys.stderr)
        return 2
    kind = args.controller or cfg.controller.kind
    follow = tuple(n.strip() for n in args.lockstep_follow.split(",") if n.strip())
    return main(cfg, kind, args.instance, args.pacing == "lockstep", stop_event_on_signals(), follow)
