"""NaN and inf in every float field of every input message the autopilot accepts, over real UDP to a
real `uam sitl` process, in three states: disarmed, armed on the ground, and hovering in OFFBOARD
(flown there over the same link, a 20 Hz position setpoint stream holding it).

One sitl per state, every sweep on the API link. Each segment (one message type) is sent in batches,
each batch followed by a PING marker whose reply comes after the autopilot handled the whole batch
(one link's datagrams are read in order, the reply is sent while handling); the counters are read
the same way: SYS_STATUS errors_count4 (refusals) and NAMED_VALUE_INT EXCEPTIONS (handler bugs)
built after the requests for them were handled. Asserted per segment: 0 handler exceptions, the
refusals counted exactly as the rule written next to each message below says, an ACK for every
command, no parameter changed. Per state: every HEARTBEAT during the sweep in the same mode and arm
state, telemetry finite, the vehicle where it was, level-ish (bounds below, from measured figures).

In flight the setpoint variants the rule accepts (NaN/inf only in fields the type_mask ignores) fly
the vehicle one at a time, the stream paused, each for at least one control step (the ATTITUDE_TARGET
of that step must be finite): in a burst the next setpoint would replace each before the controllers
saw it. NaN where MAVLink means "unset" (NAV_TAKEOFF altitude, unused command params) must not stop a
legitimate command: after the sweep LOITER, TAKEOFF (p7 NaN), RTL and LAND, each with NaN/inf in
every param, are accepted (but for a non-finite altitude other than NaN), the vehicle lands, disarms.

Inputs without a float field (HEARTBEAT, PARAM_REQUEST_*, TIMESYNC, PING, FTP, SET_MODE,
MISSION_REQUEST_LIST) cannot carry NaN; MANUAL_CONTROL's int16 axes get their extremes instead.
Vision is not the position source here (GPS): every vision sample is refused or unused, counted.
"""

from __future__ import annotations

import math
import statistics
import threading
from collections.abc import Iterable

import pytest
from pymavlink.dialects.v20 import common as M

from tests.autopilot.sitl_proc import SitlProcess
from tests.support.mav import MavClient
from tests.support.ports import free_instance, zenoh_endpoint
from tests.support.wait import wait_until

BAD = (math.nan, math.inf, -math.inf)
LOITER = (4 << 16) | (3 << 24)
OFFBOARD = 6 << 16
BATCH = 100  # datagrams between markers: far below what the sitl's UDP receive buffer holds
MAX_RATE_RADPS = 20.0  # protocol.MAX_RATE_RADPS, MAX_POS_M, MAX_VEL_MPS: the documented input ranges
MAX_POS_M = 10_000.0
MAX_VEL_MPS = 30.0
HOVER_ALT_M = 1.5
# Bounds on the autopilot's own estimate (truth is not on the wire), GPS noise off (see _start).
# Measured (6 runs, two at load average 12 on 2 cores): the 6 s of quiet hover before the sweep max
# tilt 0.73-0.74 deg, max 5.1 cm off the hover point (wind gusts); the sweep (10-12.5 s, the vehicle
# flown by the accepted setpoint variants alone, velocity-only and attitude-only ones among them)
# and 3 s after it 0.92-1.11 deg, 9.2-11.0 cm; on the ground 0.26 deg and 1-3 mm. The bounds are
# 2.3-3 times those; a NaN that reached the controllers gives NaN or a fall, far outside them.
MAX_TILT_DEG = 3.0
MAX_OFF_HOVER_M = 0.25
ON_GROUND_MAX_TILT_DEG = 2.0
ON_GROUND_MAX_OFF_M = 0.05

Base = tuple[float, float, float, float, float, float, float]


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


