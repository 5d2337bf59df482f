"""The rod of Experiment 3: resting, held by both claws, falling; grasp and placement rules.

Pure logic on given positions (no JSBSim): the world hands in claw positions
and body poses and does the mass bookkeeping.

* Grasp: evaluated at the moment both claws are closed (the later of the two
  closing completes). It succeeds only if each claw is within
  ``payload.grasp_tolerance_m`` of a distinct grasp point (the two points at
  +-grasp_separation/2 along the rod axis from its centre); otherwise it is a
  miss. A claw that is already closed cannot grasp later: it must open first.
* Held: the rod is rigid in the "claw-pair frame" (origin midway between the
  claws, e1 from the right claw to the left, e2 body-forward made orthogonal
  to e1), with the offsets it had at the grasp, so it moves rigidly with both
  claws. Its mass and inertia join the vehicle (unknown to the controller).
* Release: opening either claw. The rod keeps the velocity its centre had,
  falls ballistically (no rotation, no drag) and comes to rest on a stand if
  its centre crosses a stand's top within ``stand_radius_m`` of its centre
  (also when it was let go at most ``PRESS_DEPTH_M`` below that top: it was
  pressed onto it), else on the floor.
"""

from __future__ import annotations

import enum
import math

from uam.config.vehicle import PayloadConfig

Vec3 = tuple[float, float, float]
PRESS_DEPTH_M = 0.05


class RodState(str, enum.Enum):
    RESTING = "resting"
    HELD = "held"
    FALLING = "falling"


