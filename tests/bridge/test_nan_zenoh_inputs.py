"""NaN and inf in every float field of every Zenoh input `uam bridge` accepts, over real Zenoh to a real
bridge process, its FCU the fake FCU process (tests/bridge/fake_fcu.py) over real UDP.

- Streams (AttitudeSetpoint, MocapSample, Clock): each refused and counted (bridge/status), 0
  exceptions, and nothing non-finite reached the FCU: checked over everything the FCU received up to
  a valid marker sample published behind the bad ones on the same key (one publisher, one key:
  Zenoh keeps their order), which the FCU must receive. A finite double beyond float32 (1e39) is
  infinite once packed into MAVLink: refused the same way where it would be forwarded as is. Both
  of the bridge's paths: the Zenoh fast path (handled on Zenoh's thread) and the loop.
- Services (every request type): NaN/inf in each field gives an ERROR/DENIED reply with a reason
  (a float field: the bridge's own check; any other field: the decoder), 0 exceptions, and no
  command or parameter reached the FCU before a valid marker request that did.
- The documented claims "NaN in ParamRequest / TakeoffRequest refused" (docs/bridge.md) and
  "requests denied at once without an FCU heartbeat": with an FCU that never heartbeats, each
  service is DENIED with the reason and the FCU receives no command or parameter frame, checked up
  to a setpoint published after the replies (the bridge forwards it to the FCU link).
"""

from __future__ import annotations

import math
import socket
import typing

import msgspec
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import (
    ArmRequest,
    AttitudeSetpoint,
    BridgeStatus,
    Clock,
    ControllerKind,
    EmptyRequest,
    FcuState,
    Keys,
    MocapSample,
    OffboardRequest,
    Pacing,
    ParamRequest,
    ServiceResult,
    ServiceReply,
    SetModeRequest,
    TakeoffRequest,
    decode,
    encode,
)
from bridge.msgs.codec import MAGIC
from tests.bridge.conftest import Collector, start_bridge, zenoh_session
from tests.support.ports import free_port
from tests.support.wait import wait_matched, wait_until
from uam import frames
from uam.transport import call_service

K = Keys("uam1")
BAD = (math.nan, math.inf, -math.inf)
BEYOND_F32 = (1e39, -1e39)  # finite doubles, infinite as MAVLink's float32
Q_ENU = frames.euler_zyx_to_quat(0.05, -0.1, 0.7)
FAST = 10  # bridge.status_rate_hz: counters are read from bridge/status


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _counters(sess, pred, what: str) -> dict:
    """The counters of the first bridge/status that satisfies pred (counters only grow: a later one will)."""
    col = Collector(sess, K.bridge_status, BridgeStatus)
    try:
        return col.wait(lambda m: pred(m.counters()), 10.0).counters()
    except AssertionError:
        last = col.items[-1].counters() if col.items else {}
        raise AssertionError(f"{what}: the last bridge/status: {({k: v for k, v in last.items() if v})}") from None
    finally:
        col.undeclare()


def _no_exceptions(c: dict) -> None:
    bugs = {k: c.get(k, 0) for k in ("zenoh_input_exceptions", "zenoh_fast_path_errors", "service_exceptions",
                                     "frame_exceptions", "read_exceptions")}
    assert not any(bugs.values()), bugs


def _connected(sess) -> None:
    col = Collector(sess, K.fcu_state, FcuState)
    try:
        col.wait(lambda m: m.connected, 10.0)
    finally:
        col.undeclare()


def _raw(msg, index: int, value) -> bytes:
    """msg's wire payload with field ``index`` replaced by ``value`` (what a broken or hostile sender puts)."""
    fields = list(msgspec.structs.astuple(msg))
    fields[index] = value
    return MAGIC + bytes((msg.TYPE_ID, msg.VERSION)) + msgspec.msgpack.encode(fields)


