"""The simulated autopilot's MAVLink links, estimator source and geodetic origin (sitl/autopilot)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from uam.config.base import Port, Section, Vec3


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


class GeofenceConfig(Section):
    """Box in local NED about the origin; a breach triggers the action in param GF_ACTION (PX4 default: hold)."""

    enabled: bool = True
    box_min_ned_m: Vec3 = (-100.0, -100.0, -50.0)
    box_max_ned_m: Vec3 = (100.0, 100.0, 10.0)

    @model_validator(mode="after")
    def _ordered(self) -> "GeofenceConfig":
        for i, axis in enumerate("ned"):
            if not self.box_min_ned_m[i] < self.box_max_ned_m[i]:
                raise ValueError(f"geofence box_min_ned_m[{i}] ({axis}) must be below box_max_ned_m[{i}]")
        return self


class SitlConfig(Section):
    physics_rate_hz: Annotated[float, Field(ge=100.0, le=10_000.0)] = 1000.0
    imu_rate_hz: Annotated[float, Field(ge=250.0, le=2000.0)] = 250.0
    position_source: Literal["vision", "gps"] = "vision"
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    origin: GeodeticOrigin = GeodeticOrigin()
    gcs_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=18570, remote_port=14550)
    api_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=14580, remote_port=14540)
    onboard_link: MavlinkLinkConfig = MavlinkLinkConfig(local_port=14280, remote_port=14030)
    # MAVLink 2 signing on every autopilot link when set (32-byte key, hex).
    signing_key_hex: Annotated[str, Field(pattern=r"^[0-9a-fA-F]{64}$")] | None = None
    geofence: GeofenceConfig = GeofenceConfig()
