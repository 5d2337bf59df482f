"""``uam keys``: every Zenoh key of one vehicle with its type, producer and consumers."""

from __future__ import annotations

import argparse

from bridge.msgs import TOPICS, Keys, vehicle_name_for_instance


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="uam1", help="vehicle name (config vehicle.name)")
    parser.add_argument("--instance", type=int, default=0, help="stack instance (offsets the key prefix)")


def run(args: argparse.Namespace) -> int:
    keys = Keys(vehicle_name_for_instance(args.vehicle, args.instance))
    rows = [
        (keys.key(name), topic.msg_type.__name__, topic.kind, topic.producer, ", ".join(topic.consumers))
        for name, topic in TOPICS.items()
    ]
    header = ("key", "message", "kind", "producer", "consumers")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for row in [header, *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return 0
