"""Mission steps against a scripted stand-in for the stack (in-process Zenoh: a unit test).

The stand-in serves the vehicle services and publishes the clock and FCU state;
in lockstep it publishes the next tick only after the mission acked the last,
as the sitl does. The real stack is exercised by the end-to-end tests.
"""

from __future__ import annotations

import threading
import time

import pytest

from bridge.msgs import (
    ArmRequest, Clock, FcuState, Keys, LandedState, LockstepAck, MocapSample, Pacing, ServiceReply, ServiceResult,
    TakeoffRequest,
)
from missions.library import MissionAborted, Timeouts, Vehicle
from missions.results import RunStatus
from tests.support.ports import free_port
from tests.support.wait import wait_matched
from uam.config.links import ZenohConfig
from uam.transport import Mailbox, ServiceServer, TypedPublisher, open_session


class FakeStack:
    def __init__(self, session, keys: Keys, lockstep: bool, deny_arm: bool = False, failsafe_at_s: float | None = None,
                 stall_at_s: float | None = None):
        self.keys, self.lockstep = keys, lockstep
        self.deny_arm, self.failsafe_at_s, self.stall_at_s = deny_arm, failsafe_at_s, stall_at_s
        self.armed, self.mode, self.z = False, "AUTO.LOITER", 0.0
        self.t_us, self.acks = 0, []
        self.wake = threading.Event()
        self.clock = TypedPublisher(session, keys.clock, Clock)
        self.fcu = TypedPublisher(session, keys.fcu_state, FcuState)
        self.mocap = TypedPublisher(session, keys.mocap, MocapSample)
        self.ack_box = Mailbox(session, keys.lockstep_ack, LockstepAck, wakeup=self.wake)
        self.servers = [
            ServiceServer(session, keys.fcu_cmd_arm, ArmRequest, self._arm, wakeup=self.wake),
            ServiceServer(session, keys.fcu_cmd_takeoff, TakeoffRequest, self._takeoff, wakeup=self.wake),
        ]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _arm(self, req):
        if self.deny_arm:
            return ServiceReply(t_us=self.t_us, seq=req.seq, result=ServiceResult.DENIED, reason="pre-arm check failed")
        self.armed = req.arm
        return ServiceReply(t_us=self.t_us, seq=req.seq, result=ServiceResult.OK)

    def _takeoff(self, req):
        self.mode, self.target_z = "AUTO.TAKEOFF", req.altitude_m
        return ServiceReply(t_us=self.t_us, seq=req.seq, result=ServiceResult.OK)

    def _publish_tick(self):
        t = self.t_us * 1e-6
        if self.mode == "AUTO.TAKEOFF":
            self.z = min(self.target_z, self.z + 0.01)
        if self.failsafe_at_s is not None and t >= self.failsafe_at_s:
            self.mode = "AUTO.LAND"
        self.fcu.put(FcuState(t_us=self.t_us, seq=0, connected=True, armed=self.armed, mode=self.mode,
                              landed_state=LandedState.IN_AIR if self.z > 0.05 else LandedState.ON_GROUND,
                              system_status=4, battery_voltage_v=16.0, battery_remaining_frac=0.9))
        self.mocap.put(MocapSample(t_us=self.t_us, seq=0, pos_enu_m=(0.0, 0.0, self.z), vel_enu_mps=(0.0, 0.0, 0.0),
                                   q_enu_flu_wxyz=(1.0, 0.0, 0.0, 0.0), valid=True))
        self.clock.put(Clock(t_us=self.t_us, seq=0, pacing=Pacing.LOCKSTEP, speed_factor=1.0))

    def _run(self):
        while not self.stop.is_set():
            for s in self.servers:
                s.serve_pending(self.t_us)
            if self.stall_at_s is not None and self.t_us * 1e-6 >= self.stall_at_s:
                self.wake.wait(0.01)
                self.wake.clear()
                continue
            if self.lockstep:
                self.acks += [a.t_us for a in self.ack_box.drain()]
                if not self.acks or self.acks[-1] < self.t_us - 10_000:
                    self.wake.wait(0.01)
                    self.wake.clear()
                    continue
            self._publish_tick()
            self.t_us += 10_000
            if not self.lockstep:
                time.sleep(0.001)  # not a wait: paces the stand-in's realtime clock (10 ms ticks, about 10x)


