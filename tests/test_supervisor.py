"""The process supervisor with real child processes: nobody is left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from uam.supervisor import ChildSpec, StopReason, Supervisor

PY = sys.executable


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not alive for our purposes
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def sleeper(name: str, seconds: float = 60.0) -> ChildSpec:
    return ChildSpec(name, (PY, "-c", f"import time; time.sleep({seconds})"))


def test_primary_exit_stops_the_others():
    sup = Supervisor(grace_s=2.0)
    out = sup.run([sleeper("sitl"), sleeper("bridge"), ChildSpec("mission", (PY, "-c", "import time; time.sleep(0.3)"))],
                  primary="mission", timeout_s=30)
    assert out.reason is StopReason.PRIMARY_EXITED and out.ok
    assert out.exit_codes["sitl"] == -signal.SIGTERM and out.exit_codes["bridge"] == -signal.SIGTERM
    assert not any(alive(p) for p in sup.pids.values())


def test_a_failing_child_stops_the_run_and_is_named():
    sup = Supervisor(grace_s=2.0)
    out = sup.run([sleeper("sitl"), ChildSpec("controller", (PY, "-c", "import sys; sys.exit(3)")), sleeper("mission")],
                  primary="mission", timeout_s=30)
    assert out.reason is StopReason.CHILD_FAILED and "controller exited early with code 3" in out.detail
    assert not out.ok
    assert not any(alive(p) for p in sup.pids.values())


def test_timeout_and_a_child_that_ignores_sigterm():
    stubborn = ChildSpec("stubborn", (PY, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"))
    sup = Supervisor(grace_s=0.5)
    t0 = time.monotonic()
    out = sup.run([stubborn, sleeper("mission")], primary="mission", timeout_s=1.0)
    assert out.reason is StopReason.TIMEOUT
    assert out.exit_codes["stubborn"] == -signal.SIGKILL
    assert time.monotonic() - t0 < 10
    assert not any(alive(p) for p in sup.pids.values())


def test_grandchildren_are_stopped_with_their_parent(tmp_path):
    pidfile = tmp_path / "grandchild.pid"
    code = textwrap.dedent(f"""
        import subprocess, sys, time
        p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        open({str(pidfile)!r}, "w").write(str(p.pid))
        time.sleep(60)
    """)
    sup = Supervisor(grace_s=2.0)
    out = sup.run([ChildSpec("parent", (PY, "-c", code)), ChildSpec("mission", (PY, "-c", "import time; time.sleep(1.0)"))],
                  primary="mission", timeout_s=30)
    assert out.ok
    grandchild = int(pidfile.read_text())
    deadline = time.monotonic() + 3
    while alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(grandchild)


def test_children_die_when_the_supervisor_is_killed(tmp_path):
    pidfile = tmp_path / "pids"
    driver = textwrap.dedent(f"""
        import sys
        from uam.supervisor import ChildSpec, Supervisor
        sup = Supervisor()
        sup.start(ChildSpec("a", (sys.executable, "-c", "import time; time.sleep(60)")))
        open({str(pidfile)!r}, "w").write(" ".join(str(p) for p in sup.pids.values()))
        import time; time.sleep(60)
    """)
    proc = subprocess.Popen([PY, "-c", driver])
    deadline = time.monotonic() + 10
    while not pidfile.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    child = int(pidfile.read_text().split()[0])
    proc.kill()  # SIGKILL: no cleanup code runs in the supervisor
    proc.wait()
    deadline = time.monotonic() + 3
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child)


def test_logs_are_written_per_child(tmp_path):
    sup = Supervisor(log_dir=tmp_path, grace_s=1.0)
    out = sup.run([ChildSpec("mission", (PY, "-c", "print('hello from mission')"))], primary="mission", timeout_s=10)
    assert out.ok and "hello from mission" in (tmp_path / "mission.log").read_text()


def test_a_non_essential_child_may_die_without_ending_the_run():
    sup = Supervisor(grace_s=2.0)
    out = sup.run([sleeper("sitl"), ChildSpec("controller", (PY, "-c", "import sys; sys.exit(9)")),
                   ChildSpec("mission", (PY, "-c", "import time; time.sleep(1.0)"))],
                  primary="mission", timeout_s=30, essential=("sitl",))
    assert out.reason is StopReason.PRIMARY_EXITED and out.ok and out.exit_codes["controller"] == 9
    assert not any(alive(p) for p in sup.pids.values())
