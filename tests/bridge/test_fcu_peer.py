"""Who the bridge's FCU peer is (docs/bridge.md "Who is the peer"), at process level: a real
`uam bridge`, the FCU side a real process (tests/bridge/fake_fcu.py, or `uam sitl`), a stranger
host sending MAVLink to the bridge's FCU port from its own UDP socket, setpoints over Zenoh.

"0 frames reached the stranger" is checked after a marker, never after a sleep: the bridge
sends from one loop to one remote, and a loopback `sendto` puts the datagram in the receiver's
buffer before it returns. So once the FCU has reported a setpoint that the bridge sent after it
had read (and counted, bridge/status) every stranger frame, anything the bridge had sent to
the stranger is already in the stranger's socket buffer.
"""

from __future__ import annotations

import signal
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.msgs import (
    AttitudeSetpoint,
    BridgeStatus,
    ControllerKind,
    FcuAttitude,
    FcuState,
    Keys,
    ParamRequest,
    ServiceResult,
)
from bridge.signing import now_signing_timestamp
from tests.bridge.conftest import Collector, start_bridge, start_fake_fcu, zenoh_session
from tests.support.ports import free_port
from tests.support.wait import wait_matched, wait_until
from uam import frames
from uam.config import load_config
from uam.transport import TypedPublisher, call_service

KEY_HEX = "5a" * 32
WRONG_KEY = bytes([0xA5]) * 32
ROUNDS = 20  # stranger bursts, each followed by one setpoint that must reach the FCU
CFG = load_config(None)
Q_LEVEL = frames.euler_zyx_to_quat(0.0, 0.0, 0.0)
BOGUS_RPY = (1.2, 0.0, 0.0)  # the stranger's "attitude": 69 deg of roll, never published by the bridge
ARMED_OFFBOARD = (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16)
YEAR_10US = 100_000 * 3600 * 24 * 365
STATUS_HZ = "bridge.status_rate_hz=20"  # counters come back within 50 ms (a status is a marker)


def thrust_n(i: int) -> float:
    """A distinct thrust per setpoint (5..25 N: below hover, so a real vehicle stays on its legs)."""
    return 5.0 + 0.5 * i


def normalized(i: int) -> float:
    return CFG.vehicle.thrust_n_to_normalized(thrust_n(i))


class Stranger:
    """A host with no business on the link: sends to the bridge's FCU port, keeps what it gets back."""

    def __init__(self, target_port: int, sysid: int = 1, compid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", free_port()))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.target = ("127.0.0.1", target_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)  # claims the FCU's ids
        self.received: list[bytes] = []

    def signer(self, key: bytes, timestamp: int, link_id: int = 0) -> mavlink2.MAVLink:
        m = mavlink2.MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=self.mav.srcComponent)
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = link_id
        m.signing.timestamp = timestamp
        return m

    def send(self, msg, mav: mavlink2.MAVLink | None = None) -> None:
        self.send_raw(msg.pack(mav or self.mav))

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    def burst(self) -> dict[str, int]:
        """One datagram each: an unsigned HEARTBEAT (armed, OFFBOARD), an unsigned attitude, an unsigned
        COMMAND_ACK for the bridge, a HEARTBEAT signed with a wrong key. Returns what was sent, by kind."""
        self.send(mavlink2.MAVLink_heartbeat_message(2, 12, *ARMED_OFFBOARD, 4, 3))
        q = frames.euler_zyx_to_quat(*BOGUS_RPY)
        self.send(mavlink2.MAVLink_attitude_quaternion_message(1, *q, 0.0, 0.0, 0.0, [0, 0, 0, 0]))
        self.send(mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))
        self.send(mavlink2.MAVLink_heartbeat_message(2, 12, *ARMED_OFFBOARD, 4, 3),
                  self.signer(WRONG_KEY, now_signing_timestamp()))
        return {"unsigned_allowlisted": 1, "unsigned_other": 2, "wrong_key": 1}

    def drain(self) -> int:
        """Read what is waiting (nothing blocks); how many datagrams the stranger has received in all."""
        while True:
            try:
                self.received.append(self.sock.recv(65535))
            except BlockingIOError:
                return len(self.received)

    def got(self, msgid: int) -> bool:
        """Has a MAVLink 2 frame with ``msgid`` (first in its datagram) arrived?"""
        self.drain()
        return any(d[0] == 0xFD and len(d) > 9 and d[7] | d[8] << 8 | d[9] << 16 == msgid for d in self.received)

    def close(self) -> None:
        self.sock.close()