# --------------------------------------------------------------------------- client
class SweepClient(MavClient):
    """tests.support.mav.MavClient plus batched sending behind markers and counters read after them."""

    _ping_seq = 0

    def marker(self, timeout_s: float = 10.0) -> None:
        """Returns once the autopilot has handled everything sent before (PING answered while handling)."""
        SweepClient._ping_seq += 1
        seq = SweepClient._ping_seq
        since = self.mark()
        self.send(M.MAVLink_ping_message(seq, seq, 0, 0))
        wait_until(lambda: self.recv("PING", 0.05, cond=lambda m: m.seq == seq, since=since), timeout_s,
                   f"the PING marker {seq} answered")

    def send_batched(self, msgs: Iterable) -> int:
        n = 0
        for m in msgs:
            self.send(m)
            n += 1
            if n % BATCH == 0:
                self.marker()
        self.marker()
        return n

    _ts1 = 1_000_000_007

    def send_acting(self, msg, timeout_s: float = 10.0):
        """Send ``msg`` and return the first ATTITUDE_TARGET built at least one IMU step (4 ms) of sim
        time after the autopilot handled it: the controllers ran with it. The handling time is the
        reply to a TIMESYNC request sent right behind it (tc1 = the autopilot's sim time, ns)."""
        SweepClient._ts1 += 1
        ts1 = SweepClient._ts1
        since = self.mark()
        self.send(msg)
        self.send(M.MAVLink_timesync_message(0, ts1))
        r = wait_until(lambda: self.recv("TIMESYNC", 0.05, cond=lambda t: t.ts1 == ts1 and t.tc1 != 0, since=since),
                       timeout_s, "the TIMESYNC reply behind a setpoint")
        handled_ms = r.tc1 // 1_000_000
        return wait_until(lambda: self.recv("ATTITUDE_TARGET", 0.05, cond=lambda a: a.time_boot_ms >= handled_ms + 5,
                                            since=since), timeout_s, "an ATTITUDE_TARGET 5 ms after a setpoint")

    def counters(self, timeout_s: float = 10.0) -> tuple[int, int]:
        """(refusals, handler exceptions) counting everything sent before this call."""
        since = self.mark()
        for mid in (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_NAMED_VALUE_INT):
            self.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0))

        def got():
            msgs = self.messages_since(since)
            acks = [i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_ACK"
                    and m.command == M.MAV_CMD_REQUEST_MESSAGE]
            if len(acks) < 2:
                return None
            assert all(msgs[i].result == M.MAV_RESULT_ACCEPTED for i in acks[:2])
            # built after the request was handled: a reply, or a streamed one that came later
            st = next((m for m in msgs[acks[0] + 1:] if m.get_type() == "SYS_STATUS"), None)
            nv = next((m for m in msgs[acks[1] + 1:] if m.get_type() == "NAMED_VALUE_INT"
                       and m.name == "EXCEPTIONS"), None)
            return (st.errors_count4, nv.value) if st is not None and nv is not None else None

        return wait_until(got, timeout_s, "SYS_STATUS and NAMED_VALUE_INT EXCEPTIONS after their requests")

    def params(self) -> dict[str, tuple[float, int]]:
        """Every parameter as (wire value, type), from PARAM_REQUEST_LIST."""
        since = self.mark()
        self.send(M.MAVLink_param_request_list_message(1, 1))

        def complete():
            seen = {m.param_id: m for m in self.messages_since(since, "PARAM_VALUE")}
            if seen and len(seen) == next(iter(seen.values())).param_count:
                return {k: (m.param_value, m.param_type) for k, m in seen.items()}
            return None

        return wait_until(complete, 10.0, "every PARAM_VALUE after PARAM_REQUEST_LIST")


# --------------------------------------------------------------------------- the sitl
def _start(*overrides: str) -> tuple[SitlProcess, SweepClient]:
    # GPS noise off: the estimate then stays on the truth, so "where it was" can be checked at the scale
    # of a hold (centimetres) rather than of the GPS noise (0.3 m horizontal, 0.5 m vertical by default).
    sp = SitlProcess(free_instance(), ["sitl.position_source=gps", "scenario.gps_noise_m=0",
                                       "scenario.gps_vert_noise_m=0", "scenario.gps_vel_noise_mps=0",
                                       f"zenoh.listen=[{zenoh_endpoint()}]",
                                       "zenoh.gossip_scouting=false", "zenoh.multicast_scouting=false", *overrides],
                     zenoh=False)
    c = SweepClient(sp.port("api"))
    try:
        c.heartbeat()
        wait_until(lambda: (s := c.recv("SYS_STATUS", 1.0)) is not None
                   and s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 30.0, "pre-arm checks pass",
                   detail=lambda: sp.stderr()[-2000:])
    except AssertionError:
        c.close()
        raise AssertionError(sp.stop()[-3000:]) from None
    return sp, c


def _stop(sp: SitlProcess, c: SweepClient) -> None:
    c.close()
    err = sp.stop()
    assert "Traceback" not in err and "a bug, not a refusal" not in err, err[-3000:]


