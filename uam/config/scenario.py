"""Disturbances and truth-vs-model mismatch of one run, all seeded (DESIGN.md, scenario table)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from uam.config.base import NonNegativeFloat, Section, Vec3


class ScenarioConfig(Section):
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    wind_enu_mps: Vec3 = (0.0, 0.0, 0.0)
    gust_std_mps: Annotated[float, Field(ge=0.0, le=10.0)] = 0.2
    mass_scale: Annotated[float, Field(ge=0.5, le=2.0)] = 1.0
    payload_mass_kg: Annotated[float, Field(ge=0.0, le=2.0)] = 0.3
    mocap_rate_hz: Annotated[float, Field(ge=10.0, le=1000.0)] = 100.0
    mocap_latency_ms: Annotated[float, Field(ge=0.0, le=500.0)] = 5.0
    mocap_noise_m: Annotated[float, Field(ge=0.0, le=0.1)] = 0.0005
    mocap_dropout_prob: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0  # per sample
    setpoint_latency_ms: Annotated[float, Field(ge=0.0, le=500.0)] = 10.0
    # None: the mission decides (figure8/spiral: periodic, grasp: grasp, takeoff: none).
    arm_motion: Literal["periodic", "none", "grasp"] | None = None
    imu_gyro_noise_radps: NonNegativeFloat = 0.003
    imu_accel_noise_mps2: NonNegativeFloat = 0.03
