"""The bridge's vehicle services over Zenoh (arm, takeoff, mode, offboard, land, hold, params)
against the fake FCU: the commands on the wire, their retries (counted at the FCU, by their
confirmation numbers) and their timeouts, the bridge's own offboard rule."""

from __future__ import annotations

import math
import time

import pytest

from bridge.msgs import (
    ArmRequest,
    EmptyRequest,
    FcuState,
    OffboardRequest,
    ParamRequest,
    ServiceResult,
    SetModeRequest,
    TakeoffRequest,
)
from tests.bridge.conftest import K, Collector, SetpointStream, rx, wait_connected
from tests.support.wait import wait_until
from uam.transport import call_service

ARM, TAKEOFF, SET_MODE = 400, 22, 176
OFFBOARD_MODE = 6 << 16  # PX4 custom_mode: main mode 6


class CMD:  # MAVSDK's command policy, which the bridge follows (/work/shared/notes/mavlink-clients.md)
    sends, interval_s, timeout_s = 4, 0.5, 2.0


class PARAM:  # and its parameter policy
    sends, interval_s, timeout_s = 6, 0.5, 3.0


def arm_sends(fcu) -> list[int]:
    """The confirmation numbers of every arm COMMAND_LONG the fake FCU received."""
    return [o["confirmation"] for o in fcu.seen(rx("COMMAND_LONG", command=ARM))]


def test_services_arm_takeoff_offboard_land_params(stack):
    s = stack()
    sess, fcu = s["session"], s["fcu"]
    wait_connected(sess)
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
    assert r.result is ServiceResult.OK and r.mav_result == 0
    Collector(sess, K.fcu_state, FcuState).wait(lambda m: m.armed)
    r = call_service(sess, K.fcu_cmd_takeoff, TakeoffRequest(t_us=0, seq=0, altitude_m=3.0), 10)
    assert r.result is ServiceResult.OK, r.reason
    # (the FCU answered after handling them, but its stdout may reach us after the reply)
    pset = fcu.wait_for(rx("PARAM_SET"), 10, "PARAM_SET at the FCU")
    assert pset["name"] == "MIS_TAKEOFF_ALT" and pset["value"] == pytest.approx(3.0)
    tk = fcu.wait_for(rx("COMMAND_LONG", command=TAKEOFF), 10, "NAV_TAKEOFF at the FCU")
    assert math.isnan(tk["params"][6])
    # offboard without a setpoint stream: denied by the bridge, nothing sent
    r = call_service(sess, K.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=True), 10)
    assert r.result is ServiceResult.DENIED and "not streaming" in r.reason
    r = call_service(sess, K.fcu_cmd_mode, SetModeRequest(t_us=0, seq=0, mode="OFFBOARD"), 10)
    assert r.result is ServiceResult.DENIED
    # with a 20 Hz stream running (before and during the switch, as PX4 wants): accepted with the FCU's ACK
    with SetpointStream(sess, rate_hz=20):
        wait_until(lambda: len(fcu.seen(rx("SET_ATTITUDE_TARGET"))) >= 5, 10, "5 streamed setpoints at the FCU")
        r = call_service(sess, K.fcu_cmd_offboard, OffboardRequest(t_us=0, seq=0, engage=True), 10)
        assert r.result is ServiceResult.OK and r.mav_result == 0, r.reason
        Collector(sess, K.fcu_state, FcuState).wait(lambda m: m.mode == "OFFBOARD")
    # The denied requests sent nothing: up to the FCU's first heartbeat in OFFBOARD (it follows
    # the accepted command in the FCU's own output) it received one OFFBOARD DO_SET_MODE.
    fcu.wait_for(lambda o: o.get("tx") == "HEARTBEAT" and o["custom_mode"] == OFFBOARD_MODE, 10, "OFFBOARD heartbeat")
    offboard = [o for o in fcu.seen(rx("COMMAND_LONG", command=SET_MODE)) if o["params"][1] == 6]
    assert [o["confirmation"] for o in offboard] == [0]
    r = call_service(sess, K.fcu_cmd_land, EmptyRequest(t_us=0, seq=0), 10)
    assert r.result is ServiceResult.OK
    r = call_service(sess, K.fcu_cmd_hold, EmptyRequest(t_us=0, seq=0), 10)
    assert r.result is ServiceResult.OK
    # params: get float, set int (bytewise), unknown mode refused
    r = call_service(sess, K.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="COM_OF_LOSS_T"), 10)
    assert r.result is ServiceResult.OK and r.value == pytest.approx(1.0)
    r = call_service(sess, K.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="SYS_AUTOSTART", value=4002, is_int=True), 10)
    assert r.result is ServiceResult.OK and r.value == 4002
    r = call_service(sess, K.fcu_cmd_mode, SetModeRequest(t_us=0, seq=0, mode="GUIDED"), 10)
    assert r.result is ServiceResult.ERROR and "unknown PX4 mode" in r.reason
    # an unknown parameter: every request sent (counted at the FCU), then TIMEOUT
    t = time.monotonic()
    r = call_service(sess, K.fcu_cmd_param, ParamRequest(t_us=0, seq=0, name="NO_SUCH_PARAM"), 20)
    waited_s = time.monotonic() - t
    assert r.result is ServiceResult.TIMEOUT and f"after {PARAM.sends} sends" in r.reason, r.reason
    assert waited_s >= PARAM.timeout_s - 0.1  # a lower bound: load can only make it later
    reads = wait_until(lambda: (n := len(fcu.seen(rx("PARAM_REQUEST_READ", name="NO_SUCH_PARAM")))) >= PARAM.sends
                       and n, 10, f"{PARAM.sends} PARAM_REQUEST_READ at the FCU")
    assert reads == PARAM.sends


def test_command_retries_and_timeout(stack):
    s = stack(fake_args=("--drop-commands", "3", "--drop-command-id", str(ARM)))  # the first 3 sends of arm are ignored
    sess = s["session"]
    wait_connected(sess)
    t = time.monotonic()
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
    waited_s = time.monotonic() - t
    assert r.result is ServiceResult.OK, r.reason
    # answered at the 4th send: the FCU saw exactly sends 0..3 (their confirmation numbers),
    # and the answer cannot have come before the 4th send was due (a lower bound only)
    wait_until(lambda: len(arm_sends(s["fcu"])) >= 4, 10, "4 arm sends at the FCU")
    assert arm_sends(s["fcu"]) == [0, 1, 2, 3]
    assert waited_s >= 3 * CMD.interval_s - 0.1


def test_command_timeout_when_fcu_silent(stack):
    s = stack(fake_args=("--silent-commands",))
    sess = s["session"]
    wait_connected(sess)
    t = time.monotonic()
    r = call_service(sess, K.fcu_cmd_arm, ArmRequest(t_us=0, seq=0, arm=True), 10)
    waited_s = time.monotonic() - t
    assert r.result is ServiceResult.TIMEOUT and f"{CMD.sends} sends" in r.reason, r.reason
    assert waited_s >= CMD.timeout_s - 0.1  # the bridge waited its whole timeout (a lower bound)
    wait_until(lambda: len(arm_sends(s["fcu"])) >= CMD.sends, 10, f"{CMD.sends} arm sends at the FCU")
    assert arm_sends(s["fcu"]) == list(range(CMD.sends))
