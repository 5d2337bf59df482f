"""``python wait_udp.py PORT -- CMD...``: wait until a UDP port is bound in this network namespace, then exec CMD.

The native stand-in for docker/compose.yaml's ``bridge: depends_on: sitl:
condition: service_healthy`` (the sitl's healthcheck is the same test: its
onboard MAVLink port is bound). Exits 3 after 120 s without it.
"""

from __future__ import annotations

import os
import sys
import time


def udp_port_bound(port: int) -> bool:
    suffix = f":{port:04X}"
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table) as f:
                lines = f.readlines()[1:]
        except OSError:
            continue
        if any(line.split()[1].endswith(suffix) for line in lines if len(line.split()) > 1):
            return True
    return False


def main() -> int:
    port, sep, *cmd = sys.argv[1:]
    assert sep == "--" and cmd, __doc__
    deadline = time.monotonic() + 120.0
    while not udp_port_bound(int(port)):
        if time.monotonic() > deadline:
            print(f"wait_udp: UDP port {port} not bound within 120 s", file=sys.stderr)
            return 3
        time.sleep(0.05)  # not a wait: this child stands in for compose's healthcheck, which polls too (a bound port raises no event)
    os.execvp(cmd[0], cmd)
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main())
