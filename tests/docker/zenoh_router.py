"""A Zenoh router in Python, standing in for zenohd (none on PyPI, no Docker engine here).

    python tests/docker/zenoh_router.py --config config/zenoh/router.json5 \
        --listen tcp/127.0.0.1:7447 [--connect tcp/10.0.0.2:7447] [--report FILE]

Loads the committed JSON5 file exactly as zenohd would (zenoh.Config.from_file) and
replaces only the endpoints (loopback ports, namespace addresses). Every 0.5 s it
asks its own admin space which sessions are connected and writes
``{"zid": ..., "transports": {zid: whatami}}`` to --report (every session ever
seen), so a test can check that the stack's processes really came in as clients
through the router. Prints READY once listening; exits cleanly on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

import zenoh


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", required=True)
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=None)
    parser.add_argument("--report", default=None)
    args = parser.parse_args()

    cfg = zenoh.Config.from_file(args.config)
    if json.loads(cfg.get_json("mode")) != "router":
        print(f"{args.config}: not a router configuration", file=sys.stderr)
        return 2
    if args.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(args.connect))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    seen: dict[str, str] = {}
    with zenoh.open(cfg) as session:
        zid = str(session.info.zid())
        print("READY", zid, flush=True)
        while not stop.wait(0.5):
            for reply in session.get(f"@/{zid}/session/transport/unicast/*", timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    info = json.loads(reply.ok.payload.to_bytes())
                    seen[str(info["zid"])] = str(info["whatami"])
                except (ValueError, KeyError):
                    continue
            if args.report:
                tmp = f"{args.report}.tmp"
                with open(tmp, "w") as f:
                    json.dump({"zid": zid, "transports": seen}, f)
                os.replace(tmp, args.report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
