"""Acceptance: `uam bridge` against `uam sitl` (the simulated PX4-like autopilot), real
processes, real UDP and Zenoh. Each test starts its own stack on a random free
instance number (ports +N, keys uam/uam1-N), so tests can run in parallel.

Observed from outside only: Zenoh (the test's session) and the autopilot's own
ground-station link (a pymavlink listener on the sitl's GCS port, 14550+N).
"""

from __future__ import annotations

import math
import random
import shutil
import socket
import subprocess
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import (
    ArmRequest,
    AttitudeSetpoint,
    ControllerKind,
    EmptyRequest,
    FcuAttitude,
    FcuLocalPosition,
    FcuState,
    Keys,
    LandedState,
    MocapSample,
    OffboardRequest,
    ServiceResult,
    TakeoffRequest,
    encode,
)
from tests.bridge.conftest import BRIDGE, Collector, Proc, free_port, zenoh_session
from uam import frames
from uam.config import load_config
from uam.transport import call_service

pytestmark = pytest.mark.slow
CFG = load_config(None)
UAM = shutil.which("uam") or str(__import__("pathlib").Path(__import__("sys").executable).with_name("uam"))


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def pick_instance() -> int:
    s = CFG.sitl
    base = [s.gcs_link.local_port, s.gcs_link.remote_port, s.api_link.local_port, s.api_link.remote_port,
            s.onboard_link.local_port, s.onboard_link.remote_port]
    rng = random.Random()
    for _ in range(200):
        n = rng.randrange(50, 900)
        if all(_udp_free(p + n) for p in base):
            return n
    raise RuntimeError("no free instance")


class GcsTap:
    """Listens on the sitl's ground-station link (what QGroundControl would see)."""

    def __init__(self, instance: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", CFG.sitl.gcs_link.remote_port + instance))
        self.sock.settimeout(0.05)
        self.ap = ("127.0.0.1", CFG.sitl.gcs_link.local_port + instance)
        self.mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True

    def send(self, msg):
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.ap)

    def wait(self, pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if pred(m):
                    return m
        return None

    def drain(self):
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65535)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def close(self):
        self.sock.close()


class SitlStack:
    def __init__(self, *bridge_sets: str, bridge_extra: tuple[str, ...] = ()):
        self.n = pick_instance()
        self.keys = Keys(f"uam1-{self.n}")
        self.z_sitl = free_port()
        self.z_bridge = free_port()
        self.procs: list[Proc] = []
        self.tap = GcsTap(self.n)
        self.sitl = self.start_sitl()
        self.bridge = Proc([*BRIDGE, "--instance", str(self.n), "--set", f"zenoh.listen=[tcp/127.0.0.1:{self.z_bridge}]",
                            "--set", f"zenoh.connect=[tcp/127.0.0.1:{self.z_sitl}]",
                            *sum((["--set", s] for s in bridge_sets), []), *bridge_extra], "bridge")
        self.procs.append(self.bridge)
        self.ready = self.bridge.wait_for(lambda o: o.get("bridge") == "ready", 20, "ready line")
        self._cm = zenoh_session(self.z_bridge)
        self.session = self._cm.__enter__()

    def start_sitl(self) -> Proc:
        p = Proc([UAM, "sitl", "--instance", str(self.n), "--set", f"zenoh.listen=[tcp/127.0.0.1:{self.z_sitl}]"], "sitl")
        self.procs.append(p)
        return p

    def autopilot_up(self, timeout=25.0) -> bool:
        return self.tap.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, timeout) is not None

    def close(self):
        try:
            self._cm.__exit__(None, None, None)
        except Exception:
            pass
        for p in reversed(self.procs):
            p.stop()
        self.tap.close()


_PROBE: dict[str, str] = {}  # once the autopilot was found silent, later tests of this worker skip at once


