"""Generates the project-owned JSBSim airframe (quad-X) and planet files from config.

The XML is written at start-up into a temporary directory so that it can never
drift from config (mass, thrust curve, drag, legs are the config's numbers).
Every unit conversion goes through jsbsim_units.

What the XML models:

* Rotors: per motor ``fcs/motor-cmd-N`` (normalized 0..1, written by the
  world) -> first-order lag (``motor_time_constant_s``) -> thrust
  T = T_max (f c^2 + (1 - f) c), f = ``thrust_model_factor`` (PX4 THR_MDL_FAC),
  a BODY force at the rotor hub along -z_FRD. PX4 quad-X order and spin:
  1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW. A CCW
  rotor's drag torque turns the body clockwise seen from above, i.e. +yaw
  about z_FRD: n = k (T1 + T2 - T3 - T4).
* Friction F_f(v) (the paper's): per world axis, linear + quadratic in the
  air-relative velocity (v - wind), as LOCAL (NED) forces at the body origin;
  the wind enters through ``uam/wind-{n,e,d}-fps``.
* Legs: four BOGEY contacts used as skids (spring, damper, friction).
* Point masses: 2 fixed (shoulder servos) + 8 moving (two per rigid arm
  segment reproduce its mass, first and second moments exactly) + 2 for the
  rod (a thin rod's inertia from two halves at +-L/(2 sqrt 3)), weights and
  positions updated at run time by the world.
* Run-time loads written by the world: ``disturbance`` (LOCAL force at the body
  origin: pulses), ``impulse`` (LOCAL force at the CG: momentum exchange when
  the rod is grasped or released), ``arms`` (BODY moment: reaction of the arms'
  motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from sitl.vehicle import jsbsim_units as u
from uam.config.vehicle import ArmsConfig, VehicleConfig

AIRCRAFT_NAME = "uam_quad"
N_FIXED_POINT_MASSES = 2
N_ARM_POINT_MASSES = 8  # 4 per arm
N_ROD_POINT_MASSES = 2
ARM_PM_START = N_FIXED_POINT_MASSES
ROD_PM_START = N_FIXED_POINT_MASSES + N_ARM_POINT_MASSES
N_POINT_MASSES = ROD_PM_START + N_ROD_POINT_MASSES


@dataclass(frozen=True, slots=True)
class RotorGeometry:
    """Hub positions (body FRD, m) and spin (+1 CCW: +yaw reaction) in PX4 order."""

    positions_frd_m: tuple[tuple[float, float, float], ...]
    spin: tuple[int, ...]


def quad_x_geometry(vehicle: VehicleConfig) -> RotorGeometry:
    if vehicle.rotor.count != 4:
        raise ValueError(f"vehicle.rotor.count = {vehicle.rotor.count}: the SITL airframe is a quad-X (count 4)")
    a = vehicle.rotor.arm_length_m / math.sqrt(2.0)
    return RotorGeometry(((a, a, 0.0), (-a, -a, 0.0), (a, -a, 0.0), (-a, a, 0.0)), (1, 1, -1, -1))


def body_mass_kg(vehicle: VehicleConfig, arms: ArmsConfig, mass_scale: float) -> float:
    """True bare-body mass: m_t * mass_scale minus both arms (the arms keep their Table I masses)."""
    m = vehicle.mass_kg * mass_scale - 2.0 * arms.mass_per_arm_kg
    if m <= 0.1:
        raise ValueError(f"vehicle.mass_kg * mass_scale leaves {m:.3f} kg for the body after both arms")
    return m


def _loc(p_flu_m, tag: str = "location", name: str | None = None) -> str:
    x, y, z = u.flu_to_structural_in(p_flu_m)
    attr = f' name="{name}"' if name else ""
    return f'<{tag}{attr} unit="IN"><x>{x:.9g}</x><y>{y:.9g}</y><z>{z:.9g}</z></{tag}>'


def _pointmass(name: str, mass_kg: float, p_flu_m) -> str:
    return (
        f'<pointmass name="{escape(name)}"><weight unit="LBS">{mass_kg * u.LB_PER_KG:.12g}</weight>'
        f"{_loc(p_flu_m)}</pointmass>"
    )


def airframe_xml(
    vehicle: VehicleConfig,
    arms: ArmsConfig,
    mass_scale: float,
    arm_points_flu_m: list[tuple[float, float, float]],
    arm_point_masses_kg: list[float],
) -> str:
    """The aircraft XML. ``arm_points_*``: the 8 moving arm point masses at the initial pose."""
    rotor = vehicle.rotor
    geo = quad_x_geometry(vehicle)
    m_body = body_mass_kg(vehicle, arms, mass_scale)
    inertia_scale = m_body / body_mass_kg(vehicle, arms, 1.0)  # heavier body, same shape
    ixx, iyy, izz = (c * inertia_scale * u.SLUGFT2_PER_KGM2 for c in vehicle.body_inertia_kgm2)
    t_max_lbf = rotor.max_thrust_n * u.LBF_PER_N
    f = rotor.thrust_model_factor
    k_yaw_ft = rotor.yaw_moment_per_thrust_m * u.FT_PER_M
    gear = vehicle.gear
    drag_lin = vehicle.drag.linear_n_per_mps  # ENU axes
    drag_quad = vehicle.drag.quadratic_n_per_mps2
    # NED axis i uses ENU coefficient index: north <- y (1), east <- x (0), down <- z (2).
    ned_axes = (("n", "north", 1), ("e", "east", 0), ("d", "down", 2))

    pm = [
        _pointmass("shoulder_right", arms.shoulder_pitch.mass_kg, arms.mount_right_flu_m),
        _pointmass("shoulder_left", arms.shoulder_pitch.mass_kg, arms.mount_left_flu_m),
    ]
    for i, (m, p) in enumerate(zip(arm_point_masses_kg, arm_points_flu_m)):
        pm.append(_pointmass(f"arm_{i}", m, p))
    for i in range(N_ROD_POINT_MASSES):
        pm.append(_pointmass(f"rod_{i}", 0.0, (0.0, 0.0, 0.0)))

    contacts = []
    s, h = gear.leg_spread_m, gear.leg_height_m
    for name, (x, y) in (("leg_fr", (s, -s)), ("leg_fl", (s, s)), ("leg_rr", (-s, -s)), ("leg_rl", (-s, s))):
        contacts.append(
            # BOGEY, not STRUCTURE: JSBSim's weight-on-wheels (and with it "keep the structure
            # in place when the mass moves on the ground") only looks at BOGEY contacts. A rolling
            # friction equal to the dynamic one makes the feet skids, not wheels.
            f'<contact type="BOGEY" name="{name}">{_loc((x, y, -h))}'
            f"<static_friction>{gear.static_friction}</static_friction>"
            f"<dynamic_friction>{gear.dynamic_friction}</dynamic_friction>"
            f"<rolling_friction>{gear.dynamic_friction}</rolling_friction>"
            "<max_steer unit=\"DEG\">0</max_steer><brake_group>NONE</brake_group><retractable>0</retractable>"
            f'<spring_coeff unit="LBS/FT">{gear.spring_n_per_m * u.LBF_PER_N * u.M_PER_FT:.9g}</spring_coeff>'
            f'<damping_coeff unit="LBS/FT/SEC">{gear.damping_n_s_per_m * u.LBF_PER_N * u.M_PER_FT:.9g}</damping_coeff>'
            "</contact>"
        )

    # Crash contacts (rotor hubs, top of the body): a tumbled vehicle rests on its frame instead of
    # sinking through the floor on its legs' springs.
    crash_points = [u.frd_to_flu(p) for p in geo.positions_frd_m] + [(0.0, 0.0, 0.10)]
    for i, p in enumerate(crash_points):
        contacts.append(
            f'<contact type="STRUCTURE" name="frame_{i}">{_loc(p)}'
            f"<static_friction>{gear.static_friction}</static_friction>"
            f"<dynamic_friction>{gear.dynamic_friction}</dynamic_friction>"
            f'<spring_coeff unit="LBS/FT">{gear.spring_n_per_m * u.LBF_PER_N * u.M_PER_FT:.9g}</spring_coeff>'
            f'<damping_coeff unit="LBS/FT/SEC">{gear.damping_n_s_per_m * u.LBF_PER_N * u.M_PER_FT:.9g}</damping_coeff>'
            "</contact>"
        )

    fcs = []
    for prop in ("uam/wind-n-fps", "uam/wind-e-fps", "uam/wind-d-fps"):
        fcs.append(f'<property value="0">{prop}</property>')
    for i in range(1, 5):
        fcs.append(f'<property value="0">fcs/motor-cmd-{i}</property>')
    fcs.append('<channel name="motors">')
    for i in range(1, 5):
        fcs.append(
            f'<lag_filter name="fcs/motor-{i}"><input>fcs/motor-cmd-{i}</input>'
            f"<c1>{1.0 / rotor.motor_time_constant_s:.12g}</c1><clipto><min>0</min><max>1</max></clipto></lag_filter>"
        )
        fcs.append(
            f'<fcs_function name="fcs/thrust-{i}-lbf"><function><product><value>{t_max_lbf:.12g}</value><sum>'
            f"<product><value>{f:.12g}</value><property>fcs/motor-{i}</property><property>fcs/motor-{i}</property></product>"
            f"<product><value>{1.0 - f:.12g}</value><property>fcs/motor-{i}</property></product>"
            "</sum></product></function></fcs_function>"
        )
    fcs.append("</channel>")
    fcs.append('<channel name="friction">')
    for short, _long, idx in ned_axes:
        dv = f"<difference><property>velocities/v-{_long}-fps</property><property>uam/wind-{short}-fps</property></difference>"
        fcs.append(
            f'<fcs_function name="fcs/drag-{short}-lbf"><function><product><value>-1</value><sum>'
            f"<product><value>{drag_lin[idx] * u.LIN_DRAG_TO_JSB:.12g}</value>{dv}</product>"
            f"<product><value>{drag_quad[idx] * u.QUAD_DRAG_TO_JSB:.12g}</value>{dv}<abs>{dv}</abs></product>"
            "</sum></product></function></fcs_function>"
        )
    fcs.append("</channel>")

    ext = []
    for i, (p_frd, _spin) in enumerate(zip(geo.positions_frd_m, geo.spin), start=1):
        p_flu = u.frd_to_flu(p_frd)
        ext.append(
            f'<force name="rotor-{i}" frame="BODY" unit="LBS"><function><property>fcs/thrust-{i}-lbf</property></function>'
            f"{_loc(p_flu)}<direction><x>0</x><y>0</y><z>-1</z></direction></force>"
        )
    yaw_terms = "".join(
        f"<product><value>{spin * k_yaw_ft:.12g}</value><property>fcs/thrust-{i}-lbf</property></product>"
        for i, spin in enumerate(geo.spin, start=1)
    )
    ext.append(
        f'<moment name="rotor-yaw" frame="BODY" unit="LBSFT"><function><sum>{yaw_terms}</sum></function>'
        "<direction><x>0</x><y>0</y><z>1</z></direction></moment>"
    )
    for short, _long, _idx in ned_axes:
        d = {"n": (1, 0, 0), "e": (0, 1, 0), "d": (0, 0, 1)}[short]
        ext.append(
            f'<force name="friction-{short}" frame="LOCAL" unit="LBS"><function><property>fcs/drag-{short}-lbf</property></function>'
            f"{_loc((0.0, 0.0, 0.0))}<direction><x>{d[0]}</x><y>{d[1]}</y><z>{d[2]}</z></direction></force>"
        )
    for name in ("disturbance", "impulse"):
        ext.append(
            f'<force name="{name}" frame="LOCAL">{_loc((0.0, 0.0, 0.0))}'
            "<direction><x>0</x><y>0</y><z>0</z></direction></force>"
        )
    ext.append('<moment name="arms" frame="BODY"><direction><x>0</x><y>0</y><z>0</z></direction></moment>')

    return f"""<?xml version="1.0"?>