class Bench:
    """A bridge, its Zenoh session, its status and FCU state, a setpoint publisher, and a stranger."""

    def __init__(self, bridge, bready, zport: int, procs: list) -> None:
        self.bridge = bridge
        self.ready = bready
        self.procs = procs
        self.keys = Keys(bready["vehicle"])
        self.fcu_port = bready["endpoints"]["fcu"]["local"][1]
        self._cm = zenoh_session(zport)
        self.session = self._cm.__enter__()
        self.status = Collector(self.session, self.keys.bridge_status, BridgeStatus)
        self.states = Collector(self.session, self.keys.fcu_state, FcuState)
        self.attitudes = Collector(self.session, self.keys.fcu_attitude, FcuAttitude)
        self.pub = TypedPublisher(self.session, self.keys.setpoint_attitude, AttitudeSetpoint)
        self.stranger = Stranger(self.fcu_port)
        self.seq = 0

    def counters(self) -> dict[str, int]:
        self.status.wait(timeout=10)
        return self.status.items[-1].counters()

    def wait_counters(self, pred, what: str) -> dict[str, int]:
        def met():
            c = self.counters()
            return c if pred(c) else None

        return wait_until(met, 10, what,
                          detail=lambda: {k: v for k, v in self.counters().items()
                                          if "not_peer" in k or k.startswith("signing") or "fcu_rx" in k})

    def peer_changes(self) -> int:
        """Peer changes so far (the learnt FCU's own first: a status may predate it, so wait for it)."""
        return self.wait_counters(lambda c: c.get("event_endpoint_peer", 0) >= 1,
                                  "the FCU learnt as the peer")["event_endpoint_peer"]

    def connected(self) -> None:
        self.states.wait(lambda m: m.connected, 15)
        wait_matched(self.pub, what="the bridge's setpoint subscriber")

    def publish(self, i: int) -> None:
        self.seq += 1
        self.pub.put(AttitudeSetpoint(t_us=self.seq, seq=self.seq, q_enu_flu_wxyz=Q_LEVEL, thrust_n=thrust_n(i),
                                      controller=ControllerKind.EXTERNAL))

    def close(self) -> None:
        self.stranger.close()
        for c in (self.status, self.states, self.attitudes):
            c.undeclare()
        self.pub.undeclare()
        self._cm.__exit__(None, None, None)
        for p in reversed(self.procs):
            p.stop()


def fake_fcu_bench(*, signing: bool, named: bool, extra_sets: tuple[str, ...] = ()) -> tuple[Bench, object]:
    """fake FCU + bridge. named: fcu_url names the fake FCU's address; else the remote is learnt."""
    key = ("--key", KEY_HEX) if signing else ()
    sets = (STATUS_HZ, *((f"bridge.signing_key_hex={KEY_HEX}",) if signing else ()), *extra_sets)
    zport = free_port()
    if named:
        fcu, fready = start_fake_fcu(*key)
        url = f"udp://127.0.0.1:0@127.0.0.1:{fready['port']}"
    else:
        bport = free_port()
        fcu, fready = start_fake_fcu("--remote-port", str(bport), *key)
        url = f"udp://127.0.0.1:{bport}@"
    try:
        bridge, bready = start_bridge(url, zport, *sets)
    except BaseException:
        fcu.stop()
        raise
    return Bench(bridge, bready, zport, [fcu, bridge]), fcu


def fcu_setpoints(fcu) -> list[dict]:
    return fcu.seen(lambda o: o.get("rx") == "SET_ATTITUDE_TARGET")


