"""Start a SITL process for the real-client tests.

Prefers the real `uam sitl` (JSBSim world + this autopilot) when the CLI has it;
UAM_AP_TEST_BACKEND=plant forces the test-plant stand-in (tests/autopilot/plant_sitl.py).
"""

from __future__ import annotations

import os
import random
import select
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def uam_sitl_available() -> bool:
    try:
        from uam.cli import SUBCOMMANDS
    except Exception:  # noqa: BLE001
        return False
    return "sitl" in SUBCOMMANDS


def backend() -> str:
    forced = os.environ.get("UAM_AP_TEST_BACKEND")
    if forced:
        return forced
    return "uam" if uam_sitl_available() else "plant"


def random_instance() -> int:
    return random.randrange(1000, 12000)


class SitlProcess:
    def __init__(self, instance: int, overrides: list[str], speed: float = 1.0) -> None:
        self.instance = instance
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.backend = backend()
        sets: list[str] = []
        for o in overrides:
            sets += ["--set", o]
        if self.backend == "uam":
            cmd = [sys.executable, "-m", "uam.cli", "sitl", "--instance", str(instance), "--pacing", "realtime",
                   "--speed", str(speed), *sets]
        else:
            cmd = [sys.executable, "-m", "tests.autopilot.plant_sitl", "--instance", str(instance),
                   "--speed", str(speed), *sets]
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def port(self, link: str) -> int:
        return {"gcs": 14550, "api": 14540, "onboard": 14030}[link] + self.instance

    def local_port(self, link: str) -> int:
        return {"gcs": 18570, "api": 14580, "onboard": 14280}[link] + self.instance

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
        return err