def _stop_clean(proc) -> None:
    assert proc.p.poll() is None, "the bridge died:\n" + "".join(proc.stderr[-40:])
    assert proc.stop() == 0
    err = "".join(proc.stderr)
    assert "Traceback" not in err, err[-4000:]


# --------------------------------------------------------------------------- streams
def _setpoint(t_us: int, q=Q_ENU, thrust: float = 47.5, rates=(0.1, 0.2, 0.3)) -> AttitudeSetpoint:
    return AttitudeSetpoint(t_us=t_us, seq=t_us, q_enu_flu_wxyz=q, thrust_n=thrust, controller=ControllerKind.EXTERNAL,
                            body_rate_ff_flu_radps=rates)


def _bad_setpoints(t_us: int) -> list[AttitudeSetpoint]:
    """Each float field non-finite (and the rates, forwarded as they are, beyond float32); the thrust is
    clamped to the thrust model and the quaternion normalized, so beyond float32 is no refusal there."""
    out = []
    for bad in BAD:
        for i in range(4):
            q = list(Q_ENU)
            q[i] = bad
            out.append(_setpoint(t_us, q=tuple(q)))
        out.append(_setpoint(t_us, thrust=bad))
    for bad in BAD + BEYOND_F32:
        for i in range(3):
            r = [0.1, 0.2, 0.3]
            r[i] = bad
            out.append(_setpoint(t_us, rates=tuple(r)))
    return out


def _mocap(t_us: int, pos=(1.0, 2.0, 3.0), vel=(0.1, 0.2, 0.3), q=Q_ENU, residual: float = 0.001) -> MocapSample:
    return MocapSample(t_us=t_us, seq=t_us, pos_enu_m=pos, vel_enu_mps=vel, q_enu_flu_wxyz=q, valid=True,
                       residual_m=residual)


def _bad_mocap(t_us: int) -> list[MocapSample]:
    out = []
    for bad in BAD + BEYOND_F32:
        for i in range(3):
            p, v = [1.0, 2.0, 3.0], [0.1, 0.2, 0.3]
            p[i] = bad
            out.append(_mocap(t_us, pos=tuple(p)))
            v[i] = bad
            out.append(_mocap(t_us, vel=tuple(v)))
    for bad in BAD:
        for i in range(4):
            q = list(Q_ENU)
            q[i] = bad
            out.append(_mocap(t_us, q=tuple(q)))
    return out


@pytest.mark.parametrize("sets", [("bridge.zenoh_fast_path=true", "bridge.vision_message=vision_position_estimate"),
                                  ("bridge.zenoh_fast_path=false", "bridge.vision_message=odometry")],
                         ids=["fast_path-vision", "loop-odometry"])