def assert_not_acted_on(b: Bench) -> None:
    """Nothing the stranger said reached Zenoh: FCU state never armed (the FCU is disarmed), the
    bogus attitude never published. Checked after one more of each was published: one publisher
    each, delivered in order, so an earlier one would have come first."""
    n_states, n_att = len(b.states.items), len(b.attitudes.items)
    wait_until(lambda: len(b.states.items) > n_states, 10, "one more FCU state")
    wait_until(lambda: len(b.attitudes.items) > n_att, 10, "one more FCU attitude")
    assert not [m for m in b.states.items if m.armed], "the stranger's armed HEARTBEAT was acted on"
    bogus = frames.euler_zyx_to_quat(*BOGUS_RPY)
    assert not [m for m in b.attitudes.items if abs(sum(x * y for x, y in zip(m.q_enu_flu_wxyz, bogus))) > 0.99], \
        "the stranger's attitude was published"


def stranger_log_lines(b: Bench) -> list[str]:
    """The bridge's log lines about the stranger, once the first has come through the stderr reader."""
    def lines():
        return [ln for ln in b.bridge.stderr if f"frames from 127.0.0.1:{b.stranger.port} dropped" in ln]

    wait_until(lines, 10, "the bridge's log line about the stranger")
    return lines()


# ------------------------------------------------------------------ the acceptance test (fake FCU)
CASES = {  # id: (signing, named remote)
    "signing-named-remote": (True, True),
    "signing-learnt-remote": (True, False),
    "no-signing-named-remote": (False, True),
}


@pytest.mark.parametrize("case", list(CASES))
def test_stranger_never_receives_a_frame_nor_diverts_a_setpoint(case):
    signing, named = CASES[case]
    b, fcu = fake_fcu_bench(signing=signing, named=named)
    try:
        b.connected()
        s = b.stranger
        sent = {"unsigned_allowlisted": 0, "unsigned_other": 0, "wrong_key": 0}
        for i in range(ROUNDS):
            for k, n in s.burst().items():
                sent[k] += n
            b.publish(i)
            wait_until(lambda: len(fcu_setpoints(fcu)) > i, 10, f"setpoint {i} at the FCU",
                       detail=lambda: f"the FCU has {len(fcu_setpoints(fcu))} of {i + 1}; "
                                      f"the stranger received {s.drain()} datagrams")
            rx = fcu_setpoints(fcu)[-1]
            assert rx["thrust"] == pytest.approx(normalized(i), abs=1e-6), (i, rx)
            assert rx["signed"] is signing
        total = sum(sent.values())
        # every stranger frame read and accounted for (bridge/status), by the rule that refused it
        if named:
            c = b.wait_counters(lambda c: c["fcu_rx_not_peer"] >= total, "the stranger's frames counted")
            assert c["fcu_rx_not_peer"] == total
        else:  # learnt + signing: unsigned HEARTBEATs by the peer rule, the rest by the verifier
            c = b.wait_counters(lambda c: c["fcu_rx_not_peer"] + c["signing_rejected_unsigned"]
                                + c["signing_rejected_signature"] >= total, "the stranger's frames counted")
            assert c["fcu_rx_not_peer"] == sent["unsigned_allowlisted"]
            assert c["signing_rejected_unsigned"] == sent["unsigned_other"]
            assert c["signing_rejected_signature"] == sent["wrong_key"]
        # the marker: one more setpoint, sent after all of the above had been read
        b.publish(ROUNDS)
        wait_until(lambda: len(fcu_setpoints(fcu)) > ROUNDS, 10, "the marker setpoint at the FCU")
        assert len(fcu_setpoints(fcu)) == ROUNDS + 1, "the FCU got every setpoint, once"
        assert s.drain() == 0, f"the stranger received {len(s.received)} bridge frames"
        assert_not_acted_on(b)
        assert len(stranger_log_lines(b)) == 1, "logged once per sender: " + "".join(stranger_log_lines(b))
    finally:
        b.close()


