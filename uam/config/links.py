"""Process endpoints: SITL MAVLink links, bridge URLs, Zenoh session, data sources.

These are the only sections in which config/sitl.yaml and config/hardware.yaml
differ (a test pins that).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from uam.config.base import Port, Section


class MavlinkLinkConfig(Section):
    """One autopilot link: bound to local_port, sending to remote_port (PX4 SITL style)."""

    local_port: Port
    remote_port: Port
    remote_host: str = "127.0.0.1"


class GeodeticOrigin(Section):
    """Where local (0, 0, 0) is on Earth; PX4 SITL's default home."""

    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 47.397742
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 8.545594
    alt_m: Annotated[float, Field(ge=-500.0, le=9000.0)] = 488.0


class SitlConfig(Section):
    physics_rate_hz: Annotated[float, Field(ge=100.0, le=10_000.0)] = 1000.0
    imu_rate_hz: Annotated[float, Field(ge=250.0, le=2000.0)] = 250.0
    position_source: Literal["vision", "gps"] = "vision"
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    origin: GeodeticOrigin = GeodeticOrigin()
    gcs_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=18570, remote_port=14550)
    api_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=14580, remote_port=14540)
    onboard_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=14280, remote_port=14030)
    signing_key_hex: Annotated[str, Field(pattern=r"^[0-9a-fA-F]{64}$")] | None = None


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


class ZenohConfig(Section):
    """Zenoh session. Embedded default: peers on loopback, no router (see config/zenoh/)."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    config_file: str | None = None  # a zenoh JSON5 file; the keys above are then ignored


class SourcesConfig(Section):
    """Where world data comes from: the simulator, or hardware adapters."""

    mocap: Literal["sitl", "qualisys"] = "sitl"
    joints: Literal["sitl", "dynamixel"] = "sitl"
    clock: Literal["sim", "mocap"] = "sim"

    @model_validator(mode="after")
    def _consistent_clock(self) -> "SourcesConfig":
        if (self.mocap == "sitl") != (self.clock == "sim"):
            raise ValueError("clock must be 'sim' exactly when mocap is 'sitl' (the run's clock is the mocap's)")
        return self