def test_nan_inf_in_every_stream_refused_counted_and_never_sent(stack, sets) -> None:
    s = stack(*sets, f"bridge.status_rate_hz={FAST}")
    sess, fcu = s["session"], s["fcu"]
    _connected(sess)
    pubs = {k: sess.declare_publisher(k) for k in (K.setpoint_attitude, K.mocap, K.clock)}
    for p in pubs.values():
        wait_matched(p)
    n0 = len(fcu.all)
    # setpoints: one good one first (the bad ones must not be compared with nothing), the bad ones
    # with later stamps (so that none is refused as stale instead), then the marker
    pubs[K.setpoint_attitude].put(encode(_setpoint(1_000)))
    bad_sp = _bad_setpoints(2_000)
    for m in bad_sp:
        pubs[K.setpoint_attitude].put(encode(m))
    pubs[K.setpoint_attitude].put(encode(_setpoint(3_000, thrust=33.0)))
    marker = _thrust_norm(33.0)
    fcu.wait_for(lambda o: o.get("rx") == "SET_ATTITUDE_TARGET" and abs(o["thrust"] - marker) < 1e-6,
                 10, "the marker setpoint at the FCU")
    # mocap: samples 20 ms apart (the 50 Hz vision rate: none decimated), each bad one in its own slot
    t = 1_000_000
    bad_mc = _bad_mocap(0)
    good = [_mocap(t), _mocap(t + 20_000, residual=math.nan)]  # residual_m is not forwarded: no refusal
    for m in good:
        pubs[K.mocap].put(encode(m))
    for k, m in enumerate(bad_mc):
        pubs[K.mocap].put(encode(msgspec.structs.replace(m, t_us=t + 40_000 + 20_000 * k)))
    pubs[K.mocap].put(encode(_mocap(t + 40_000 + 20_000 * len(bad_mc), pos=(7.0, 8.0, 9.0))))
    vision = "ODOMETRY" if "odometry" in sets[1] else "VISION_POSITION_ESTIMATE"
    fcu.wait_for(lambda o: o.get("rx") == vision and o["xyz"] == pytest.approx([8.0, 7.0, -9.0]), 10,
                 "the marker mocap sample at the FCU")
    # clock: a bad speed factor would make every stamp and age check non-finite
    bad_clk = [Clock(t_us=5_000_000 + k, seq=k, pacing=Pacing.REALTIME, speed_factor=f)
               for k, f in enumerate((*BAD, -1.0))]
    for m in bad_clk:
        pubs[K.clock].put(encode(m))
    rx = fcu.all[n0:]
    sps = [o for o in rx if o.get("rx") == "SET_ATTITUDE_TARGET"]
    assert sps and all(_finite(*o["q"], o["thrust"], *o["rates"]) for o in sps), sps
    vis = [o for o in rx if o.get("rx") == vision]
    assert len(vis) == 3, vis  # the two good samples and the marker
    for o in vis:
        assert _finite(*o["xyz"], *(o["rpy"] if vision == "VISION_POSITION_ESTIMATE" else (*o["q"], *o["vel"]))), o
    c = _counters(sess, lambda c: c.get("clock_invalid", 0) >= len(bad_clk), "the bad clocks counted")
    assert c.get("setpoint_nonfinite") == len(bad_sp), c
    # the loop sends only the newest of several queued setpoints (the rest: superseded)
    assert c.get("setpoint_forwarded") == len(sps) and len(sps) + c.get("setpoint_superseded", 0) == 2, c
    assert c.get("mocap_nonfinite") == len(bad_mc) and c.get("mocap_forwarded") == 3, c
    assert c["clock_invalid"] == len(bad_clk), c
    _no_exceptions(c)
    # the bridge still stamps and serves (a NaN speed factor broke every stamp: t_us())
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=False), 5)
    assert r.result is ServiceResult.OK and r.t_us >= 0, r
    _stop_clean(s["bridge"])


def _thrust_norm(thrust_n: float) -> float:
    from uam.config import load_config

    return load_config(None).vehicle.thrust_n_to_normalized(thrust_n)


# --------------------------------------------------------------------------- services
REQUESTS = [  # (service key, a valid request)
    (K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True)),
    (K.fcu_cmd_mode, SetModeRequest(t_us=0, seq=0, mode="AUTO.LOITER")),
    (K.fcu_cmd_takeoff, TakeoffRequest(t_us=0, seq=0, altitude_m=2.0)),
    (K.fcu_cmd_land, EmptyRequest(t_us=0, seq=0)),
    (K.fcu_cmd_hold, EmptyRequest(t_us=0, seq=0)),
    (K.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="COM_OF_LOSS_T", value=1.5)),
    (K.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="SYS_AUTOSTART", value=4002, is_int=True)),
    (K.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=False)),
]