# --------------------------------------------------------------------------- commands
# The commands the autopilot handles (protocol._command) and, per state, the params that make each a
# no-op or a refusal there (NaN/inf then goes into every slot of each). Left out where the command's
# legitimate effect would end the state under test (arm when disarmed, disarm armed on the ground,
# TAKEOFF with p7 NaN armed, RTL and LAND: a mode change even on the ground); in flight LOITER,
# TAKEOFF with p7 NaN, RTL and LAND come after the sweep, their effect expected.
def _p(*xs: float) -> Base:
    return tuple(list(xs) + [0.0] * (7 - len(xs)))  # type: ignore[return-value]


COMMON: dict[int, list[Base]] = {
    M.MAV_CMD_NAV_TAKEOFF: [_p()],  # p7 = 0: below 0.3 m, refused whatever the state
    M.MAV_CMD_DO_FLIGHTTERMINATION: [_p(0.0)],
    M.MAV_CMD_REQUEST_MESSAGE: [_p(M.MAVLINK_MSG_ID_HEARTBEAT)],
    M.MAV_CMD_SET_MESSAGE_INTERVAL: [_p(M.MAVLINK_MSG_ID_HEARTBEAT, 0.0)],  # 0: the default rate
    M.MAV_CMD_GET_MESSAGE_INTERVAL: [_p(M.MAVLINK_MSG_ID_HEARTBEAT)],
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: [_p(1.0)],
    M.MAV_CMD_GET_HOME_POSITION: [_p()],
    M.MAV_CMD_DO_SET_HOME: [_p(0.0)],  # 0: "at the given position": unsupported
    31999: [_p()],  # unknown: UNSUPPORTED
}
COMMANDS = {
    "disarmed": {**COMMON, M.MAV_CMD_COMPONENT_ARM_DISARM: [_p(0.0)],
                 M.MAV_CMD_DO_SET_MODE: [_p(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)],  # AUTO.LOITER, the mode
                 M.MAV_CMD_NAV_LOITER_UNLIM: [_p()]},
    "armed": {**COMMON, M.MAV_CMD_COMPONENT_ARM_DISARM: [_p(1.0)],
              M.MAV_CMD_DO_SET_MODE: [_p(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)],
              M.MAV_CMD_NAV_LOITER_UNLIM: [_p()]},
    "flight": {**COMMON, M.MAV_CMD_COMPONENT_ARM_DISARM: [_p(1.0), _p(0.0)],  # disarm in flight: denied
               M.MAV_CMD_DO_SET_MODE: [_p(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)]},  # OFFBOARD, the mode
}
# TAKEOFF with NaN in p7 (the default altitude: a legitimate takeoff) is sent only where it cannot fly
LEGIT_TAKEOFF = (M.MAV_CMD_NAV_TAKEOFF, 6)
SKIP = {"disarmed": set(), "armed": {LEGIT_TAKEOFF}, "flight": {LEGIT_TAKEOFF}}
PHASE2 = [M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND]


def _command_refused(cmd: int, p: Base) -> bool:
    """The rule: a value the command reads that is non-finite or out of range is refused and counted
    (docs/autopilot.md); a NaN where MAVLink means "unset" (NAV_TAKEOFF p7, unused params) is not."""
    if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
        return not _finite(p[0]) or p[0] not in (0.0, 1.0)
    if cmd == M.MAV_CMD_DO_SET_MODE:
        return not _finite(p[0], p[1])
    if cmd == M.MAV_CMD_NAV_TAKEOFF:
        return not math.isnan(p[6]) and not (math.isfinite(p[6]) and 0.3 <= p[6] <= 100.0)
    if cmd in (M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_GET_MESSAGE_INTERVAL,
               M.MAV_CMD_DO_SET_HOME):
        return not _finite(p[0])
    if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        return not _finite(p[0], p[1])
    return False


