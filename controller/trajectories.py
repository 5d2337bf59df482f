"""Reference trajectories p_d(t) with their first three derivatives.

Figure-eight and spiral are the paper's Experiment 1 and 2 formulas exactly as
printed (Section "Hardware Experimental Validation"), shifted by an origin so
that the same shape can be flown anywhere; with origin (0, 0, 0) they are the
paper's numbers. The controller needs p_d, ṗ_d, p̈_d (e1, e2, x_d, ẋ_d and the
m_t p̈_d feed-forward); p⃛_d is returned as well because ẍ_d-dependent terms and
smoothness checks use it.

Every trajectory is a pure function of time: ``sample(t_s)`` on the run's
clock, with the trajectory's own time τ = t_s − t0_s. Before t0 the reference
holds its τ = 0 point with zero derivatives: the vehicle waits there (hovering)
until the reference starts, as in the paper's experiments.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from bridge.msgs.types import ReferenceKind, ReferenceTrajectory
from controller.errors import TrajectoryError

Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class ReferenceSample(NamedTuple):
    """p_d and its derivatives at one instant, world ENU (a NamedTuple: one per control update)."""

    pos_enu_m: Vec3
    vel_enu_mps: Vec3
    acc_enu_mps2: Vec3
    jerk_enu_mps3: Vec3
    yaw_enu_rad: float = 0.0


def _check_vec(name: str, v: Vec3) -> Vec3:
    if len(v) != 3 or not all(math.isfinite(c) for c in v):
        raise TrajectoryError(f"{name} must be three finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _check_scalar(name: str, x: float) -> float:
    if not math.isfinite(x):
        raise TrajectoryError(f"{name} must be finite, got {x!r}")
    return float(x)


# --------------------------------------------------------- paper formulas
def figure8_paper(tau_s: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """Experiment 1: x = 0.5 sin(π t/10), y = sin(π t/20 + π), z = 0.65 + 0.1 sin(π t/20 + π)."""
    wx = math.pi / 10.0
    wy = math.pi / 20.0
    sx, cx = math.sin(wx * tau_s), math.cos(wx * tau_s)
    sy, cy = math.sin(wy * tau_s + math.pi), math.cos(wy * tau_s + math.pi)
    p = (0.5 * sx, sy, 0.65 + 0.1 * sy)
    v = (0.5 * wx * cx, wy * cy, 0.1 * wy * cy)
    a = (-0.5 * wx**2 * sx, -(wy**2) * sy, -0.1 * wy**2 * sy)
    j = (-0.5 * wx**3 * cx, -(wy**3) * cy, -0.1 * wy**3 * cy)
    return p, v, a, j


def spiral_paper(tau_s: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """Experiment 2: x = (t+5)/80 sin(π t/20 + π/4), y = (t+5)/80 cos(π t/20 + π/4), z = 0.65 + 0.1 sin(π t/10 + π/2)."""
    w = math.pi / 20.0
    wz = math.pi / 10.0
    g = (tau_s + 5.0) / 80.0  # radius; g' = 1/80, g'' = 0
    gd = 1.0 / 80.0
    th = w * tau_s + math.pi / 4.0
    s, c = math.sin(th), math.cos(th)
    sz, cz = math.sin(wz * tau_s + math.pi / 2.0), math.cos(wz * tau_s + math.pi / 2.0)
    # Product rule on g(t)·h(t) with h = sin or cos: (gh)' = g'h + gh', (gh)'' = 2g'h' + gh'', (gh)''' = 3g'h'' + gh'''.
    p = (g * s, g * c, 0.65 + 0.1 * sz)
    v = (gd * s + g * w * c, gd * c - g * w * s, 0.1 * wz * cz)
    a = (2.0 * gd * w * c - g * w**2 * s, -2.0 * gd * w * s - g * w**2 * c, -0.1 * wz**2 * sz)
    j = (-3.0 * gd * w**2 * s - g * w**3 * c, -3.0 * gd * w**2 * c + g * w**3 * s, -0.1 * wz**3 * cz)
    return p, v, a, j


def min_jerk_profile(tau_s: float, duration_s: float) -> tuple[float, float, float, float]:
    """s(τ) = 10σ³ − 15σ⁴ + 6σ⁵ with σ = τ/T, and its derivatives (zero velocity and acceleration at both ends)."""
    if tau_s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau_s >= duration_s:
        return 1.0, 0.0, 0.0, 0.0
    t = duration_s
    x = tau_s / t
    x2 = x * x
    x3 = x2 * x
    s = x3 * (10.0 - 15.0 * x + 6.0 * x2)
    ds = 30.0 * x2 * (1.0 - x) ** 2 / t
    dds = 60.0 * x * (1.0 - 3.0 * x + 2.0 * x2) / (t * t)
    ddds = 60.0 * (1.0 - 6.0 * x + 6.0 * x2) / (t * t * t)
    return s, ds, dds, ddds


# ------------------------------------------------------------ trajectories
class Trajectory:
    """Base: a reference evaluated at absolute time t_s (run clock)."""

    yaw_enu_rad: float = 0.0

    def sample(self, t_s: float) -> ReferenceSample:  # pragma: no cover - abstract
        raise NotImplementedError


class Hold(Trajectory):
    def __init__(self, origin_enu_m: Vec3, yaw_enu_rad: float = 0.0) -> None:
        self.origin_enu_m = _check_vec("origin_enu_m", origin_enu_m)
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)

    def sample(self, t_s: float) -> ReferenceSample:
        return ReferenceSample(self.origin_enu_m, _ZERO, _ZERO, _ZERO, self.yaw_enu_rad)


class _PaperShape(Trajectory):
    _formula = staticmethod(figure8_paper)

    def __init__(self, origin_enu_m: Vec3 = _ZERO, t0_s: float = 0.0, yaw_enu_rad: float = 0.0) -> None:
        self.origin_enu_m = _check_vec("origin_enu_m", origin_enu_m)
        self.t0_s = _check_scalar("t0_s", t0_s)
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)

    def sample(self, t_s: float) -> ReferenceSample:
        tau = t_s - self.t0_s
        if tau < 0.0:
            p, _, _, _ = self._formula(0.0)
            v = a = j = _ZERO
        else:
            p, v, a, j = self._formula(tau)
        o = self.origin_enu_m
        return ReferenceSample((p[0] + o[0], p[1] + o[1], p[2] + o[2]), v, a, j, self.yaw_enu_rad)


class Figure8(_PaperShape):
    """The paper's Experiment 1 plus origin_enu_m."""

    _formula = staticmethod(figure8_paper)


