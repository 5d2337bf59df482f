"""IMU for the autopilot: accelerometer (specific force) and gyro, body FRD, with bias and noise.

Measured at the body reference point (where the flight controller sits), so
the accelerometer feels the arms' reaction (the paper's F_m terms) and not only
thrust/mass. Bias: a constant turn-on bias per axis drawn once from
N(0, imu_*_bias); noise: white, std imu_*_noise per sample.
"""

from __future__ import annotations

from sitl.interfaces import ImuSample
from sitl.rng import NormalBlocks, stream
from uam.config.scenario import ScenarioConfig


class ImuSensor:
    def __init__(self, sc: ScenarioConfig) -> None:
        self.gyro_noise = sc.imu_gyro_noise_radps
        self.accel_noise = sc.imu_accel_noise_mps2
        gb = stream(sc.seed, "imu.gyro_bias").standard_normal(3)
        ab = stream(sc.seed, "imu.accel_bias").standard_normal(3)
        self.gyro_bias = tuple(float(x) * sc.imu_gyro_bias_radps for x in gb)
        self.accel_bias = tuple(float(x) * sc.imu_accel_bias_mps2 for x in ab)
        self._g = NormalBlocks(stream(sc.seed, "imu.gyro_noise"), 3)
        self._a = NormalBlocks(stream(sc.seed, "imu.accel_noise"), 3)

    def measure(self, t_us: int, specific_force_frd, rate_frd) -> ImuSample:
        ng, na = self._g.next(), self._a.next()
        sg, sa = self.gyro_noise, self.accel_noise
        gb, ab = self.gyro_bias, self.accel_bias
        return ImuSample(
            t_us=t_us,
            accel_frd_mps2=(
                specific_force_frd[0] + ab[0] + sa * na[0],
                specific_force_frd[1] + ab[1] + sa * na[1],
                specific_force_frd[2] + ab[2] + sa * na[2],
            ),
            gyro_frd_radps=(rate_frd[0] + gb[0] + sg * ng[0], rate_frd[1] + gb[1] + sg * ng[1], rate_frd[2] + gb[2] + sg * ng[2]),
        )
