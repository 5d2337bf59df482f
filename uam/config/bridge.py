"""The bridge: FCU endpoint URL, forwarded GCS/API endpoints, rates, watchdogs, signing."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator

from uam.config.base import Section


class BridgeConfig(Section):
    fcu_url: str = "udp://:14030@127.0.0.1:14280"
    gcs_urls: tuple[str, ...] = ()
    api_urls: tuple[str, ...] = ()
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    component_id: Annotated[int, Field(ge=1, le=255)] = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system_id: Annotated[int, Field(ge=1, le=255)] = 1
    target_component_id: Annotated[int, Field(ge=1, le=255)] = 1
    vision_rate_hz: Annotated[float, Field(ge=1.0, le=200.0)] = 50.0
    vision_position_std_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.005
    vision_angle_std_rad: Annotated[float, Field(gt=0.0, le=1.0)] = 0.01
    setpoint_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.3
    heartbeat_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 3.0
    stream_rates_hz: dict[str, Annotated[float, Field(ge=0.0, le=1000.0)]] = {
        "ATTITUDE_QUATERNION": 100.0,
        "LOCAL_POSITION_NED": 50.0,
        "EXTENDED_SYS_STATE": 5.0,
        "SYS_STATUS": 2.0,
        "BATTERY_STATUS": 1.0,
    }
    signing_key_hex: Annotated[str, Field(pattern=r"^[0-9a-fA-F]{64}$")] | None = None

    @field_validator("fcu_url")
    @classmethod
    def _known_scheme(cls, url: str) -> str:
        schemes = ("udp://", "udp-b://", "tcp://", "tcp-l://", "serial://")
        if not url.startswith(schemes):
            raise ValueError(f"fcu_url {url!r} must start with one of {', '.join(schemes)}")
        return url
