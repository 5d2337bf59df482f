"""Junk on every input of a running `uam bridge`: random bytes on its MAVLink endpoints,
random payloads on every Zenoh key it subscribes and every service it serves. Nothing
crashes, every request gets a reply, everything is counted, the FCU link still works."""

from __future__ import annotations

import os
import random
import socket

from bridge.msgs import ArmRequest, ServiceResult, encode
from tests.bridge.conftest import K, bridge_status, free_port, rx, setpoint, wait_connected
from tests.support.wait import wait_matched
from uam.transport import call_service

JUNK_PUTS_PER_KEY = 100
BAD_REQUESTS_PER_SERVICE = 3


def test_bad_input_everywhere_no_crash(stack):
    s = stack(f"bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:{free_port()}']")
    sess = s["session"]
    wait_connected(sess)
    before = bridge_status(sess)
    rng = random.Random(6)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for name in ("fcu", "gcs0"):
        port = s["ready"]["endpoints"][name]["local"][1]
        for _ in range(300):
            n = rng.randrange(1, 300)
            data = bytes(rng.randrange(256) for _ in range(n))
            if rng.random() < 0.3:
                data = bytes([0xFD]) + data
            junk.sendto(data, ("127.0.0.1", port))
    junk.close()
    subscribed = [K.setpoint_attitude, K.mocap, K.clock]
    services = [K.fcu_cmd_arm, K.fcu_cmd_mode, K.fcu_cmd_takeoff, K.fcu_cmd_land, K.fcu_cmd_hold, K.fcu_cmd_param,
                K.fcu_cmd_offboard]
    pubs = [sess.declare_publisher(k) for k in subscribed]
    for p in pubs:
        wait_matched(p)
    for _ in range(JUNK_PUTS_PER_KEY):
        for p in pubs:
            n = rng.randrange(0, 80)
            payload = bytes(rng.randrange(256) for _ in range(n))
            if rng.random() < 0.5:
                payload = b"UM" + bytes([rng.choice([1, 5, 40]), 1]) + payload
            p.put(payload)
    for key in services:
        for _ in range(BAD_REQUESTS_PER_SERVICE):
            replies = list(sess.get(key, payload=os.urandom(rng.randrange(0, 40)), timeout=10))
            assert replies and replies[0].ok is not None, key  # every request gets a reply
    # a valid setpoint behind the junk on the setpoint key: once at the FCU, the junk before it was read
    pubs[0].put(encode(setpoint(1, thrust=30.0)))
    s["fcu"].wait_for(rx("SET_ATTITUDE_TARGET"), 10, "the setpoint behind the junk")
    assert s["bridge"].p.poll() is None
    after = bridge_status(sess, lambda c: c["zenoh_decode_errors"] + c["zenoh_overflow"] >= 280,
                          what="the junk payloads counted")
    assert after["mav_junk_bytes"] > before.get("mav_junk_bytes", 0)
    assert after["zenoh_decode_errors"] >= 100
    assert sum(after[f"service_bad_requests_{k}"] for k in ("fcu_cmd_arm", "fcu_cmd_param")) == 2 * BAD_REQUESTS_PER_SERVICE
    # the FCU link still works (junk did not hijack the FCU peer address)
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
    assert r.result is ServiceResult.OK
    assert s["bridge"].stop() == 0