# ------------------------------------------------------------------ learnt remote: who may take it
def test_learnt_remote_without_signing_follows_the_last_valid_sender():
    """mavconn: with `udp://:P@` and no signing the peer is the last sender of valid MAVLink."""
    b, fcu = fake_fcu_bench(signing=False, named=False)
    try:
        b.connected()
        s = b.stranger
        peers = b.peer_changes()
        fcu.p.send_signal(signal.SIGSTOP)  # the FCU silent: the stranger's frame is the last one read
        try:
            s.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            b.wait_counters(lambda c: c["event_endpoint_peer"] > peers, "the peer change read")
            b.publish(0)
            wait_until(lambda: s.got(mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET), 10,
                       "the setpoint at the stranger (the peer now)")
        finally:
            fcu.p.send_signal(signal.SIGCONT)
        # the FCU speaks again: it is the peer again
        n = len(fcu_setpoints(fcu))
        b.wait_counters(lambda c: c["event_endpoint_peer"] > peers + 1, "the peer back to the FCU")
        b.publish(1)
        wait_until(lambda: len(fcu_setpoints(fcu)) > n, 10, "the next setpoint at the FCU")
    finally:
        b.close()


def test_learnt_remote_with_signing_is_taken_only_by_a_correctly_signed_frame():
    """A stranger without the key (unsigned, wrong key, a replayed FCU frame, forged far-future, a
    correctly signed but 60 s old new stream) never becomes the peer and never locks the FCU out;
    one with the key does (it has the key: signing cannot tell it from the FCU)."""
    tap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a ground station: FCU frames forwarded raw
    tap.bind(("127.0.0.1", free_port()))
    tap.settimeout(0.5)
    key = bytes.fromhex(KEY_HEX)
    b, fcu = fake_fcu_bench(signing=True, named=False,
                            extra_sets=(f"bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:{tap.getsockname()[1]}']",))
    try:
        b.connected()
        s = b.stranger
        c0 = b.counters()
        # a signed FCU frame off the air (the bridge forwards FCU frames to the ground station as they came)
        parser = mavlink2.MAVLink(None)

        def signed_fcu_heartbeat() -> bytes | None:
            try:
                data = tap.recv(65535)
            except TimeoutError:
                return None
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.get_msgbuf()[2] & 0x01:
                    return bytes(m.get_msgbuf())  # as sent, signature included
            return None

        captured = wait_until(signed_fcu_heartbeat, 10, "a signed FCU HEARTBEAT forwarded to the ground station")
        old = Stranger(b.fcu_port, sysid=77, compid=1)  # has the key, but a new stream 90 s old
        forwarded = c0.get("setpoint_forwarded", 0)  # counted from the first one on
        fcu.p.send_signal(signal.SIGSTOP)  # the FCU silent: the strangers' frames are the last ones read
        try:
            s.send(mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))  # unsigned, not allowlisted
            s.send(mavlink2.MAVLink_heartbeat_message(2, 12, *ARMED_OFFBOARD, 4, 3),
                   s.signer(WRONG_KEY, now_signing_timestamp()))  # wrong key
            s.send_raw(captured)  # a replay of the FCU's own frame
            for _ in range(3):  # forged: the FCU's ids and link id, wrong key, a year ahead
                s.send(mavlink2.MAVLink_heartbeat_message(2, 12, *ARMED_OFFBOARD, 4, 3),
                       s.signer(WRONG_KEY, now_signing_timestamp() + YEAR_10US))
            old.send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3),
                     old.signer(key, now_signing_timestamp() - 9_000_000))
            want = {"signing_rejected_unsigned": 1, "signing_rejected_signature": 4, "signing_rejected_timestamp": 2}
            c = b.wait_counters(lambda c: all(c[k] - c0[k] >= n for k, n in want.items()), "the refused frames counted")
            assert {k: c[k] - c0[k] for k in want} == want
            b.publish(0)  # sent after all of them were read: to the peer, whoever that is now
            b.wait_counters(lambda c: c.get("setpoint_forwarded", 0) > forwarded, "the setpoint sent")
        finally:
            fcu.p.send_signal(signal.SIGCONT)
        wait_until(lambda: len(fcu_setpoints(fcu)) >= 1, 10, "the setpoint at the FCU",
                   detail=lambda: f"the strangers received {s.drain()} and {old.drain()} datagrams")
        assert s.drain() == 0 and old.drain() == 0, "a stranger without a valid signature became the peer"
        assert c["fcu_rx_not_peer"] == c0["fcu_rx_not_peer"]  # refused by signing, not by the peer rule
        # the genuine FCU was not locked out by the forged far-future frames: a command answered
        r = call_service(b.session, b.keys.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="COM_OF_LOSS_T"), 10)
        assert r.result is ServiceResult.OK and r.value == pytest.approx(1.0), r.reason
        old.close()
        # a correctly signed frame does make its sender the peer (the FCU silenced, so it is the last)
        keyed = Stranger(b.fcu_port, sysid=1, compid=1)
        peers = b.peer_changes()
        fcu.p.send_signal(signal.SIGSTOP)
        try:
            keyed.send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3), keyed.signer(key, now_signing_timestamp(), 7))
            b.wait_counters(lambda c: c["event_endpoint_peer"] > peers, "the peer change read")
            b.publish(1)
            wait_until(lambda: keyed.got(mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET), 10,
                       "the setpoint at the sender with the key (the peer now)")
        finally:
            fcu.p.send_signal(signal.SIGCONT)
            keyed.close()
    finally:
        tap.close()
        b.close()


