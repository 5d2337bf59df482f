"""In-process interfaces between the simulated world and the simulated autopilot.

The SITL step loop (sitl/runner) advances the world on a fixed physics step and
hands sensor samples to the autopilot, which answers with motor commands, as
PX4 SITL does with its simulator bridge. Everything here is on the sim clock
(``t_us``) and in the autopilot's own frames: world NED, body FRD (PX4 and
JSBSim conventions). Conversions to the Zenoh side (ENU/FLU) go through
uam/frames.py only.

Motor order and spin directions follow PX4's quad-X geometry
(1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Normalized motor commands 0..1, PX4 motor order. Thrust per motor follows the
    airframe's curve (config vehicle.rotor.thrust_model_factor)."""

    t_us: int
    normalized: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class ImuSample:
    t_us: int
    accel_frd_mps2: Vec3  # specific force (what an accelerometer measures), body FRD
    gyro_frd_radps: Vec3


@dataclass(frozen=True, slots=True)
class GpsSample:
    t_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_mps: Vec3
    eph_m: float
    epv_m: float
    fix_type: int  # GPS_FIX_TYPE (3 = 3D fix)
    satellites_visible: int


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """Ground truth of the vehicle body (for sensors, logs and tests, never for control)."""

    t_us: int
    pos_ned_m: Vec3  # body reference point relative to the local origin
    vel_ned_mps: Vec3
    q_ned_frd: Quat
    body_rate_frd_radps: Vec3
    accel_ned_mps2: Vec3
    on_ground: bool


class SimBackend(Protocol):
    """One small interface for the physics backend (crazyswarm2-style)."""

    @property
    def t_us(self) -> int: ...

    def step(self, motors: MotorCommand, until_t_us: int) -> None:
        """Advance physics with these motor commands held until ``until_t_us``."""

    def truth(self) -> VehicleTruth: ...


class AutopilotModel(Protocol):
    """The simulated flight controller, driven by the SITL step loop on sim time."""

    def on_imu(self, sample: ImuSample) -> MotorCommand:
        """Run estimator + controllers for one IMU sample; return the motor commands to hold."""

    def on_gps(self, sample: GpsSample) -> None: ...

    def service_links(self, t_us: int) -> None:
        """Handle MAVLink I/O due at ``t_us`` (receive, stream telemetry)."""