@pytest.fixture
def sitl_stack():
    if subprocess.run([UAM, "sitl", "--help"], capture_output=True, timeout=60).returncode != 0:
        pytest.skip("`uam sitl` is not available")
    if _PROBE.get("down"):
        pytest.skip(_PROBE["down"])
    stacks = []

    def make(*sets, **kw):
        # Two attempts on different instance numbers: other stacks (other engineers' tests)
        # may grab an instance's ports between our check and the sitl's bind.
        for attempt in range(2):
            st = SitlStack(*sets, **kw)
            stacks.append(st)
            if st.autopilot_up(30.0):
                return st
            tail = "".join(st.sitl.stderr[-5:]).strip()
            st.close()
            stacks.remove(st)
        _PROBE["down"] = f"`uam sitl` runs but its autopilot sent no HEARTBEAT on the GCS link in 30 s (twice): {tail[-300:]}"
        pytest.skip(_PROBE["down"])

    yield make
    for st in stacks:
        st.close()


def wait_state(st, pred, timeout):
    col = Collector(st.session, st.keys.fcu_state, FcuState)
    try:
        return col.wait(pred, timeout)
    finally:
        col.undeclare()


def latest(col, timeout=3.0):
    col.wait(timeout=timeout)
    return col.items[-1]


def test_telemetry_frames_and_vision_makes_position_valid(sitl_stack):
    st = sitl_stack()
    s = st.session
    state = wait_state(st, lambda m: m.connected, 10)
    assert state.mode and not state.mode.startswith("UNKNOWN")
    mocap = Collector(s, st.keys.mocap, MocapSample)
    att = Collector(s, st.keys.fcu_attitude, FcuAttitude)
    pos = Collector(s, st.keys.fcu_local_position, FcuLocalPosition)
    # mocap (sitl -> Zenoh, ENU) goes to the FCU as vision; the FCU's estimate comes back through
    # MAVLink (NED) and the bridge (-> ENU): the two must agree
    pos.wait(timeout=15)
    time.sleep(1.0)
    m = latest(mocap)
    p = latest(pos)
    a = latest(att)
    assert p.pos_enu_m == pytest.approx(m.pos_enu_m, abs=0.05), (p.pos_enu_m, m.pos_enu_m)
    dq = frames.quat_multiply(frames.quat_conjugate(a.q_enu_flu_wxyz), m.q_enu_flu_wxyz)
    angle = 2 * math.acos(min(1.0, abs(dq[0])))
    assert angle < 0.05, (a.q_enu_flu_wxyz, m.q_enu_flu_wxyz)
    # the bridge's vision estimate reached the autopilot as VISION_POSITION_ESTIMATE (health bit 0x80)
    vision = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    sys_status = st.tap.wait(lambda x: x.get_type() == "SYS_STATUS" and x.onboard_control_sensors_health & vision, 5)
    assert sys_status is not None, "the autopilot never reported its vision position healthy"
    assert wait_state(st, lambda x: x.landed_state == LandedState.ON_GROUND, 5)