@pytest.fixture()
def sessions():
    port = free_port()
    with open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as a, \
         open_session(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",))) as b:
        yield a, b


def _run_with(sessions, **kw):
    stack_session, mission_session = sessions
    keys = Keys("t1")
    stack = FakeStack(stack_session, keys, **kw)
    vehicle = Vehicle(mission_session, keys, lockstep=kw.get("lockstep", True), timeouts=Timeouts(clock_wall_s=2.0),
                      follow_acks=())  # the stand-in has no bridge
    for pub in (stack.clock, stack.fcu, stack.mocap):  # no late-joiner delivery: publish once the mission listens
        wait_matched(pub, 10.0, f"the mission's subscriber of {pub.key}")
    stack.thread.start()
    return stack, vehicle


def _stop(stack, vehicle):
    stack.stop.set()
    stack.thread.join()
    vehicle.close()


def test_arm_and_takeoff_in_lockstep_ack_every_tick(sessions):
    stack, v = _run_with(sessions, lockstep=True)
    try:
        v.wait_connected()
        v.arm()
        v.takeoff(0.5, tolerance_m=0.02)
        assert v.telemetry.mocap.pos_enu_m[2] > 0.48
        assert stack.armed is True
        # every tick the mission saw was acked, in order, with nothing skipped
        assert stack.acks[0] == 0  # the hello before the clock started
        acked = [t for t in stack.acks if t > 0]
        assert acked == sorted(acked) and acked[-1] >= v.t_us - 20_000
        assert all(b - a == 10_000 for a, b in zip(acked, acked[1:]))
    finally:
        _stop(stack, v)


def test_a_denied_arm_aborts_with_the_reason(sessions):
    stack, v = _run_with(sessions, lockstep=True, deny_arm=True)
    try:
        v.wait_connected()
        with pytest.raises(MissionAborted) as info:
            v.arm()
        assert info.value.status is RunStatus.ABORTED and "pre-arm check failed" in info.value.reason
    finally:
        _stop(stack, v)


def test_an_unrequested_mode_change_is_reported_as_failsafe(sessions):
    stack, v = _run_with(sessions, lockstep=False, failsafe_at_s=0.5)
    try:
        v.wait_connected()
        v.arm()  # a disarmed vehicle changing mode is in no failsafe
        with pytest.raises(MissionAborted) as info:
            v.hold_for(5.0)
        assert info.value.status is RunStatus.FAILSAFE and "AUTO.LAND" in info.value.reason
    finally:
        _stop(stack, v)


def test_a_stalled_clock_is_a_timeout_not_a_hang(sessions):
    stack, v = _run_with(sessions, lockstep=False, stall_at_s=0.2)
    try:
        v.wait_connected()
        t0 = time.monotonic()
        with pytest.raises(MissionAborted) as info:
            v.hold_for(10.0)
        assert info.value.status is RunStatus.TIMEOUT
        assert time.monotonic() - t0 < 2.0 + 10.0  # a hang bound only, far above clock_wall_s
    finally:
        _stop(stack, v)


def test_a_step_that_does_not_finish_aborts_on_sim_time(sessions):
    stack, v = _run_with(sessions, lockstep=True)
    try:
        v.wait_connected()
        with pytest.raises(MissionAborted) as info:
            v.wait_until(lambda: False, 0.3, "something impossible")
        assert info.value.status is RunStatus.ABORTED and "something impossible" in info.value.reason
        assert 0.3 < v.now_s < 0.6
    finally:
        _stop(stack, v)
