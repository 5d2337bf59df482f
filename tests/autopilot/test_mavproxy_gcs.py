"""Acceptance: MAVProxy as a ground station on the GCS link sees mode and arm state; arm/disarm/DO_SET_MODE get ACKs."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.autopilot.sitl_proc import SitlProcess
from tests.support.wait import wait_until

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
# MAVProxy prints its prompt (the mode, "LOITER> ") in front of some lines; measured output, e.g.
# "LOITER> Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", "LAND> Mode LAND", "ARMED", "DISARMED".
PROMPTS = r"(?:\S+> )*"
RECEIVED_PARAMS = re.compile(rf"^{PROMPTS}Received \d+ parameters$")


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_mavproxy_mode_arm_disarm(tmp_path) -> None:
    # MAVProxy is declared in pyproject.toml's test extra: missing is a broken set-up, not a skip
    assert MAVPROXY.exists(), f"{MAVPROXY} not found: MAVProxy is a declared test dependency (pip install -e '.[test]')"
    sp = SitlProcess(None, ["sitl.position_source=gps"])
    mp = subprocess.Popen([sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{sp.port('gcs')}", "--nowait"],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=tmp_path)
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(l.rstrip()) for l in mp.stdout], daemon=True).start()

    def wait_for(text: str, timeout: float = 10.0, after: int = 0) -> int:
        """Until MAVProxy prints exactly ``text`` as a line (after line ``after``); the next line's index."""
        pattern = re.compile(rf"^{PROMPTS}{re.escape(text)}$")

        def found() -> int | None:
            return next((i + 1 for i in range(after, len(lines)) if pattern.match(lines[i])), None)

        return wait_until(found, timeout, f"MAVProxy printing the line {text!r}", detail=lambda: "\n".join(lines[-40:]))

    def send(cmd: str) -> None:
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

    try:
        n = wait_for("Mode LOITER", 20.0)
        # parameters (MAVProxy fell back from FTP after our NAK); the count is the autopilot's list
        n = wait_until(lambda: next((i + 1 for i in range(len(lines)) if RECEIVED_PARAMS.match(lines[i])), None),
                       20.0, "MAVProxy's 'Received N parameters'", detail=lambda: "\n".join(lines[-40:]))
        send("long DO_SET_MODE 1 4 6")
        n = wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", 5.0, n)
        n = wait_for("Mode LAND", 5.0, n)
        send("long DO_SET_MODE 1 4 3")
        n = wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", 5.0, n)
        n = wait_for("Mode LOITER", 5.0, n)
        send("arm throttle")
        n = wait_for("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 5.0, n)
        n = wait_for("ARMED", 5.0, n)  # the whole line: "DISARMED" does not match
        send("disarm")
        n = wait_for("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 5.0, n)
        wait_for("DISARMED", 5.0, n)
    finally:
        mp.terminate()
        try:
            mp.wait(timeout=5)
        except subprocess.TimeoutExpired:
            mp.kill()
        err = sp.stop()
    assert "Traceback" not in err, err[-3000:]