def _command_variants(commands: dict[int, list[Base]], skip_nan: set = frozenset()) -> list[tuple[object, bool]]:
    """(message, refused) for each command, base, slot and bad value, as COMMAND_LONG and COMMAND_INT
    (whose x, y, params 5 and 6, are int32: no NaN there); NaN not in the (command, slot)s of skip_nan."""
    out = []
    for cmd, bases in commands.items():
        for base in bases:
            for slot in range(7):
                for bad in BAD:
                    if math.isnan(bad) and (cmd, slot) in skip_nan:
                        continue
                    p = list(base)
                    p[slot] = bad
                    refused = _command_refused(cmd, tuple(p))  # type: ignore[arg-type]
                    out.append((M.MAVLink_command_long_message(1, 1, cmd, 0, *p), refused))
                    if slot not in (4, 5):
                        x, y = (int(v) if math.isfinite(v) else 0 for v in base[4:6])
                        out.append((M.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, p[0], p[1], p[2], p[3],
                                                                  x, y, p[6]), refused))
    return out


# --------------------------------------------------------------------------- setpoints and vision
ATT_MASKS = [sum(b for i, b in enumerate((1, 2, 4, 64, 128)) if k >> i & 1) for k in range(32)]  # every combination


def _attitude_refused(mask: int, q, rates, thrust: float) -> bool:
    """The rule (docs/autopilot.md: mask 7 quaternion + thrust, 128 rates + thrust): thrust is always
    needed; with the attitude used, the quaternion (unit) and the yaw rate unless ignored; with the
    attitude ignored, at least one rate and each rate not ignored, within MAX_RATE_RADPS."""
    if mask & 64 or not _finite(thrust) or not 0.0 <= thrust <= 1.0:
        return True
    if not mask & 128:
        if not _finite(*q) or abs(math.sqrt(sum(x * x for x in q)) - 1.0) > 0.1:
            return True
        return not mask & 4 and not (_finite(rates[2]) and abs(rates[2]) <= MAX_RATE_RADPS)
    if mask & 7 == 7:
        return True
    used = [rates[i] for i in range(3) if not mask & (1 << i)]
    return not _finite(*used) or max(abs(x) for x in used) > MAX_RATE_RADPS


def _attitude_variants(q0, thrust0: float) -> list[tuple[object, bool]]:
    out = []
    for mask in ATT_MASKS:
        for field in range(8):  # q0..q3, roll/pitch/yaw rate, thrust
            for bad in BAD:
                v = [*q0, 0.0, 0.0, 0.0, thrust0]
                v[field] = bad
                msg = M.MAVLink_set_attitude_target_message(0, 1, 1, mask, v[:4], v[4], v[5], v[6], v[7])
                out.append((msg, _attitude_refused(mask, v[:4], v[4:7], v[7])))
    return out


# position (all, none, x only), velocity (all, none, vx only), acceleration (used, ignored), yaw, yaw rate
POS_MASKS = [p | v | a | y | r for p in (0, 7, 6) for v in (0, 0x38, 0x30) for a in (0, 0x1C0)
             for y in (0, 1024) for r in (0, 2048)]


def _position_refused(mask: int, v) -> bool:
    """The rule: each position/velocity component used must be finite and in range, yaw and yaw rate
    when used; acceleration is not used (PX4 without acceleration control); position or velocity needed."""
    for i in range(6):
        lim = MAX_POS_M if i < 3 else MAX_VEL_MPS
        if not mask & (1 << i) and not (_finite(v[i]) and abs(v[i]) <= lim):
            return True
    if not mask & 1024 and not (_finite(v[9]) and abs(v[9]) <= 2 * math.pi + 0.01):
        return True
    if not mask & 2048 and not (_finite(v[10]) and abs(v[10]) <= MAX_RATE_RADPS):
        return True
    return mask & 0x3F == 0x3F


def _position_variants(pos0, yaw0: float) -> list[tuple[object, bool]]:
    out = []
    for mask in POS_MASKS:
        for field in range(11):  # x y z vx vy vz afx afy afz yaw yaw_rate
            for bad in BAD:
                v = [*pos0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw0, 0.0]
                v[field] = bad
                msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *v)
                out.append((msg, _position_refused(mask, v)))
    return out