class Spiral(_PaperShape):
    """The paper's Experiment 2 plus origin_enu_m."""

    _formula = staticmethod(spiral_paper)


class MinJerk(Trajectory):
    """Straight segment origin → target over duration_s with a minimum-jerk time law."""

    def __init__(
        self, origin_enu_m: Vec3, target_enu_m: Vec3, duration_s: float, t0_s: float = 0.0, yaw_enu_rad: float = 0.0
    ) -> None:
        self.origin_enu_m = _check_vec("origin_enu_m", origin_enu_m)
        self.target_enu_m = _check_vec("target_enu_m", target_enu_m)
        self.duration_s = _check_scalar("duration_s", duration_s)
        if self.duration_s <= 0.0:
            raise TrajectoryError(f"min_jerk needs duration_s > 0, got {duration_s!r}")
        self.t0_s = _check_scalar("t0_s", t0_s)
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)

    def sample(self, t_s: float) -> ReferenceSample:
        s, ds, dds, ddds = min_jerk_profile(t_s - self.t0_s, self.duration_s)
        o, g = self.origin_enu_m, self.target_enu_m
        d = (g[0] - o[0], g[1] - o[1], g[2] - o[2])
        return ReferenceSample(
            (o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]),
            (ds * d[0], ds * d[1], ds * d[2]),
            (dds * d[0], dds * d[1], dds * d[2]),
            (ddds * d[0], ddds * d[1], ddds * d[2]),
            self.yaw_enu_rad,
        )


def from_message(msg: ReferenceTrajectory) -> Trajectory:
    """The trajectory a ReferenceTrajectory message describes (t0 from its t0_us)."""
    t0_s = msg.t0_us * 1e-6
    try:
        kind = ReferenceKind(msg.kind)
    except ValueError as exc:
        raise TrajectoryError(f"unknown reference kind {msg.kind!r}") from exc
    if kind is ReferenceKind.HOLD:
        return Hold(msg.origin_enu_m, msg.yaw_enu_rad)
    if kind is ReferenceKind.FIGURE8:
        return Figure8(msg.origin_enu_m, t0_s, msg.yaw_enu_rad)
    if kind is ReferenceKind.SPIRAL:
        return Spiral(msg.origin_enu_m, t0_s, msg.yaw_enu_rad)
    if kind is ReferenceKind.MIN_JERK:
        return MinJerk(msg.origin_enu_m, msg.target_enu_m, msg.duration_s, t0_s, msg.yaw_enu_rad)
    raise TrajectoryError(f"reference kind {kind!r} has no evaluator")  # pragma: no cover - enum is closed
