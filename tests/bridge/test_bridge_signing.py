"""MAVLink 2 signing on the bridge's FCU link against the fake FCU with the same key: what the
bridge sends is signed (its own frames and those it forwards from an unsigned GCS), unsigned
frames claiming to be the FCU are refused and counted. (Who may become the FCU peer:
tests/bridge/test_fcu_peer.py.)"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import ArmRequest, ServiceResult, encode
from tests.bridge.conftest import K, bridge_status, free_port, rx, setpoint, wait_connected
from tests.support.mav import MavClient
from tests.support.wait import wait_matched
from uam.transport import call_service

KEY_HEX = "42" * 32


def test_signing(stack):
    gport = free_port()
    with MavClient(gport, 255, 190) as gcs:  # an unsigned ground station
        s = stack(f"bridge.signing_key_hex='{KEY_HEX}'", f"bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:{gport}']",
                  fake_args=("--key", KEY_HEX))
        sess, fcu = s["session"], s["fcu"]
        wait_connected(sess)
        r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
        assert r.result is ServiceResult.OK, r.reason  # signed command accepted, signed ACK verified
        pub = sess.declare_publisher(K.setpoint_attitude)
        wait_matched(pub)
        pub.put(encode(setpoint(1)))
        got = fcu.wait_for(rx("SET_ATTITUDE_TARGET"), 10, "the setpoint at the FCU")
        assert got["signed"]
        # an unsigned GCS command is signed on the FCU leg
        gcs.expect("HEARTBEAT", since=0, what="the bridge's frames at the GCS")  # the GCS has learnt the bridge's port
        g0 = gcs.mark()
        gcs.heartbeat()
        gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        got = fcu.wait_for(lambda o: rx("COMMAND_LONG")(o) and o["src"] == [255, 190], 10, "the GCS command at the FCU")
        assert got["signed"]
        gcs.expect("COMMAND_ACK", since=g0, cond=lambda m: m.command == 400, what="the FCU's ACK at the GCS")
        # unsigned frames claiming to be the FCU, from another address: dropped by the peer rule
        # (the URL names the FCU's address) before verification, and counted (tests/bridge/test_fcu_peer.py)
        port = s["ready"]["endpoints"]["fcu"]["local"][1]
        with MavClient(port, 1, 1, mode="udpout") as forger:
            for _ in range(5):
                forger.send(mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))
            c = bridge_status(sess, lambda c: c["fcu_rx_not_peer"] >= 5, what="5 frames from a stranger dropped")
        assert c["signing_accepted"] > 10