def test_nan_inf_in_every_service_request_refused_with_a_reason(stack) -> None:
    s = stack(f"bridge.status_rate_hz={FAST}")
    sess, fcu = s["session"], s["fcu"]
    _connected(sess)
    n0 = len(fcu.all)
    undecodable = 0
    for key, req in REQUESTS:
        for index, field in enumerate(msgspec.structs.fields(req)):
            for bad in BAD:
                replies = list(sess.get(key, payload=_raw(req, index, bad), timeout=10))
                assert replies and replies[0].ok is not None, (key, index, bad)
                r = decode(ServiceReply, replies[0].ok.payload.to_bytes())
                assert r.result in (ServiceResult.ERROR, ServiceResult.DENIED) and r.reason, \
                    (key, type(req).__name__, field.name, bad, r)
                # a float field decodes and the bridge refuses it; any other field is a decode error
                undecodable += float not in (field.type, *typing.get_args(field.type))
    # floats finite as doubles but not as MAVLink's float32 / int32, and a name MAVLink cannot carry
    for req in (TakeoffRequest(t_us=0, seq=0, altitude_m=1e39), ParamRequest(t_us=0, seq=0, name="X", value=1e39),
                ParamRequest(t_us=0, seq=0, name="X", value=2.0 ** 31, is_int=True),
                ParamRequest(t_us=0, seq=0, name="MPC_\u00c9", value=1.0)):
        key = K.fcu_cmd_takeoff if isinstance(req, TakeoffRequest) else K.fcu_cmd_param
        r = call_service(sess, key, req, 10)
        assert r.result is ServiceResult.ERROR and r.reason, (req, r)
    # the marker: a valid request that reaches the FCU; nothing from the bad ones before it
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=False), 10)
    assert r.result is ServiceResult.OK, r
    fcu.wait_for(lambda o: o.get("rx") == "COMMAND_LONG" and o["command"] == 400 and o["params"][0] == 0.0, 10,
                 "the marker disarm at the FCU")
    sent_to_fcu = [o for o in fcu.all[n0:] if o.get("rx") in ("COMMAND_LONG", "PARAM_SET")
                   and o.get("command") not in (511, 512)]  # the bridge's own stream requests
    assert len(sent_to_fcu) == 1, sent_to_fcu  # the marker only
    c = _counters(sess, lambda c: c.get("service_served_fcu_cmd_arm", 0) >= 1, "the services counted")
    _no_exceptions(c)
    assert sum(v for k, v in c.items() if k.startswith("service_bad_requests_")) == undecodable, c
    _stop_clean(s["bridge"])


def test_requests_denied_at_once_without_an_fcu_heartbeat() -> None:
    """A bridge that never heard the FCU denies every request with the reason, without starting the
    command (and so without waiting for its retries and timeout): the FCU receives no command."""
    fcu = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fcu.bind(("127.0.0.1", free_port()))
    fcu.settimeout(10.0)
    zport = free_port()
    bridge, _ = start_bridge(f"udp://127.0.0.1:0@127.0.0.1:{fcu.getsockname()[1]}", zport)
    try:
        with zenoh_session(zport) as sess:
            Collector(sess, K.fcu_state, FcuState).wait(lambda m: not m.connected, 10)
            for key, req in REQUESTS:
                r = call_service(sess, key, req, 10)
                assert r.result is ServiceResult.DENIED and "no HEARTBEAT" in r.reason, (key, req, r)
            r = call_service(sess, K.fcu_cmd_mode, SetModeRequest(t_us=0, seq=0, mode="OFFBOARD"), 10)
            assert r.result is ServiceResult.DENIED and r.reason, r  # not streaming: denied before the link check
            # marker: a setpoint after the replies, forwarded to the FCU link; every frame before it
            pub = sess.declare_publisher(K.setpoint_attitude)
            wait_matched(pub)
            pub.put(encode(_setpoint(1_000, thrust=33.0)))
            parser = mavlink2.MAVLink(None)
            before = []
            while True:
                data, _ = fcu.recvfrom(65536)
                msgs = parser.parse_buffer(data) or []
                if any(m.get_type() == "SET_ATTITUDE_TARGET" for m in msgs):
                    break
                before.extend(m.get_type() for m in msgs)
            assert not {"COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ"} & set(before), before
    finally:
        fcu.close()
        _stop_clean(bridge)