def _vision_variants(pos0, q0) -> list[tuple[object, bool]]:
    """GPS is the position source here: a pose with NaN is refused at the handler, any other sample is not
    used (counted too). ODOMETRY in both child frames the autopilot reads."""
    out = []
    roll, pitch, yaw = _euler(q0)
    for bad in BAD:
        for field in range(6):
            v = [*pos0, roll, pitch, yaw]
            v[field] = bad
            out.append((M.MAVLink_vision_position_estimate_message(0, *v), True))
        out.append((M.MAVLink_vision_position_estimate_message(0, *pos0, roll, pitch, yaw, [bad] * 21, 0), True))
        for child in (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_LOCAL_NED):
            for field in range(13):  # x y z q0..q3 vx vy vz rollspeed pitchspeed yawspeed
                v = [*pos0, *q0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                v[field] = bad
                out.append((M.MAVLink_odometry_message(0, M.MAV_FRAME_LOCAL_NED, child, *v[:3], v[3:7], *v[7:13],
                                                       [bad] * 21, [bad] * 21, 0, 0, 0), True))
    return out


def _manual_variants() -> list[tuple[object, bool]]:
    out = []
    for axis in range(4):
        for extreme in (-32768, 32767):
            v = [0, 0, 500, 0]
            v[axis] = extreme
            out.append((M.MAVLink_manual_control_message(1, *v, 0), True))
    return out


def _param_variants(params: dict[str, tuple[float, int]]) -> list[tuple[object, bool]]:
    """Every parameter with NaN/inf as REAL32 and as INT32 (bytewise: those bit patterns are integers
    far outside every range): all refused, nothing stored."""
    out = []
    for name in params:
        for bad in BAD:
            for ptype in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32):
                out.append((M.MAVLink_param_set_message(1, 1, name.encode(), bad, ptype), True))
    return out


