"""Per-mode setpoint generation (PX4 flight tasks, simplified): what the controllers should track.

A Target is one of
  idle      - landed and armed in a mode that waits on the ground: motors at zero thrust
  posvel    - position (per-axis optional) + velocity feed-forward + yaw, through the position controller
  attitude  - attitude quaternion + normalized thrust (offboard)
  rates     - body rates + normalized thrust (offboard)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.autopilot import commander as cm
from sitl.autopilot.vec import Vec3


@dataclass(frozen=True, slots=True)
class Target:
    kind: str
    pos: tuple[float | None, float | None, float | None] | None = None
    vel: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    yaw_rate: float = 0.0
    q: tuple[float, float, float, float] | None = None
    rates: Vec3 | None = None
    thrust: float = 0.0


@dataclass(slots=True)
class OffboardSetpoint:
    kind: str  # position | velocity | attitude | rates
    t_us: int
    pos: tuple[float | None, float | None, float | None] | None = None
    vel: Vec3 = (0.0, 0.0, 0.0)
    yaw: float | None = None
    yaw_rate: float | None = None
    q: tuple[float, float, float, float] | None = None
    rates: Vec3 | None = None
    thrust: float = 0.0


class Navigator:
    def __init__(self) -> None:
        self._epoch = -1
        self._hold: Vec3 = (0.0, 0.0, 0.0)
        self._yaw = 0.0
        self._tko_z = 0.0
        self._rtl_phase = 0
        self._mode: tuple[int, int] | None = None
        self.home: Vec3 | None = None
        self.home_yaw = 0.0

    def update(self, dt: float, mode: tuple[int, int], epoch: int, landed: bool, pos: Vec3, vel: Vec3, yaw: float,
               pos_valid: bool, p, takeoff_alt: float, offboard: OffboardSetpoint | None, manual) -> Target:
        home = self.home if self.home is not None else (0.0, 0.0, 0.0)
        if epoch != self._epoch:
            self._epoch = epoch
            prev_mode, self._mode = self._mode, mode
            # brake: hold a bit ahead of where we are (as PX4's hold with braking distance)
            self._hold = (pos[0] + 0.3 * vel[0], pos[1] + 0.3 * vel[1], pos[2] + 0.2 * vel[2])
            self._yaw = yaw
            self._tko_z = pos[2]
            self._rtl_phase = 0
            if prev_mode == cm.AUTO_TAKEOFF and mode == cm.AUTO_LOITER:
                self._hold = (self._hold[0], self._hold[1], home[2] - takeoff_alt)  # hold at the takeoff altitude
        self._mode = mode
        if mode == cm.OFFBOARD and offboard is not None:
            return self._offboard(offboard)
        if mode == cm.AUTO_TAKEOFF:
            z_target = home[2] - takeoff_alt
            self._tko_z = max(z_target, self._tko_z - p["MPC_TKO_SPEED"] * dt)
            vz = -p["MPC_TKO_SPEED"] if self._tko_z > z_target else 0.0
            return Target("posvel", (self._hold[0], self._hold[1], self._tko_z), (0.0, 0.0, vz), self._yaw)
        if mode in (cm.AUTO_LOITER, cm.POSCTL) and landed:
            return Target("idle", yaw=self._yaw)
        if mode == cm.AUTO_LOITER:
            return Target("posvel", self._hold, (0.0, 0.0, 0.0), self._yaw)
        if mode == cm.POSCTL:
            # sticks: x forward, y right, z throttle (500 centre), r yaw (PX4 POSCTL without RC curve)
            x, y, z, r = manual if manual is not None else (0.0, 0.0, 500.0, 0.0)
            cy, sy = math.cos(yaw), math.sin(yaw)
            vmax = p["MPC_XY_VEL_MAX"]
            vx_b, vy_b = x / 1000.0 * vmax, y / 1000.0 * vmax
            vz = -(z - 500.0) / 500.0 * p["MPC_Z_VEL_MAX_UP"]
            vn, ve = cy * vx_b - sy * vy_b, sy * vx_b + cy * vy_b
            hx, hy, hz = self._hold
            if abs(x) > 50 or abs(y) > 50:
                hx, hy = pos[0], pos[1]
            else:
                vn = ve = 0.0
            if abs(z - 500.0) > 50:
                hz = pos[2]
            else:
                vz = 0.0
            self._hold = (hx, hy, hz)
            self._yaw += r / 1000.0 * 1.5 * dt
            return Target("posvel", (hx if vn == 0 else None, hy if ve == 0 else None, hz if vz == 0 else None),
                          (vn, ve, vz), self._yaw, r / 1000.0 * 1.5)
        if mode in (cm.MANUAL, cm.STABILIZED, cm.ALTCTL, cm.ACRO):
            if landed and (manual is None or manual[2] < 100):
                return Target("idle", yaw=self._yaw)
            x, y, z, r = manual if manual is not None else (0.0, 0.0, 0.0, 0.0)
            tilt = math.radians(p["MPC_TILTMAX_AIR"]) * 0.7
            roll, pitch = y / 1000.0 * tilt, -x / 1000.0 * tilt
            self._yaw += r / 1000.0 * 1.5 * dt
            from uam.frames import euler_zyx_to_quat
            return Target("attitude", q=euler_zyx_to_quat(roll, pitch, self._yaw), thrust=max(0.0, z / 1000.0),
                          yaw_rate=r / 1000.0 * 1.5)
        if mode == cm.AUTO_RTL:
            if landed:
                return Target("idle", yaw=self._yaw)
            rtl_z = home[2] - p["RTL_RETURN_ALT"]
            if self._rtl_phase == 0:  # climb
                z = min(rtl_z, self._hold[2])
                if abs(pos[2] - z) < 0.3:
                    self._rtl_phase = 1
                    self._hold = (self._hold[0], self._hold[1], z)
                return Target("posvel", (self._hold[0], self._hold[1], z), yaw=self._yaw)
            if self._rtl_phase == 1:  # return
                z = self._hold[2]
                if math.hypot(pos[0] - home[0], pos[1] - home[1]) < 0.3:
                    self._rtl_phase = 2
                return Target("posvel", (home[0], home[1], z), yaw=self._yaw)
            return self._land(p, pos, home, (home[0], home[1]))
        if mode == cm.AUTO_LAND:
            if landed:
                return Target("idle", yaw=self._yaw)
            if not pos_valid:
                # descend without position: level, velocity control on the (dead-reckoned) velocity only
                return Target("posvel", (None, None, None), (0.0, 0.0, p["MPC_LAND_SPEED"]), self._yaw)
            return self._land(p, pos, home, (self._hold[0], self._hold[1]))
        return Target("posvel", self._hold, (0.0, 0.0, 0.0), self._yaw) if not landed else Target("idle", yaw=self._yaw)

    def _land(self, p, pos: Vec3, home: Vec3, xy: tuple[float, float]) -> Target:
        height = home[2] - pos[2]
        alt2 = p["MPC_LAND_ALT2"]
        speed = p["MPC_LAND_SPEED"] if height <= alt2 else max(p["MPC_LAND_SPEED"], p["MPC_Z_VEL_MAX_DN"])
        return Target("posvel", (xy[0], xy[1], None), (0.0, 0.0, speed), self._yaw)

    def _offboard(self, sp: OffboardSetpoint) -> Target:
        if sp.kind in ("position", "velocity"):
            yaw = self._yaw if sp.yaw is None else sp.yaw
            yr = 0.0 if sp.yaw_rate is None else sp.yaw_rate
            if sp.yaw is None and sp.yaw_rate is not None:
                self._yaw = self._yaw  # integrated by the caller through yaw_rate feed-forward
            return Target("posvel", sp.pos, sp.vel, yaw, yr)
        if sp.kind == "attitude":
            return Target("attitude", q=sp.q, thrust=sp.thrust, yaw_rate=sp.yaw_rate or 0.0)
        return Target("rates", rates=sp.rates, thrust=sp.thrust)
