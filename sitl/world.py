"""The simulated world: JSBSim vehicle + dual arm + rod + wind + force pulses, on a fixed step.

Implements sitl.interfaces.SimBackend (truth in NED/FRD). Pure: no wall time,
all randomness from scenario.seed (sitl.rng streams).

Coupling of the arms (and a held rod) to the body, per physics step:

* Mass properties: the 8 moving equivalent point masses (+2 for the rod) are
  written to JSBSim, which recomputes mass, CG and inertia.
* Translation: JSBSim integrates the CG, and in flight it keeps the CG in place
  when point masses move (measured, see jsbsim_vehicle.py), so the structure
  moves instead. With the body reference point reported as p = c - R r_c
  (r_c the CG offset in the body) this is exactly the paper's
  m_t p'' + F_m = forces, F_m = m_t R[w x (w x r) + w' x r + 2 w x r' + r'']:
  injecting F_m as an extra force would count it twice.
* Rotation: JSBSim knows nothing of the arms' own angular momentum h
  (relative to the body, about the CG). The injected body moment is
  M = -(dh/dt + w x h + dJ/dt w), discretised so that I w + h is conserved
  step to step (dJ/dt from JSBSim's inertia of the previous step).
* Grasp/release change the mass at once: the CG is moved by hand (JSBSim
  would otherwise move the structure) and the momentum exchange with the rod
  is a one-step impulse at the CG. On the legs (weight on wheels) JSBSim
  already keeps the structure in place.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.interfaces import MotorCommand, VehicleTruth
from sitl.manipulator.arms import DualArm
from sitl.payload.rod import Rod, RodState
from sitl.rng import stream
from sitl.vehicle import airframe
from sitl.vehicle import jsbsim_units as u
from sitl.vehicle.jsbsim_vehicle import JsbsimVehicle
from sitl.wind.gusts import GustModel
from sitl.wind.pulses import ForcePulses
from uam import frames
from uam.config.schema import UamConfig

class SimulationDiverged(RuntimeError):
    """The physics produced a non-finite state (never expected; reported, not hidden)."""


# A claw this far open from its closed position has let go of the rod.
_RELEASE_OPEN_RAD = 0.05


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class World:
    def __init__(self, cfg: UamConfig) -> None:
        self.cfg = cfg
        sc = cfg.scenario
        self.dt_us = int(round(1e6 / cfg.sitl.physics_rate_hz))
        self.dt = self.dt_us * 1e-6
        self.t_us = 0
        self.g = cfg.vehicle.gravity_mps2
        self.arms = DualArm(cfg.arms, self.dt, self.g)
        self.rod = Rod(cfg.payload, sc.payload_mass_kg, self.g)
        self.body_mass_kg = airframe.body_mass_kg(cfg.vehicle, cfg.arms, sc.mass_scale)
        self.geometry = airframe.quad_x_geometry(cfg.vehicle)

        # Start pose: the body reference point at initial_pos, on the legs if that is below them.
        mass = self.body_mass_kg + self.arms.mass_kg
        gear = cfg.vehicle.gear
        z_rest = gear.leg_height_m - mass * self.g / (4.0 * gear.spring_n_per_m)
        p0 = list(sc.initial_pos_enu_m)
        self.started_on_ground = p0[2] <= z_rest
        if self.started_on_ground:
            p0[2] = z_rest
        s = self.arms.S
        r_cg = (s[0] / mass, s[1] / mass, s[2] / mass)  # FLU; the bare body's CG is the origin
        q_enu_flu = frames.quat_from_axis_angle((0.0, 0.0, 1.0), sc.initial_yaw_enu_rad)
        rc = frames.quat_rotate(q_enu_flu, r_cg)
        cg0 = (p0[0] + rc[0], p0[1] + rc[1], p0[2] + rc[2])
        arm_points = [p for _, p in self.arms.point_list()[2:]]
        self.vehicle = JsbsimVehicle(
            cfg.vehicle,
            cfg.arms,
            mass_scale=sc.mass_scale,
            dt_s=self.dt,
            arm_points_flu_m=arm_points,
            arm_point_masses_kg=self.arms.point_masses_kg,
            initial_cg_enu_m=cg0,
            initial_yaw_ned_rad=frames.yaw_enu_to_ned(sc.initial_yaw_enu_rad),
        )
        self.gusts = GustModel(sc.wind_enu_mps, sc.gust_std_mps, sc.gust_time_constant_s, self.dt, stream(sc.seed, "wind.gusts"))
        self.pulses = ForcePulses(sc.force_pulses)
        self._pulse_force = (0.0, 0.0, 0.0)
        self._motors: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.bad_motor_commands = 0

        # Coupling state (FLU for the arm model, FRD for what goes into JSBSim).
        self._h_prev = (0.0, 0.0, 0.0)
        self._moment = (0.0, 0.0, 0.0)
        self._J = self.vehicle.inertia_frd_kgm2()
        self._dJ = (0.0,) * 6
        self._P_tot = (0.0, 0.0, 0.0)
        self._Pdot = (0.0, 0.0, 0.0)
        self._rod_pts_prev: tuple | None = None
        self._rod_pts: tuple | None = None
        self._rod_P = (0.0, 0.0, 0.0)
        self._rod_L = (0.0, 0.0, 0.0)
        self._pending_shift: tuple[float, float, float] | None = None
        self._impulse_on = False
        self._truth_t = -1
        self._truth: VehicleTruth | None = None
        self._specific_force = (0.0, 0.0, 0.0)
        self.events: list[tuple[int, str]] = []  # (t_us, "grasp" | "miss" | "release" | "rest:<support>")
        self._last_rod_state = self.rod.state

    def close(self) -> None:
        self.vehicle.close()

    # --------------------------------------------------------------- motors
    def set_motors(self, normalized) -> bool:
        """Hold these normalized commands (PX4 order). NaN / wrong length: ignored and counted."""
        try:
            vals = tuple(float(c) for c in normalized)
        except (TypeError, ValueError):
            self.bad_motor_commands += 1
            return False
        if len(vals) != 4 or not all(math.isfinite(c) for c in vals):
            self.bad_motor_commands += 1
            return False
        self._motors = tuple(0.0 if c < 0.0 else 1.0 if c > 1.0 else c for c in vals)
        self.vehicle.set_motors(self._motors)
        return True

    def spin_up_motors(self, normalized) -> None:
        """Start with the rotors already spun up to this command (tests, benches): JSBSim holds the
        vehicle (hold-down) while the motor lag settles; the sim clock does not advance."""
        self.set_motors(normalized)
        v = self.vehicle
        v.set_hold_down(True)
        steps = int(40.0 * self.cfg.vehicle.rotor.motor_time_constant_s / self.dt) + 1
        for _ in range(steps):
            v.run()
        v.set_hold_down(False)
        self._truth_t = -1

    def hover_command(self) -> tuple[float, float, float, float]:
        """Per-motor commands whose thrusts carry the true weight with zero moment about the CG."""
        v = self.vehicle
        w = v.mass_kg() * v.gravity_mps2()
        r = u.flu_to_frd(v.cg_flu_m())
        rotor = self.cfg.vehicle.rotor
        pos, spin = self.geometry.positions_frd_m, self.geometry.spin
        a = np.array(
            [
                [1.0] * 4,
                [p[1] - r[1] for p in pos],  # roll moment arm of an upward thrust
                [p[0] - r[0] for p in pos],  # pitch
                [float(s) * rotor.yaw_moment_per_thrust_m for s in spin],
            ]
        )
        thrusts = np.linalg.solve(a, np.array([w, 0.0, 0.0, 0.0]))
        return tuple(self.thrust_to_command(float(t)) for t in thrusts)  # type: ignore[return-value]

    def thrust_to_command(self, thrust_n: float) -> float:
        """Inverse of the rotor curve T = T_max (f c^2 + (1 - f) c)."""
        rotor = self.cfg.vehicle.rotor
        tau = min(1.0, max(0.0, thrust_n / rotor.max_thrust_n))
        f = rotor.thrust_model_factor
        if f <= 0.0:
            return tau
        return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * tau)) / (2.0 * f)

    # ----------------------------------------------------------- arms, claws
    def command_arm(self, side: int, joint_pos_rad, max_vel_radps: float = 0.0) -> bool:
        return self.arms.command_arm(side, joint_pos_rad, max_vel_radps)

    def command_claws(self, right_closed: bool, left_closed: bool) -> None:
        self.arms.command_claws(right_closed, left_closed)

    # ----------------------------------------------------------------- step
    def step(self, motors: MotorCommand, until_t_us: int) -> None:
        """SimBackend: hold ``motors`` until ``until_t_us``."""
        self.set_motors(motors.normalized)
        while self.t_us < until_t_us:
            self.step_once()

    def step_once(self) -> None:
        arms, rod, veh = self.arms, self.rod, self.vehicle
        changed = arms.step()
        rod_changed = False
        if rod.state != RodState.HELD:
            if arms.claw_just_closed and arms.claw_closed(0) and arms.claw_closed(1):
                rod_changed = self._try_grasp()
        else:
            closed = self.cfg.arms.claw_closed_rad
            if arms.claw[0] - closed > _RELEASE_OPEN_RAD or arms.claw[1] - closed > _RELEASE_OPEN_RAD:
                self._release()
                rod_changed = True
            elif changed:
                self._update_held_rod()
            elif self._rod_P != (0.0, 0.0, 0.0) or self._rod_L != (0.0, 0.0, 0.0):
                self._rod_P = self._rod_L = (0.0, 0.0, 0.0)  # arms (and rod) at rest in the body
                rod_changed = True
        if not (changed or rod_changed):
            self._Pdot = (0.0, 0.0, 0.0)
        if changed or rod_changed or self._moment != (0.0, 0.0, 0.0) or self._dJ != (0.0,) * 6:
            self._apply_reaction_moment(changed or rod_changed)
        if self.gusts.active:
            w = self.gusts.step()
            veh.set_wind_ned_mps(w[1], w[0], -w[2])
        if self.pulses:
            f = self.pulses.force_enu_n(self.t_us)
            if f != self._pulse_force:
                veh.set_disturbance_enu_n(f)
                self._pulse_force = f
        if changed:
            veh.set_arm_points_xz(arms.xz)
        veh.run()
        if self._pending_shift is not None:
            veh.shift_cg_enu(self._pending_shift)
            self._pending_shift = None
        if self._impulse_on:
            veh.set_impulse_enu_n((0.0, 0.0, 0.0), location_flu_m=None)
            self._impulse_on = False
        if changed or rod_changed:
            j_new = veh.inertia_frd_kgm2()
            self._dJ = (0.0,) * 6 if rod_changed else tuple(a - b for a, b in zip(j_new, self._J))
            self._J = j_new
        elif self._dJ != (0.0,) * 6:
            self._dJ = (0.0,) * 6
        if rod.state == RodState.FALLING:
            rod.step(self.dt)
        if rod.state != self._last_rod_state:
            if rod.state == RodState.RESTING:
                self.events.append((self.t_us + self.dt_us, f"rest:{rod.support}"))
            self._last_rod_state = rod.state
        self.t_us += self.dt_us
        self._truth_t = -1

    # ------------------------------------------------------ coupling moment
    def _apply_reaction_moment(self, geometry_changed: bool) -> None:
        arms = self.arms
        m_tot = self.body_mass_kg + arms.mass_kg
        # h at t + 2 dt from the arms' lead state (see DualArm); the rod rides on the public state.
        sx, sy, sz = arms.S_next
        px, py, pz = arms.P_next
        lx, ly, lz = arms.L_next
        qx, qy, qz = arms.P  # public momentum, for the CG velocity in truth()
        if self._rod_pts is not None:
            m = self.rod.mass_kg
            a, b = self._rod_pts
            m_tot += m
            sx += 0.5 * m * (a[0] + b[0])
            sy += 0.5 * m * (a[1] + b[1])
            sz += 0.5 * m * (a[2] + b[2])
            rp, rl = self._rod_P, self._rod_L
            px += rp[0]
            py += rp[1]
            pz += rp[2]
            lx += rl[0]
            ly += rl[1]
            lz += rl[2]
            qx += rp[0]
            qy += rp[1]
            qz += rp[2]
        if geometry_changed:
            pt = self._P_tot
            inv = 1.0 / self.dt
            self._Pdot = ((qx - pt[0]) * inv, (qy - pt[1]) * inv, (qz - pt[2]) * inv)
            self._P_tot = (qx, qy, qz)
        else:
            self._Pdot = (0.0, 0.0, 0.0)
        # Internal angular momentum about the system CG: sum m s x s' - (S x P) / M (body FLU).
        inv_m = 1.0 / m_tot
        hx = lx - (sy * pz - sz * py) * inv_m
        hy = ly - (sz * px - sx * pz) * inv_m
        hz = lz - (sx * py - sy * px) * inv_m
        h = (hx, -hy, -hz)  # FRD
        hp = self._h_prev
        w = self.vehicle.rates_frd_radps()
        dj = self._dJ
        inv_dt = 1.0 / self.dt
        # dJ/dt w with J symmetric: (Jxx, Jyy, Jzz, Jxy, Jxz, Jyz).
        jw = (
            (dj[0] * w[0] + dj[3] * w[1] + dj[4] * w[2]) * inv_dt,
            (dj[3] * w[0] + dj[1] * w[1] + dj[5] * w[2]) * inv_dt,
            (dj[4] * w[0] + dj[5] * w[1] + dj[2] * w[2]) * inv_dt,
        )
        wxh = _cross(w, hp)
        m_frd = (
            -((h[0] - hp[0]) * inv_dt + wxh[0] + jw[0]),
            -((h[1] - hp[1]) * inv_dt + wxh[1] + jw[1]),
            -((h[2] - hp[2]) * inv_dt + wxh[2] + jw[2]),
        )
        if m_frd != self._moment:
            self.vehicle.set_arms_moment_frd_nm(*m_frd)
            self._moment = m_frd
        self._h_prev = h

    @property
    def reaction_moment_frd_nm(self) -> tuple[float, float, float]:
        return self._moment

    # ------------------------------------------------------------------ rod
    def _rod_points_body(self) -> tuple[tuple, tuple, tuple, tuple]:
        cr, cl = self.arms.claw_point_flu(0), self.arms.claw_point_flu(1)
        centre, axis = self.rod.held_pose_body(cr, cl)
        d = self.rod.inertia_half_span_m
        a = (centre[0] - d * axis[0], centre[1] - d * axis[1], centre[2] - d * axis[2])
        b = (centre[0] + d * axis[0], centre[1] + d * axis[1], centre[2] + d * axis[2])
        return a, b, centre, axis

    def _update_held_rod(self) -> None:
        a, b, _, _ = self._rod_points_body()
        prev = self._rod_pts if self._rod_pts is not None else (a, b)
        half = 0.5 * self.rod.mass_kg
        inv_dt = 1.0 / self.dt
        va = ((a[0] - prev[0][0]) * inv_dt, (a[1] - prev[0][1]) * inv_dt, (a[2] - prev[0][2]) * inv_dt)
        vb = ((b[0] - prev[1][0]) * inv_dt, (b[1] - prev[1][1]) * inv_dt, (b[2] - prev[1][2]) * inv_dt)
        self._rod_P = (half * (va[0] + vb[0]), half * (va[1] + vb[1]), half * (va[2] + vb[2]))
        la, lb = _cross(a, va), _cross(b, vb)
        self._rod_L = (half * (la[0] + lb[0]), half * (la[1] + lb[1]), half * (la[2] + lb[2]))
        self._rod_pts = (a, b)
        self.vehicle.set_rod_points(half, a, b)

    def _body_pose_enu(self):
        """(p_body ENU, q_enu_flu, v_body ENU, w FLU) at the current state."""
        tr = self.truth()
        return (
            frames.ned_to_enu(tr.pos_ned_m),
            frames.q_ned_frd_to_q_enu_flu(tr.q_ned_frd),
            frames.ned_to_enu(tr.vel_ned_mps),
            frames.frd_to_flu(tr.body_rate_frd_radps),
        )

    def _to_world(self, p_b, q, s_flu):
        r = frames.quat_rotate(q, s_flu)
        return (p_b[0] + r[0], p_b[1] + r[1], p_b[2] + r[2])

    def _try_grasp(self) -> bool:
        p_b, q, v_b, _w = self._body_pose_enu()
        cr_b, cl_b = self.arms.claw_point_flu(0), self.arms.claw_point_flu(1)
        ok = self.rod.try_grasp(self._to_world(p_b, q, cr_b), self._to_world(p_b, q, cl_b))
        if not ok:
            self.events.append((self.t_us, "miss"))
            return False
        qc = frames.quat_conjugate(q)
        c = self.rod.centre_enu
        centre_b = frames.quat_rotate(qc, (c[0] - p_b[0], c[1] - p_b[1], c[2] - p_b[2]))
        axis_b = frames.quat_rotate(qc, self.rod.axis_enu)
        self.rod.attach(centre_b, axis_b, cr_b, cl_b)
        self._rod_pts = None
        self._update_held_rod()
        self._rod_P = (0.0, 0.0, 0.0)  # the first held step: no relative motion yet
        self._rod_L = (0.0, 0.0, 0.0)
        self._mass_event(+1.0, c, (0.0, 0.0, 0.0), centre_b)
        self.events.append((self.t_us, "grasp"))
        return True

    def _release(self) -> None:
        p_b, q, v_b, w = self._body_pose_enu()
        _, _, centre_b, axis_b = self._rod_points_body()
        centre = self._to_world(p_b, q, centre_b)
        axis = frames.quat_rotate(q, axis_b)
        rel = _cross(w, centre_b)
        pv = self._rod_P
        m = self.rod.mass_kg
        rel = (rel[0] + pv[0] / m, rel[1] + pv[1] / m, rel[2] + pv[2] / m)
        rv = frames.quat_rotate(q, rel)
        vel = (v_b[0] + rv[0], v_b[1] + rv[1], v_b[2] + rv[2])
        self.rod.release(centre, axis, vel)
        self._mass_event(-1.0, centre, vel, centre_b)
        self._rod_pts = None
        self._rod_P = self._rod_L = (0.0, 0.0, 0.0)
        self.vehicle.set_rod_points(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.events.append((self.t_us, "release"))

    def _mass_event(self, sign: float, rod_centre_enu, rod_vel_enu, rod_centre_body) -> None:
        """Grasp (+1) or release (-1) of the rod: keep the structure and the total momentum."""
        veh = self.vehicle
        m_r = self.rod.mass_kg
        m_old = veh.mass_kg()
        m_new = m_old + sign * m_r
        c_old = veh.cg_enu_m()
        v_old = frames.ned_to_enu(veh.cg_vel_ned_mps())
        c_new = tuple((m_old * c_old[i] + sign * m_r * rod_centre_enu[i]) / m_new for i in range(3))
        if not veh.on_ground():  # on the legs JSBSim keeps the structure itself
            self._pending_shift = (c_new[0] - c_old[0], c_new[1] - c_old[1], c_new[2] - c_old[2])
        # Momentum: grasp  (m_old v_old + m_r v_rod) = m_new v_new,
        #           release m_old v_old = m_new v_new + m_r v_rod; JSBSim keeps v_old.
        dv = tuple(sign * m_r * (rod_vel_enu[i] - v_old[i]) / m_new for i in range(3))
        f = tuple(m_new * dv[i] / self.dt for i in range(3))
        r_old = veh.cg_flu_m()
        loc = tuple((m_old * r_old[i] + sign * m_r * rod_centre_body[i]) / m_new for i in range(3))
        veh.set_impulse_enu_n(f, location_flu_m=loc)
        self._impulse_on = True

    # ---------------------------------------------------------------- truth
    def truth(self) -> VehicleTruth:
        """Body reference point (not the CG) in NED/FRD, at the current t_us."""
        if self._truth_t == self.t_us and self._truth is not None:
            return self._truth
        v = self.vehicle
        c = frames.enu_to_ned(v.cg_enu_m())
        if not (math.isfinite(c[0]) and math.isfinite(c[1]) and math.isfinite(c[2])):
            raise SimulationDiverged(f"non-finite vehicle position at t = {self.t_us * 1e-6:.3f} s")
        q = v.q_ned_frd()
        r = u.flu_to_frd(v.cg_flu_m())
        m = v.mass_kg()
        p_tot = self._P_tot
        rd = u.flu_to_frd((p_tot[0] / m, p_tot[1] / m, p_tot[2] / m))
        pd = self._Pdot
        rdd = u.flu_to_frd((pd[0] / m, pd[1] / m, pd[2] / m))
        w = v.rates_frd_radps()
        wd = v.rate_derivs_frd_radps2()
        rr = frames.quat_rotate(q, r)
        pos = (c[0] - rr[0], c[1] - rr[1], c[2] - rr[2])
        wxr = _cross(w, r)
        rel_v = frames.quat_rotate(q, (wxr[0] + rd[0], wxr[1] + rd[1], wxr[2] + rd[2]))
        vc = v.cg_vel_ned_mps()
        vel = (vc[0] - rel_v[0], vc[1] - rel_v[1], vc[2] - rel_v[2])
        f = v.force_frd_n()
        a1 = _cross(wd, r)
        a2 = _cross(w, wxr)
        a3 = _cross(w, rd)
        sf = tuple(f[i] / m - (a1[i] + a2[i] + 2.0 * a3[i] + rdd[i]) for i in range(3))
        self._specific_force = sf
        acc_b = frames.quat_rotate(q, sf)
        g = v.gravity_mps2()
        acc = (acc_b[0], acc_b[1], acc_b[2] + g)
        self._truth = VehicleTruth(
            t_us=self.t_us,
            pos_ned_m=pos,
            vel_ned_mps=vel,
            q_ned_frd=q,
            body_rate_frd_radps=w,
            accel_ned_mps2=acc,
            on_ground=v.on_ground(),
        )
        self._truth_t = self.t_us
        return self._truth

    def specific_force_frd_mps2(self) -> tuple[float, float, float]:
        """What an ideal accelerometer at the body reference point reads (call after truth())."""
        self.truth()
        return self._specific_force

    def cg_enu_m(self) -> tuple[float, float, float]:
        return self.vehicle.cg_enu_m()

    def total_mass_kg(self) -> float:
        return self.vehicle.mass_kg()

    @property
    def motors(self) -> tuple[float, ...]:
        return self._motors
