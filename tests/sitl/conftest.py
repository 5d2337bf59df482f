"""Shared helpers for the SITL world tests: quiet configs (no wind, no noise) and world runners."""

from __future__ import annotations

from typing import Any

import pytest

from uam.config import config_from_mapping


def quiet_cfg(**sections: Any):
    """Defaults with every disturbance and sensor noise off; ``sections`` deep-merge on top."""
    base: dict[str, Any] = {
        "scenario": {
            "gust_std_mps": 0.0,
            "wind_enu_mps": [0.0, 0.0, 0.0],
            "mocap_noise_m": 0.0,
            "mocap_angle_noise_rad": 0.0,
            "mocap_vel_noise_mps": 0.0,
            "imu_gyro_noise_radps": 0.0,
            "imu_accel_noise_mps2": 0.0,
            "imu_gyro_bias_radps": 0.0,
            "imu_accel_bias_mps2": 0.0,
            "gps_noise_m": 0.0,
            "gps_vert_noise_m": 0.0,
            "gps_vel_noise_mps": 0.0,
        }
    }
    for name, values in sections.items():
        base.setdefault(name, {})
        base[name].update(values)
    return config_from_mapping(base)


NO_DRAG = {"drag": {"linear_n_per_mps": [0.0, 0.0, 0.0], "quadratic_n_per_mps2": [0.0, 0.0, 0.0]}}


@pytest.fixture
def make_world():
    from sitl.world import World

    worlds = []

    def make(cfg):
        w = World(cfg)
        worlds.append(w)
        return w

    yield make
    for w in worlds:
        w.close()
