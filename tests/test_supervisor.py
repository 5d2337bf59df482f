"""The process supervisor with real child processes: nobody is left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from tests.support.wait import wait_until
from uam.supervisor import ChildSpec, StopReason, Supervisor

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]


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
    return ChildSpec(name, (PY, "-c", f"import time; time.sleep({seconds})"))  # not a wait: the child's own body


def waiter(name: str, body: str) -> ChildSpec:
    """A child that waits on an event with the suite's wait helper (``wait_until`` is in scope)."""
    code = "import os, sys\nfrom tests.support.wait import wait_until\n" + textwrap.dedent(body)
    return ChildSpec(name, (PY, "-c", code), env={"PYTHONPATH": str(ROOT)})


def write_atomically(path: Path) -> str:
    """Child code: write ``content`` to path so that a reader never sees half of it."""
    return f"open({str(path) + '.tmp'!r}, 'w').write(content); os.rename({str(path) + '.tmp'!r}, {str(path)!r})"


def test_primary_exit_stops_the_others():
    sup = Supervisor(grace_s=2.0)
    out = sup.run([sleeper("sitl"), sleeper("bridge"), sleeper("mission", 0.3)], primary="mission", timeout_s=30)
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
    # sh ignores SIGTERM before anything else (a Python child would need its start-up time first,
    # and a SIGTERM landing before signal.signal() would end it); exec keeps the disposition.
    stubborn = ChildSpec("stubborn", ("/bin/sh", "-c", "trap '' TERM; exec sleep 60"))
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
        import os, subprocess, sys, time
        p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # not a wait: the grandchild's body
        content = str(p.pid)
        {write_atomically(pidfile)}
        time.sleep(60)  # not a wait: the child's own body
    """)
    sup = Supervisor(grace_s=2.0)
    # the mission (primary) ends the run once the grandchild exists
    mission = waiter("mission", f"wait_until(lambda: os.path.exists({str(pidfile)!r}), 60.0, 'the grandchild pid')")
    out = sup.run([ChildSpec("parent", (PY, "-c", code)), mission], primary="mission", timeout_s=90)
    assert out.ok
    grandchild = int(pidfile.read_text())
    wait_until(lambda: not alive(grandchild), 10.0, f"the grandchild {grandchild} gone with its parent")


def test_children_die_when_the_supervisor_is_killed(tmp_path):
    pidfile = tmp_path / "pids"
    driver = textwrap.dedent(f"""
        import sys
        from uam.supervisor import ChildSpec, Supervisor
        sup = Supervisor()
        sup.start(ChildSpec("a", (sys.executable, "-c", "import time; time.sleep(60)")))  # not a wait: the child's body
        open({str(pidfile)!r}, "w").write(" ".join(str(p) for p in sup.pids.values()))
        import time; time.sleep(60)  # not a wait: the supervisor's own body, until killed
    """)
    proc = subprocess.Popen([PY, "-c", driver])
    wait_until(lambda: pidfile.exists() and pidfile.read_text().strip(), 20.0, "the supervisor's child pid")
    child = int(pidfile.read_text().split()[0])
    proc.kill()  # SIGKILL: no cleanup code runs in the supervisor
    proc.wait()
    wait_until(lambda: not alive(child), 10.0, f"the child {child} gone with its supervisor")


def test_logs_are_written_per_child(tmp_path):
    sup = Supervisor(log_dir=tmp_path, grace_s=1.0)
    out = sup.run([ChildSpec("mission", (PY, "-c", "print('hello from mission')"))], primary="mission", timeout_s=10)
    assert out.ok and "hello from mission" in (tmp_path / "mission.log").read_text()


def test_a_non_essential_child_may_die_without_ending_the_run(tmp_path):
    pidfile = tmp_path / "controller.pid"
    controller = ChildSpec("controller", (PY, "-c", f"import os, sys\ncontent = str(os.getpid())\n"
                                                  f"{write_atomically(pidfile)}\nsys.exit(9)"))
    # The mission ends only after the supervisor has reaped the dead controller (its /proc entry
    # is gone then): the supervisor has seen that death while the run went on.
    mission = waiter("mission", f"""
        wait_until(lambda: os.path.exists({str(pidfile)!r}), 60.0, "the controller's pid")
        pid = int(open({str(pidfile)!r}).read())
        wait_until(lambda: not os.path.exists(f"/proc/{{pid}}"), 60.0, "the controller reaped by the supervisor")
    """)
    sup = Supervisor(grace_s=2.0)
    out = sup.run([sleeper("sitl"), controller, mission], primary="mission", timeout_s=90, essential=("sitl",))
    assert out.reason is StopReason.PRIMARY_EXITED and out.ok and out.exit_codes["controller"] == 9
    assert not any(alive(p) for p in sup.pids.values())
