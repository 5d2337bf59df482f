"""A small rigid-body quad-X plant for closed-loop autopilot tests (not the SITL world).

NED/FRD, PX4 motor order, first-order motor lag, the airframe thrust curve,
linear+quadratic drag, a flat ground at z = 0. Semi-implicit Euler at 1 kHz.
"""

from __future__ import annotations

import math
import random

import numpy as np

from uam.frames import quat_multiply, quat_normalize, quat_rotate, quat_conjugate

from sitl.autopilot.estimator import ned_to_geodetic
from sitl.interfaces import GpsSample, ImuSample

_X = (1.0, -1.0, 1.0, -1.0)
_Y = (1.0, -1.0, -1.0, 1.0)
_S = (1.0, 1.0, -1.0, -1.0)


class QuadPlant:
    def __init__(self, vehicle, seed: int = 0, gyro_noise: float = 0.003, accel_noise: float = 0.03,
                 mass_scale: float = 1.0) -> None:
        self.v = vehicle
        self.m = vehicle.mass_kg * mass_scale
        self.g = vehicle.gravity_mps2
        self.j = np.array(vehicle.body_inertia_kgm2)
        r = vehicle.rotor
        self.fmax = r.max_thrust_n
        self.d = r.arm_length_m / math.sqrt(2.0)
        self.k = r.yaw_moment_per_thrust_m
        self.tau = r.motor_time_constant_s
        self.fac = r.thrust_model_factor
        self.lin = np.array(vehicle.drag.linear_n_per_mps)
        self.quad = np.array(vehicle.drag.quadratic_n_per_mps2)
        self.rng = random.Random(seed)
        self.gyro_noise = gyro_noise
        self.accel_noise = accel_noise
        self.t_us = 0
        self.p = np.zeros(3)
        self.vel = np.zeros(3)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.w = np.zeros(3)
        self.f = np.zeros(4)
        self.acc = np.zeros(3)
        self.on_ground = True
        self.touchdowns: list[float] = []  # vertical speed at each ground contact
        self.u = (0.0, 0.0, 0.0, 0.0)
        self.disturbance_n = np.zeros(3)
        self.gyro_bias = (0.0, 0.0, 0.0)
        self.k_ground = 3000.0
        self.c_ground = 100.0

    def step(self, dt: float) -> None:
        u = self.u
        target = np.array([self.fmax * (self.fac * x * x + (1 - self.fac) * x) for x in u])
        self.f += (target - self.f) * min(1.0, dt / self.tau)
        f = self.f
        thrust = float(f.sum())
        tx = -sum(self.d * _Y[i] * f[i] for i in range(4))
        ty = sum(self.d * _X[i] * f[i] for i in range(4))
        tz = sum(self.k * _S[i] * f[i] for i in range(4))
        f_ned = np.array(quat_rotate(self.q, (0.0, 0.0, -thrust)))
        drag = self.lin * self.vel + self.quad * self.vel * np.abs(self.vel)
        force = f_ned - drag + np.array([0.0, 0.0, self.m * self.g]) + self.disturbance_n
        w = self.w
        tau = np.array([tx, ty, tz])
        contact = self.p[2] >= 0.0
        if contact:
            # spring-damper legs (as the world's gear): the accelerometer sees the touchdown
            n = self.k_ground * self.p[2] + self.c_ground * self.vel[2]
            if n > 0.0:
                force[2] -= n
                force[0] -= self.c_ground * self.vel[0]
                force[1] -= self.c_ground * self.vel[1]
                tau = tau - 0.5 * w  # leg friction damps rotation
        acc = force / self.m
        wdot = (tau - np.cross(w, self.j * w)) / self.j
        if self.on_ground:
            if acc[2] < -1e-6:  # lifting off
                self.on_ground = False
            else:
                acc = np.zeros(3)
                self.vel[:] = 0.0
                self.w[:] = 0.0
                wdot = np.zeros(3)
        was_above = self.p[2] < 0.0
        self.vel += acc * dt
        self.p += self.vel * dt
        self.w += wdot * dt
        self.q = quat_normalize(quat_multiply(self.q, _qexp(self.w * dt)))
        if not self.on_ground and was_above and self.p[2] >= 0.0:
            self.touchdowns.append(float(self.vel[2]))
        if not self.on_ground and contact and np.linalg.norm(self.vel) < 0.02 and thrust < 0.9 * self.m * self.g:
            self.p[2] = max(self.p[2], 0.0)
            self.vel[:] = 0.0
            self.w[:] = 0.0
            acc = np.zeros(3)
            r, p, y = _euler(self.q)
            self.q = _from_yaw(y)
            self.on_ground = True
        self.acc = acc
        self.t_us += int(round(dt * 1e6))

    def imu(self) -> ImuSample:
        sf = quat_rotate(quat_conjugate(self.q), tuple(self.acc - np.array([0.0, 0.0, self.g])))
        n = self.rng.gauss
        return ImuSample(self.t_us,
                         tuple(sf[i] + n(0.0, self.accel_noise) for i in range(3)),
                         tuple(float(self.w[i]) + self.gyro_bias[i] + n(0.0, self.gyro_noise) for i in range(3)))

    def gps(self, origin, noise_m: float = 0.0, vert_noise_m: float | None = None, vel_noise_mps: float = 0.0) -> GpsSample:
        n = self.rng.gauss
        sig = (noise_m, noise_m, noise_m if vert_noise_m is None else vert_noise_m)
        pn = tuple(float(self.p[i]) + (n(0.0, sig[i]) if sig[i] else 0.0) for i in range(3))
        vn = tuple(float(self.vel[i]) + (n(0.0, vel_noise_mps) if vel_noise_mps else 0.0) for i in range(3))
        lat, lon, alt = ned_to_geodetic(pn, origin)
        return GpsSample(self.t_us, lat, lon, alt, vn, max(noise_m, 0.3), max(sig[2], 0.5), 3, 12)


def _qexp(v):
    a = float(np.linalg.norm(v))
    if a < 1e-12:
        return (1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2])
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), v[0] * s, v[1] * s, v[2] * s)


def _euler(q):
    w, x, y, z = q
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _from_yaw(yaw):
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
