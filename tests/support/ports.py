"""The one port allocator of the test suite, safe across pytest-xdist workers and across
several test runs on one machine.

Why not ``bind(("", 0))`` and hand the number over: the kernel gives that number again to
the next ``bind(0)`` or outgoing connection of any process, and a child started a moment
later may then find it taken (flaky ``Address already in use``). Here every port handed out
lies *below* Linux's ephemeral range (``/proc/sys/net/ipv4/ip_local_port_range``, 32768+),
so the kernel never picks it on its own, and is reserved with an ``flock`` on a file named
after it, so two workers never receive the same one. A lease lasts until ``release()`` or
the end of the process that took it (the kernel drops an flock with its file descriptor).

Two shapes, one namespace (both lock per *port*, so they never overlap):
- ``free_port()``: one TCP or UDP port (Zenoh listen endpoints, fake FCUs, tcp-l links).
- ``free_instance()``: an ``--instance N`` whose six MAVLink ports (the PX4 SITL bases
  14030/14280/14540/14550/14580/18570, each + N) are all free and reserved.
"""

from __future__ import annotations

import fcntl
import os
import random
import socket
import tempfile
from pathlib import Path

LOCK_DIR = Path(tempfile.gettempdir()) / "uam-test-ports"
MAVLINK_BASES = (14030, 14280, 14540, 14550, 14580, 18570)  # uam sitl / uam bridge defaults, + instance
INSTANCE_RANGE = (100, 5000)  # its ports span 14130 .. 23569
SINGLE_PORT_RANGE = (24000, 32700)  # below the ephemeral range, above every instance port
_MAX_TRIES = 500


class Lease:
    """Ports reserved for this process until release() (or exit)."""

    def __init__(self, ports: tuple[int, ...], files: list) -> None:
        self.ports = ports
        self._files = files

    def release(self) -> None:
        for f in self._files:
            f.close()
        self._files = []
        _LEASES.pop(self.ports, None)


_LEASES: dict[tuple[int, ...], Lease] = {}  # kept alive: a lease ends with the process unless released


def _bindable(port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


def _lock(port: int):
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    f = open(LOCK_DIR / f"{port}.lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


def _reserve(ports: tuple[int, ...]) -> Lease | None:
    files = []
    for p in ports:
        f = _lock(p)
        if f is None or not _bindable(p):
            if f is not None:
                f.close()
            for g in files:
                g.close()
            return None
        files.append(f)
    lease = Lease(ports, files)
    _LEASES[ports] = lease
    return lease


def _rng() -> random.Random:
    return random.Random(os.getpid() ^ int.from_bytes(os.urandom(4), "little"))


def reserve_port() -> Lease:
    rng = _rng()
    for _ in range(_MAX_TRIES):
        lease = _reserve((rng.randrange(*SINGLE_PORT_RANGE),))
        if lease is not None:
            return lease
    raise RuntimeError(f"no free test port in {SINGLE_PORT_RANGE} after {_MAX_TRIES} tries")


def reserve_instance() -> tuple[int, Lease]:
    rng = _rng()
    for _ in range(_MAX_TRIES):
        n = rng.randrange(*INSTANCE_RANGE)
        lease = _reserve(tuple(b + n for b in MAVLINK_BASES))
        if lease is not None:
            return n, lease
    raise RuntimeError(f"no free MAVLink instance in {INSTANCE_RANGE} after {_MAX_TRIES} tries")


def free_port() -> int:
    """A TCP/UDP port nobody else on this machine will be handed, reserved until this process exits."""
    return reserve_port().ports[0]


def free_instance() -> int:
    """An instance number whose six MAVLink ports are free and reserved until this process exits."""
    return reserve_instance()[0]


def zenoh_endpoint() -> str:
    """A loopback Zenoh listen endpoint on a reserved port."""
    return f"tcp/127.0.0.1:{free_port()}"
