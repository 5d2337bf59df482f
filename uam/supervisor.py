"""Start the stack's processes, watch them, and stop every one of them on the way out.

Used by ``uam fly``: the mission is the primary child; when it exits the run is
over. Any other child exiting first, a wall-clock limit, Ctrl-C or SIGTERM
stops the run. Whatever happens, every child is stopped (SIGTERM to its
process group, SIGKILL after a grace period), and children also die with the
supervisor if it is killed outright (Linux PR_SET_PDEATHSIG), so no run leaves
orphans behind.
"""

from __future__ import annotations

import ctypes
import enum
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


@dataclass(frozen=True)
class ChildSpec:
    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)  # added to the supervisor's environment


class StopReason(str, enum.Enum):
    PRIMARY_EXITED = "primary_exited"
    CHILD_FAILED = "child_failed"  # a non-primary child exited first
    TIMEOUT = "timeout"
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM to the supervisor


@dataclass(frozen=True)
class RunOutcome:
    reason: StopReason
    detail: str
    exit_codes: Mapping[str, int | None]  # after stopping; None only if a child could not be reaped
    primary_exit_code: int | None

    @property
    def ok(self) -> bool:
        return self.reason is StopReason.PRIMARY_EXITED and self.primary_exit_code == 0


class Supervisor:
    def __init__(self, log_dir: Path | None = None, grace_s: float = 5.0) -> None:
        self._log_dir = log_dir
        self._grace_s = grace_s
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []

    @property
    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self._procs.items()}

    def start(self, spec: ChildSpec) -> subprocess.Popen[bytes]:
        if spec.name in self._procs:
            raise ValueError(f"child {spec.name!r} already started")
        env = {**os.environ, **spec.env}
        stdout: int | IO[bytes] | None = None
        if self._log_dir is not None:
            self._log_dir.mkdir(parents=True, exist_ok=True)
            f = open(self._log_dir / f"{spec.name}.log", "ab")  # noqa: SIM115 (closed in stop_all)
            self._logs.append(f)
            stdout = f
        proc = subprocess.Popen(
            list(spec.argv),
            env=env,
            stdout=stdout,
            stderr=subprocess.STDOUT if stdout is not None else None,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # own process group: we can stop it and whatever it spawned
            preexec_fn=_die_with_parent,
        )
        self._procs[spec.name] = proc
        log.info("started %s (pid %d): %s", spec.name, proc.pid, " ".join(spec.argv))
        return proc

    def run(self, specs: Sequence[ChildSpec], primary: str, timeout_s: float,
            essential: Sequence[str] | None = None) -> RunOutcome:
        """Start all specs, wait for the primary, stop everyone, report why the run ended.

        ``essential``: the children whose early exit ends the run (default: all).
        Others may die (e.g. the controller: the autopilot's failsafe takes over and
        the primary reports it); their exit is logged and the run goes on.
        """
        if primary not in {s.name for s in specs}:
            raise ValueError(f"primary {primary!r} is not among the children")
        previous = signal.getsignal(signal.SIGTERM)
        interrupted = {"flag": False}

        def on_sigterm(signum, frame):  # noqa: ARG001
            interrupted["flag"] = True

        in_main_thread = _is_main_thread()
        if in_main_thread:
            signal.signal(signal.SIGTERM, on_sigterm)
        try:
            for spec in specs:
                self.start(spec)
            must_live = set(essential) if essential is not None else {sp.name for sp in specs}
            reason, detail = self._watch(primary, timeout_s, interrupted, must_live)
        except KeyboardInterrupt:
            reason, detail = StopReason.INTERRUPTED, "interrupted (Ctrl-C)"
        finally:
            codes = self.stop_all()
            if in_main_thread:
                signal.signal(signal.SIGTERM, previous)
        return RunOutcome(reason, detail, codes, codes.get(primary))

    def _watch(self, primary: str, timeout_s: float, interrupted: dict, must_live: set[str]) -> tuple[StopReason, str]:
        deadline = time.monotonic() + timeout_s
        reported: set[str] = set()
        while True:
            if interrupted["flag"]:
                return StopReason.INTERRUPTED, "interrupted (SIGTERM)"
            for name, proc in self._procs.items():
                code = proc.poll()
                if code is None or name in reported:
                    continue
                if name == primary:
                    return StopReason.PRIMARY_EXITED, f"{name} exited with code {code}"
                if name in must_live:
                    return StopReason.CHILD_FAILED, f"{name} exited early with code {code}"
                reported.add(name)
                log.warning("%s exited early with code %s; the run goes on without it", name, code)
            if time.monotonic() > deadline:
                return StopReason.TIMEOUT, f"no result within {timeout_s:.0f} s wall time"
            try:
                # Block on the primary (cheap) but wake regularly to check the others.
                self._procs[primary].wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass

    def stop_all(self) -> dict[str, int | None]:
        """SIGTERM every child's group, SIGKILL what is left after the grace period, reap all."""
        for proc in self._procs.values():
            if proc.poll() is None:
                _signal_group(proc, signal.SIGTERM)
        deadline = time.monotonic() + self._grace_s
        for proc in self._procs.values():
            remaining = max(0.0, deadline - time.monotonic())
            try:
                proc.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                log.warning("pid %d ignored SIGTERM for %.1f s: killing it", proc.pid, self._grace_s)
                _signal_group(proc, signal.SIGKILL)
        codes: dict[str, int | None] = {}
        for name, proc in self._procs.items():
            try:
                codes[name] = proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                codes[name] = None
            # The group may hold grandchildren even after the leader exited.
            _signal_group(proc, signal.SIGKILL)
        for f in self._logs:
            f.close()
        self._logs.clear()
        return codes


def _signal_group(proc: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
