"""MAVLink 2 signing end to end at process level (issue 12 Build 2): `uam sitl` with a key, `uam bridge`
with the same key on the onboard link, keyed pymavlink clients (tests/support/mav.py) on the GCS and API
links. On each of the three links: unsigned, wrong-key, replayed and forged far-future frames are refused
and counted and the genuine sender keeps working; a new stream older than 60 s is refused; HEARTBEAT is
accepted unsigned but makes no peer.

Observed from outside only. Every check comes after a marker that took the same path as the attack:
frames to one autopilot link are read in arrival order from one socket, so a keyed client's request sent
after the attack is handled after it; what the autopilot sends back after that request's COMMAND_ACK
(the requested SYS_STATUS and HEARTBEAT) shows the counters and the state as of after the attack. On the
onboard link the bridge's own commands (a Zenoh parameter service) are such markers too.
"""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import common as M

from bridge.msgs import FcuState, Keys, ParamRequest, ServiceResult
from bridge.signing import now_signing_timestamp
from tests.autopilot.sitl_proc import SitlProcess
from tests.bridge.conftest import Collector, start_bridge, zenoh_session
from tests.support.mav import MavClient
from tests.support.ports import free_instance, free_port
from tests.support.wait import wait_until
from uam.transport import call_service

KEY = bytes.fromhex("c3" * 32)
WRONG_KEY = bytes([0x3C]) * 32
YEAR_10US = 100_000 * 3600 * 24 * 365
S_10US = 100_000  # one second in signing-timestamp units
LINKS = ("gcs", "api", "onboard")
PEER_SYSID = {"gcs": 201, "api": 202, "onboard": 203}  # the keyed client that is the genuine sender, per link
REMOTE_SYSID = {"gcs": 211, "api": 212}  # keyed clients listening on the links' remote ports (QGC, MAVSDK)
BRIDGE_IDS = (1, 191, 0)  # sysid, compid, signing link id: config defaults

pytestmark = pytest.mark.timeout(180)


class Keyed(MavClient):
    """A keyed client that picks out the answers meant for it: the autopilot sends every reply on a link
    to all of the link's destinations, so other clients' COMMAND_ACKs arrive here too."""

    def __init__(self, port: int, sysid: int, mode: str) -> None:
        super().__init__(port, sysid=sysid, compid=190, mode=mode, signing_key=KEY)
        self.sysid = sysid

    def sign(self, msg) -> bytes:
        """The frame as this client would send it (signed, its timestamp advanced), not sent."""
        with self._io:
            return msg.pack(self.mav)

    def acks(self, since: int, command: int, target_sysid: int | None = None) -> list:
        who = self.sysid if target_sysid is None else target_sysid
        return [m for m in self.messages_since(since, "COMMAND_ACK") if m.command == command and m.target_system == who]

    def command_mine(self, cmd: int, *params: float, timeout: float = 10.0):
        p = list(params) + [0.0] * (7 - len(params))
        since = self.mark()
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return wait_until(lambda: (self.acks(since, cmd) or [None])[0], timeout, f"COMMAND_ACK {cmd} for {self.sysid}")

    def fresh(self, msgid: int, mtype: str, timeout: float = 10.0):
        """``mtype`` as the autopilot builds it on handling our REQUEST_MESSAGE: the first one after its ACK."""
        since = self.mark()
        self.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msgid, 0, 0, 0, 0, 0, 0))

        def after_ack():
            msgs = self.messages_since(since)
            for k, m in enumerate(msgs):
                if (m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_REQUEST_MESSAGE
                        and m.target_system == self.sysid):
                    assert m.result == M.MAV_RESULT_ACCEPTED, m
                    return next((x for x in msgs[k + 1:] if x.get_type() == mtype), None)
            return None

        return wait_until(after_ack, timeout, f"{mtype} requested by {self.sysid}")

    def probe(self) -> tuple[object, bool]:
        """(SYS_STATUS, armed) as of now, after everything sent to this link before."""
        st = self.fresh(M.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS")
        hb = self.fresh(M.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT")
        return st, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


class Attacker:
    """Sends crafted frames to one autopilot port from its own socket; keeps what comes back."""

    def __init__(self, port: int, sysid: int = 66, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", free_port()))
        self.sock.setblocking(False)
        self.target = ("127.0.0.1", port)
        self.sysid, self.compid = sysid, compid
        self.received: list[bytes] = []

    def mav(self, key: bytes | None = None, timestamp: int = 0, link_id: int = 0, ids: tuple[int, int] | None = None):
        sysid, compid = ids or (self.sysid, self.compid)
        m = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            m.signing.secret_key = key
            m.signing.sign_outgoing = True
            m.signing.link_id = link_id
            m.signing.timestamp = timestamp
        return m

    def send(self, msg, mav=None) -> None:
        self.raw(msg.pack(mav or self.mav()))

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)

    def drain(self) -> int:
        while True:
            try:
                self.received.append(self.sock.recv(65535))
            except BlockingIOError:
                return len(self.received)

    def close(self) -> None:
        self.sock.close()


def arm_cmd(arm: int = 1):
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, 0, 0, 0, 0, 0, 0)


def request_cmd(msgid: int = M.MAVLINK_MSG_ID_HEARTBEAT):
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msgid, 0, 0, 0, 0, 0, 0)


