"""A simulated GNSS receiver (GpsSample) around config sitl.origin, for an autopilot that wants it.

Flat-earth projection of the local NED position onto the geodetic origin
(exact to well below the noise at lab scale). White noise per axis
(gps_noise_m horizontal, gps_vert_noise_m vertical, gps_vel_noise_mps); eph/epv
report the configured stds; always a 3D fix with 12 satellites.
"""

from __future__ import annotations

import math

from sitl.interfaces import GpsSample, VehicleTruth
from sitl.rng import NormalBlocks, stream
from uam.config.scenario import ScenarioConfig
from uam.config.sitl import GeodeticOrigin

EARTH_RADIUS_M = 6378137.0


class GpsSensor:
    def __init__(self, sc: ScenarioConfig, origin: GeodeticOrigin) -> None:
        self.origin = origin
        self.h_std = sc.gps_noise_m
        self.v_std = sc.gps_vert_noise_m
        self.vel_std = sc.gps_vel_noise_mps
        self._n = NormalBlocks(stream(sc.seed, "gps.noise"), 6)
        self._cos_lat = math.cos(math.radians(origin.lat_deg))

    def measure(self, truth: VehicleTruth) -> GpsSample:
        n = self._n.next()
        p, v = truth.pos_ned_m, truth.vel_ned_mps
        north = p[0] + self.h_std * n[0]
        east = p[1] + self.h_std * n[1]
        down = p[2] + self.v_std * n[2]
        lat = self.origin.lat_deg + math.degrees(north / EARTH_RADIUS_M)
        lon = self.origin.lon_deg + math.degrees(east / (EARTH_RADIUS_M * self._cos_lat))
        return GpsSample(
            t_us=truth.t_us,
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=self.origin.alt_m - down,
            vel_ned_mps=(v[0] + self.vel_std * n[3], v[1] + self.vel_std * n[4], v[2] + self.vel_std * n[5]),
            eph_m=self.h_std,
            epv_m=self.v_std,
            fix_type=3,
            satellites_visible=12,
        )