def _sub(a, b) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _norm(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def pair_frame(p_right, p_left) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """(origin, e1, e2, e3) of the claw-pair frame, in whatever frame the claws are given (body FLU)."""
    o = (0.5 * (p_right[0] + p_left[0]), 0.5 * (p_right[1] + p_left[1]), 0.5 * (p_right[2] + p_left[2]))
    d = _sub(p_left, p_right)
    n = _norm(d)
    e1 = (d[0] / n, d[1] / n, d[2] / n)
    # Body forward (1, 0, 0) made orthogonal to e1; the claws of this vehicle are never aligned with x.
    x = (1.0 - e1[0] * e1[0], -e1[0] * e1[1], -e1[0] * e1[2])
    nx = _norm(x)
    e2 = (x[0] / nx, x[1] / nx, x[2] / nx)
    return o, e1, e2, _cross(e1, e2)


class Rod:
    def __init__(self, cfg: PayloadConfig, mass_kg: float, gravity_mps2: float) -> None:
        self.cfg = cfg
        self.mass_kg = float(mass_kg)
        self.g = gravity_mps2
        self.state = RodState.RESTING
        self.support = "start_stand"  # start_stand | target_stand | floor | none
        self.centre_enu: Vec3 = tuple(float(c) for c in cfg.start_stand_enu_m)  # type: ignore[assignment]
        yaw = cfg.axis_yaw_enu_rad
        self.axis_enu: Vec3 = (math.cos(yaw), math.sin(yaw), 0.0)
        self.vel_enu: Vec3 = (0.0, 0.0, 0.0)
        # Half the distance between the two point masses that carry a thin rod's inertia exactly.
        self.inertia_half_span_m = cfg.length_m / (2.0 * math.sqrt(3.0))
        self._held_c = (0.0, 0.0, 0.0)
        self._held_a = (1.0, 0.0, 0.0)
        self.grasp_attempts = 0
        self.grasp_misses = 0
        self.grasped = False  # ever grasped in this run
        self.releases = 0
        self.last_miss_m = math.nan  # how far the worse claw was from its grasp point at the last miss

    # ----------------------------------------------------------- grasping
    def grasp_points_enu(self) -> tuple[Vec3, Vec3]:
        h = 0.5 * self.cfg.grasp_separation_m
        c, a = self.centre_enu, self.axis_enu
        return (
            (c[0] - h * a[0], c[1] - h * a[1], c[2] - h * a[2]),
            (c[0] + h * a[0], c[1] + h * a[1], c[2] + h * a[2]),
        )

    def grasp_error_m(self, claw_right_enu, claw_left_enu) -> float:
        """Distance of the worse claw from its grasp point, for the better of the two assignments."""
        g0, g1 = self.grasp_points_enu()
        a = max(_norm(_sub(claw_right_enu, g0)), _norm(_sub(claw_left_enu, g1)))
        b = max(_norm(_sub(claw_right_enu, g1)), _norm(_sub(claw_left_enu, g0)))
        return min(a, b)

    def try_grasp(self, claw_right_enu, claw_left_enu) -> bool:
        """Both claws just closed: grasp if within tolerance, else count a miss."""
        if self.state == RodState.HELD:
            return False
        self.grasp_attempts += 1
        err = self.grasp_error_m(claw_right_enu, claw_left_enu)
        if err <= self.cfg.grasp_tolerance_m:
            return True
        self.grasp_misses += 1
        self.last_miss_m = err
        return False

    def attach(self, centre_body, axis_body, claw_right_body, claw_left_body) -> None:
        """Start holding: store the rod's pose in the claw-pair frame (all inputs body FLU)."""
        o, e1, e2, e3 = pair_frame(claw_right_body, claw_left_body)
        d = _sub(centre_body, o)
        self._held_c = (_dot(d, e1), _dot(d, e2), _dot(d, e3))
        self._held_a = (_dot(axis_body, e1), _dot(axis_body, e2), _dot(axis_body, e3))
        self.state = RodState.HELD
        self.support = "none"
        self.grasped = True
        self.vel_enu = (0.0, 0.0, 0.0)

    def held_pose_body(self, claw_right_body, claw_left_body) -> tuple[Vec3, Vec3]:
        """(centre, axis) in body FLU while held."""
        o, e1, e2, e3 = pair_frame(claw_right_body, claw_left_body)
        c, a = self._held_c, self._held_a
        centre = (
            o[0] + c[0] * e1[0] + c[1] * e2[0] + c[2] * e3[0],
            o[1] + c[0] * e1[1] + c[1] * e2[1] + c[2] * e3[1],
            o[2] + c[0] * e1[2] + c[1] * e2[2] + c[2] * e3[2],
        )
        axis = (
            a[0] * e1[0] + a[1] * e2[0] + a[2] * e3[0],
            a[0] * e1[1] + a[1] * e2[1] + a[2] * e3[1],
            a[0] * e1[2] + a[1] * e2[2] + a[2] * e3[2],
        )
        return centre, axis

    # ------------------------------------------------------------ release
    def release(self, centre_enu, axis_enu, vel_enu) -> None:
        self.releases += 1
        self.centre_enu = tuple(centre_enu)  # type: ignore[assignment]
        n = _norm(axis_enu)
        self.axis_enu = (axis_enu[0] / n, axis_enu[1] / n, axis_enu[2] / n)
        self.vel_enu = tuple(vel_enu)  # type: ignore[assignment]
        self.state = RodState.FALLING
        self.support = "none"
        for name, stand in self._stands():
            z_top = stand[2]
            if self._over(stand) and z_top - PRESS_DEPTH_M <= self.centre_enu[2] <= z_top:
                self._rest(name, (self.centre_enu[0], self.centre_enu[1], z_top))
                return

    def step(self, dt_s: float) -> None:
        """Ballistic fall (only while FALLING)."""
        if self.state != RodState.FALLING:
            return
        c, v = self.centre_enu, self.vel_enu
        vz = v[2] - self.g * dt_s
        new = (c[0] + v[0] * dt_s, c[1] + v[1] * dt_s, c[2] + vz * dt_s)
        self.vel_enu = (v[0], v[1], vz)
        for name, stand in self._stands():
            if c[2] >= stand[2] >= new[2] and self._over(stand, new):
                self._rest(name, (new[0], new[1], stand[2]))
                return
        if new[2] <= self.cfg.radius_m:
            self._rest("floor", (new[0], new[1], self.cfg.radius_m))
            return
        self.centre_enu = new

    def _stands(self):
        # The target first: where the two overlap, a rod put there counts as delivered.
        return (("target_stand", self.cfg.target_stand_enu_m), ("start_stand", self.cfg.start_stand_enu_m))

    def _over(self, stand, p=None) -> bool:
        p = self.centre_enu if p is None else p
        return math.hypot(p[0] - stand[0], p[1] - stand[1]) <= self.cfg.stand_radius_m

    def _rest(self, support: str, centre) -> None:
        self.state = RodState.RESTING
        self.support = support
        self.centre_enu = tuple(centre)  # type: ignore[assignment]
        self.vel_enu = (0.0, 0.0, 0.0)
        # The rod lies flat on whatever holds it.
        a = self.axis_enu
        h = math.hypot(a[0], a[1])
        self.axis_enu = (a[0] / h, a[1] / h, 0.0) if h > 1e-9 else (1.0, 0.0, 0.0)

    # ------------------------------------------------------------ results
    @property
    def delivered(self) -> bool:
        return self.state == RodState.RESTING and self.support == "target_stand"

    def placement_error_m(self) -> float:
        """Distance of the resting rod's centre from the target stand's point; NaN unless resting after a grasp."""
        if self.state != RodState.RESTING or not self.grasped:
            return math.nan
        return _norm(_sub(self.centre_enu, self.cfg.target_stand_enu_m))