class Stack:
    def __init__(self) -> None:
        self.n = free_instance()
        self.sp = SitlProcess(self.n, ["sitl.position_source=gps", f"sitl.signing_key_hex={KEY.hex()}"], zenoh=False)
        self.clients: list[Keyed] = []
        self.bridge = None
        self._cm = None
        try:
            zport = free_port()
            self.bridge, ready = start_bridge("udp://:14030@127.0.0.1:14280", zport, f"bridge.signing_key_hex={KEY.hex()}",
                                              "bridge.status_rate_hz=20", extra=("--instance", str(self.n)))
            self.keys = Keys(ready["vehicle"])
            self.bridge_port = ready["endpoints"]["fcu"]["local"][1]
            self._cm = zenoh_session(zport)
            self.session = self._cm.__enter__()
            self.remote = {link: self._client(self.sp.port(link), sysid, "udpin") for link, sysid in REMOTE_SYSID.items()}
            self.peer = {link: self._client(self.sp.local_port(link), sysid, "udpout") for link, sysid in PEER_SYSID.items()}
            states = Collector(self.session, self.keys.fcu_state, FcuState)
            states.wait(lambda m: m.connected, 30)  # the bridge and the autopilot verify each other
            states.undeclare()
            self.remote["gcs"].wait(lambda cl: (st := cl.recv("SYS_STATUS", 1.0)) is not None
                                    and st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 30,
                                    "pre-arm checks pass (an ARM would be executed)")
            for link in LINKS:
                self.peer[link].probe()  # a verified frame: each keyed client is a learned peer from now on
        except BaseException:
            self.close()
            raise

    def _client(self, port: int, sysid: int, mode: str) -> Keyed:
        c = Keyed(port, sysid, mode)
        self.clients.append(c)
        return c

    def bridge_param(self) -> float:
        """The bridge's own command over the onboard link (signed by the bridge): it still works."""
        r = call_service(self.session, self.keys.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="COM_OF_LOSS_T"), 10)
        assert r.result is ServiceResult.OK, f"the bridge's commands no longer get through: {r.reason}"
        return r.value

    def close(self) -> str:
        for c in self.clients:
            c.close()
        if self._cm is not None:
            self._cm.__exit__(None, None, None)
        if self.bridge is not None:
            self.bridge.stop()
        return self.sp.stop()


@pytest.fixture(scope="module")
def stack():
    st = Stack()
    yield st
    err = st.close()
    assert "Traceback" not in err, err[-3000:]


@pytest.fixture
def attack(stack):
    """Attackers made by the test; after it, the vehicle must be disarmed (else the next test starts armed)."""
    made: list[Attacker] = []

    def make(link: str, sysid: int = 66) -> Attacker:
        a = Attacker(stack.sp.local_port(link), sysid)
        made.append(a)
        return a

    yield make
    for a in made:
        a.close()
    _, armed = stack.peer["gcs"].probe()
    if armed:
        stack.peer["gcs"].command_mine(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert not armed, "the test left the vehicle armed"


def counts(st) -> tuple[int, int]:
    """SYS_STATUS errors_count2 (frames dropped by signing, all links) and errors_count3 (of which replays)."""
    return st.errors_count2, st.errors_count3


def refused(stack, link: str, attacker: Attacker, before_since: int, command: int = M.MAV_CMD_COMPONENT_ARM_DISARM):
    """After the marker: the attack was not executed (still disarmed, no COMMAND_ACK for the attacker on
    the link, nothing sent to the attacker). Returns the SYS_STATUS as of after the attack."""
    peer = stack.peer[link]
    st, armed = peer.probe()
    assert not armed, "the refused ARM was executed"
    assert peer.acks(before_since, command, attacker.sysid) == [], "the refused command was answered"
    assert attacker.drain() == 0, f"the attacker received {len(attacker.received)} datagrams"
    return st


# ------------------------------------------------------------------ frames without the key
@pytest.mark.parametrize("link", LINKS)
def test_unsigned_command_refused_and_counted(stack, attack, link):
    a = attack(link)
    peer = stack.peer[link]
    st0, _ = peer.probe()
    since = peer.mark()
    a.send(arm_cmd())
    st1 = refused(stack, link, a, since)
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3)
    if link == "onboard":
        stack.bridge_param()


