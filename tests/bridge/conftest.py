"""What the bridge's process tests share: the fake FCU and `uam bridge` as real processes
(Proc), a Zenoh session connected to the bridge, subscribers that keep what they received
(Collector), a paced setpoint stream, message builders and the waits built on them.

Ports come from tests/support/ports.py, every wait from tests/support/wait.py. A negative
("X never reached the FCU") is checked after a *marker* that travels the same ordered path
behind X has arrived. The orders the markers rely on:
- one Zenoh session to another over one link delivers in the order of the puts, across keys
  too, on Zenoh's network thread (docs/lockstep.md "Ordering", measured); the bridge's inbox
  reads it there, and so does every Collector here (``indirect=False``: zenoh-python's
  default handler gives each subscriber its own thread and loses the order between keys);
- one UDP socket to another on loopback is FIFO (and, at these rates, lossless);
- a child process's stdout lines come in the order it handled its input.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from bridge.msgs import (
    AttitudeSetpoint,
    BridgeStatus,
    ControllerKind,
    FcuState,
    Keys,
    MocapSample,
    encode,
)
from tests.support import ports
from tests.support.wait import wait_matched, wait_until
from uam import frames

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
UAM = str(Path(PY).with_name("uam"))
# The bridge runs as `python -m uam.commands.bridge_cmd` (the same code as `uam bridge`), so that
# these tests do not depend on the other subcommands importing; test_cli_registration checks `uam bridge`.
BRIDGE = [PY, "-m", "uam.commands.bridge_cmd"]
FAKE_FCU = str(Path(__file__).with_name("fake_fcu.py"))
K = Keys("uam1")
Q_ENU = frames.euler_zyx_to_quat(0.05, -0.1, 0.7)  # a setpoint attitude with no symmetry to hide a frame error
START_TIMEOUT_S = 30.0  # a failure bound for a child's ready line on a loaded machine


def free_port(kind: int | None = None) -> int:
    """A reserved port (tests/support/ports.py); ``kind`` is ignored: it is free for TCP and UDP."""
    return ports.free_port()


# ------------------------------------------------------------------ processes
class Proc:
    """A child process; its stdout JSON lines (``all``), every stdout line (``out``) and its
    stderr (``stderr``) are collected by threads."""

    def __init__(self, argv: list[str], name: str, env: dict | None = None) -> None:
        self.name = name
        self.argv = argv
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                  env=env, start_new_session=True)
        self.all: list[dict] = []
        self.out: list[str] = []
        self.stderr: list[str] = []
        self._cursor = 0  # wait_for() consumes the JSON lines up to its match
        self._eof = threading.Event()
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            try:
                obj = json.loads(line)
            except ValueError:
                obj = None
            with self._lock:
                self.out.append(line)
                if isinstance(obj, dict):
                    self.all.append(obj)
        self._eof.set()

    def _read_err(self) -> None:
        for line in self.p.stderr:
            self.stderr.append(line)

    def tail(self, n: int = 30) -> str:
        return "".join(self.stderr[-n:])

    def _exited(self, what: str) -> AssertionError:
        try:
            rc = self.p.wait(5)
        except subprocess.TimeoutExpired:
            rc = None
        return AssertionError(f"{self.name} closed its stdout (rc={rc}) while waiting for {what}\n{self.tail()}")

    def wait_for(self, pred, timeout: float = 10.0, what: str = "line") -> dict:
        """The first JSON line after the last one consumed that satisfies pred (consumed with
        those before it); fails at once if the process has ended without it."""

        def find():
            with self._lock:
                for i in range(self._cursor, len(self.all)):
                    if pred(self.all[i]):
                        self._cursor = i + 1
                        return (self.all[i],)
                self._cursor = len(self.all)
                ended = self._eof.is_set()
            if ended:
                raise self._exited(what)
            return None

        return wait_until(find, timeout, f"{self.name}: {what}",
                          detail=lambda: f"rc={self.p.poll()}\n{self.tail()}")[0]

    def wait_for_text(self, pattern: str, timeout: float = 10.0) -> str:
        """The first stdout line (JSON or not) matching the regex ``pattern``."""
        rx = re.compile(pattern)

        def find():
            with self._lock:
                hit = next((line for line in self.out if rx.search(line)), None)
                ended = self._eof.is_set()
            if hit is None and ended:
                raise self._exited(f"a line matching {pattern!r}")
            return hit

        return wait_until(find, timeout, f"{self.name}: a line matching {pattern!r}",
                          detail=lambda: "".join(self.out[-20:]))

    def seen(self, pred) -> list[dict]:
        with self._lock:
            return [o for o in self.all if pred(o)]

    def drain(self) -> None:
        """Consume every line read so far: the next wait_for() looks only at later ones."""
        with self._lock:
            self._cursor = len(self.all)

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
        return self.p.returncode

    def kill(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(5)


def rx(msg_name: str, /, **fields):
    """A predicate on the fake FCU's lines: it received message ``msg_name`` with these fields."""
    return lambda o: o.get("rx") == msg_name and all(o.get(k) == v for k, v in fields.items())


