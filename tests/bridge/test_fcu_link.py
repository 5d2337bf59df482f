"""The FCU link itself: the bridge finds a restarted or rebooted FCU again (and requests its
streams again), and talks to it over a serial port (a pty) and as a TCP client that keeps
retrying until the FCU is up."""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import BridgeEvent, FcuAttitude, FcuState
from tests.bridge.conftest import (
    K,
    Collector,
    bridge_status,
    free_port,
    rx,
    start_bridge,
    start_fake_fcu,
    wait_connected,
    zenoh_session,
)
from tests.bridge.fake_fcu import KNOWN_RPY, euler_to_quat
from tests.support.wait import wait_until
from uam import frames

SET_MESSAGE_INTERVAL = 511


def test_reconnect_after_fcu_restart(stack):
    s = stack("bridge.heartbeat_timeout_s=1.0")
    sess = s["session"]
    wait_connected(sess)
    states = Collector(sess, K.fcu_state, FcuState)
    port = s["fcu_port"]
    s["fcu"].kill()
    states.wait(lambda m: not m.connected, what="FcuState(connected=False) after the FCU died")
    bridge_port = s["ready"]["endpoints"]["fcu"]["local"][1]
    # The new FCU heartbeats once at start, then every 5 s: the bridge must connect (and
    # resync) on that first heartbeat, i.e. the new FCU receives the stream requests before
    # it sends its second one (both in its own output, in the order it did them). Its boot
    # time is ahead of the old one's, so that no reboot is detected (a reboot resyncs too).
    fcu2, _ = start_fake_fcu("--port", str(port), "--remote-port", str(bridge_port), "--boot-offset-ms", "100000000",
                             "--heartbeat-hz", "0.2")
    s["procs"].append(fcu2)
    states.clear()
    states.wait(lambda m: m.connected, 15, "FcuState(connected=True) from the new FCU")
    fcu2.wait_for(rx("COMMAND_LONG", command=SET_MESSAGE_INTERVAL), 15, "the stream requests at the new FCU")
    lines = fcu2.seen(lambda o: True)
    first_request = next(i for i, o in enumerate(lines) if rx("COMMAND_LONG", command=SET_MESSAGE_INTERVAL)(o))
    sent_before = [o["n"] for o in lines[:first_request] if o.get("tx") == "HEARTBEAT"]
    assert sent_before == [1], f"the bridge resynced after the new FCU's heartbeats {sent_before}, not after its first"


def test_fcu_reboot_detected_without_heartbeat_loss(stack):
    s = stack()
    sess = s["session"]
    wait_connected(sess)
    ev = Collector(sess, K.bridge_event, BridgeEvent)
    port = s["fcu_port"]
    bridge_port = s["ready"]["endpoints"]["fcu"]["local"][1]
    s["fcu"].kill()
    fcu2, _ = start_fake_fcu("--port", str(port), "--remote-port", str(bridge_port), "--boot-offset-ms", "0")
    s["procs"].append(fcu2)
    ev.wait(lambda m: m.kind == "fcu_reboot", 15)
    fcu2.wait_for(rx("COMMAND_LONG", command=SET_MESSAGE_INTERVAL), 15, "the stream requests after the reboot")


def test_serial_fcu_over_pty():
    fcu, ready = start_fake_fcu("--pty")
    zport = free_port()
    bridge, _ = start_bridge(f"serial://{ready['pty']}:921600", zport)
    try:
        with zenoh_session(zport) as sess:
            wait_connected(sess)
            att = Collector(sess, K.fcu_attitude, FcuAttitude).wait()
            assert att.q_enu_flu_wxyz == pytest.approx(frames.q_ned_frd_to_q_enu_flu(euler_to_quat(*KNOWN_RPY)), abs=1e-6)
    finally:
        bridge.stop()
        fcu.stop()


def test_tcp_client_fcu_reconnects():
    """tcp:// towards an FCU that is not up yet: the bridge keeps retrying and connects."""
    port = free_port()  # reserved for us; nothing listens on it yet
    zport = free_port()
    bridge, _ = start_bridge(f"tcp://127.0.0.1:{port}", zport)
    srv = socket.socket()
    try:
        with zenoh_session(zport) as sess:
            # Two heartbeats found no FCU: by the second the first connect attempt (made at
            # once) has been refused, so what follows is a retry.
            bridge_status(sess, lambda c: c.get("fcu_tx_no_peer", 0) >= 2, what="two heartbeats with no FCU")
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        srv.settimeout(10)
        try:
            conn, _ = srv.accept()
        except TimeoutError:
            raise AssertionError("the bridge did not connect within 10 s of the FCU coming up (no retry?)") from None
        conn.settimeout(0.2)
        parser = mavlink2.MAVLink(None)
        msgs: list = []

        def bridge_heartbeat():
            try:
                msgs.extend(m for m in parser.parse_buffer(conn.recv(4096)) or [] if m.get_type() == "HEARTBEAT")
            except TimeoutError:
                pass
            return msgs

        wait_until(bridge_heartbeat, 10, "the bridge's HEARTBEAT over TCP")
        assert msgs[0].get_srcComponent() == 191
        conn.close()
    finally:
        srv.close()
        bridge.stop()