@pytest.mark.parametrize("link", LINKS)
def test_wrong_key_command_refused_and_counted(stack, attack, link):
    a = attack(link)
    peer = stack.peer[link]
    st0, _ = peer.probe()
    since = peer.mark()
    a.send(arm_cmd(), a.mav(WRONG_KEY, now_signing_timestamp()))
    st1 = refused(stack, link, a, since)
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3)


@pytest.mark.parametrize("link", LINKS)
def test_replayed_frame_refused_and_counted(stack, attack, link):
    """The genuine sender's own ARM frame, captured and sent again (from elsewhere): a replay."""
    peer = stack.peer[link]
    frame = peer.sign(arm_cmd())
    since = peer.mark()
    peer.raw(frame)
    ack = wait_until(lambda: (peer.acks(since, M.MAV_CMD_COMPONENT_ARM_DISARM) or [None])[0], 10, "the genuine ARM's ACK")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert peer.probe()[1], "the genuine ARM was executed"
    ack = peer.command_mine(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    st0, armed = peer.probe()
    assert not armed
    a = attack(link)
    since = peer.mark()
    a.raw(frame)
    st1 = refused(stack, link, a, since)
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3 + 1)
    assert peer.acks(since, M.MAV_CMD_COMPONENT_ARM_DISARM) == [], "the replayed ARM was answered"


@pytest.mark.parametrize("link", LINKS)
def test_forged_far_future_frames_do_not_lock_out_the_genuine_sender(stack, attack, link):
    """Wrong key, the genuine sender's ids and link id, a timestamp a year ahead. If such a frame moved the
    stream's timestamp (pymavlink 2.4.50's order), every later genuine frame would be a "replay". The
    genuine sender of the onboard link is the bridge."""
    peer = stack.peer[link]
    st0, _ = peer.probe()
    a = attack(link)
    if link == "onboard":
        sysid, compid, link_id = BRIDGE_IDS
        ts = now_signing_timestamp() + YEAR_10US
    else:
        sysid, compid, link_id = peer.sysid, 190, peer.mav.signing.link_id
        ts = peer.mav.signing.timestamp + YEAR_10US
    forger = a.mav(WRONG_KEY, ts, link_id, ids=(sysid, compid))
    since = peer.mark()
    for _ in range(3):
        a.send(arm_cmd(), forger)
    if link == "onboard":
        assert stack.bridge_param() == pytest.approx(1.0)  # the genuine sender's next frames get through
    st1 = refused(stack, link, a, since)  # the keyed client's own requests get through too
    assert counts(st1) == (st0.errors_count2 + 3, st0.errors_count3)
    ack = peer.command_mine(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT)
    assert ack.result == M.MAV_RESULT_ACCEPTED


# ------------------------------------------------------------------ frames with the key
@pytest.mark.parametrize("link", LINKS)
def test_new_stream_older_than_60_s_refused(stack, attack, link):
    """Correctly signed, on a stream the autopilot has not seen: refused 90 s old, accepted 30 s old."""
    peer = stack.peer[link]
    st0, _ = peer.probe()
    old = attack(link, sysid=70)
    since = peer.mark()
    old.send(request_cmd(), old.mav(KEY, now_signing_timestamp() - 90 * S_10US, link_id=5))
    st1 = refused(stack, link, old, since, command=M.MAV_CMD_REQUEST_MESSAGE)
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3 + 1)
    recent = attack(link, sysid=71)
    since = peer.mark()
    recent.send(request_cmd(), recent.mav(KEY, now_signing_timestamp() - 30 * S_10US, link_id=5))
    ack = wait_until(lambda: (peer.acks(since, M.MAV_CMD_REQUEST_MESSAGE, recent.sysid) or [None])[0], 10,
                     "the ACK for the 30 s old new stream")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    st2, _ = peer.probe()
    assert counts(st2) == counts(st1)
    assert recent.drain() > 0, "a verified sender is answered (a learned peer)"


