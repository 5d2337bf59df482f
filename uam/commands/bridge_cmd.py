"""``uam bridge``: the MAVLink <-> Zenoh bridge, the only process owning the FCU link.

Prints one JSON line ``{"bridge": "ready", ...}`` on stdout once every endpoint
is open (with the bound addresses, useful with port 0), and one
``{"bridge": "exit", "counters": {...}}`` line when it stops (SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys

from uam.commands.common import add_config_arguments, config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--instance", type=int, default=0, metavar="N",
                        help="stack instance: +N on every endpoint port (as PX4 SITL) and the key prefix")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="realtime",
                        help="lockstep: ack every clock tick on lockstep/ack once the nodes of --lockstep-after "
                             "acked it (docs/lockstep.md); realtime (default): no acks")
    parser.add_argument("--lockstep-after", default="controller", metavar="NODES",
                        help="comma-separated nodes whose ack of a tick the bridge waits for (default: controller; "
                             "'' to ack at once)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="FACTOR",
                        help="sim speed factor: scales the setpoint watchdog and stream-rate checks (default 1.0)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (tests)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s bridge %(levelname)s %(name)s: %(message)s")
    if args.instance < 0:
        print("uam bridge: --instance must be >= 0", file=sys.stderr)
        return 2
    if not args.speed > 0:
        print("uam bridge: --speed must be > 0", file=sys.stderr)
        return 2
    cfg = config_from_args(args)
    if cfg is None:
        return 2

    # Zenoh callbacks run on Zenoh's threads and hand over to the select loop; the
    # default 5 ms GIL switch interval would show up as millisecond latency spikes.
    sys.setswitchinterval(0.0002)

    from bridge.endpoints.url import EndpointUrlError
    from bridge.node import BridgeNode
    from uam.transport import open_session

    with open_session(cfg.zenoh) as session:
        try:
            wait_for = tuple(n.strip() for n in args.lockstep_after.split(",") if n.strip())
            node = BridgeNode(cfg, session, instance=args.instance, speed=args.speed, pacing=args.pacing,
                              lockstep_wait_for=wait_for)
        except (EndpointUrlError, OSError, ValueError) as exc:
            print(f"uam bridge: {exc}", file=sys.stderr)
            return 2

        def _stop(signum, frame):  # noqa: ARG001
            node.stop()

        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        ready = {
            "bridge": "ready",
            "vehicle": node.keys.vehicle,
            "endpoints": {name: {"url": ep.spec.url, "describe": ep.spec.describe(),
                                 "local": list(ep.local_address) if ep.local_address else None}
                          for name, ep in node.endpoints.items()},
        }
        print(json.dumps(ready), flush=True)
        try:
            node.run(args.duration)
        finally:
            counters = node.counters()
            node.close()
            print(json.dumps({"bridge": "exit", "counters": counters}), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m uam.commands.bridge_cmd``: the same process without the other subcommands' imports."""
    parser = argparse.ArgumentParser(prog="uam bridge", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
