"""Routing between the bridge's MAVLink endpoints (FCU, GCS, API) as mavlink-router does:
by target, broadcasts everywhere else, over UDP (named and learnt remotes, broadcast until a
peer spoke) and TCP; MAVProxy as a real ground station. Clients: tests/support/mav.py."""

from __future__ import annotations

import os
import shutil
import socket
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from tests.bridge.conftest import PY, Proc, free_port, rx, start_bridge, start_fake_fcu, wait_connected
from tests.support.mav import MavClient
from tests.support.wait import wait_until

ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def _from_autopilot(m) -> bool:
    return m.get_srcComponent() == 1


def _command(target: tuple[int, int], command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(*target, command, 0, *p)


def test_routing_gcs_and_api(stack):
    gport, aport = free_port(), free_port()
    with MavClient(gport, 255, 190) as gcs, MavClient(aport, 245, 190) as api:  # udpin: answer the bridge
        s = stack(f"bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:{gport}']",
                  f"bridge.api_urls=['udp://127.0.0.1:0@127.0.0.1:{aport}']")
        fcu = s["fcu"]
        wait_connected(s["session"])
        hb = gcs.expect("HEARTBEAT", cond=_from_autopilot, since=0, what="the FCU's HEARTBEAT on the GCS link")
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        api.expect("HEARTBEAT", cond=_from_autopilot, since=0, what="the FCU's HEARTBEAT on the API link")
        gcs.heartbeat()
        api.heartbeat()
        # both heartbeats forwarded to the FCU: the bridge has learnt where 255 and 245 live
        wait_until(lambda: fcu.seen(rx("HEARTBEAT", src=[255, 190])) and fcu.seen(rx("HEARTBEAT", src=[245, 190])),
                   10, "the GCS and API heartbeats at the FCU")
        g0, a0 = gcs.mark(), api.mark()
        gcs.send(_command((1, 1), 400, 1))
        got = fcu.wait_for(rx("COMMAND_LONG", command=400), 10, "the GCS's arm command at the FCU")
        assert got["src"] == [255, 190]
        ack = gcs.expect("COMMAND_ACK", since=g0, what="the ACK at the GCS")
        assert ack.command == 400 and ack.target_system == 255
        # The FCU's first armed HEARTBEAT follows its ACK on the FCU -> bridge socket and is a
        # broadcast: once the API has it, the ACK would have reached the API before it.
        api.expect("HEARTBEAT", since=a0, cond=lambda m: _from_autopilot(m) and m.base_mode & ARMED,
                   what="the FCU's armed HEARTBEAT on the API link")
        assert not api.messages_since(a0, "COMMAND_ACK"), "the ACK to the GCS also went to the API"
        api.expect("ATTITUDE_QUATERNION", since=a0, what="a broadcast on the API link")
        # a GCS -> API addressed message goes to the API only; a GCS command to the FCU behind it is the marker
        a1 = api.mark()
        gcs.send(_command((245, 190), 31000))
        api.expect("COMMAND_LONG", since=a1, cond=lambda m: m.command == 31000, what="31000 at the API")
        gcs.send(_command((1, 1), 31001))
        fcu.wait_for(rx("COMMAND_LONG", command=31001), 10, "the marker command at the FCU")
        assert not fcu.seen(rx("COMMAND_LONG", command=31000)), "a message addressed to the API reached the FCU"


@pytest.mark.slow
def test_mavproxy_gcs_sees_heartbeat_and_arms(stack, tmp_path):
    mavproxy = shutil.which("mavproxy.py") or os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
    # MAVProxy is declared in the test extra (pyproject.toml): missing is a broken install, not a skip
    assert os.path.exists(mavproxy), f"mavproxy.py not found ({mavproxy}): run `pip install -e .[test]`"
    s = stack("bridge.gcs_urls=['udp://127.0.0.1:0@']")
    wait_connected(s["session"])
    gport = s["ready"]["endpoints"]["gcs0"]["local"][1]
    mp = Proc([PY, mavproxy, f"--master=udpout:127.0.0.1:{gport}", "--daemon", "--nowait", "--non-interactive",
               "--cmd=set heartbeat 1; arm throttle", f"--state-basedir={tmp_path}", "--streamrate=-1"], "mavproxy")
    try:
        got = s["fcu"].wait_for(rx("COMMAND_LONG", command=400), 60, "MAVProxy's arm command at the FCU")
        assert got["src"][0] == 255 and got["params"][0] == 1
        # MAVProxy prints the ACK and then the armed state from the next HEARTBEAT
        # (word boundaries: "DISARMED" must not pass as "ARMED")
        mp.wait_for_text(r"COMPONENT_ARM_DISARM: ACCEPTED", 30)
        mp.wait_for_text(r"(?<![A-Z])ARMED\b", 30)
    finally:
        mp.stop()


def test_tcp_server_gcs_endpoint(stack):
    s = stack("bridge.gcs_urls=['tcp-l://127.0.0.1:0']")
    wait_connected(s["session"])
    port = s["ready"]["endpoints"]["gcs0"]["local"][1]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as c:
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        parser = mavlink2.MAVLink(None)
        c.sendall(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
        c.settimeout(0.2)
        got: list = []

        def autopilot_heartbeat():
            try:
                got.extend(parser.parse_buffer(c.recv(4096)) or [])
            except TimeoutError:
                pass
            return any(m.get_type() == "HEARTBEAT" and _from_autopilot(m) for m in got)

        wait_until(autopilot_heartbeat, 10, "the FCU's HEARTBEAT over tcp-l")


def test_udp_broadcast_until_peer_seen():
    """udp-b:// on loopback only: broadcasts go to 127.255.255.255, then unicast to the peer."""
    gport = free_port()
    gsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    gsock.bind(("127.255.255.255", gport))
    gsock.settimeout(10)
    fcu, ready = start_fake_fcu()
    zport = free_port()
    bridge, _ = start_bridge(f"udp://127.0.0.1:0@127.0.0.1:{ready['port']}", zport,
                             f"bridge.gcs_urls=['udp-b://127.0.0.1:0@127.255.255.255:{gport}']")
    try:
        data, addr = gsock.recvfrom(65535)  # a broadcast from the bridge
        assert addr[0] == "127.0.0.1" and data[0] in (0xFD, 0xFE)
        with MavClient(addr[1], 255, 190, mode="udpout", local_port=free_port()) as gcs:
            gcs.heartbeat()
            gcs.expect("HEARTBEAT", what="a frame unicast to the peer that spoke")  # now unicast to us
    finally:
        gsock.close()
        bridge.stop()
        fcu.stop()
