"""A mission that is done leaves the lockstep of a real ``uam sitl`` process.

Why: after its flight the mission writes results and plots on the wall clock; a sitl
still waiting for its acks took that for a stuck chain after 5 s (exit 3) and the
supervisor killed the mission mid-plot (2 of 18 flights under load). Vehicle.close()
now sends a leaving ack. Proved here against the real process: after close(), the
sitl's clock runs on (well past its 5 s guard's worth of sim ticks) and the process
stays up; without the leaving ack the clock stands still and the sitl exits 3.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from bridge.msgs import Clock, Keys, vehicle_name_for_instance
from missions.library import Vehicle
from tests.support.ports import free_instance, zenoh_endpoint
from tests.support.wait import wait_until
from uam.config import UamConfig
from uam.config.links import ZenohConfig
from uam.transport import Mailbox, open_session

SIM_AFTER_LEAVE_US = 20_000_000  # 20 s of sim ticks: 2000 ticks the sitl would have waited for us at each


def test_a_closed_mission_no_longer_holds_the_sitl_clock():
    endpoint = zenoh_endpoint()
    instance = free_instance()
    proc = subprocess.Popen(
        [sys.executable, "-m", "uam.cli", "sitl", "--pacing", "lockstep", "--lockstep-wait", "mission",
         "--set", f"zenoh.listen=[{endpoint}]", "--set", "zenoh.gossip_scouting=false", "--instance", str(instance)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    keys = Keys(vehicle_name_for_instance(UamConfig().vehicle.name, instance))
    try:
        with open_session(ZenohConfig(connect=(endpoint,), gossip_scouting=False)) as session:
            vehicle = Vehicle(session, keys, lockstep=True, follow_acks=())
            ticks = Mailbox(session, keys.clock, Clock, capacity=100_000, wakeup=threading.Event())
            try:
                for _ in range(10):
                    vehicle.tick()
                left_at_us = vehicle.t_us
                assert left_at_us > 0
            finally:
                vehicle.close()
            newest = [left_at_us]

            def clock_ran_on() -> bool:
                assert proc.poll() is None, f"the sitl exited rc={proc.returncode}: {proc.stderr.read()[-2000:]}"
                newest.extend(c.t_us for c in ticks.drain())
                return max(newest) >= left_at_us + SIM_AFTER_LEAVE_US

            wait_until(clock_ran_on, 60.0, "the sitl's clock 20 s of sim time past the mission's leave",
                       detail=lambda: f"newest tick {max(newest)} us, left at {left_at_us} us")
            ticks.undeclare()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert rc == 0, proc.stderr.read()[-2000:]
