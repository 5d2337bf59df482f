"""Qualisys-like 6-DOF motion capture: body pose and velocity, ENU/FLU, noisy, late, sometimes lost.

* Position noise: white, std scenario.mocap_noise_m per axis.
* Orientation noise: a random rotation vector (std mocap_angle_noise_rad per axis)
  applied in the body frame.
* Velocity: truth + white noise (mocap_vel_noise_mps); real pipelines filter
  differenced positions, the result is close to this.
* Dropout: with probability mocap_dropout_prob per sample the body is not
  tracked: valid=False and NaN fields, as Qualisys reports an untracked body.
* Latency: handled by the runner (a sample measured at t is published at
  t + mocap_latency_ms and stamped t_us = t, its measurement time).
"""

from __future__ import annotations

import math

from bridge.msgs.types import MocapSample
from sitl.interfaces import VehicleTruth
from sitl.rng import NormalBlocks, UniformBlocks, stream
from uam import frames
from uam.config.scenario import ScenarioConfig

_NAN3 = (math.nan, math.nan, math.nan)
_Q_NED_ENU = frames.Q_NED_ENU
_Q_FLU_FRD = frames.Q_FLU_FRD


class MocapSensor:
    def __init__(self, sc: ScenarioConfig) -> None:
        self.noise_m = sc.mocap_noise_m
        self.angle_noise_rad = sc.mocap_angle_noise_rad
        self.vel_noise_mps = sc.mocap_vel_noise_mps
        self.dropout_prob = sc.mocap_dropout_prob
        self._pos = NormalBlocks(stream(sc.seed, "mocap.position"), 3)
        self._ang = NormalBlocks(stream(sc.seed, "mocap.angle"), 3)
        self._vel = NormalBlocks(stream(sc.seed, "mocap.velocity"), 3)
        self._drop = UniformBlocks(stream(sc.seed, "mocap.dropout"))
        self.seq = 0
        self.dropouts = 0

    def measure(self, truth: VehicleTruth) -> MocapSample:
        seq = self.seq
        self.seq += 1
        # Draw every stream for every sample so a dropout does not shift later noise.
        n_p, n_a, n_v = self._pos.next(), self._ang.next(), self._vel.next()
        dropped = self._drop.next() < self.dropout_prob
        if dropped:
            self.dropouts += 1
            return MocapSample(t_us=truth.t_us, seq=seq, pos_enu_m=_NAN3, vel_enu_mps=_NAN3,
                               q_enu_flu_wxyz=(math.nan,) * 4, valid=False, residual_m=math.nan)
        # frames.ned_to_enu, q_ned_frd_to_q_enu_flu, quat_from_axis_angle, quat_multiply and
        # quat_normalize, inlined with the same arithmetic (per sample at the mocap rate).
        pn, pe, pd = truth.pos_ned_m
        vn, ve, vd = truth.vel_ned_mps
        s = self.noise_m
        np0, np1, np2 = n_p
        pos = (pe + s * np0, pn + s * np1, -pd + s * np2)
        sv = self.vel_noise_mps
        vel = (ve + sv * n_v[0], vn + sv * n_v[1], -vd + sv * n_v[2])
        # Q_NED_ENU (x) q_ned_frd (x) Q_FLU_FRD, then normalized
        aw, ax, ay, az = _Q_NED_ENU
        bw, bx, by, bz = truth.q_ned_frd
        qw = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        bw, bx, by, bz = _Q_FLU_FRD
        q = (
            qw * bw - qx * bx - qy * by - qz * bz,
            qw * bx + qx * bw + qy * bz - qz * by,
            qw * by - qx * bz + qy * bw + qz * bx,
            qw * bz + qx * by - qy * bx + qz * bw,
        )
        q = frames.quat_normalize(q)
        a = self.angle_noise_rad
        if a > 0.0:
            rv = (a * n_a[0], a * n_a[1], a * n_a[2])
            ang = math.sqrt(rv[0] ** 2 + rv[1] ** 2 + rv[2] ** 2)
            if ang > 0.0:
                q = frames.quat_normalize(frames.quat_multiply(q, frames.quat_from_axis_angle(rv, ang)))
        residual = s * math.sqrt(np0**2 + np1**2 + np2**2)
        return MocapSample(t_us=truth.t_us, seq=seq, pos_enu_m=pos, vel_enu_mps=vel, q_enu_flu_wxyz=q,
                           valid=True, residual_m=residual)
