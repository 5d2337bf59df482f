"""The paper's PD baseline: u = −K_p e_1 − K_d ė_1 + F_c + m_t p̈_d (F_c added by the shell)."""

from __future__ import annotations

from controller.interface import ForceLaw, Vec3
from controller.trajectories import ReferenceSample


class PdLaw(ForceLaw):
    kind = "pd"

    def __init__(self, mass_kg: float, kp: Vec3, kd: Vec3, k1: float) -> None:
        self.mass_kg = mass_kg
        self.kp = tuple(float(k) for k in kp)
        self.kd = tuple(float(k) for k in kd)
        self._k1 = k1  # only to report e2 = ė1 + k1 e1 beside DNN-RISE's
        self.reset()

    @classmethod
    def from_config(cls, cfg) -> PdLaw:  # cfg: UamConfig
        c = cfg.controller
        return cls(cfg.vehicle.mass_kg, c.pd.kp, c.pd.kd, c.rise.k1)

    def reset(self) -> None:
        self.e2 = (0.0, 0.0, 0.0)

    def force(self, e1: Vec3, e1_dot: Vec3, ref: ReferenceSample, dt: float, first: bool) -> Vec3:
        kp, kd, m, a, k1 = self.kp, self.kd, self.mass_kg, ref.acc_enu_mps2, self._k1
        self.e2 = (e1_dot[0] + k1 * e1[0], e1_dot[1] + k1 * e1[1], e1_dot[2] + k1 * e1[2])
        return (
            -kp[0] * e1[0] - kd[0] * e1_dot[0] + m * a[0],
            -kp[1] * e1[1] - kd[1] * e1_dot[1] + m * a[1],
            -kp[2] * e1[2] - kd[2] * e1_dot[2] + m * a[2],
        )