<!-- Generated by sitl/vehicle/airframe.py from config; do not edit. -->
<fdm_config name="{AIRCRAFT_NAME}" version="2.0" release="BETA">
 <fileheader><author>uam-sitl</author><description>Quad-X dual-arm aerial manipulator (paper Sec. V)</description></fileheader>
 <metrics>
  <wingarea unit="FT2">1</wingarea><wingspan unit="FT">1</wingspan><chord unit="FT">1</chord>
  <htailarea unit="FT2">0</htailarea><htailarm unit="FT">0</htailarm><vtailarea unit="FT2">0</vtailarea><vtailarm unit="FT">0</vtailarm>
  {_loc((0, 0, 0), name="AERORP")}
  {_loc((0, 0, 0), name="EYEPOINT")}
  {_loc((0, 0, 0), name="VRP")}
 </metrics>
 <mass_balance>
  <ixx unit="SLUG*FT2">{ixx:.12g}</ixx><iyy unit="SLUG*FT2">{iyy:.12g}</iyy><izz unit="SLUG*FT2">{izz:.12g}</izz>
  <ixy unit="SLUG*FT2">0</ixy><ixz unit="SLUG*FT2">0</ixz><iyz unit="SLUG*FT2">0</iyz>
  <emptywt unit="LBS">{m_body * u.LB_PER_KG:.12g}</emptywt>
  {_loc((0, 0, 0), name="CG")}
  {"".join(pm)}
 </mass_balance>
 <ground_reactions>{"".join(contacts)}</ground_reactions>
 <flight_control name="fcs">{"".join(fcs)}</flight_control>
 <external_reactions>{"".join(ext)}</external_reactions>
 <aerodynamics><axis name="DRAG"/></aerodynamics>
