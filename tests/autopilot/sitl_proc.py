"""Start a real `uam sitl` process (JSBSim world + this autopilot) for the real-client tests.

Ports come from the suite's one allocator (tests/support/ports.py): an instance number N
whose six MAVLink ports 14030+N .. 18570+N are reserved for this test process (flock, safe
across xdist workers and concurrent runs), and a reserved loopback TCP port for Zenoh, with
scouting off, so a test's Zenoh session meets only its own sitl.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.support.ports import reserve_instance, zenoh_endpoint

ROOT = Path(__file__).resolve().parents[2]
LINKS_REMOTE = {"gcs": 14550, "api": 14540, "onboard": 14030}  # the client side (autopilot sends here)
LINKS_LOCAL = {"gcs": 18570, "api": 14580, "onboard": 14280}  # the autopilot's bound ports


class SitlProcess:
    """`python -m uam.cli sitl --instance N --pacing realtime --speed S --set ...`, stopped by stop()."""

    def __init__(self, instance: int | None, overrides: list[str], speed: float = 1.0, zenoh: bool = True) -> None:
        self._lease = None
        if instance is None:
            instance, self._lease = reserve_instance()
        self.instance = instance
        self.zenoh_endpoint = zenoh_endpoint() if zenoh else None
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        sets: list[str] = []
        if self.zenoh_endpoint is not None:
            sets += ["--set", f"zenoh.listen=[{self.zenoh_endpoint}]", "--set", "zenoh.gossip_scouting=false",
                     "--set", "zenoh.multicast_scouting=false"]
        for o in overrides:
            sets += ["--set", o]
        self.cmd = [sys.executable, "-m", "uam.cli", "sitl", "--instance", str(self.instance), "--pacing", "realtime",
                    "--speed", str(speed), *sets]
        self.t_start = time.monotonic()
        self._err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=self._err)

    @property
    def vehicle(self) -> str:
        return f"uam1-{self.instance}"

    def port(self, link: str) -> int:
        """The port a client listens on (udpin), as MAVSDK on 14540."""
        return LINKS_REMOTE[link] + self.instance

    def local_port(self, link: str) -> int:
        """The autopilot's own bound port (a client may also udpout to it)."""
        return LINKS_LOCAL[link] + self.instance

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        self._err.seek(0)
        return self._err.read().decode(errors="replace")

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.stderr()
        self._err.close()
        if self._lease is not None:
            self._lease.release()
        return err