# ------------------------------------------------------------------ GCS/API endpoints with signing on
def test_with_signing_forwarding_endpoints_never_sign_a_strangers_commands():
    """The bridge signs what it forwards to the FCU. A named-remote GCS endpoint forwards its remote's
    unsigned frames (signed on the FCU leg) and drops everyone else's; a learnt one takes only frames
    signed with the key, so a host without it cannot get a command signed (docs/bridge.md)."""
    named_gcs = Stranger(0, sysid=255, compid=190)  # the ground station the URL names (no key)
    b, fcu = fake_fcu_bench(signing=True, named=True, extra_sets=(
        "bridge.gcs_urls=['udp://127.0.0.1:0@127.0.0.1:%d','udp://127.0.0.1:0@']" % named_gcs.port,))
    key = bytes.fromhex(KEY_HEX)
    ports = {name: ep["local"][1] for name, ep in b.ready["endpoints"].items()}
    try:
        b.connected()

        def commands_from(sysid: int) -> list[dict]:
            return fcu.seen(lambda o: o.get("rx") == "COMMAND_LONG" and o["src"][0] == sysid)

        arm = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        request = mavlink2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        # the named endpoint: a stranger's ARM dropped, the named station's request forwarded and signed
        intruder = Stranger(ports["gcs0"], sysid=66, compid=190)
        named_gcs.target = ("127.0.0.1", ports["gcs0"])
        intruder.send(arm)
        named_gcs.send(request)  # read after the intruder's frame (one socket): the marker
        rx = wait_until(lambda: commands_from(255), 10, "the named station's command at the FCU")[0]
        assert rx["command"] == 512 and rx["signed"], rx
        assert commands_from(66) == [], "a stranger's command was signed and sent to the FCU"
        b.wait_counters(lambda c: c["gcs0_rx_not_peer"] >= 1, "the intruder's frame counted")
        # the learnt endpoint: no key, nothing forwarded and no peer; with the key, forwarded
        keyless = Stranger(ports["gcs1"], sysid=67, compid=190)
        keyless.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        keyless.send(arm)
        keyed = Stranger(ports["gcs1"], sysid=68, compid=190)
        keyed.send(request, keyed.signer(key, now_signing_timestamp(), 3))  # the marker (same socket)
        rx = wait_until(lambda: commands_from(68), 10, "the keyed station's command at the FCU")[0]
        assert rx["command"] == 512 and rx["signed"], rx
        c = b.wait_counters(lambda c: c["gcs1_rx_not_peer"] >= 1 and c["gcs1_signing_rejected_unsigned"] >= 1,
                            "the keyless frames counted")
        assert (c["gcs1_rx_not_peer"], c["gcs1_signing_rejected_unsigned"]) == (1, 1)
        assert commands_from(67) == [], "a command without the key was signed and sent to the FCU"
        wait_until(lambda: keyed.got(mavlink2.MAVLINK_MSG_ID_COMMAND_ACK), 10, "the FCU's ACK at the keyed station")
        assert keyless.drain() == 0, "the host without the key became the endpoint's peer"
        assert intruder.drain() == 0
    finally:
        for x in (named_gcs, locals().get("intruder"), locals().get("keyless"), locals().get("keyed")):
            if x is not None:
                x.close()
        b.close()