# ------------------------------------------------------------------ the unsigned allowlist
@pytest.mark.parametrize("link", LINKS)
def test_unsigned_heartbeat_is_accepted_from_a_peer_but_makes_no_peer(stack, attack, link):
    peer = stack.peer[link]
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    # from a stranger: neither acted on nor answered, no telemetry for it from now on
    st0, _ = peer.probe()
    a = attack(link)
    since = peer.mark()
    a.send(hb)
    st1 = refused(stack, link, a, since)  # the probe's replies went to every destination before its last ACK
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3)
    # from a peer (learned, and on the GCS/API links the remote): accepted unsigned, not counted...
    senders = [peer] + ([stack.remote[link]] if link in stack.remote else [])
    for s in senders:
        s.raw(hb.pack(M.MAVLink(None, srcSystem=s.sysid, srcComponent=190)))
    st2, _ = peer.probe()
    assert counts(st2) == counts(st1), "an unsigned HEARTBEAT from a peer was dropped"
    # ...while any other unsigned frame from the same peer is refused
    peer.raw(request_cmd().pack(M.MAVLink(None, srcSystem=peer.sysid, srcComponent=190)))
    st3, _ = peer.probe()
    assert counts(st3) == (st2.errors_count2 + 1, st2.errors_count3)


@pytest.mark.parametrize("link", LINKS)
def test_the_autopilots_own_signed_frames_sent_back_make_no_peer(stack, attack, link):
    """A stranger replays a signed frame the autopilot itself sent (picked up off the link). Its own
    streams are not in its table of others' streams, so the frame would verify: refused because nobody
    else has the autopilot's ids, counted as a replay; the stranger gets no telemetry. Found in review:
    eight such replays from eight ports filled the link's peer table."""
    peer = stack.peer[link]
    since = peer.mark()
    own = wait_until(lambda: next((m for m in peer.messages_since(since, "HEARTBEAT")
                                   if m.get_srcSystem() == 1 and m.get_srcComponent() == 1), None),
                     10, "a signed HEARTBEAT of the autopilot")
    frame = bytes(own.get_msgbuf())
    assert frame[2] & 0x01, "the autopilot signs its frames"
    st0, _ = peer.probe()
    a = attack(link)
    a.raw(frame)
    st1 = refused(stack, link, a, peer.mark())
    assert counts(st1) == (st0.errors_count2 + 1, st0.errors_count3 + 1)


# ------------------------------------------------------------------ the bridge's end of the onboard link
def test_bridge_end_of_the_onboard_link_refuses_strangers(stack):
    """Unsigned, wrong-key and forged far-future frames with the autopilot's ids, sent to the bridge's FCU
    port: the fcu_url names the autopilot, so they are dropped and counted before anything looks at them;
    the bridge stays connected and its commands get through."""
    from bridge.msgs import BridgeStatus

    a = Attacker(stack.bridge_port, sysid=1, compid=1)
    status = Collector(stack.session, stack.keys.bridge_status, BridgeStatus)
    try:
        status.wait(timeout=10)
        c0 = status.items[-1].counters()
        hb = M.MAVLink_heartbeat_message(2, 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4, 3)
        a.send(hb)
        a.send(M.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))
        a.send(hb, a.mav(WRONG_KEY, now_signing_timestamp()))
        a.send(hb, a.mav(WRONG_KEY, now_signing_timestamp() + YEAR_10US, ids=(1, 1)))
        wait_until(lambda: status.items[-1].counters()["fcu_rx_not_peer"] - c0["fcu_rx_not_peer"] >= 4, 10,
                   "the frames counted", detail=lambda: status.items[-1].counters()["fcu_rx_not_peer"])
        c1 = status.items[-1].counters()
        assert c1["fcu_rx_not_peer"] - c0["fcu_rx_not_peer"] == 4
        assert c1["signing_accepted"] > c0["signing_accepted"], "the autopilot's frames still verified"
        assert stack.bridge_param() == pytest.approx(1.0)
        assert a.drain() == 0
    finally:
        status.undeclare()
        a.close()
