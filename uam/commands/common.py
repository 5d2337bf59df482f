"""Arguments every process shares: --config, --set, --seed, --instance."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from uam.config import ConfigError, UamConfig, load_config


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="YAML config file (default: config/sitl.yaml)")
    parser.add_argument(
        "--set",
        metavar="KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help="override one config key, dotted, YAML-typed (repeatable), e.g. --set scenario.wind_enu_mps=[1,0,0]",
    )
    parser.add_argument("--seed", type=int, help="shorthand for --set scenario.seed=N")


def config_from_args(args: argparse.Namespace) -> UamConfig | None:
    """The resolved config, or None after printing the error (callers exit 2)."""
    overrides = list(args.overrides)
    if getattr(args, "seed", None) is not None:
        overrides.append(f"scenario.seed={args.seed}")
    try:
        return load_config(args.config, overrides)
    except ConfigError as exc:
        print(f"uam: {exc}", file=sys.stderr)
        return None


def add_process_arguments(parser: argparse.ArgumentParser, pacing_default: str = "realtime") -> None:
    """--instance and --pacing/--speed: the flags every stack process takes (uam fly passes them)."""
    parser.add_argument("--instance", type=int, default=0, help="stack instance N: offsets ports and the key prefix")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default=pacing_default,
                        help=f"lockstep: follow the sim clock tick by tick; realtime: wall clock x --speed (default {pacing_default})")
    parser.add_argument("--speed", type=float, default=1.0, metavar="FACTOR", help="realtime speed factor (default 1.0)")


def stop_event_on_signals() -> threading.Event:
    """An Event set by SIGTERM or SIGINT, so a process loop can close its Zenoh session and exit cleanly."""
    stop = threading.Event()

    def _handler(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    return stop