# ------------------------------------------------------------------ the same against `uam sitl`
@pytest.mark.timeout(120)
def test_stranger_never_takes_the_signed_link_to_uam_sitl():
    """The acceptance test against the real autopilot, both signing with one key: each setpoint is
    seen arriving as the autopilot's ATTITUDE_TARGET (armed on the ground in OFFBOARD, thrust
    below hover), on its API link through a keyed pymavlink client."""
    from bridge.msgs import ArmRequest, OffboardRequest
    from tests.autopilot.sitl_proc import SitlProcess
    from tests.support.mav import MavClient
    from tests.support.ports import free_instance

    key = bytes.fromhex(KEY_HEX)
    n = free_instance()
    sp = SitlProcess(n, ["sitl.position_source=gps", f"sitl.signing_key_hex={KEY_HEX}"], zenoh=False)
    api = None
    b = None
    try:
        api = MavClient(sp.port("api"), sysid=245, compid=190, signing_key=key)
        zport = free_port()
        bridge, bready = start_bridge("udp://:14030@127.0.0.1:14280", zport, STATUS_HZ,
                                      f"bridge.signing_key_hex={KEY_HEX}", extra=("--instance", str(n)))
        b = Bench(bridge, bready, zport, [bridge])
        b.connected()
        api.wait(lambda cl: (st := cl.recv("SYS_STATUS", 1.0)) is not None
                 and st.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK, 30, "pre-arm checks")
        # setpoints may pause while a round waits: no offboard-loss failsafe within the test
        assert api.set_param("COM_OF_LOSS_T", 30.0) is not None
        ack = api.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET, 10_000)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        # OFFBOARD (and arming in it) needs setpoints streaming, as a controller does, while the requests go
        stop = threading.Event()

        def stream() -> None:
            while not stop.is_set():
                b.publish(0)
                time.sleep(0.02)  # not a wait: pacing the setpoint stream at 50 Hz

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        try:
            wait_until(lambda: b.counters().get("setpoint_forwarded", 0) >= 5, 10, "setpoints streaming")
            r = call_service(b.session, b.keys.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=True), 10)
            assert r.result is ServiceResult.OK and r.mav_result == 0, r.reason
            r = call_service(b.session, b.keys.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
            assert r.result is ServiceResult.OK and r.mav_result == 0, r.reason
        finally:
            stop.set()
            streamer.join(5)
        s = b.stranger

        def target_is(i: int) -> bool:
            m = api.recv("ATTITUDE_TARGET", 0.5, cond=lambda m: m.thrust == pytest.approx(normalized(i), abs=1e-5))
            return m is not None

        sent = 0
        for i in range(1, ROUNDS + 1):
            sent += sum(s.burst().values())
            b.publish(i)
            wait_until(lambda: target_is(i), 10, f"setpoint {i} as the autopilot's attitude target",
                       detail=lambda: f"the stranger received {s.drain()} datagrams")
        b.wait_counters(lambda c: c["fcu_rx_not_peer"] >= sent, "the stranger's frames counted")
        assert b.counters()["fcu_rx_not_peer"] == sent
        b.publish(ROUNDS + 1)  # the marker
        wait_until(lambda: target_is(ROUNDS + 1), 10, "the marker setpoint as the attitude target")
        assert s.drain() == 0, f"the stranger received {len(s.received)} bridge frames"
        assert len(stranger_log_lines(b)) == 1
        r = call_service(b.session, b.keys.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=False), 10)
        assert r.result is ServiceResult.OK, r.reason
    finally:
        if b is not None:
            b.close()
        if api is not None:
            api.close()
        err = sp.stop()
    assert "Traceback" not in err, err[-3000:]
