"""Arguments every process shares: --config, --set, --seed, --instance."""

from __future__ import annotations

import argparse
import sys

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