def start_fake_fcu(*extra: str) -> tuple[Proc, dict]:
    args = list(extra)
    if "--port" not in args and "--pty" not in args:
        args += ["--port", str(ports.free_port())]
    proc = Proc([PY, FAKE_FCU, *args], "fake_fcu")
    ready = proc.wait_for(lambda o: o.get("fake_fcu") == "ready", START_TIMEOUT_S, "ready line")
    return proc, ready


def start_bridge(fcu_url: str, zenoh_port: int, *sets: str, extra: tuple[str, ...] = ()) -> tuple[Proc, dict]:
    argv = [*BRIDGE, "--set", f"bridge.fcu_url={fcu_url}", "--set", f"zenoh.listen=[tcp/127.0.0.1:{zenoh_port}]"]
    for s in sets:
        argv += ["--set", s]
    argv += list(extra)
    proc = Proc(argv, "bridge")
    ready = proc.wait_for(lambda o: o.get("bridge") == "ready", START_TIMEOUT_S, "ready line")
    return proc, ready


def zenoh_session(port: int):
    from uam.config.links import ZenohConfig
    from uam.transport import open_session

    return open_session(ZenohConfig(mode="peer", connect=(f"tcp/127.0.0.1:{port}",)))


# ------------------------------------------------------------------ Zenoh side
class Collector:
    """Subscribes one key; keeps decoded messages (the callback only appends)."""

    def __init__(self, session, key: str, cls) -> None:
        from bridge.msgs import decode

        self.items: list = []
        self.errors = 0
        self._cls = cls
        self._decode = decode
        self._lock = threading.Lock()
        # On Zenoh's network thread, in arrival order across keys (see the module docstring);
        # safe because _cb never blocks (decode and append).
        self.sub = session.declare_subscriber(key, zenoh.handlers.Callback(self._cb, indirect=False))

    def _cb(self, sample) -> None:
        data = sample.payload.to_bytes()
        try:
            msg = self._decode(self._cls, data)
        except Exception:
            self.errors += 1
            return
        with self._lock:
            self.items.append(msg)

    def snapshot(self) -> list:
        with self._lock:
            return list(self.items)

    def wait(self, pred=lambda m: True, timeout: float = 10.0, what: str | None = None):
        """The first message received (since the last clear()) that satisfies pred."""

        def find():
            with self._lock:
                return next(((m,) for m in self.items if pred(m)), None)

        return wait_until(find, timeout, what or f"a matching {self._cls.__name__}",
                          detail=lambda: f"{len(self.items)} received, last {self.items[-1:]}")[0]

    def clear(self) -> None:
        with self._lock:
            self.items.clear()

    def undeclare(self) -> None:
        self.sub.undeclare()


def wait_connected(session, keys: Keys = K, timeout: float = 15.0) -> FcuState:
    col = Collector(session, keys.fcu_state, FcuState)
    try:
        return col.wait(lambda m: m.connected, timeout, "FcuState(connected=True)")
    finally:
        col.undeclare()


def bridge_status(session, pred=lambda c: True, keys: Keys = K, timeout: float = 10.0,
                  what: str = "a BridgeStatus") -> dict:
    """The counters of the first BridgeStatus (published at status_rate_hz) satisfying pred(counters)."""
    col = Collector(session, keys.bridge_status, BridgeStatus)
    try:
        return col.wait(lambda m: pred(m.counters()), timeout, what).counters()
    finally:
        col.undeclare()


def setpoint(seq: int, t_us: int | None = None, thrust: float = 47.5, q=Q_ENU, rates=None) -> AttitudeSetpoint:
    return AttitudeSetpoint(t_us=t_us if t_us is not None else seq * 10_000, seq=seq, q_enu_flu_wxyz=q,
                            thrust_n=thrust, controller=ControllerKind.EXTERNAL, body_rate_ff_flu_radps=rates)


def mocap(seq: int, t_us: int | None = None, pos=(1.0, 2.0, 3.0), valid: bool = True) -> MocapSample:
    return MocapSample(t_us=t_us if t_us is not None else seq * 10_000, seq=seq, pos_enu_m=pos,
                       vel_enu_mps=(0.0, 0.0, 0.0), q_enu_flu_wxyz=frames.euler_zyx_to_quat(0, 0, math.pi / 2),
                       valid=valid)


class SetpointStream:
    """Publishes setpoints at ``rate_hz`` from a thread while the block runs (as a controller
    does before and during an OFFBOARD switch: PX4 wants the stream to keep coming)."""

    def __init__(self, session, keys: Keys = K, rate_hz: float = 20.0, first_seq: int = 1) -> None:
        self.pub = session.declare_publisher(keys.setpoint_attitude)
        self.period_s = 1.0 / rate_hz
        self.seq = first_seq - 1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.seq += 1
            self.pub.put(encode(setpoint(self.seq)))
            time.sleep(self.period_s)  # not a wait: pacing the stream at rate_hz

    def __enter__(self) -> SetpointStream:
        wait_matched(self.pub, what="the bridge's setpoint subscriber")
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.pub.undeclare()


@pytest.fixture
def stack():
    """fake FCU + uam bridge + a Zenoh session: yields a factory of dicts; everything is stopped after."""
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
