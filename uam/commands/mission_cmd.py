"""``uam mission NAME``: fly one mission against a running stack (sitl or hardware) and write its results."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from missions import MISSIONS
from uam.commands.common import (
    add_config_arguments,
    add_process_arguments,
    config_from_args,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mission", choices=MISSIONS)
    add_config_arguments(parser)
    add_process_arguments(parser)
    parser.add_argument("--out", metavar="DIR", default=None, help="write result.json, plots and run.mcap here")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = config_from_args(args)
    if cfg is None:
        return 2
    from missions.run import MissionRun, main

    result = main(MissionRun(cfg=cfg, mission=args.mission, instance=args.instance,
                             lockstep=args.pacing == "lockstep", out_dir=Path(args.out) if args.out else None))
    print(json.dumps(result.as_dict(), indent=2))
    return 0 if result.status.value == "complete" else 1


