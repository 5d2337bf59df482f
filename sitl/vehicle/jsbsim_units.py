"""The ONE place where JSBSim's units and frames meet the project's (SI, FLU/FRD, ENU/NED).

JSBSim works in ft, lbf, slug, slug*ft^2 and inches; its XML "structural"
frame is X aft, Y right, Z up (inches), its body frame is X forward, Y right,
Z down (FRD), its LOCAL frame is NED. The project's body frame on the Zenoh
side is FLU (config arms/vehicle geometry), the autopilot side FRD; the body
<-> body and world <-> world rotations themselves live in uam/frames.py and are
only called from here.

Local world frame of the sim: the planet is a non-rotating sphere (see
airframe.py) and the run starts at latitude 0, longitude 0, where ECEF x
points up, y east and z north. ENU of the sim = (ecef_y, ecef_z, ecef_x - R)
with R the ground radius: exactly Cartesian, no geodetic trigonometry.
"""

from __future__ import annotations

import math

from uam import frames

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
IN_PER_M = 1.0 / 0.0254
M_PER_IN = 0.0254
LBF_PER_N = 0.22480894387096
N_PER_LBF = 1.0 / LBF_PER_N
KG_PER_SLUG = 14.593902937206
SLUG_PER_KG = 1.0 / KG_PER_SLUG
LB_PER_KG = 2.2046226218487757  # weight pounds JSBSim uses for masses (lbm)
KG_PER_LB = 1.0 / LB_PER_KG
NM_PER_LBFFT = N_PER_LBF * M_PER_FT
LBFFT_PER_NM = 1.0 / NM_PER_LBFFT
KGM2_PER_SLUGFT2 = KG_PER_SLUG * M_PER_FT * M_PER_FT
SLUGFT2_PER_KGM2 = 1.0 / KGM2_PER_SLUGFT2
# Drag coefficients: F_N = c_lin * v_mps -> F_lbf = c_lin * (N->lbf) * (ft/s -> m/s) * v_fps.
LIN_DRAG_TO_JSB = LBF_PER_N * M_PER_FT  # N/(m/s) -> lbf/(ft/s)
QUAD_DRAG_TO_JSB = LBF_PER_N * M_PER_FT * M_PER_FT  # N/(m/s)^2 -> lbf/(ft/s)^2


# ----------------------------------------------------- structural <-> body FLU
def flu_to_structural_in(p_flu_m) -> tuple[float, float, float]:
    """Body FLU position (m, from the body reference point) -> JSBSim structural (in)."""
    return (-p_flu_m[0] * IN_PER_M, -p_flu_m[1] * IN_PER_M, p_flu_m[2] * IN_PER_M)


def structural_in_to_flu(p_in) -> tuple[float, float, float]:
    return (-p_in[0] * M_PER_IN, -p_in[1] * M_PER_IN, p_in[2] * M_PER_IN)


def flu_to_frd(v_flu) -> tuple[float, float, float]:
    return frames.flu_to_frd(v_flu)


def frd_to_flu(v_frd) -> tuple[float, float, float]:
    return frames.frd_to_flu(v_frd)


# --------------------------------------------------------------- world frame
def ecef_ft_to_enu_m(x_ft: float, y_ft: float, z_ft: float, ground_radius_ft: float) -> tuple[float, float, float]:
    return (y_ft * M_PER_FT, z_ft * M_PER_FT, (x_ft - ground_radius_ft) * M_PER_FT)


def enu_m_to_geocentric(p_enu_m, ground_radius_ft: float) -> tuple[float, float, float]:
    """ENU (m) -> (latitude_gc_rad, longitude_rad, altitude above the sphere ft) for JSBSim setters."""
    x = ground_radius_ft + p_enu_m[2] * FT_PER_M
    y = p_enu_m[0] * FT_PER_M
    z = p_enu_m[1] * FT_PER_M
    r = math.sqrt(x * x + y * y + z * z)
    return (math.asin(z / r), math.atan2(y, x), r - ground_radius_ft)


def ned_to_enu(v_ned) -> tuple[float, float, float]:
    return frames.ned_to_enu(v_ned)


def enu_to_ned(v_enu) -> tuple[float, float, float]:
    return frames.enu_to_ned(v_enu)


def euler_ned_frd_to_quat(phi_rad: float, theta_rad: float, psi_rad: float) -> tuple[float, float, float, float]:
    """JSBSim's Euler angles (local NED, body FRD) -> q_ned_frd (w-first)."""
    return frames.euler_zyx_to_quat(phi_rad, theta_rad, psi_rad)
