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
        ng0, ng1, ng2 = self._g.next()
        na0, na1, na2 = self._a.next()
        sg, sa = self.gyro_noise, self.accel_noise
        gb0, gb1, gb2 = self.gyro_bias
        ab0, ab1, ab2 = self.accel_bias
        f0, f1, f2 = specific_force_frd
        w0, w1, w2 = rate_frd
        return ImuSample(
            t_us,
            (f0 + ab0 + sa * na0, f1 + ab1 + sa * na1, f2 + ab2 + sa * na2),
            (w0 + gb0 + sg * ng0, w1 + gb1 + sg * ng1, w2 + gb2 + sg * ng2),
        )
