"""Acceptance: MAVLink 2 signing on a real `uam sitl` process (key in config), pymavlink clients over UDP.

Observed from the wire only: COMMAND_ACK, HEARTBEAT (armed), SYS_STATUS errors_count2 (frames dropped
by signing: unsigned, bad signature, replay) and errors_count3 (replays).

Negatives ("no ACK", "still disarmed") are read after a marker that the autopilot sent later on the
same link: the SYS_STATUS whose counter shows the frame handled (an ACK for it would have gone out
before), a signed command's ACK after a replay, a HEARTBEAT sent after the counter moved.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from tests.autopilot.sitl_proc import SitlProcess
from tests.support.mav import MavClient
from tests.support.wait import wait_until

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
        wait_until(lambda: c.custom_mode is not None, 30.0, "first HEARTBEAT")
        wait_until(lambda: (s := c.recv("SYS_STATUS", 2.0)) is not None
                   and s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 30.0, "pre-arm checks pass")
    except AssertionError:
        c.close()
        raise AssertionError(sp.stop()[-3000:]) from None
    yield sp, c
    c.close()
    err = sp.stop()
    assert "Traceback" not in err, err[-3000:]


def _arm_ack(cl: MavClient, arm: int, timeout: float = 5.0):
    return cl.command(400, arm, timeout=timeout)


def _send_arm(cl: MavClient, arm: int) -> None:
    cl.send(M.MAVLink_command_long_message(1, 1, 400, 0, arm, 0, 0, 0, 0, 0, 0))


def _counted(c: MavClient, field: str, above: int, what: str, at_least: int = 1):
    """The first SYS_STATUS whose ``field`` exceeds ``above`` by at_least: the marker that the frame was handled."""
    return wait_until(lambda: (st := c.sys_status()) is not None
                      and getattr(st, field) - above >= at_least and st, 10.0, what)


def _armed_now(c: MavClient) -> bool:
    """Armed state from a HEARTBEAT sent after this call (not the last one seen, which may predate a change)."""
    since = c.mark()
    hb = c.recv("HEARTBEAT", 5.0, cond=lambda h: h.get_srcComponent() == 1, since=since)
    assert hb is not None, "no HEARTBEAT"
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _arm_acks(cl: MavClient, since: int) -> list:
    return [a for a in cl.messages_since(since, "COMMAND_ACK") if a.command == 400]


def test_unsigned_refused_signed_accepted_replay_refused(signed_sitl) -> None:
    sp, c = signed_sitl
    hb = c.recv("HEARTBEAT", 5.0, cond=lambda h: h.get_srcSystem() == 1)
    assert hb is not None and hb.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED, "outgoing frames are signed"
    st0 = c.sys_status()
    # unsigned arm: dropped (no ACK at all), counted, still disarmed
    since = c.mark()
    _send_arm(c, 1)
    _counted(c, "errors_count2", st0.errors_count2, "unsigned frame counted")
    assert _arm_acks(c, since) == [], "an unsigned command was answered"
    assert not _armed_now(c)
    # signed arm (same key): accepted
    s = _signed(sp, KEY)
    try:
        frame = s.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(s.mav)  # signed on pack
        since = s.mark()
        s.raw(frame)
        ack = s.recv("COMMAND_ACK", 5.0, cond=lambda a: a.command == 400, since=since)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and ack.get_signed()
        wait_until(lambda: c.armed is True, 10.0, "armed by the signed command")
        ack = _arm_ack(s, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        wait_until(lambda: c.armed is False, 10.0, "disarmed")
        # the genuine signed arm frame again, byte for byte: a replay, refused
        st1 = c.sys_status()
        since = s.mark()
        s.raw(frame)
        marker = s.command(31999)  # signed, fresh: its ACK comes after any answer to the replay
        assert marker is not None and marker.result == M.MAV_RESULT_UNSUPPORTED
        assert _arm_acks(s, since) == [], "the replayed arm was answered"
        _counted(c, "errors_count3", st1.errors_count3, "replay counted")
        assert not _armed_now(c)
        # a wrong key: refused, counted
        w = _signed(sp, bytes([9]) * 32, sysid=246)
        st2 = c.sys_status()
        since_c, since_w = c.mark(), w.mark()
        _send_arm(w, 1)
        _counted(c, "errors_count2", st2.errors_count2, "bad signature counted")
        assert _arm_acks(c, since_c) == [] and _arm_acks(w, since_w) == [], "a wrong-key command was answered"
        assert not _armed_now(c)
        w.close()
    finally:
        s.close()


def test_forged_far_future_frame_does_not_lock_out_genuine_sender(signed_sitl) -> None:
    sp, c = signed_sitl
    g = _signed(sp, KEY)
    f = MavClient(sp.local_port("api"), 245, 190, mode="udpout")  # the genuine sender's ids
    try:
        ack = g.command(31999, timeout=5.0)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED  # the genuine stream exists
        # forger: wrong key, same sysid/compid/link id, timestamp a year ahead
        f.conn.setup_signing(bytes([7]) * 32, sign_outgoing=True)
        f.mav.signing.link_id = 0
        f.mav.signing.timestamp = g.mav.signing.timestamp + YEAR_10US
        st0 = c.sys_status()
        since = f.mark()
        for _ in range(5):
            f.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        _counted(c, "errors_count2", st0.errors_count2, "forged frames counted", at_least=5)
        assert not _armed_now(c)
        assert all(m.result != M.MAV_RESULT_ACCEPTED for m in _arm_acks(f, since)), "a forged arm was accepted"
        # the genuine sender still gets through with its own (older than the forged) timestamps
        ack = _arm_ack(g, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, "genuine sender locked out"
        wait_until(lambda: c.armed is True, 10.0, "armed by the genuine sender")
        ack = _arm_ack(g, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        wait_until(lambda: c.armed is False, 10.0, "disarmed")
    finally:
        f.close()
        g.close()
