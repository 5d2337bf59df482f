"""Disturbances and truth-vs-model mismatch of one run, all seeded (DESIGN.md, scenario table)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from uam.config.base import NonNegativeFloat, Section, Vec3


class ForcePulse(Section):
    """An external push on the body (world ENU) from t_start_s for duration_s."""

    t_start_s: NonNegativeFloat
    duration_s: Annotated[float, Field(gt=0.0, le=3600.0)]
    force_enu_n: Vec3


class ScenarioConfig(Section):
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    wind_enu_mps: Vec3 = (0.0, 0.0, 0.0)
    gust_std_mps: Annotated[float, Field(ge=0.0, le=10.0)] = 0.2
    # Correlation time of the gusts (first-order Dryden / Gauss-Markov form, per world axis).
    gust_time_constant_s: Annotated[float, Field(gt=0.0, le=600.0)] = 1.0
    force_pulses: tuple[ForcePulse, ...] = ()
    # Where the run starts: body reference point (ENU) and heading. A z below the resting height
    # on the legs puts the vehicle on the ground.
    initial_pos_enu_m: Vec3 = (0.0, 0.0, 0.0)
    initial_yaw_enu_rad: Annotated[float, Field(ge=-7.0, le=7.0)] = 0.0
    mass_scale: Annotated[float, Field(ge=0.5, le=2.0)] = 1.0
    payload_mass_kg: Annotated[float, Field(ge=0.0, le=2.0)] = 0.3
    mocap_rate_hz: Annotated[float, Field(ge=10.0, le=1000.0)] = 100.0
    mocap_latency_ms: Annotated[float, Field(ge=0.0, le=500.0)] = 5.0
    mocap_noise_m: Annotated[float, Field(ge=0.0, le=0.1)] = 0.0005
    mocap_dropout_prob: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0  # per sample
    mocap_angle_noise_rad: Annotated[float, Field(ge=0.0, le=0.5)] = 0.001  # rotation-vector std per axis
    mocap_vel_noise_mps: Annotated[float, Field(ge=0.0, le=1.0)] = 0.005
    joint_state_rate_hz: Annotated[float, Field(ge=1.0, le=1000.0)] = 100.0
    setpoint_latency_ms: Annotated[float, Field(ge=0.0, le=500.0)] = 10.0
    # None: the mission decides (figure8/spiral: periodic, grasp: grasp, takeoff: none).
    arm_motion: Literal["periodic", "none", "grasp"] | None = None
    imu_gyro_noise_radps: NonNegativeFloat = 0.003  # white noise std per sample
    imu_accel_noise_mps2: NonNegativeFloat = 0.03
    imu_gyro_bias_radps: NonNegativeFloat = 0.001  # std of the constant turn-on bias per axis
    imu_accel_bias_mps2: NonNegativeFloat = 0.02
    gps_rate_hz: Annotated[float, Field(ge=1.0, le=50.0)] = 10.0
    gps_noise_m: NonNegativeFloat = 0.3  # horizontal std per axis
    gps_vert_noise_m: NonNegativeFloat = 0.5
    gps_vel_noise_mps: NonNegativeFloat = 0.05