def _euler(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


# --------------------------------------------------------------------------- the sweep
def _segment(c: SweepClient, name: str, variants: list[tuple[object, bool]]) -> None:
    acks = _send_counted(c, name, variants)
    cmds = [m.command for m, _ in variants if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    assert sorted(a.command for a in acks) == sorted(cmds), \
        f"{name}: an ACK for every command ({len(acks)} ACKs for {len(cmds)} commands)"


def _send_counted(c: SweepClient, name: str, variants: list[tuple[object, bool]], acting: bool = False) -> list:
    """Send the variants; assert 0 handler exceptions and exactly the refusals the rule says; the ACKs.

    acting: the variants the rule accepts (NaN/inf only where the mask says "ignored") are sent one at
    a time, each flying the vehicle for at least one control step before the next (a burst would let
    the next setpoint replace it before the controllers ever saw it), the ATTITUDE_TARGET that step
    produced checked finite; the refused ones still go in bursts."""
    refused0, exc0 = c.counters()
    since = c.mark()
    if acting:
        c.send_batched(m for m, refused in variants if refused)
        for m, refused in variants:
            if not refused:
                at = c.send_acting(m)
                assert _finite(*at.q, at.body_roll_rate, at.body_pitch_rate, at.body_yaw_rate, at.thrust), \
                    f"{name}: the controllers' output went non-finite after {m}"
    else:
        c.send_batched(m for m, _ in variants)
    acks = c.messages_since(since, "COMMAND_ACK")  # all in: the last marker came after them
    refused1, exc1 = c.counters()
    assert exc1 - exc0 == 0, f"{name}: {exc1 - exc0} handler exceptions (a bug; the sitl's log has the traceback)"
    want = sum(r for _, r in variants)
    assert refused1 - refused0 == want, \
        f"{name}: {refused1 - refused0} refusals counted, the rule says {want} of {len(variants)}"
    return acks


def _sweep(c: SweepClient, state: str, pos0, q0, thrust0: float, stream: "HoverStream | None" = None) -> None:
    """stream (in flight): paused while the setpoint variants the rule accepts fly the vehicle."""
    _segment(c, "COMMAND_LONG/INT", _command_variants(COMMANDS[state], SKIP[state]))
    params0 = c.params()
    _segment(c, "PARAM_SET", _param_variants(params0))
    assert c.params() == params0, "a parameter changed"
    if stream is not None:
        stream.pause()
    # in flight: attitude and position setpoints interleaved, so that no run of attitude setpoints
    # (open loop in position) lasts long
    att = _attitude_variants(q0, thrust0)
    pos = _position_variants(pos0, _euler(q0)[2])
    _send_counted(c, "SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED", _interleave(att, pos),
                  acting=stream is not None)
    if stream is not None:
        stream.resume()
    _segment(c, "VISION_POSITION_ESTIMATE/ODOMETRY", _vision_variants(pos0, q0))
    _segment(c, "MANUAL_CONTROL", _manual_variants())


def _interleave(a: list, b: list) -> list:
    """a and b merged, a's items spread evenly through b's."""
    out: list = []
    k = 0
    for i, x in enumerate(b):
        while k < len(a) and k * len(b) <= i * len(a):
            out.append(a[k])
            k += 1
        out.append(x)
    return out + a[k:]


def _pose(c: SweepClient) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    lp = c.recv("LOCAL_POSITION_NED", 2.0)
    aq = c.recv("ATTITUDE_QUATERNION", 2.0)
    assert lp is not None and aq is not None, "no LOCAL_POSITION_NED / ATTITUDE_QUATERNION"
    return (lp.x, lp.y, lp.z), (aq.q1, aq.q2, aq.q3, aq.q4)


def _check_window(c: SweepClient, since: int, armed: bool, custom_mode: int, pos0, max_tilt_deg: float,
                  max_off_m: float) -> tuple[float, float]:
    """Every HEARTBEAT, ATTITUDE and LOCAL_POSITION_NED since ``since``: same arm state and mode,
    finite, tilt and distance from pos0 within bounds. Returns (max tilt deg, max distance m)."""
    hbs = [h for h in c.messages_since(since, "HEARTBEAT") if h.get_srcComponent() == 1]
    atts = c.messages_since(since, "ATTITUDE")
    lps = c.messages_since(since, "LOCAL_POSITION_NED")
    assert hbs and atts and lps, (len(hbs), len(atts), len(lps))
    for h in hbs:
        assert bool(h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed and h.custom_mode == custom_mode, \
            f"HEARTBEAT armed {bool(h.base_mode & 128)} mode {hex(h.custom_mode)} (want {armed}, {hex(custom_mode)})"
    assert all(_finite(a.roll, a.pitch, a.yaw, a.rollspeed, a.pitchspeed, a.yawspeed) for a in atts)
    assert all(_finite(p.x, p.y, p.z, p.vx, p.vy, p.vz) for p in lps)
    tilt = max(math.degrees(math.acos(max(-1.0, min(1.0, math.cos(a.roll) * math.cos(a.pitch))))) for a in atts)
    off = max(math.dist((p.x, p.y, p.z), pos0) for p in lps)
    assert tilt <= max_tilt_deg, f"tilt {tilt:.2f} deg > {max_tilt_deg}"
    assert off <= max_off_m, f"{off:.3f} m from where it was (> {max_off_m} m)"
    return tilt, off


# --------------------------------------------------------------------------- the three states
@pytest.mark.timeout(120)
def test_nan_inf_over_the_wire_disarmed() -> None:
    sp, c = _start()
    try:
        pos0, q0 = _pose(c)
        thrust0 = c.read_param("MPC_THR_HOVER", timeout=5.0)
        since = c.mark()
        _sweep(c, "disarmed", pos0, q0, thrust0)
        tilt, off = _check_window(c, since, False, LOITER, pos0, ON_GROUND_MAX_TILT_DEG, ON_GROUND_MAX_OFF_M)
        print(f"disarmed: max tilt {tilt:.2f} deg, max {off:.3f} m from the start")
        assert c.landed_state == M.MAV_LANDED_STATE_ON_GROUND and sp.alive()
    finally:
        _stop(sp, c)


@pytest.mark.timeout(120)
def test_nan_inf_over_the_wire_armed_on_the_ground() -> None:
    sp, c = _start()
    try:
        assert c.set_param("COM_DISARM_PRFLT", -1.0, timeout=5.0) is not None  # no auto-disarm during the sweep
        since = c.mark()
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=5.0).result == M.MAV_RESULT_ACCEPTED
        assert c.recv("HEARTBEAT", 5.0, cond=lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, since=since)
        pos0, q0 = _pose(c)
        thrust0 = c.read_param("MPC_THR_HOVER", timeout=5.0)
        since = c.mark()
        _sweep(c, "armed", pos0, q0, thrust0)
        tilt, off = _check_window(c, since, True, LOITER, pos0, ON_GROUND_MAX_TILT_DEG, ON_GROUND_MAX_OFF_M)
        print(f"armed on the ground: max tilt {tilt:.2f} deg, max {off:.3f} m from the start")
        assert c.landed_state == M.MAV_LANDED_STATE_ON_GROUND and sp.alive()
    finally:
        _stop(sp, c)


class HoverStream:
    """SET_POSITION_TARGET_LOCAL_NED at 20 Hz on the hover point (what an offboard computer streams)."""

    def __init__(self, c: SweepClient, pos, yaw: float) -> None:
        self._c, self._pos, self._yaw = c, pos, yaw
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._paused.is_set():
                self._c.send(M.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8, *self._pos, 0, 0, 0, 0, 0, 0, self._yaw, 0))
            self._stop.wait(0.05)  # not a wait: paces the setpoint stream at 20 Hz

    def pause(self) -> None:
        self._paused.set()  # takes effect before the next put: a put in flight is just one more setpoint

    def resume(self) -> None:
        self._paused.clear()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.mark.timeout(180)
def test_nan_inf_over_the_wire_hovering_in_offboard() -> None:
    sp, c = _start()
    stream = None
    try:
        assert c.set_param("MIS_TAKEOFF_ALT", HOVER_ALT_M, timeout=5.0) is not None
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=5.0).result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7), timeout=5.0).result == M.MAV_RESULT_ACCEPTED
        c.wait(lambda cl: cl.mode == "AUTO.LOITER" and cl.landed_state == M.MAV_LANDED_STATE_IN_AIR, 30.0,
               "hold after takeoff")
        wait_until(lambda: (lp := c.recv("LOCAL_POSITION_NED", 1.0)) is not None
                   and math.hypot(lp.vx, lp.vy, lp.vz) < 0.05, 20.0, "the hold settled (speed < 5 cm/s)")
        hover, q0 = _pose(c)
        stream = HoverStream(c, hover, _euler(q0)[2])
        wait_until(lambda: (a := c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                                           timeout=5.0)) is not None and a.result == M.MAV_RESULT_ACCEPTED,
                   10.0, "OFFBOARD accepted (the stream needs > 2 Hz for 0.5 s)")
        c.wait(lambda cl: cl.mode == "OFFBOARD", 5.0, "OFFBOARD")
        # a quiet hover first: the figures the bounds are set from
        quiet = c.mark()
        wait_until(lambda: len(c.messages_since(quiet, "HEARTBEAT")) >= 6, 15.0, "6 s of quiet hover")
        tilt_q, off_q = _check_window(c, quiet, True, OFFBOARD, hover, MAX_TILT_DEG, MAX_OFF_HOVER_M)
        _, q0 = _pose(c)
        thrust0 = statistics.fmean(a.thrust for a in c.messages_since(quiet, "ATTITUDE_TARGET"))  # what hovers
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_TARGET, 2000,
                         timeout=5.0).result == M.MAV_RESULT_ACCEPTED  # 500 Hz: each setpoint variant's control step is seen (send_acting)
        since = c.mark()
        t0_ms = c.t_ms
        _sweep(c, "flight", hover, q0, thrust0, stream)
        sweep_s = (c.t_ms - t0_ms) / 1e3
        after = c.mark()  # and still hovering there 3 s later (whatever the sweep left behind has acted)
        wait_until(lambda: len(c.messages_since(after, "HEARTBEAT")) >= 3, 10.0, "3 s of hover after the sweep")
        tilt, off = _check_window(c, since, True, OFFBOARD, hover, MAX_TILT_DEG, MAX_OFF_HOVER_M)
        print(f"in flight: quiet hover (6 s) max tilt {tilt_q:.2f} deg, max {off_q:.3f} m off the hover point; "
              f"the sweep ({sweep_s:.1f} s) and 3 s after: max tilt {tilt:.2f} deg, max {off:.3f} m off")
        assert c.landed_state == M.MAV_LANDED_STATE_IN_AIR and sp.alive()
        # The mode commands whose legitimate effect ends the hover, NaN/inf in each param, in this order:
        # each accepted (NaN there means "unset", inf in a param they do not read is ignored) but
        # TAKEOFF with a non-finite altitude other than NaN, which is refused.
        stream.stop()
        for cmd, mode in zip(PHASE2, ("AUTO.LOITER", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND")):
            variants = _command_variants({cmd: [_p(*([math.nan] * 7))]})
            acks = _send_counted(c, f"command {cmd}", variants)
            assert sorted((a.command, a.result == M.MAV_RESULT_ACCEPTED) for a in acks) == sorted(
                (m.command, not r) for m, r in variants), cmd
            c.wait(lambda cl: cl.mode == mode, 10.0, f"{mode} after command {cmd}")
        c.wait(lambda cl: cl.armed is False and cl.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 30.0,
               "landed and disarmed")
    finally:
        if stream is not None:
            stream.stop()
        _stop(sp, c)
