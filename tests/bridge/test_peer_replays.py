"""Replays and posers against the bridge's peer rule with signing on (docs/bridge.md "Who is the
peer"), at process level: a real `uam bridge`, the fake FCU process, strangers on their own sockets.

Found in review after the peer rule landed: each endpoint kept its own table of signing
timestamps, so a signed frame accepted on one endpoint was a new stream on another (a ground
station's signed frame replayed to a learnt FCU port made the replayer the FCU peer); a tcp-l
client was routed frames, and had its unsigned HEARTBEAT accepted, without ever proving the key;
and a host on a ground-station link could claim the FCU's ids to be routed the FCU's traffic.
"""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink2

from bridge.signing import now_signing_timestamp
from tests.bridge.conftest import start_bridge, start_fake_fcu
from tests.bridge.test_fcu_peer import KEY_HEX, STATUS_HZ, Bench, Stranger, fake_fcu_bench, fcu_setpoints
from tests.support.ports import free_port
from tests.support.wait import wait_until

KEY = bytes.fromhex(KEY_HEX)


def test_a_signed_frame_seen_on_one_endpoint_is_a_replay_on_every_other():
    """A keyed ground station on a named GCS endpoint; a stranger captures one of its signed frames and
    replays it to the bridge's learnt FCU port: refused as a replay (one stream table), no peer change,
    the stranger receives nothing, setpoints keep reaching the genuine FCU."""
    gcs = Stranger(0, sysid=255, compid=190)
    b, fcu = fake_fcu_bench(signing=True, named=False,
                            extra_sets=(f"bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:{gcs.port}']",))
    try:
        b.connected()
        gcs.target = ("127.0.0.1", b.ready["endpoints"]["gcs0"]["local"][1])
        peers0 = b.peer_changes()  # the learnt FCU's own first (a status may predate it)
        c0 = b.counters()
        frame = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs.signer(KEY, now_signing_timestamp(), 7))
        gcs.send_raw(frame)  # genuine, on the GCS endpoint: accepted there, its stream recorded
        b.wait_counters(lambda c: c["gcs0_signing_accepted"] > c0.get("gcs0_signing_accepted", 0),
                        "the station's signed frame accepted on gcs0")
        b.stranger.send_raw(frame)  # the same bytes to the FCU port
        c = b.wait_counters(lambda c: c["signing_rejected_timestamp"] > c0["signing_rejected_timestamp"],
                            "the replay refused on the FCU endpoint")
        assert c["event_endpoint_peer"] == peers0, "the replayer became a peer"
        n = len(fcu_setpoints(fcu))
        b.publish(1)  # sent after the replay was read: to the peer, whoever that is now
        wait_until(lambda: len(fcu_setpoints(fcu)) > n, 10, "the setpoint at the genuine FCU")
        assert b.stranger.drain() == 0, "the replayer received the bridge's frames"
    finally:
        gcs.close()
        b.close()


def test_on_a_forwarding_endpoint_nobody_may_claim_the_fcus_or_the_bridges_ids():
    """Even without signing: a ground station sending as (1, 1) (the FCU) or (1, 191) (the bridge)
    is dropped and counted; its command never reaches the FCU; a genuine station's does (marker)."""
    gcs = Stranger(0, sysid=1, compid=1)  # claims the FCU's ids
    b, fcu = fake_fcu_bench(signing=False, named=True,
                            extra_sets=("bridge.gcs_urls=['udp://127.0.0.1:0@']",))
    try:
        b.connected()
        gcs.target = ("127.0.0.1", b.ready["endpoints"]["gcs0"]["local"][1])
        arm = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        gcs.send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        gcs.send(arm)
        as_bridge = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        gcs.send(arm, as_bridge)
        honest = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs.send(mavlink2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0), honest)  # marker
        wait_until(lambda: fcu.seen(lambda o: o.get("rx") == "COMMAND_LONG" and o["src"] == [255, 190]), 10,
                   "the honest station's command at the FCU")
        assert not fcu.seen(lambda o: o.get("rx") == "COMMAND_LONG" and o["command"] == 400), \
            "a command from a host posing as the FCU or the bridge reached the FCU"
        c = b.wait_counters(lambda c: c.get("gcs0_rx_ids_refused", 0) >= 3, "the posers' frames counted")
        assert c["gcs0_rx_ids_refused"] == 3
    finally:
        gcs.close()
        b.close()


def _tcp_frames(sock: socket.socket, parser: mavlink2.MAVLink) -> list:
    """The frames of one read (at most 0.2 s of waiting: the socket's timeout)."""
    try:
        data = sock.recv(65535)
    except (BlockingIOError, TimeoutError):
        return []
    return parser.parse_buffer(data) or []


def test_with_signing_a_tcp_l_client_is_routed_nothing_until_it_signs_a_frame():
    fcu, fready = start_fake_fcu("--key", KEY_HEX)
    tport, zport = free_port(), free_port()
    bridge, bready = start_bridge(f"udp://127.0.0.1:0@127.0.0.1:{fready['port']}", zport, STATUS_HZ,
                                  f"bridge.signing_key_hex={KEY_HEX}", f"bridge.gcs_urls=['tcp-l://127.0.0.1:{tport}']")
    b = Bench(bridge, bready, zport, [fcu, bridge])
    keyless = socket.create_connection(("127.0.0.1", tport))
    keyed = socket.create_connection(("127.0.0.1", tport))
    try:
        b.connected()
        for s in (keyless, keyed):
            s.settimeout(0.2)
        c0 = b.counters()
        keyless.sendall(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(
            mavlink2.MAVLink(None, srcSystem=70, srcComponent=190)))  # unsigned, allowlisted: not admitted
        keyed_mav = mavlink2.MAVLink(None, srcSystem=71, srcComponent=190)
        keyed_mav.signing.secret_key, keyed_mav.signing.sign_outgoing = KEY, True
        keyed_mav.signing.link_id, keyed_mav.signing.timestamp = 9, now_signing_timestamp()
        keyed.sendall(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(keyed_mav))
        b.wait_counters(lambda c: c["gcs0_rx_not_peer"] > c0["gcs0_rx_not_peer"]
                        and c["gcs0_signing_accepted"] > c0.get("gcs0_signing_accepted", 0), "both clients read")
        keyed_parser = mavlink2.MAVLink(None)
        got: list = []
        wait_until(lambda: got.extend(_tcp_frames(keyed, keyed_parser)) or {1, 191} <= {
            m.get_srcComponent() for m in got if m.get_type() == "HEARTBEAT"}, 10,
            "the FCU's HEARTBEAT routed to the keyed client, and the bridge's own")
        # The markers: the keyless client connected first, so the bridge's loop serves its link first
        # (routing, and its own 1 Hz HEARTBEAT to every link); it received nothing
        assert _tcp_frames(keyless, mavlink2.MAVLink(None)) == [], "a keyless tcp-l client was routed frames"
    finally:
        keyless.close()
        keyed.close()
        b.close()
