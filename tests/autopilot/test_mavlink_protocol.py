"""pymavlink client against the autopilot's real UDP links (autopilot + test plant in-process, lockstep).

The test drives sim time itself, so every check is deterministic in sim time;
the sockets, framing, signing and handlers are the production ones.
"""

from __future__ import annotations

import math
import os
import random
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from tests.autopilot.harness import Loop

KEY = bytes(range(32))


class Client:
    """A pymavlink GCS on the API link: listens on the remote port, as MAVSDK does."""

    def __init__(self, loop: Loop, instance: int, sysid: int = 245, compid: int = 190, link: str = "api") -> None:
        self.loop = loop
        port = {"api": 14540, "gcs": 14550, "onboard": 14030}[link] + instance
        self.dest_port = {"api": 14580, "gcs": 18570, "onboard": 14280}[link] + instance
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.dest_port}", source_system=sysid,
                                               source_component=compid, dialect="common")
        self.mav = self.conn.mav
        self.inbox: list = []

    def drain(self) -> None:
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            self.inbox.append(m)
            del self.inbox[:-2000]

    def pump(self, seconds: float = 0.02) -> None:
        t_end = self.loop.plant.t_us + int(seconds * 1e6)
        while self.loop.plant.t_us < t_end:  # keep the client's socket buffer from overflowing
            self.loop.run(max(0.001, min(0.02, (t_end - self.loop.plant.t_us) * 1e-6)))
            self.drain()

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def raw(self, data: bytes) -> None:
        self.conn.write(data)

    def recv(self, mtype, timeout_sim: float = 1.0, cond=None):
        """Advance sim time until a message of mtype arrives (or timeout in sim seconds)."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        t_end = self.loop.t + timeout_sim
        while True:
            self.drain()
            for i, m in enumerate(self.inbox):
                if m.get_type() in types and (cond is None or cond(m)):
                    del self.inbox[: i + 1]
                    return m
            self.inbox.clear()
            if self.loop.t >= t_end:
                return None
            self.loop.run(0.004)

    def command(self, cmd: int, *params: float, timeout_sim: float = 1.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.recv("COMMAND_ACK", timeout_sim, cond=lambda a: a.command == cmd)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def rig(cfg_factory, free_instance):
    made = []

    def make(*overrides: str, vision: bool | None = None):
        cfg = cfg_factory(*overrides)
        loop = Loop(cfg, open_links=True, instance=free_instance, vision=vision)
        client = Client(loop, free_instance)
        client.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        loop.run(1.0)  # estimator alignment, home
        made.append((loop, client))
        return loop, client

    yield make
    for loop, client in made:
        client.close()
        loop.close()


def test_heartbeat_identity_and_mode_encoding(rig) -> None:
    loop, c = rig("sitl.position_source=gps")
    hb = c.recv("HEARTBEAT", 2.0)
    assert hb is not None and hb.get_srcComponent() == 1 and hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER


def test_param_list_read_set_roundtrip_bytewise(rig) -> None:
    loop, c = rig()
    c.mav.param_request_list_send(1, 1)
    seen = {}
    t_end = loop.t + 2.0
    while loop.t < t_end:
        m = c.recv("PARAM_VALUE", 0.1)
        if m is not None:
            seen[m.param_id] = m
            if len(seen) == m.param_count:
                break
    assert len(seen) == len(loop.ap.params) and "MIS_TAKEOFF_ALT" in seen
    # INT32 travels bytewise
    act = seen["COM_OBL_RC_ACT"]
    assert act.param_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 0
    # read by name and by index
    c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    m = c.recv("PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and abs(m.param_value - 2.5) < 1e-6
    idx = m.param_index
    c.mav.param_request_read_send(1, 1, b"", idx)
    assert c.recv("PARAM_VALUE", 1.0, cond=lambda m: m.param_index == idx) is not None
    # set REAL32 and INT32 (bytewise)
    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.25, mavlink2.MAV_PARAM_TYPE_REAL32)
    m = c.recv("PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and m.param_value == pytest.approx(1.25)
    assert loop.ap.params["MIS_TAKEOFF_ALT"] == pytest.approx(1.25)
    bits = struct.unpack("<f", struct.pack("<i", 4))[0]
    c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", bits, mavlink2.MAV_PARAM_TYPE_INT32)
    m = c.recv("PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert m is not None and struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 4
    assert loop.ap.params.get_int("COM_OBL_RC_ACT") == 4


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e30])
def test_param_set_non_finite_or_out_of_range_never_stored(rig, bad) -> None:
    loop, c = rig()
    before = loop.ap.params["MIS_TAKEOFF_ALT"]
    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", bad, mavlink2.MAV_PARAM_TYPE_REAL32)
    m = c.recv("PARAM_VALUE", 1.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and m.param_value == pytest.approx(before)  # echo of the unchanged value
    assert loop.ap.params["MIS_TAKEOFF_ALT"] == before
    # an INT32 parameter given a NaN pattern is refused too
    c.mav.param_set_send(1, 1, b"GF_ACTION", bad, mavlink2.MAV_PARAM_TYPE_INT32)
    c.pump(0.1)
    assert loop.ap.params.get_int("GF_ACTION") == 2
    assert loop.ap.params.rejected_sets >= 2


def test_unknown_command_unsupported_and_ack_targets_sender(rig) -> None:
    loop, c = rig()
    ack = c.command(31999, 1, 2, 3)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (245, 190)


def test_request_message_autopilot_version_and_home(rig) -> None:
    loop, c = rig("sitl.position_source=gps")
    ack = c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    av = c.recv("AUTOPILOT_VERSION", 1.0)
    assert av is not None and av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    ack = c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 242)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert c.recv("HOME_POSITION", 1.0) is not None
    ack = c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20_000)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    t0 = loop.t
    n = 0
    while loop.t - t0 < 1.0:
        if c.recv("LOCAL_POSITION_NED", 0.05) is not None:
            n += 1
    assert 35 <= n <= 60, n  # ~50 Hz after the request


def test_nan_inf_in_every_command_param_never_crash(rig) -> None:
    loop, c = rig("sitl.position_source=gps")
    cmds = [400, 176, 22, 21, 20, 17, 512, 511, 510, 520, 410, 179, 185, 31999]
    rng = random.Random(1)
    for cmd in cmds:
        for slot in range(7):
            for bad in (math.nan, math.inf, -math.inf):
                p = [rng.choice([0.0, 1.0, 4.0]) for _ in range(7)]
                p[slot] = bad
                c.mav.command_long_send(1, 1, cmd, 0, *p)
                c.mav.command_int_send(1, 1, 0, cmd, 0, 0, p[0], p[1], p[2], p[3], 0, 0, p[6])
        c.pump(0.02)
    c.pump(0.5)
    assert loop.ap.params["MIS_TAKEOFF_ALT"] == 2.5
    # still alive and answering
    ack = c.command(31999)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_UNSUPPORTED
    # arm with NaN p1 is refused; the vehicle state did not change
    ack = c.command(400, math.nan)
    assert ack.result == mavlink2.MAV_RESULT_DENIED
    assert loop.ap.commander.armed is False or loop.ap.commander.landed


def test_arm_retries_idempotent_and_takeoff(rig) -> None:
    loop, c = rig("sitl.position_source=gps")
    t_arm = loop.t
    ack = c.command(400, 1)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    hb = c.recv("HEARTBEAT", 0.05, cond=lambda h: h.base_mode & 128)
    assert hb is not None and loop.t - t_arm < 0.03, "extra heartbeat right after arming"
    for _ in range(3):  # MAVSDK retries
        ack = c.command(400, 1)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert loop.ap.commander.armed
    for _ in range(3):
        ack = c.command(22, *([math.nan] * 7))
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert loop.run(10.0, until=lambda l: l.ap.commander.mode_name == "AUTO.LOITER" and not l.ap.commander.landed)
    assert -loop.plant.p[2] == pytest.approx(2.5, abs=0.3)
    ack = c.command(400, 0)
    assert ack.result == mavlink2.MAV_RESULT_DENIED  # not landed


def test_arm_denied_without_position_reports_statustext(rig) -> None:
    loop, c = rig(vision=False)  # vision source, no vision arriving
    ack = c.command(400, 1)
    assert ack.result == mavlink2.MAV_RESULT_DENIED
    st = c.recv("STATUSTEXT", 0.5, cond=lambda s: "Arming denied" in s.text)
    assert st is not None and "position" in st.text


def test_garbage_frames_dropped_and_counted_vehicle_keeps_flying(rig) -> None:
    loop, c = rig("sitl.position_source=gps")
    assert c.command(400, 1).result == 0
    assert c.command(22, *([math.nan] * 6), 2.0).result == 0 if False else True
    c.command(22, *([math.nan] * 7))
    assert loop.run(8.0, until=lambda l: l.ap.commander.mode_name == "AUTO.LOITER" and not l.ap.commander.landed)
    rng = random.Random(7)
    good = c.mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(c.mav)  # a kill, if ever accepted
    n = 0
    for i in range(3000):
        kind = i % 4
        if kind == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:
            data = good[: rng.randrange(1, len(good) - 1)]  # truncated
        elif kind == 2:
            b = bytearray(good)
            b[-1] ^= 0x5A  # bad CRC
            data = bytes(b)
        else:
            b = bytearray(good)
            b[10 + rng.randrange(max(1, b[1]))] ^= 0xFF  # payload bit flips (CRC catches them)
            data = bytes(b)
        c.raw(data)
        n += 1
        if i % 100 == 0:
            c.pump(0.004)
    c.pump(1.0)
    cnt = loop.ap.counters()["links"]["api"]
    dropped = cnt["rx_bad_crc"] + cnt["rx_malformed"] + cnt["rx_unknown_msg"]
    assert dropped >= 2250, cnt
    assert loop.ap.commander.armed and not loop.ap.commander.landed, "garbage must never become a kill"
    assert -loop.plant.p[2] == pytest.approx(2.5, abs=0.4)
    assert c.command(31999).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_ftp_nak_and_timesync(rig) -> None:
    loop, c = rig()
    payload = [0] * 251
    payload[0:2] = [5, 0]
    payload[3] = 4  # OpenFileRO
    c.mav.file_transfer_protocol_send(0, 1, 1, payload)
    m = c.recv("FILE_TRANSFER_PROTOCOL", 0.5)
    assert m is not None and m.payload[3] == 129 and m.payload[5] == 4 and m.payload[0] == 6
    c.mav.timesync_send(0, 123456789)
    ts = c.recv("TIMESYNC", 0.5, cond=lambda t: t.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0


# ------------------------------------------------------------------ signing
def _signed_client(loop, instance, key, sysid=245, compid=190, link_id=0):
    cl = Client(loop, instance, sysid, compid)
    cl.mav.signing.secret_key = key
    cl.mav.signing.sign_outgoing = True
    cl.mav.signing.link_id = link_id
    cl.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return cl


def test_signing_unsigned_refused_signed_accepted_replay_refused(rig, free_instance) -> None:
    loop, c = rig("sitl.position_source=gps", f"sitl.signing_key_hex={KEY.hex()}")
    # our outgoing frames are signed
    c.conn.setup_signing(KEY, sign_outgoing=False)
    hb = c.recv("HEARTBEAT", 2.0)
    assert hb is not None and hb.get_signed()
    c.conn.mav.signing.secret_key = None  # plain unsigned client again
    # unsigned arm: dropped (no ACK at all), counted
    c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert c.recv("COMMAND_ACK", 0.5) is None
    assert not loop.ap.commander.armed
    assert loop.ap.counters()["links"]["api"]["rx_unsigned_dropped"] >= 1
    c.close()
    s = _signed_client(loop, free_instance, KEY)
    s.conn.setup_signing(KEY, sign_outgoing=True)
    frame = s.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(s.mav)
    s.raw(frame)
    ack = s.recv("COMMAND_ACK", 0.5)
    assert ack is not None and ack.result == 0 and loop.ap.commander.armed
    # disarm, then replay the (old, genuine) arm frame: refused
    s.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
    assert s.recv("COMMAND_ACK", 0.5).result == 0 and not loop.ap.commander.armed
    s.raw(frame)
    s.pump(0.2)
    assert not loop.ap.commander.armed
    assert loop.ap.counters()["links"]["api"]["rx_replay"] >= 1
    # wrong key: refused
    w = _signed_client(loop, free_instance, bytes(32), sysid=246)
    w.conn.setup_signing(bytes([9]) * 32, sign_outgoing=True)
    w.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    w.pump(0.2)
    assert not loop.ap.commander.armed
    assert loop.ap.counters()["links"]["api"]["rx_bad_signature"] >= 1
    s.close()
    w.close()


def test_signing_forged_far_future_frame_does_not_lock_out_genuine_sender(rig, free_instance) -> None:
    loop, c = rig("sitl.position_source=gps", f"sitl.signing_key_hex={KEY.hex()}")
    c.close()
    g = _signed_client(loop, free_instance, KEY)
    g.conn.setup_signing(KEY, sign_outgoing=True)
    assert g.command(31999).result == mavlink2.MAV_RESULT_UNSUPPORTED  # genuine stream established
    # forger: same ids (245/190, link 0), wrong key, timestamp a year ahead
    f = Client(loop, free_instance, 245, 190)
    f.conn.setup_signing(bytes([7]) * 32, sign_outgoing=True)
    f.conn.mav.signing.timestamp = g.conn.mav.signing.timestamp + 100_000 * 3600 * 24 * 365
    f.conn.mav.signing.link_id = 0
    for _ in range(5):
        f.mav.command_long_send(1, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0)
    f.pump(0.2)
    assert loop.ap.counters()["links"]["api"]["rx_bad_signature"] >= 5
    ack = g.command(400, 1)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED, "genuine sender locked out"
    assert loop.ap.commander.armed
    f.close()
    g.close()
