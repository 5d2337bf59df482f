"""µs per 1 ms physics step of the full SITL world, its real-time factor, and RotorPy on the same flight.

World: JSBSim vehicle + both arms moving periodically (paper Experiments 1-2
style) + the rod held by both claws (grasped at the start) + gusts + every
sensor (IMU 250 Hz, mocap 100 Hz, joint state 100 Hz, GPS 10 Hz) through
SitlRunner, flown for 40 s of sim time by a small truth-fed hover controller
(the stand-in autopilot; its own time is measured and subtracted, it is not
the world's cost).

RotorPy (optional extra ``bench``): its Multirotor (crazyflie parameters, aero
on) with its SE3 controller hovering for the same 40 s at the same 1 ms step;
only ``Multirotor.step`` is timed.

Figures are medians over 1 s chunks of one run. Last line: one JSON object.
Run: ``python bench/physics_step.py [--seconds 40] [--rotorpy-seconds 40] [--profile]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bridge.msgs.types import ArmJointCommand, GripperCommand, JointCommand  # noqa: E402
from sitl.interfaces import MotorCommand  # noqa: E402
from sitl.runner import SitlRunner, SitlSinks  # noqa: E402
from uam import frames  # noqa: E402
from uam.config import config_from_mapping  # noqa: E402

HOVER_AT_GRASP = [-0.05, 0.0, 0.75]  # claws on the rod's grasp points with the arms hanging (yaw 0)


class TruthHoverController:
    """A bench stand-in for the autopilot: position PD -> thrust vector -> attitude PD -> allocation."""

    def __init__(self, world, target_enu) -> None:
        self.world = world
        self.target = np.array(target_enu, dtype=float)
        geo = world.geometry
        k = world.cfg.vehicle.rotor.yaw_moment_per_thrust_m
        # FRD rows: total thrust, then roll, pitch, yaw moments of upward rotor thrusts (r x (0, 0, -T)).
        a = np.array([[1.0] * 4, [-p[1] for p in geo.positions_frd_m], [p[0] for p in geo.positions_frd_m],
                      [s * k for s in geo.spin]])
        self.alloc = np.linalg.inv(a).tolist()
        self.cpu_s = 0.0  # wall time spent in on_imu (excluded from the world's figure)
        self.thread_s = 0.0  # the same as CPU time of this thread

    def on_imu(self, sample):
        t0 = time.perf_counter()
        k0 = time.thread_time()
        w = self.world
        tr = w.truth()
        m = w.total_mass_kg()
        p = frames.ned_to_enu(tr.pos_ned_m)
        v = frames.ned_to_enu(tr.vel_ned_mps)
        g = w.g
        ax = 4.0 * (self.target[0] - p[0]) - 3.0 * v[0]
        ay = 4.0 * (self.target[1] - p[1]) - 3.0 * v[1]
        az = 4.0 * (self.target[2] - p[2]) - 3.0 * v[2] + g
        f = (m * ax, m * ay, m * az)
        fn = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
        b3d = (f[0] / fn, f[1] / fn, f[2] / fn)
        q = frames.q_ned_frd_to_q_enu_flu(tr.q_ned_frd)
        b3 = frames.quat_rotate(q, (0.0, 0.0, 1.0))
        e_w = (b3[1] * b3d[2] - b3[2] * b3d[1], b3[2] * b3d[0] - b3[0] * b3d[2], b3[0] * b3d[1] - b3[1] * b3d[0])
        e_b = frames.quat_rotate(frames.quat_conjugate(q), e_w)  # FLU
        b1 = frames.quat_rotate(q, (1.0, 0.0, 0.0))
        yaw_err = -math.atan2(b1[1], b1[0])  # hold yaw 0 (east)
        wr = frames.frd_to_flu(tr.body_rate_frd_radps)
        tau_flu = (12.0 * e_b[0] - 1.8 * wr[0], 12.0 * e_b[1] - 1.8 * wr[1], 2.0 * yaw_err - 0.6 * wr[2])
        thrust = fn * (b3[0] * b3d[0] + b3[1] * b3d[1] + b3[2] * b3d[2])
        tau = frames.flu_to_frd(tau_flu)
        u = (thrust, tau[0], tau[1], tau[2])
        cmds = []
        for row in self.alloc:
            ti = row[0] * u[0] + row[1] * u[1] + row[2] * u[2] + row[3] * u[3]
            cmds.append(w.thrust_to_command(ti))
        self.cpu_s += time.perf_counter() - t0
        self.thread_s += time.thread_time() - k0
        return MotorCommand(t_us=sample.t_us, normalized=tuple(cmds))

    def on_gps(self, sample) -> None:
        pass

    def service_links(self, t_us: int) -> None:
        pass


def bench_world(seconds: float, profile: bool) -> dict:
    cfg = config_from_mapping({"scenario": {"initial_pos_enu_m": HOVER_AT_GRASP, "seed": 1}})
    sinks = SitlSinks(mocap=lambda m: None, joint_state=lambda m: None, clock=lambda m: None, world_status=lambda m: None)
    runner = SitlRunner(cfg, sinks=sinks)
    world = runner.world
    ctrl = TruthHoverController(world, HOVER_AT_GRASP)
    runner.autopilot = ctrl
    world.spin_up_motors(world.hover_command())
    runner.handle_gripper_command(GripperCommand(t_us=0, seq=0, right_claw_closed=True, left_claw_closed=True))
    runner.step(500_000)
    held = world.rod.state.value == "held"
    ctrl.cpu_s = 0.0
    chunk_us = 1_000_000
    steps_per_chunk = chunk_us // world.dt_us
    per_step = []
    cpu_per_step = []  # CPU time of this thread: what the wall figure would be on an idle machine
    ctrl_per_step = []
    seq = 0
    t_start = runner.t_us
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    while runner.t_us - t_start < seconds * 1e6:
        c0 = ctrl.cpu_s
        k0 = ctrl.thread_s
        w0 = time.perf_counter()
        t0 = time.thread_time()
        end = runner.t_us + chunk_us
        while runner.t_us < end:
            t = runner.t_us * 1e-6
            s = math.sin(2.0 * math.pi * 0.25 * t)
            arm = ArmJointCommand((0.5 + 0.4 * s, -0.5 - 0.3 * s, 0.5 * s))
            runner.handle_joint_command(JointCommand(t_us=runner.t_us, seq=seq, right=arm, left=arm))
            seq += 1
            runner.step(runner.t_us + 10_000)  # joint commands at 100 Hz, like a mission
        wall = time.perf_counter() - w0
        cpu = time.thread_time() - t0
        c = ctrl.cpu_s - c0
        per_step.append((wall - c) / steps_per_chunk * 1e6)
        cpu_per_step.append((cpu - (ctrl.thread_s - k0)) / steps_per_chunk * 1e6)
        ctrl_per_step.append(c / steps_per_chunk * 1e6)
    if prof is not None:
        import pstats

        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(18)
    tr = world.truth()
    result = {
        "us_per_step": statistics.median(per_step),
        "cpu_us_per_step": statistics.median(cpu_per_step),
        "controller_us_per_step": statistics.median(ctrl_per_step),
        "rod_held": held and world.rod.state.value == "held",
        "final_pos_enu_m": frames.ned_to_enu(tr.pos_ned_m),
    }
    runner.close()
    return result


def bench_rotorpy(seconds: float) -> float | None:
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.trajectories.hover_traj import HoverTraj
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    vehicle = Multirotor(quad_params)
    ctrl = SE3Control(quad_params)
    traj = HoverTraj(x0=np.array([0.0, 0.0, 1.0]))
    state = dict(vehicle.initial_state)
    state["x"] = np.array([0.0, 0.0, 1.0])
    dt = 0.001
    per_step = []
    t = 0.0
    n_chunks = int(seconds)
    for _ in range(n_chunks):
        spent = 0.0
        for _ in range(1000):
            control = ctrl.update(t, state, traj.update(t))
            t0 = time.perf_counter()
            state = vehicle.step(state, control, dt)
            spent += time.perf_counter() - t0
            t += dt
        per_step.append(spent / 1000 * 1e6)
    return statistics.median(per_step)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="sim seconds of the world flight")
    ap.add_argument("--rotorpy-seconds", type=float, default=40.0, help="sim seconds of the RotorPy flight (0: skip)")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of the world run")
    args = ap.parse_args()
    w = bench_world(args.seconds, args.profile)
    us = w["us_per_step"]
    rtf = 1000.0 / us
    print(f"world (vehicle + arms moving + rod held={w['rod_held']} + gusts + sensors): "
          f"{us:.2f} us per 1 ms step (median of 1 s chunks), real-time factor {rtf:.1f}x")
    print(f"  (stand-in controller, excluded: {w['controller_us_per_step']:.2f} us per step; final pos {w['final_pos_enu_m']})")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"  CPU time of the world per step (median of the same chunks): {w['cpu_us_per_step']:.2f} us; "
          f"load average {load:.2f} on {os.cpu_count()} cores (wall > CPU when the machine is shared)")
    rp = bench_rotorpy(args.rotorpy_seconds) if args.rotorpy_seconds > 0 else None
    speedup = None
    if rp is None:
        print("RotorPy: not run (pip install -e '.[bench]')")
    else:
        speedup = rp / us
        print(f"RotorPy Multirotor.step: {rp:.1f} us per 1 ms step; world is {speedup:.1f}x faster per step")
    print(f"targets: <= 25 us per step ({'met' if us <= 25 else 'MISSED'}), >= 40x RotorPy "
          f"({'n/a' if speedup is None else ('met' if speedup >= 40 else 'MISSED')})")
    print(json.dumps({"bench": "physics_step", "us_per_step": round(us, 3), "rtf": round(rtf, 2),
                      "rotorpy_us_per_step": None if rp is None else round(rp, 2),
                      "speedup_vs_rotorpy": None if speedup is None else round(speedup, 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
