"""Plain-float 3-vector helpers for the hot paths (no numpy per-sample overhead)."""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)


def add(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Sequence[float], s: float) -> Vec3:
    return (a[0] * s, a[1] * s, a[2] * s)


def mul(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] * b[0], a[1] * b[1], a[2] * b[2])


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Sequence[float]) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def clamp_norm2(a: Sequence[float], max_norm: float) -> Vec3:
    """Limit the horizontal (x, y) part of a to max_norm, keep z."""
    n = math.hypot(a[0], a[1])
    if n > max_norm > 0.0:
        s = max_norm / n
        return (a[0] * s, a[1] * s, a[2])
    if max_norm <= 0.0:
        return (0.0, 0.0, a[2])
    return (a[0], a[1], a[2])


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def quat_exp(rotvec: Sequence[float]) -> tuple[float, float, float, float]:
    """Unit quaternion of a rotation vector (axis * angle)."""
    angle = norm(rotvec)
    if angle < 1e-9:
        return (1.0, 0.5 * rotvec[0], 0.5 * rotvec[1], 0.5 * rotvec[2])
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rotvec[0] * s, rotvec[1] * s, rotvec[2] * s)
