"""JSBSim rigid body of the vehicle: load, write loads and point masses, read state (SI, NED/FRD out).

JSBSim integrates the motion of the CENTRE OF MASS (its EOM location is the
CG). Measured on JSBSim 1.3.3: moving a point mass in flight leaves the CG
where it is and shifts the structure (body reference point) instead, i.e. the
translational reaction of moving arms (the paper's F_m terms) is exact by
construction; on the ground (weight on wheels) JSBSim keeps the structure and
moves the CG. Only the rotational reaction has to be injected (world.py), and
a sudden mass change (grasp, release) needs the CG moved by hand
(``shift_cg_enu``) because JSBSim would otherwise move the structure.

All property access goes through cached property nodes (about 0.05 µs each).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import jsbsim

from sitl.vehicle import airframe
from sitl.vehicle import jsbsim_units as u
from uam.config.vehicle import ArmsConfig, VehicleConfig


class JsbsimVehicle:
    def __init__(
        self,
        vehicle: VehicleConfig,
        arms: ArmsConfig,
        *,
        mass_scale: float,
        dt_s: float,
        arm_points_flu_m: list[tuple[float, float, float]],
        arm_point_masses_kg: list[float],
        initial_cg_enu_m: tuple[float, float, float],
        initial_yaw_ned_rad: float,
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="uam-sitl-airframe-")
        xml = airframe.airframe_xml(vehicle, arms, mass_scale, arm_points_flu_m, arm_point_masses_kg)
        ac_dir, planet = airframe.write_files(Path(self._tmp.name), xml, airframe.planet_xml(vehicle.gravity_mps2))
        self.aircraft_xml = xml
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        fdm.set_dt(dt_s)  # before load: filters keep the dt current at load time
        if not fdm.load_planet(str(planet), False):
            raise RuntimeError("JSBSim refused the planet file")
        if not fdm.load_model_with_paths(airframe.AIRCRAFT_NAME, str(ac_dir), str(ac_dir), str(ac_dir)):
            raise RuntimeError("JSBSim refused the generated airframe")
        fdm["simulation/gravity-model"] = 0  # GM/r^2 of the sphere above, no J2
        self.ground_radius_ft = airframe.PLANET_RADIUS_FT
        lat, lon, alt_ft = u.enu_m_to_geocentric(initial_cg_enu_m, self.ground_radius_ft)
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/lat-gc-rad"] = lat
        fdm["ic/long-gc-rad"] = lon
        fdm["ic/h-sl-ft"] = alt_ft
        fdm["ic/psi-true-rad"] = initial_yaw_ned_rad % (2.0 * math.pi)
        fdm["ic/theta-rad"] = 0.0
        fdm["ic/phi-rad"] = 0.0
        for k in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[k] = 0.0
        if not fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        self.fdm = fdm
        pm = fdm.get_property_manager()
        self._pm = pm

        def node(name: str):
            n = pm.get_node(name)
            if n is None:
                raise KeyError(f"JSBSim property {name} does not exist")
            return n

        self._node = node
        self._motor_set = [node(f"fcs/motor-cmd-{i}").set_double_value for i in range(1, 5)]
        self._motor_get = [node(f"fcs/motor-{i}").get_double_value for i in range(1, 5)]
        self._thrust_get = [node(f"fcs/thrust-{i}-lbf").get_double_value for i in range(1, 5)]
        self._wind_set = [node(f"uam/wind-{a}-fps").set_double_value for a in ("n", "e", "d")]
        node("external_reactions/disturbance/magnitude").set_double_value(1.0)
        node("external_reactions/impulse/magnitude").set_double_value(1.0)
        node("external_reactions/arms/magnitude-lbsft").set_double_value(1.0)
        self._dist_set = [node(f"external_reactions/disturbance/{a}").set_double_value for a in "xyz"]
        self._imp_set = [node(f"external_reactions/impulse/{a}").set_double_value for a in "xyz"]
        self._imp_loc_set = [node(f"external_reactions/impulse/location-{a}-in").set_double_value for a in "xyz"]
        self._arms_m_set = [node(f"external_reactions/arms/{a}").set_double_value for a in "lmn"]
        self._pm_w_set = [node(f"inertia/pointmass-weight-lbs[{i}]").set_double_value for i in range(airframe.N_POINT_MASSES)]
        self._pm_x_set = [node(f"inertia/pointmass-location-X-inches[{i}]").set_double_value for i in range(airframe.N_POINT_MASSES)]
        self._pm_y_set = [node(f"inertia/pointmass-location-Y-inches[{i}]").set_double_value for i in range(airframe.N_POINT_MASSES)]
        self._pm_z_set = [node(f"inertia/pointmass-location-Z-inches[{i}]").set_double_value for i in range(airframe.N_POINT_MASSES)]
        g = lambda name: node(name).get_double_value  # noqa: E731
        self._ecef = (g("position/ecef-x-ft"), g("position/ecef-y-ft"), g("position/ecef-z-ft"))
        self._vel = (g("velocities/v-north-fps"), g("velocities/v-east-fps"), g("velocities/v-down-fps"))
        self._euler = (g("attitude/phi-rad"), g("attitude/theta-rad"), g("attitude/psi-rad"))
        self._pqr = (g("velocities/p-rad_sec"), g("velocities/q-rad_sec"), g("velocities/r-rad_sec"))
        self._pqr_dot = (g("accelerations/pdot-rad_sec2"), g("accelerations/qdot-rad_sec2"), g("accelerations/rdot-rad_sec2"))
        self._fb = (g("forces/fbx-total-lbs"), g("forces/fby-total-lbs"), g("forces/fbz-total-lbs"))
        self._cg = (g("inertia/cg-x-in"), g("inertia/cg-y-in"), g("inertia/cg-z-in"))
        self._mass = g("inertia/mass-slugs")
        self._inertia = tuple(
            g(f"inertia/{n}-slugs_ft2") for n in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
        )
        self._wow = g("gear/wow")
        self._g = g("accelerations/gravity-ft_sec2")
        self._lat_set = node("position/lat-gc-rad").set_double_value
        self._lon_set = node("position/long-gc-rad").set_double_value
        self._alt_set = node("position/h-sl-ft").set_double_value
        self._hold_set = node("forces/hold-down").set_double_value
        self._run = fdm.run
        self._motors: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        # Per-step fast path (world.py): the 16 setters of the moving arm points in write order
        # (x0, z0, x1, z1, ...) and the rod points' 6 position setters (weights only on change).
        j0 = airframe.ARM_PM_START
        self._arm_xz_setters = tuple(
            f for j in range(j0, j0 + airframe.N_ARM_POINT_MASSES) for f in (self._pm_x_set[j], self._pm_z_set[j])
        )
        r0 = airframe.ROD_PM_START
        self._rod_pos_setters = tuple(
            f for j in (r0, r0 + 1) for f in (self._pm_x_set[j], self._pm_y_set[j], self._pm_z_set[j])
        )
        self._rod_weight_lb = None  # last written rod point weight (lbs); None: not written yet

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        self.fdm = None  # type: ignore[assignment]
        self._tmp.cleanup()

    # -------------------------------------------------------------- inputs
    def set_motors(self, normalized: tuple[float, ...]) -> None:
        if normalized != self._motors:
            s = self._motor_set
            s[0](normalized[0])
            s[1](normalized[1])
            s[2](normalized[2])
            s[3](normalized[3])
            self._motors = normalized

    def set_wind_ned_mps(self, n: float, e: float, d: float) -> None:
        s = self._wind_set
        s[0](n * u.FT_PER_M)
        s[1](e * u.FT_PER_M)
        s[2](d * u.FT_PER_M)

    def set_disturbance_enu_n(self, f_enu) -> None:
        n, e, d = u.enu_to_ned(f_enu)
        s = self._dist_set
        s[0](n * u.LBF_PER_N)
        s[1](e * u.LBF_PER_N)
        s[2](d * u.LBF_PER_N)

    def set_impulse_enu_n(self, f_enu, location_flu_m=None) -> None:
        """A LOCAL-frame force for the next run(); applied at location_flu_m if given (the new CG)."""
        if location_flu_m is not None:
            for setter, c in zip(self._imp_loc_set, u.flu_to_structural_in(location_flu_m)):
                setter(c)
        n, e, d = u.enu_to_ned(f_enu)
        s = self._imp_set
        s[0](n * u.LBF_PER_N)
        s[1](e * u.LBF_PER_N)
        s[2](d * u.LBF_PER_N)

    def set_arms_moment_frd_nm(self, l_nm: float, m_nm: float, n_nm: float) -> None:
        s = self._arms_m_set
        k = u.LBFFT_PER_NM
        s[0](l_nm * k)
        s[1](m_nm * k)
        s[2](n_nm * k)

    def set_arm_points_xz(self, xz_flu_m: list[float]) -> None:
        """The 8 moving arm point masses: x0, z0, x1, z1, ... (body FLU, m); y never changes."""
        k = u.IN_PER_M
        (sx0, sz0, sx1, sz1, sx2, sz2, sx3, sz3, sx4, sz4, sx5, sz5, sx6, sz6, sx7, sz7) = self._arm_xz_setters
        (x0, z0, x1, z1, x2, z2, x3, z3, x4, z4, x5, z5, x6, z6, x7, z7) = xz_flu_m
        sx0(-x0 * k)
        sz0(z0 * k)
        sx1(-x1 * k)
        sz1(z1 * k)
        sx2(-x2 * k)
        sz2(z2 * k)
        sx3(-x3 * k)
        sz3(z3 * k)
        sx4(-x4 * k)
        sz4(z4 * k)
        sx5(-x5 * k)
        sz5(z5 * k)
        sx6(-x6 * k)
        sz6(z6 * k)
        sx7(-x7 * k)
        sz7(z7 * k)

    def set_arm_point_y(self, index: int, y_flu_m: float) -> None:
        self._pm_y_set[airframe.ARM_PM_START + index](-y_flu_m * u.IN_PER_M)

    def set_rod_points(self, mass_each_kg: float, p0_flu_m, p1_flu_m) -> None:
        self.set_rod_points_flat(mass_each_kg, p0_flu_m[0], p0_flu_m[1], p0_flu_m[2], p1_flu_m[0], p1_flu_m[1], p1_flu_m[2])

    def set_rod_points_flat(self, mass_each_kg: float, x0: float, y0: float, z0: float, x1: float, y1: float, z1: float) -> None:
        """The rod's two point masses (kg each; body FLU, m); the weights are written only when they change."""
        k = u.IN_PER_M
        sx0, sy0, sz0, sx1, sy1, sz1 = self._rod_pos_setters
        sx0(-x0 * k)
        sy0(-y0 * k)
        sz0(z0 * k)
        sx1(-x1 * k)
        sy1(-y1 * k)
        sz1(z1 * k)
        w = mass_each_kg * u.LB_PER_KG
        if w != self._rod_weight_lb:
            self._pm_w_set[airframe.ROD_PM_START](w)
            self._pm_w_set[airframe.ROD_PM_START + 1](w)
            self._rod_weight_lb = w

    def set_hold_down(self, hold: bool) -> None:
        self._hold_set(1.0 if hold else 0.0)

    def run(self) -> None:
        self._run()

    def shift_cg_enu(self, d_enu_m) -> None:
        """Move the EOM location (the CG) by d in the world, keeping velocity and attitude."""
        c = self.cg_enu_m()
        lat, lon, alt = u.enu_m_to_geocentric((c[0] + d_enu_m[0], c[1] + d_enu_m[1], c[2] + d_enu_m[2]), self.ground_radius_ft)
        self._lat_set(lat)
        self._lon_set(lon)
        self._alt_set(alt)

    # ------------------------------------------------------------- outputs
    def cg_enu_m(self) -> tuple[float, float, float]:
        e = self._ecef
        return u.ecef_ft_to_enu_m(e[0](), e[1](), e[2](), self.ground_radius_ft)

    def cg_vel_ned_mps(self) -> tuple[float, float, float]:
        v = self._vel
        k = u.M_PER_FT
        return (v[0]() * k, v[1]() * k, v[2]() * k)

    def q_ned_frd(self) -> tuple[float, float, float, float]:
        e = self._euler
        return u.euler_ned_frd_to_quat(e[0](), e[1](), e[2]())

    def rates_frd_radps(self) -> tuple[float, float, float]:
        p = self._pqr
        return (p[0](), p[1](), p[2]())

    def rate_derivs_frd_radps2(self) -> tuple[float, float, float]:
        p = self._pqr_dot
        return (p[0](), p[1](), p[2]())

    def force_frd_n(self) -> tuple[float, float, float]:
        """Total force except gravity (rotors, friction, legs, disturbances), body FRD."""
        f = self._fb
        k = u.N_PER_LBF
        return (f[0]() * k, f[1]() * k, f[2]() * k)

    def cg_flu_m(self) -> tuple[float, float, float]:
        """Centre of mass relative to the body reference point, body FLU."""
        c = self._cg
        return u.structural_in_to_flu((c[0](), c[1](), c[2]()))

    def mass_kg(self) -> float:
        return self._mass() * u.KG_PER_SLUG

    def inertia_frd_kgm2(self) -> tuple[float, float, float, float, float, float]:
        """(Jxx, Jyy, Jzz, Jxy, Jxz, Jyz) of the matrix J about the CG, body FRD (J_xy = -I_xy)."""
        i = self._inertia
        k = u.KGM2_PER_SLUGFT2
        return (i[0]() * k, i[1]() * k, i[2]() * k, -i[3]() * k, -i[4]() * k, -i[5]() * k)

    def on_ground(self) -> bool:
        return self._wow() > 0.5

    def gravity_mps2(self) -> float:
        return self._g() * u.M_PER_FT

    def motor_states(self) -> tuple[float, ...]:
        return tuple(g() for g in self._motor_get)

    def rotor_thrusts_n(self) -> tuple[float, ...]:
        return tuple(g() * u.N_PER_LBF for g in self._thrust_get)
