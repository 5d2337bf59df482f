"""Experiment 3 of the paper: grasp the rod with both claws, carry it to the target stand, release it.

The flight, step by step (times on the run's clock; the paper grasps at
t ≈ 3 s and delivers at t ≈ 15 s after the task starts):

1. take off and engage the controller under test in OFFBOARD (as tracking.py);
2. arms to the grasp pose, claws open; fly above the rod, then down so that
   both claws sit on the rod's grasp points (mission.grasp_approach_s);
3. close both claws, wait mission.grasp_close_s;
4. carry: up 0.15 m, across to above the target stand, down until the rod
   is mission.release_clearance_m above it (mission.carry_s in all);
5. open the claws, wait, retreat up by mission.retreat_up_m, land.

The grasp pose comes from the arms' forward kinematics (the claws' mid-point in
the body frame at mission.grasp_joint_pos_rad) and the rod's stand position
and heading from config: the vehicle yaws so that its arms lie across the rod.
Outcome (grasped, delivered, placement error) is the world's (WorldStatus);
on hardware it is not measured and reported as null.
"""

from __future__ import annotations

import math

import numpy as np

from bridge.msgs import ArmJointCommand, JointCommand, ReferenceKind
from controller.trajectories import from_message
from missions.library import MissionAborted, Vehicle
from missions.results import GraspOutcome, RunStatus, TrackingMetrics
from missions.tracking import (
    land,
    metrics_from_history,
    move_to,
    reference,
    take_off_and_engage,
)
from sitl.manipulator.kinematics import LEFT, RIGHT, end_effector_pose
from uam.config import UamConfig

Vec3 = tuple[float, float, float]
LIFT_M = 0.15


def claw_midpoint_body_m(cfg: UamConfig) -> np.ndarray:
    q = cfg.mission.grasp_joint_pos_rad
    right, _ = end_effector_pose(cfg.arms, RIGHT, q)
    left, _ = end_effector_pose(cfg.arms, LEFT, q)
    return 0.5 * (right + left)


def grasp_vehicle_position(cfg: UamConfig, rod_centre_enu: Vec3) -> Vec3:
    """Vehicle position (yaw 0: body axes = ENU) that puts the claws' mid-point on the rod centre."""
    if abs(math.cos(cfg.payload.axis_yaw_enu_rad)) > 1e-6:
        raise MissionAborted(RunStatus.ABORTED, "the grasp mission flies at yaw 0: the rod must lie along north "
                             f"(payload.axis_yaw_enu_rad = pi/2), got {cfg.payload.axis_yaw_enu_rad}")
    mid = claw_midpoint_body_m(cfg)
    return (rod_centre_enu[0] - float(mid[0]), rod_centre_enu[1] - float(mid[1]), rod_centre_enu[2] - float(mid[2]))


def fly_grasp(v: Vehicle, cfg: UamConfig) -> tuple[GraspOutcome, TrackingMetrics | None]:
    m, p = cfg.mission, cfg.payload
    here = take_off_and_engage(v, cfg)
    q = m.grasp_joint_pos_rad
    v.send_joints(JointCommand(t_us=v.t_us, seq=1, right=ArmJointCommand(q), left=ArmJointCommand(q)))
    v.send_gripper(False, False)

    at_grasp = grasp_vehicle_position(cfg, p.start_stand_enu_m)
    above_grasp = (at_grasp[0], at_grasp[1], at_grasp[2] + LIFT_M)
    v.recording = True
    move_to(v, here, above_grasp, m.grasp_approach_s, 0.5)
    move_to(v, above_grasp, at_grasp, 1.5, 0.5)

    _grasp(v, cfg, at_grasp)

    offset = np.subtract(at_grasp, p.start_stand_enu_m)  # rod centre -> vehicle while held
    release = tuple(float(x) for x in np.add(p.target_stand_enu_m, offset) + (0.0, 0.0, m.release_clearance_m))
    above_release = (release[0], release[1], release[2] + LIFT_M)
    t_carry = v.t_us
    carry_ref = [
        (at_grasp, above_grasp, 2.0),
        (above_grasp, above_release, max(1.0, m.carry_s - 4.0)),
        (above_release, release, 2.0),
    ]
    for start, end, duration in carry_ref:
        move_to(v, start, end, duration, 0.0)
    v.hold_for(0.5)

    v.send_gripper(False, False)
    v.hold_for(1.0)
    retreat = (release[0], release[1], release[2] + m.retreat_up_m)
    move_to(v, release, retreat, 2.0, 0.5)
    v.recording = False
    land(v, cfg)

    world = v.telemetry.world
    if world is None:
        outcome = GraspOutcome(grasped=True, delivered=False, placement_error_m=None)
        tracking = None
    else:
        err = world.placement_error_m if math.isfinite(world.placement_error_m) else None
        outcome = GraspOutcome(grasped=world.grasped or any(w.grasped for w in v.history.world),
                               delivered=world.delivered, placement_error_m=err)
        # Tracking over the carry, against the piecewise reference flown.
        tracking = _carry_metrics(v, carry_ref, t_carry)
    return outcome, tracking


GRASP_ATTEMPTS = 3


def _grasp(v: Vehicle, cfg: UamConfig, at_grasp: Vec3) -> None:
    """Close the claws when the vehicle is (predicted to be) at the grasp pose; retry a miss.

    The claws take claw_open_rad / claw_speed_radps to close, during which the
    vehicle keeps moving (its hover is not still: RISE's sign term keeps it in a
    small limit cycle), so the mission closes when the position predicted at the
    end of the closing time is within half the grasp tolerance, as an operator
    watching the mocap would. A miss (WorldStatus) opens the claws and tries again.
    """
    m, arms = cfg.mission, cfg.arms
    close_s = (arms.claw_open_rad - arms.claw_closed_rad) / arms.claw_speed_radps
    tol = 0.5 * cfg.payload.grasp_tolerance_m
    for attempt in range(1, GRASP_ATTEMPTS + 1):
        start = v.now_s
        while v.now_s - start < m.grasp_close_s * 10:
            s = v.telemetry.mocap
            if s is not None and s.valid:
                pred = [s.pos_enu_m[i] + s.vel_enu_mps[i] * close_s for i in range(3)]
                if math.dist(pred, at_grasp) < tol:
                    break
            v.tick()
        v.send_gripper(True, True)
        v.hold_for(m.grasp_close_s)
        world = v.telemetry.world
        if world is None or world.grasped:
            return
        v.send_gripper(False, False)
        v.hold_for(close_s + 0.5)
    w = v.telemetry.world
    raise MissionAborted(RunStatus.ABORTED, f"grasp missed {GRASP_ATTEMPTS} times (world: {w.grasp_misses} misses, "
                         f"rod {w.payload_state})" if w else "grasp missed")


def _carry_metrics(v: Vehicle, segments, t0_us: int) -> TrackingMetrics | None:
    class Piecewise:
        def __init__(self) -> None:
            self.parts = []
            t = t0_us
            for start, end, duration in segments:
                ref = reference(ReferenceKind.MIN_JERK, t, start, end, duration)
                self.parts.append((t * 1e-6, from_message(ref)))
                t += int(round(duration * 1e6))
            self.t_end = t * 1e-6

        def sample(self, t_s: float):
            current = self.parts[0][1]
            for t_start, traj in self.parts:
                if t_s >= t_start:
                    current = traj
            return current.sample(t_s)

    pw = Piecewise()
    try:
        return metrics_from_history(v, pw, (t0_us * 1e-6, pw.t_end))  # type: ignore[arg-type]
    except ValueError:
        return None
