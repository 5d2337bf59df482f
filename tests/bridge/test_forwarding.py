"""Zenoh -> FCU: setpoints as SET_ATTITUDE_TARGET and mocap as vision, converted to NED/FRD;
bad or stale samples never reach the fake FCU (checked behind a valid marker that follows
them on the same ordered path); the setpoint watchdog; age checks against the run clock."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import BridgeEvent, Clock, FcuState, MocapSample, Pacing, encode
from tests.bridge.conftest import (
    K,
    Q_ENU,
    Collector,
    bridge_status,
    free_port,
    mocap,
    rx,
    setpoint,
    start_bridge,
    wait_connected,
    zenoh_session,
)
from tests.support.wait import wait_matched, wait_until
from uam import frames
from uam.config import load_config

VCFG = load_config(None).vehicle


def _thrust(o: dict, newtons: float) -> bool:
    return o["thrust"] == pytest.approx(VCFG.thrust_n_to_normalized(newtons), abs=1e-6)


def test_setpoint_forwarding_and_bad_setpoints_never_sent(stack):
    s = stack()
    sess, fcu = s["session"], s["fcu"]
    wait_connected(sess)
    pub = sess.declare_publisher(K.setpoint_attitude)
    wait_matched(pub)
    pub.put(encode(setpoint(1, thrust=47.5)))
    got = fcu.wait_for(rx("SET_ATTITUDE_TARGET"), 10, "the first setpoint")
    assert got["q"] == pytest.approx(list(frames.q_enu_flu_to_q_ned_frd(Q_ENU)), abs=1e-6)
    assert _thrust(got, 47.5)
    assert got["type_mask"] == 7 and got["target"] == [1, 1] and got["src"] == [1, 191]
    pub.put(encode(setpoint(2, rates=(0.1, 0.2, 0.3))))
    got = fcu.wait_for(rx("SET_ATTITUDE_TARGET"), 10, "the setpoint with body rates")
    assert got["type_mask"] == 0 and got["rates"] == pytest.approx([0.1, -0.2, -0.3], abs=1e-6)
    # bad setpoints, then a valid marker behind them on the same publisher
    pub.put(encode(setpoint(3, thrust=math.nan)))
    pub.put(encode(setpoint(4, q=(0.0, 0.0, 0.0, 0.0))))
    pub.put(encode(setpoint(5, t_us=1)))  # older than the last one: stale
    pub.put(encode(setpoint(6, thrust=30.0)))  # the marker
    after = fcu.wait_for(rx("SET_ATTITUDE_TARGET"), 10, "the marker setpoint")
    assert _thrust(after, 30.0), "a bad setpoint reached the FCU before the marker"
    c = bridge_status(sess, lambda c: c["setpoint_forwarded"] >= 3)
    assert c["setpoint_nonfinite"] == 2 and c["setpoint_stale"] == 1 and c["setpoint_forwarded"] == 3
    assert not fcu.seen(lambda o: o.get("rx") == "SET_ATTITUDE_TARGET" and not math.isfinite(o["thrust"]))


def test_mocap_forwarded_as_vision_decimated_on_stamps(stack):
    s = stack()
    sess, fcu = s["session"], s["fcu"]
    wait_connected(sess)
    mpub = sess.declare_publisher(K.mocap)
    wait_matched(mpub)
    # 40 samples stamped 10 ms apart (100 Hz) -> vision at 50 Hz: decimation runs on the
    # samples' stamps, so no pacing is needed: the odd ones (t = 10, 30, ..., 390 ms) go out.
    for i in range(1, 41):
        mpub.put(encode(mocap(i)))
    mpub.put(encode(mocap(41, pos=(math.inf, 0, 0))))
    mpub.put(encode(mocap(42, valid=False)))
    mpub.put(encode(mocap(43, t_us=5)))  # older than the last one
    mpub.put(encode(mocap(44, pos=(7.0, 8.0, 9.0))))  # the marker (t = 440 ms, due)
    fcu.wait_for(lambda o: rx("VISION_POSITION_ESTIMATE")(o) and o["xyz"] == pytest.approx([8.0, 7.0, -9.0]),
                 10, "the marker mocap sample as vision")
    vis = fcu.seen(rx("VISION_POSITION_ESTIMATE"))
    assert [v["usec"] for v in vis] == [*range(10_000, 400_000, 20_000), 440_000]
    assert vis[0]["xyz"] == pytest.approx([2.0, 1.0, -3.0]) and vis[0]["rpy"][2] == pytest.approx(0.0, abs=1e-6)
    assert vis[0]["cov0"] == pytest.approx(0.005**2) and vis[0]["cov15"] == pytest.approx(0.01**2)
    assert all(math.isfinite(x) for v in vis for x in v["xyz"])
    c = bridge_status(sess, lambda c: c["mocap_forwarded"] >= len(vis))
    assert c["mocap_nonfinite"] == 1 and c["mocap_invalid"] == 1 and c["mocap_stale"] == 1
    assert c["mocap_forwarded"] == len(vis) == 21 and c["mocap_decimated"] == 20


def test_odometry_vision(stack):
    s = stack("bridge.vision_message=odometry")
    sess = s["session"]
    wait_connected(sess)
    mpub = sess.declare_publisher(K.mocap)
    wait_matched(mpub)
    m = MocapSample(t_us=1000, seq=1, pos_enu_m=(1.0, 2.0, 3.0), vel_enu_mps=(1.0, 0.0, 0.0),
                    q_enu_flu_wxyz=frames.euler_zyx_to_quat(0, 0, math.pi / 2), valid=True)
    mpub.put(encode(m))
    got = s["fcu"].wait_for(rx("ODOMETRY"), 10, "ODOMETRY")
    assert got["frame"] == [mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD]
    assert got["xyz"] == pytest.approx([2.0, 1.0, -3.0])
    assert got["q"] == pytest.approx(list(frames.q_enu_flu_to_q_ned_frd(m.q_enu_flu_wxyz)), abs=1e-6)
    assert got["vel"] == pytest.approx([0.0, 1.0, 0.0], abs=1e-6)  # east = right of a north-facing body (FRD)


def test_setpoint_watchdog_event_and_no_resend(stack):
    s = stack()
    sess, fcu = s["session"], s["fcu"]
    wait_connected(sess)
    ev = Collector(sess, K.bridge_event, BridgeEvent)
    pub = sess.declare_publisher(K.setpoint_attitude)
    wait_matched(pub)
    for i in range(1, 11):
        pub.put(encode(setpoint(i)))
        fcu.wait_for(rx("SET_ATTITUDE_TARGET"), 10, f"setpoint {i}")  # one at a time: none superseded
    e = ev.wait(lambda m: m.kind == "setpoint_timeout")
    assert "0.30 s" in e.detail
    # Never re-sent: two bridge heartbeats (1 Hz, the same bridge -> FCU socket) after the trip
    # are the marker; a re-send of the last setpoint would have come before them.
    n_hb = len(fcu.seen(rx("HEARTBEAT", src=[1, 191])))
    wait_until(lambda: len(fcu.seen(rx("HEARTBEAT", src=[1, 191]))) >= n_hb + 2, 10, "two more bridge heartbeats")
    assert len(fcu.seen(rx("SET_ATTITUDE_TARGET"))) == 10
    pub.put(encode(setpoint(11)))
    ev.wait(lambda m: m.kind == "setpoint_resumed")


def test_stale_against_run_clock_and_state_while_disconnected():
    """With a clock on Zenoh, setpoints/mocap older than their max age are dropped; without an
    FCU the bridge still publishes FcuState(connected=False)."""
    zport = free_port()
    dead = free_port()  # reserved, nobody listens: the FCU never answers
    bridge, _ = start_bridge(f"udp://127.0.0.1:0@127.0.0.1:{dead}", zport)
    try:
        with zenoh_session(zport) as sess:
            st = Collector(sess, K.fcu_state, FcuState).wait(lambda m: not m.connected)
            assert not st.connected
            clock = sess.declare_publisher(K.clock)
            sp = sess.declare_publisher(K.setpoint_attitude)
            mc = sess.declare_publisher(K.mocap)
            for p in (clock, sp, mc):
                wait_matched(p)
            # one session, in this order: the bridge reads the clock before the samples
            clock.put(encode(Clock(t_us=10_000_000, seq=0, pacing=Pacing.LOCKSTEP, speed_factor=0.0)))
            sp.put(encode(setpoint(1, t_us=9_000_000)))  # 1 s old > setpoint_timeout_s
            mc.put(encode(mocap(1, t_us=9_800_000)))  # 200 ms old > vision_max_age_s
            sp.put(encode(setpoint(2, t_us=9_990_000)))  # fresh
            mc.put(encode(mocap(2, t_us=9_995_000)))  # fresh: the last one, the marker
            c = bridge_status(sess, lambda c: c["mocap_forwarded"] >= 1, what="the fresh mocap sample counted")
            assert c["setpoint_stale"] == 1 and c["mocap_stale"] == 1
            assert c["setpoint_forwarded"] == 1 and c["mocap_forwarded"] == 1
    finally:
        bridge.stop()
