"""The real ``uam sitl`` process on Zenoh: decoded mocap / joint state arrive, a JointCommand moves the joints."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading

from bridge.msgs import ArmJointCommand, JointCommand, JointState, Keys, MocapSample, WorldStatus, vehicle_name_for_instance
from tests.support.ports import free_instance, zenoh_endpoint
from tests.support.wait import wait_matched, wait_until
from uam.config import UamConfig
from uam.config.links import ZenohConfig
from uam.transport import Mailbox, TypedPublisher, open_session


def test_uam_sitl_process_publishes_and_obeys_joint_commands():
    endpoint = zenoh_endpoint()
    instance = free_instance()  # its MAVLink ports too: the sitl binds them even with nobody listening
    proc = subprocess.Popen(
        [sys.executable, "-m", "uam.cli", "sitl", "--pacing", "realtime", "--speed", "2", "--duration", "60",
         "--set", f"zenoh.listen=[{endpoint}]", "--set", "zenoh.gossip_scouting=false", "--instance", str(instance)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    keys = Keys(vehicle_name_for_instance(UamConfig().vehicle.name, instance))
    try:
        with open_session(ZenohConfig(connect=(endpoint,), gossip_scouting=False)) as session:
            wake = threading.Event()
            mocap = Mailbox(session, keys.mocap, MocapSample, capacity=1000, wakeup=wake)
            joints = Mailbox(session, keys.joints_state, JointState, capacity=1000, wakeup=wake)
            status = Mailbox(session, keys.world_status, WorldStatus, capacity=100, wakeup=wake)
            pub = TypedPublisher(session, keys.joints_cmd, JointCommand)
            got_mocap: list[MocapSample] = []
            got_joints: list[JointState] = []

            def received(n: int) -> bool:
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                got_mocap.extend(mocap.drain())
                got_joints.extend(joints.drain())
                return len(got_mocap) >= n and len(got_joints) >= n

            wait_until(lambda: received(20), 60.0, "20 mocap samples and 20 joint states",
                       detail=lambda: f"{len(got_mocap)} mocap, {len(got_joints)} joints")
            assert all(m.valid for m in got_mocap)
            legs = UamConfig().vehicle.gear.leg_height_m
            assert legs - 0.05 < got_mocap[-1].pos_enu_m[2] < legs + 0.05  # on its legs
            assert got_joints[-1].right.joint_pos_rad[0] == 0.0
            target = 0.6
            wait_matched(pub, 10.0, "the sitl's joint command subscriber")
            pub.put(JointCommand(t_us=0, seq=0, right=ArmJointCommand((target, 0.0, 0.0), 2.0),
                                 left=ArmJointCommand((0.0, 0.0, 0.0))))
            latest: list[JointState] = []

            def moved() -> bool:
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                latest[:] = joints.drain()[-1:] or latest
                mocap.drain()
                return bool(latest) and abs(latest[0].right.joint_pos_rad[0] - target) < 2e-3

            wait_until(moved, 40.0, "the right shoulder at the commanded angle",
                       detail=lambda: latest[0].right.joint_pos_rad if latest else None)
            wait_until(status.drain, 10.0, "a world status")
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