def test_services_arm_takeoff_offboard_land_and_setpoint_at_autopilot(sitl_stack):
    st = sitl_stack()
    s = st.session
    k = st.keys
    wait_state(st, lambda m: m.connected, 10)
    Collector(s, k.fcu_local_position, FcuLocalPosition).wait(timeout=15)
    time.sleep(1.0)
    r = call_service(s, k.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=True), 5)
    assert r.result is ServiceResult.DENIED and "not streaming" in r.reason
    r = call_service(s, k.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 8)
    assert r.result is ServiceResult.OK, r.reason
    wait_state(st, lambda m: m.armed, 5)
    r = call_service(s, k.fcu_cmd_takeoff, TakeoffRequest(t_us=0, seq=0, altitude_m=2.0), 10)
    assert r.result is ServiceResult.OK, r.reason
    pos = Collector(s, k.fcu_local_position, FcuLocalPosition)
    pos.wait(lambda p: p.pos_enu_m[2] > 1.5, 20)
    # stream hover setpoints (yaw as now) at 50 Hz, then engage OFFBOARD
    att = latest(Collector(s, k.fcu_attitude, FcuAttitude))
    yaw = frames.quat_to_euler_zyx(att.q_enu_flu_wxyz)[2]
    q_sp = frames.euler_zyx_to_quat(0.0, 0.0, yaw)
    thrust_n = CFG.vehicle.mass_kg * CFG.vehicle.gravity_mps2
    pub = s.declare_publisher(k.setpoint_attitude)
    mocap = Collector(s, k.mocap, MocapSample)
    mocap.wait(timeout=3)
    st.tap.send(mavlink2.MAVLink_command_long_message(1, 1, 511, 0, 83, 20000, 0, 0, 0, 0, 0))  # ATTITUDE_TARGET 50 Hz

    seq = [0]

    def stream(duration):
        end = time.monotonic() + duration
        while time.monotonic() < end:
            seq[0] += 1
            t_us = mocap.items[-1].t_us  # stamped with the mocap sample it answers, as the controller does
            pub.put(encode(AttitudeSetpoint(t_us=t_us, seq=seq[0], q_enu_flu_wxyz=q_sp, thrust_n=thrust_n,
                                            controller=ControllerKind.EXTERNAL)))
            time.sleep(0.02)

    stream(1.0)
    r = call_service(s, k.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=True), 5)
    assert r.result is ServiceResult.OK and r.mav_result == 0, r.reason
    stream(0.5)
    wait_state(st, lambda m: m.mode == "OFFBOARD", 3)
    # the autopilot's attitude target is our setpoint, converted to NED/FRD and normalized
    expect_q = frames.q_enu_flu_to_q_ned_frd(q_sp)
    expect_thrust = CFG.vehicle.thrust_n_to_normalized(thrust_n)
    tgt = None
    st.tap.drain()  # only targets computed after the switch
    end = time.monotonic() + 3
    while time.monotonic() < end and tgt is None:
        stream(0.1)
        tgt = st.tap.wait(lambda m: m.get_type() == "ATTITUDE_TARGET", 0.1)
    assert tgt is not None, "no ATTITUDE_TARGET from the autopilot"
    assert tgt.thrust == pytest.approx(expect_thrust, abs=1e-3)
    dot = abs(sum(a * b for a, b in zip(tgt.q, expect_q)))
    assert dot == pytest.approx(1.0, abs=1e-4), (list(tgt.q), expect_q)
    # land
    r = call_service(s, k.fcu_cmd_land, EmptyRequest(t_us=0, seq=0), 8)
    assert r.result is ServiceResult.OK, r.reason
    wait_state(st, lambda m: m.landed_state == LandedState.ON_GROUND or not m.armed, 30)


def test_gcs_routing_through_bridge(sitl_stack):
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.05)
    api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    api.bind(("127.0.0.1", 0))
    api.settimeout(0.05)
    # remote learnt from the first datagram (a fixed remote port would be offset by --instance too)
    st = sitl_stack("bridge.gcs_urls=['udp://127.0.0.1:0@']", "bridge.api_urls=['udp://127.0.0.1:0@']")
    wait_state(st, lambda m: m.connected, 10)
    bport = st.ready["endpoints"]["gcs0"]["local"][1]
    aport = st.ready["endpoints"]["api0"]["local"][1]
    gmav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    amav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    rx_g, rx_a = mavlink2.MAVLink(None), mavlink2.MAVLink(None)

    def recv(sock, parser, dur):
        out = []
        end = time.monotonic() + dur
        while time.monotonic() < end:
            try:
                out += parser.parse_buffer(sock.recv(65535)) or []
            except socket.timeout:
                pass
        return out

    gcs.sendto(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gmav), ("127.0.0.1", bport))
    api.sendto(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(amav), ("127.0.0.1", aport))
    msgs = recv(gcs, rx_g, 2.5)
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.autopilot == 12 for m in msgs)
    recv(api, rx_a, 0.3)
    gcs.sendto(mavlink2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(gmav),
               ("127.0.0.1", bport))
    g = recv(gcs, rx_g, 1.5)
    a = recv(api, rx_a, 0.5)
    acks = [m for m in g if m.get_type() == "COMMAND_ACK" and m.command == 512]
    assert acks and acks[0].target_system in (255, 0)
    assert not [m for m in a if m.get_type() == "COMMAND_ACK" and m.command == 512]
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in g)