</fdm_config>
"""


def planet_xml(gravity_mps2: float) -> str:
    """A non-rotating sphere whose surface gravity is exactly the config's g (the paper's 9.8).

    Earth's rotation (Coriolis) and WGS84 gravity would be disturbances the paper's
    model does not have; a lab-scale flight wants flat, uniform gravity.
    """
    a_ft = 20925646.32546  # WGS84 semi-major axis, only sets the curvature (negligible at lab scale)
    gm = gravity_mps2 * u.FT_PER_M * a_ft * a_ft
    return f"""<?xml version="1.0"?>
<planet name="uam-lab">
 <semimajor_axis unit="FT">{a_ft!r}</semimajor_axis>
 <semiminor_axis unit="FT">{a_ft!r}</semiminor_axis>
 <rotation_rate unit="RAD/SEC">0.0</rotation_rate>
 <GM unit="FT3/SEC2">{gm!r}</GM>
 <J2>0.0</J2>
</planet>
"""


PLANET_RADIUS_FT = 20925646.32546


def write_files(directory: Path, aircraft: str, planet: str) -> tuple[Path, Path]:
    """Write <dir>/aircraft/<name>/<name>.xml and <dir>/planet.xml; return (aircraft dir, planet path)."""
    ac_dir = directory / "aircraft"
    (ac_dir / AIRCRAFT_NAME).mkdir(parents=True, exist_ok=True)
    (ac_dir / AIRCRAFT_NAME / f"{AIRCRAFT_NAME}.xml").write_text(aircraft, encoding="utf-8")
    planet_path = directory / "planet.xml"
    planet_path.write_text(planet, encoding="utf-8")
    return ac_dir, planet_path
