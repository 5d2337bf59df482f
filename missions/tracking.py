"""Experiments 1 and 2 of the paper: track the figure-eight or the spiral while the arms move.

The flight, step by step:

1. connect, arm, take off (AUTO.TAKEOFF) to mission.takeoff_altitude_m, settle;
2. hold the current point with the controller under test, stream its setpoints
   for mission.setpoint_stream_s (PX4's rule), then switch to OFFBOARD;
3. a minimum-jerk move to the reference's start point (mission.approach_s), settle;
4. the paper's reference for mission.tracking_duration_s, the arms moving
   periodically (scenario.arm_motion, missions/arm_motion.py);
5. hold the end point, arms still, land (AUTO.LAND), wait until disarmed.

The tracking metrics cover mission.tracking_window_s after the reference
started (the engage transient is left out), on the mocap samples.
"""

from __future__ import annotations

import numpy as np

from bridge.msgs import ReferenceKind, ReferenceTrajectory
from controller.trajectories import Trajectory, from_message
from missions.arm_motion import periodic_command, still_command
from missions.library import Vehicle
from missions.results import TrackingMetrics, tracking_metrics
from uam.config import UamConfig

Vec3 = tuple[float, float, float]


def reference(kind: ReferenceKind, t0_us: int, origin: Vec3, target: Vec3 = (0.0, 0.0, 0.0), duration_s: float = 0.0,
              seq: int = 0) -> ReferenceTrajectory:
    return ReferenceTrajectory(t_us=t0_us, seq=seq, kind=kind, t0_us=t0_us, origin_enu_m=origin, target_enu_m=target,
                               duration_s=duration_s)


def start_point(kind: ReferenceKind, origin: Vec3) -> Vec3:
    """Where the paper's reference is at its own t = 0."""
    return from_message(reference(kind, 0, origin)).sample(0.0).pos_enu_m


def take_off_and_engage(v: Vehicle, cfg: UamConfig) -> Vec3:
    """Steps 1-2: airborne, the controller under test flying in OFFBOARD. Returns the hover point."""
    m = cfg.mission
    v.wait_connected()
    v.arm()
    v.takeoff(m.takeoff_altitude_m)
    v.hold_for(m.settle_s)
    here = v.telemetry.mocap.pos_enu_m if v.telemetry.mocap else (0.0, 0.0, m.takeoff_altitude_m)
    v.send_reference(reference(ReferenceKind.HOLD, v.t_us, here))
    v.hold_for(0.05)  # the reference reaches the controller before it engages
    v.engage_controller()
    v.hold_for(m.setpoint_stream_s)
    v.start_offboard()
    v.hold_for(m.settle_s)
    return here


def move_to(v: Vehicle, start: Vec3, target: Vec3, duration_s: float, settle_s: float) -> None:
    v.send_reference(reference(ReferenceKind.MIN_JERK, v.t_us, start, target, duration_s))
    v.hold_for(duration_s)
    v.send_reference(reference(ReferenceKind.HOLD, v.t_us, target))
    v.hold_for(settle_s)


def land(v: Vehicle, cfg: UamConfig) -> None:
    v.land()
    v.wait_landed()


def fly_reference(v: Vehicle, cfg: UamConfig, kind: ReferenceKind, arm_motion: str) -> tuple[TrackingMetrics, Trajectory]:
    """The whole experiment; returns the tracking metrics over the configured window and the reference flown."""
    m = cfg.mission
    here = take_off_and_engage(v, cfg)
    start = start_point(kind, m.reference_origin_enu_m)
    move_to(v, here, start, m.approach_s, m.settle_s)

    ref = reference(kind, v.t_us, m.reference_origin_enu_m)
    trajectory = from_message(ref)
    v.send_reference(ref)
    t0_s = ref.t0_us * 1e-6

    def drive_arms(veh: Vehicle) -> None:
        tau = veh.now_s - t0_s
        if arm_motion == "periodic":
            veh.send_joints(periodic_command(veh.t_us, veh.t_us // 1000, tau))

    v.recording = True
    v.set_tick_hook(drive_arms)
    v.hold_for(m.tracking_duration_s)
    v.set_tick_hook(None)
    v.recording = False
    window = (t0_s + m.tracking_window_s[0], t0_s + m.tracking_window_s[1])
    metrics = metrics_from_history(v, trajectory, window)
    v.partial_results["tracking"] = metrics  # kept even if the landing goes wrong
    v.partial_results["trajectory"] = trajectory
    end = trajectory.sample(v.now_s).pos_enu_m
    v.send_reference(reference(ReferenceKind.HOLD, v.t_us, end))
    v.send_joints(still_command(v.t_us, 0))
    v.hold_for(m.settle_s)
    land(v, cfg)
    return metrics, trajectory


def metrics_from_history(v: Vehicle, trajectory: Trajectory, window_s: tuple[float, float]) -> TrackingMetrics:
    samples = [s for s in v.history.mocap if s.valid]
    t = np.array([s.t_us * 1e-6 for s in samples])
    pos = np.array([s.pos_enu_m for s in samples])
    ref = np.array([trajectory.sample(x).pos_enu_m for x in t])
    return tracking_metrics(t, pos, ref, window_s)