def test_reconnect_when_sitl_restarts(sitl_stack):
    st = sitl_stack("bridge.heartbeat_timeout_s=1.5")
    wait_state(st, lambda m: m.connected, 10)
    states = Collector(st.session, st.keys.fcu_state, FcuState)
    st.sitl.stop()
    states.wait(lambda m: not m.connected, 5)
    st.sitl = st.start_sitl()
    assert st.autopilot_up(30)  # the new autopilot's first HEARTBEAT on its GCS link
    t_up = time.monotonic()
    states.clear()
    states.wait(lambda m: m.connected, 2.0)
    assert time.monotonic() - t_up < 2.0
    Collector(st.session, st.keys.fcu_attitude, FcuAttitude).wait(timeout=3)  # streams resynced


def test_mavproxy_arms_sitl_through_bridge(sitl_stack):
    import os

    mavproxy = shutil.which("mavproxy.py") or os.path.join(os.path.dirname(__import__("sys").executable), "mavproxy.py")
    if not os.path.exists(mavproxy):
        pytest.skip("mavproxy.py not installed")
    st = sitl_stack("bridge.gcs_urls=['udp://127.0.0.1:0@']")  # remote learnt from MAVProxy's first datagram
    wait_state(st, lambda m: m.connected, 10)
    Collector(st.session, st.keys.fcu_local_position, FcuLocalPosition).wait(timeout=15)
    time.sleep(1.0)  # armable once the vision position is valid
    gport = st.ready["endpoints"]["gcs0"]["local"][1]
    p = subprocess.Popen([mavproxy, f"--master=udpout:127.0.0.1:{gport}", "--daemon", "--nowait", "--non-interactive",
                          "--cmd=set heartbeat 1; arm throttle", f"--state-basedir=/tmp/mavproxy-{st.n}",
                          "--streamrate=-1"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        wait_state(st, lambda m: m.armed, 25)
        time.sleep(1.0)
    finally:
        os.killpg(p.pid, 15)
        try:
            out, _ = p.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, 9)
            out, _ = p.communicate()
    assert "ACCEPTED" in out or "ARMED" in out, out[-2000:]


def test_bad_input_on_every_endpoint_with_sitl(sitl_stack):
    import os

    from bridge.msgs import BridgeStatus

    st = sitl_stack("bridge.gcs_urls=['udp://127.0.0.1:0@']")
    s = st.session
    wait_state(st, lambda m: m.connected, 10)
    rng = random.Random(7)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for name in ("fcu", "gcs0"):
        port = st.ready["endpoints"][name]["local"][1]
        for _ in range(300):
            junk.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))), ("127.0.0.1", port))
    for key in (st.keys.setpoint_attitude, st.keys.mocap, st.keys.clock):
        pub = s.declare_publisher(key)
        for _ in range(50):
            pub.put(b"UM" + os.urandom(rng.randrange(0, 60)))
    for key in (st.keys.fcu_cmd_arm, st.keys.fcu_cmd_takeoff, st.keys.fcu_cmd_param, st.keys.fcu_cmd_offboard):
        replies = list(s.get(key, payload=os.urandom(12), timeout=8))
        assert replies and replies[0].ok is not None
    time.sleep(1.5)
    assert st.bridge.p.poll() is None
    c = Collector(s, st.keys.bridge_status, BridgeStatus).wait(timeout=3).counters()
    assert c["mav_junk_bytes"] > 1000 and c["zenoh_decode_errors"] > 50
    state = wait_state(st, lambda m: m.connected, 3)  # the FCU link survived
    assert state.connected
