"""Acceptance: MAVLink 2 signing on a real `uam sitl` process (key in config), pymavlink clients over UDP.

Observed from the wire only: COMMAND_ACK, HEARTBEAT (armed), SYS_STATUS errors_count2 (frames dropped
by signing: unsigned, bad signature, replay) and errors_count3 (replays).
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from tests.support.mav import MavClient
from tests.autopilot.sitl_proc import SitlProcess

KEY = bytes(range(32))
YEAR_10US = 100_000 * 3600 * 24 * 365

pytestmark = pytest.mark.timeout(120)


def _signed(sp: SitlProcess, key: bytes, sysid: int = 245, compid: int = 190) -> MavClient:
    cl = MavClient(sp.local_port("api"), sysid, compid, mode="udpout")
    cl.conn.setup_signing(key, sign_outgoing=True)
    cl.mav.signing.link_id = 0
    return cl


@pytest.fixture(scope="module")
def signed_sitl():
    sp = SitlProcess(None, ["sitl.position_source=gps", f"sitl.signing_key_hex={KEY.hex()}"])
    c = MavClient(sp.port("api"))  # an unsigned client, listening as MAVSDK does
    try:
        c.wait(lambda cl: cl.custom_mode is not None, 20.0, "first HEARTBEAT")
        c.wait(lambda cl: (s := cl.recv("SYS_STATUS", 1.0)) is not None
               and s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 20.0, "pre-arm checks pass")
    except AssertionError:
        c.close()
        raise AssertionError(sp.stop()[-3000:]) from None
    yield sp, c
    c.close()
    err = sp.stop()
    assert "Traceback" not in err, err[-3000:]


def _arm_ack(cl: MavClient, arm: int, timeout: float = 1.0):
    return cl.command(400, arm, timeout=timeout)


def test_unsigned_refused_signed_accepted_replay_refused(signed_sitl) -> None:
    sp, c = signed_sitl
    hb = c.recv("HEARTBEAT", 2.0, cond=lambda h: h.get_srcSystem() == 1)
    assert hb is not None and hb.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED, "outgoing frames are signed"
    st0 = c.sys_status()
    # unsigned arm: dropped (no ACK at all), counted, still disarmed
    assert _arm_ack(c, 1, timeout=1.0) is None
    c.wait(lambda cl: cl.sys_status().errors_count2 > st0.errors_count2, 3.0, "unsigned frame counted")
    assert c.armed is False
    # signed arm (same key): accepted
    s = _signed(sp, KEY)
    try:
        frame = s.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(s.mav)  # signed on pack
        since = s.mark()
        s.raw(frame)
        ack = s.recv("COMMAND_ACK", 1.0, cond=lambda a: a.command == 400, since=since)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and ack.get_signed()
        c.wait(lambda cl: cl.armed is True, 2.0, "armed by the signed command")
        ack = _arm_ack(s, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        c.wait(lambda cl: cl.armed is False, 2.0, "disarmed")
        # the genuine signed arm frame again, byte for byte: a replay, refused
        st1 = c.sys_status()
        since = s.mark()
        s.raw(frame)
        assert s.recv("COMMAND_ACK", 1.0, since=since) is None
        c.wait(lambda cl: cl.sys_status().errors_count3 > st1.errors_count3, 3.0, "replay counted")
        assert c.armed is False
        # a wrong key: refused, counted
        w = _signed(sp, bytes([9]) * 32, sysid=246)
        st2 = c.sys_status()
        assert _arm_ack(w, 1, timeout=1.0) is None
        c.wait(lambda cl: cl.sys_status().errors_count2 > st2.errors_count2, 3.0, "bad signature counted")
        assert c.armed is False
        w.close()
    finally:
        s.close()


def test_forged_far_future_frame_does_not_lock_out_genuine_sender(signed_sitl) -> None:
    sp, c = signed_sitl
    g = _signed(sp, KEY)
    f = MavClient(sp.local_port("api"), 245, 190, mode="udpout")  # the genuine sender's ids
    try:
        ack = g.command(31999)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED  # the genuine stream exists
        # forger: wrong key, same sysid/compid/link id, timestamp a year ahead
        f.conn.setup_signing(bytes([7]) * 32, sign_outgoing=True)
        f.mav.signing.link_id = 0
        f.mav.signing.timestamp = g.mav.signing.timestamp + YEAR_10US
        st0 = c.sys_status()
        since = f.mark()
        for _ in range(5):
            f.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        c.wait(lambda cl: (cl.sys_status().errors_count2 - st0.errors_count2) >= 5, 3.0, "forged frames counted")
        assert c.armed is False
        assert f.recv("COMMAND_ACK", 0.3, since=since) is None or all(
            m.result != M.MAV_RESULT_ACCEPTED for m in f.messages_since(since, "COMMAND_ACK") if m.command == 400)
        # the genuine sender still gets through with its own (older than the forged) timestamps
        ack = _arm_ack(g, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, "genuine sender locked out"
        c.wait(lambda cl: cl.armed is True, 2.0, "armed by the genuine sender")
        ack = _arm_ack(g, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        c.wait(lambda cl: cl.armed is False, 2.0, "disarmed")
    finally:
        f.close()
        g.close()
