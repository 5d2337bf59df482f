"""The real ``uam sitl`` process on Zenoh: decoded mocap / joint state arrive, a JointCommand moves the joints."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

from bridge.msgs import ArmJointCommand, JointCommand, JointState, Keys, MocapSample, WorldStatus
from tests.ports import free_tcp_port
from uam.config import UamConfig
from uam.config.links import ZenohConfig
from uam.transport import Mailbox, TypedPublisher, open_session


def test_uam_sitl_process_publishes_and_obeys_joint_commands():
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uam.cli", "sitl", "--pacing", "realtime", "--speed", "2", "--duration", "60",
         "--set", f"zenoh.listen=[{endpoint}]", "--set", "zenoh.gossip_scouting=false", "--instance", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    keys = Keys("uam1-2")
    try:
        with open_session(ZenohConfig(connect=(endpoint,), gossip_scouting=False)) as session:
            wake = threading.Event()
            mocap = Mailbox(session, keys.mocap, MocapSample, capacity=1000, wakeup=wake)
            joints = Mailbox(session, keys.joints_state, JointState, capacity=1000, wakeup=wake)
            status = Mailbox(session, keys.world_status, WorldStatus, capacity=100, wakeup=wake)
            pub = TypedPublisher(session, keys.joints_cmd, JointCommand)
            got_mocap: list[MocapSample] = []
            got_joints: list[JointState] = []
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and (len(got_mocap) < 20 or len(got_joints) < 20):
                wake.wait(0.1)
                wake.clear()
                got_mocap += mocap.drain()
                got_joints += joints.drain()
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert len(got_mocap) >= 20 and len(got_joints) >= 20
            assert all(m.valid for m in got_mocap)
            legs = UamConfig().vehicle.gear.leg_height_m
            assert legs - 0.05 < got_mocap[-1].pos_enu_m[2] < legs + 0.05  # on its legs
            assert got_joints[-1].right.joint_pos_rad[0] == 0.0
            target = 0.6
            cmd = JointCommand(t_us=0, seq=0, right=ArmJointCommand((target, 0.0, 0.0), 2.0), left=ArmJointCommand((0.0, 0.0, 0.0)))
            moved = False
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline and not moved:
                pub.put(cmd)
                wake.wait(0.1)
                wake.clear()
                js = joints.drain()
                mocap.drain()
                moved = bool(js) and abs(js[-1].right.joint_pos_rad[0] - target) < 2e-3
            assert moved, "the right shoulder did not reach the commanded angle"
            assert status.drain(), "no world status"
            for mb in (mocap, joints, status):
                mb.undeclare()
            pub.undeclare()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert rc == 0, proc.stderr.read() if proc.stderr else ""
