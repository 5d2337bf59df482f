"""Helpers for the bridge tests: free ports, the fake FCU and `uam bridge` as real processes,
a Zenoh session connected to the bridge, and JSON-line readers."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
UAM = str(Path(PY).with_name("uam"))
# The bridge runs as `python -m uam.commands.bridge_cmd` (the same code as `uam bridge`), so that
# these tests do not depend on the other subcommands importing; test_cli_registration checks `uam bridge`.
BRIDGE = [PY, "-m", "uam.commands.bridge_cmd"]
FAKE_FCU = str(Path(__file__).with_name("fake_fcu.py"))


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Proc:
    """A child process whose stdout JSON lines are collected by a thread."""

    def __init__(self, argv: list[str], name: str, env: dict | None = None) -> None:
        self.name = name
        self.argv = argv
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                  env=env, start_new_session=True)
        self.lines: "queue.Queue[dict]" = queue.Queue()
        self.all: list[dict] = []
        self.stderr: list[str] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                self.all.append(obj)
            self.lines.put(obj)

    def _read_err(self) -> None:
        for line in self.p.stderr:
            self.stderr.append(line)

    def wait_for(self, pred, timeout: float = 10.0, what: str = "line") -> dict:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                tail = "".join(self.stderr[-30:])
                raise AssertionError(f"{self.name}: no {what} within {timeout} s (rc={self.p.poll()})\n{tail}")
            try:
                obj = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    time.sleep(0.1)
                    if self.lines.empty():
                        tail = "".join(self.stderr[-30:])
                        raise AssertionError(f"{self.name} exited rc={self.p.returncode} waiting for {what}\n{tail}")
                continue
            if pred(obj):
                return obj

    def seen(self, pred) -> list[dict]:
        with self._lock:
            return [o for o in self.all if pred(o)]

    def drain(self) -> None:
        while True:
            try:
                self.lines.get_nowait()
            except queue.Empty:
                return

    def stop(self, timeout: float = 8.0) -> int | None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(5)
        time.sleep(0.05)
        return self.p.returncode

    def kill(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(5)


def start_fake_fcu(*extra: str) -> tuple[Proc, dict]:
    proc = Proc([PY, FAKE_FCU, *extra], "fake_fcu")
    ready = proc.wait_for(lambda o: o.get("fake_fcu") == "ready", 10, "ready line")
    return proc, ready


def start_bridge(fcu_url: str, zenoh_port: int, *sets: str, extra: tuple[str, ...] = ()) -> tuple[Proc, dict]:
    argv = [*BRIDGE, "--set", f"bridge.fcu_url={fcu_url}", "--set", f"zenoh.listen=[tcp/127.0.0.1:{zenoh_port}]"]
    for s in sets:
        argv += ["--set", s]
    argv += list(extra)
    proc = Proc(argv, "bridge")
    ready = proc.wait_for(lambda o: o.get("bridge") == "ready", 15, "ready line")
    return proc, ready


def zenoh_session(port: int):
    from uam.config.links import ZenohConfig
    from uam.transport import open_session

    return open_session(ZenohConfig(mode="peer", connect=(f"tcp/127.0.0.1:{port}",)))


class Collector:
    """Subscribes one key; keeps decoded messages (callback only appends)."""

    def __init__(self, session, key: str, cls) -> None:
        from bridge.msgs import decode

        self.items: list = []
        self.errors = 0
        self._cls = cls
        self._decode = decode
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._cb)

    def _cb(self, sample) -> None:
        data = sample.payload.to_bytes()
        try:
            msg = self._decode(self._cls, data)
        except Exception:
            self.errors += 1
            return
        with self._lock:
            self.items.append(msg)

    def wait(self, pred=lambda m: True, timeout: float = 5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for m in self.items:
                    if pred(m):
                        return m
            time.sleep(0.01)
        raise AssertionError(f"no matching {self._cls.__name__} within {timeout} s (got {len(self.items)})")

    def clear(self) -> None:
        with self._lock:
            self.items.clear()

    def undeclare(self) -> None:
        self.sub.undeclare()


@pytest.fixture
def stack():
    """fake FCU + uam bridge + a Zenoh session: yields a dict; everything is stopped after."""
    procs: list[Proc] = []
    closers: list = []

    def make(*sets: str, fake_args: tuple[str, ...] = (), extra: tuple[str, ...] = ()):
        fcu, fready = start_fake_fcu(*fake_args)
        procs.append(fcu)
        zport = free_port()
        bridge, bready = start_bridge(f"udp://127.0.0.1:0@127.0.0.1:{fready['port']}", zport, *sets, extra=extra)
        procs.append(bridge)
        cm = zenoh_session(zport)
        session = cm.__enter__()
        closers.append(cm)
        return {"fcu": fcu, "fcu_port": fready["port"], "bridge": bridge, "ready": bready, "session": session,
                "zport": zport, "procs": procs, "closers": closers}

    yield make
    for cm in closers:
        try:
            cm.__exit__(None, None, None)
        except Exception:
            pass
    for p in procs:
        p.stop()
