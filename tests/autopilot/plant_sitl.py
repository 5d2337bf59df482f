"""Realtime stand-in for `uam sitl` built on the test plant: `python -m tests.autopilot.plant_sitl [--instance N] [--set K=V ...]`.

Paces the lockstep loop to the wall clock x speed and waits on the autopilot's
sockets between steps (select), as the SITL runner does. Used by the
real-client tests when the SITL world is not wanted (faster start, no JSBSim).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

from uam.config import load_config

from tests.autopilot.harness import Loop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--gps-noise", type=float, default=0.0)
    a = ap.parse_args(argv)
    cfg = load_config(None, a.overrides)
    loop = Loop(cfg, open_links=True, instance=a.instance, gps_noise_m=a.gps_noise)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    t0 = time.monotonic()
    sim0 = loop.plant.t_us
    try:
        while not stop:
            loop.step()
            due = t0 + (loop.plant.t_us - sim0) * 1e-6 / a.speed
            while True:
                left = due - time.monotonic()
                if left <= 0:
                    break
                loop.ap.wait_io(left)
    except KeyboardInterrupt:
        pass
    finally:
        loop.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
