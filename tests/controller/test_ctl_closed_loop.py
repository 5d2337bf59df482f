"""Closed loop on the point-mass plant (ctl_pointmass.py): DNN-RISE vs the paper's PD, and RISE alone.

Plant: m p̈ = U − m g e3 − F_f(ṗ) − F(t), true mass = nominal, the vehicle's
linear + quadratic drag, a bounded smooth disturbance (seeded bias ≤ 0.3 N
plus 3 × 0.3 N sinusoids at 0.05–0.31 Hz), the arms' CoM reaction for a
periodic arm motion, 15 ms latency, mocap noise. 100 Hz control, the paper's
figure-eight and spiral, 60 s, errors over [10, 50] s (DESIGN.md's window).

Claim (issue 5): DNN-RISE's mean and max error are each below PD's on every axis, by ≥ 30 %;
docs/controller.md documents 88-96 % on this plant, and that is what is held here (below).
RISE alone (f̂_d ≡ 0) flies too, so the table shows what the DNN itself adds; run with ``-s``
to see it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import PositionController
from sitl import pointmass as plant

SCENARIO = plant.PlantScenario(seed=0)
KINDS = ("dnn-rise", "rise", "pd")
# docs/controller.md "Closed loop" (this test, seed 0; deterministic, the same code gives the same
# digits): DNN-RISE below PD by 87.9-92.3 % in max error and 92.3-95.9 % in mean error, every axis,
# both references; 30 % would pass a controller six times worse. A broken advantage shows far below
# 80 %: with no disturbance force in the scenario (drag and arm reaction only) it is -14 % / -35 %
# (bench/gamma_sweep.py --variants). 80 % leaves 8 points under the documented minimum.
MIN_REDUCTION_VS_PD = 0.80
# DNN-RISE's own max error 4.3-9.9 mm on every axis here; RISE alone, worst of the Γ sweep's runs,
# 10.5 mm; PD 54-86 mm.
MAX_ERROR_M = 0.015


@pytest.fixture(scope="module")
def results():
    cfg = plant.make_config()
    out = {}
    for traj in ("figure8", "spiral"):
        for kind in KINDS:
            out[(traj, kind)] = plant.run(PositionController.from_config(cfg, kind), traj, SCENARIO, cfg)
    lines = ["", "| trajectory | controller | max x | max y | max z | mean x | mean y | mean z | (mm) |"]
    for (traj, kind), r in out.items():
        cells = [f"{1000 * v:.2f}" for v in (*r.max_m, *r.mean_m)]
        lines.append(f"| {traj} | {kind} | " + " | ".join(cells) + " | |")
    for traj in ("figure8", "spiral"):
        d, p = out[(traj, "dnn-rise")], out[(traj, "pd")]
        red_max = 100 * (1 - d.max_m / p.max_m)
        red_mean = 100 * (1 - d.mean_m / p.mean_m)
        lines.append(f"| {traj} | reduced vs PD % | " + " | ".join(f"{v:.1f}" for v in (*red_max, *red_mean)) + " | |")
    print("\n".join(lines))
    return out


@pytest.mark.parametrize("traj", ("figure8", "spiral"))
def test_dnn_rise_beats_pd_by_the_documented_margin_on_every_axis_mean_and_max(results, traj):
    d, p = results[(traj, "dnn-rise")], results[(traj, "pd")]
    assert not d.diverged and not p.diverged
    reduction = {f"{stat} {'xyz'[ax]}": float(1.0 - getattr(d, stat)[ax] / getattr(p, stat)[ax])
                 for stat in ("max_m", "mean_m") for ax in range(3)}
    assert all(r >= MIN_REDUCTION_VS_PD for r in reduction.values()), reduction
    assert bool(np.all(d.max_m < MAX_ERROR_M)), d.max_m


@pytest.mark.parametrize("traj", ("figure8", "spiral"))
@pytest.mark.parametrize("kind", KINDS)
def test_every_recorded_command_is_finite_and_within_limits(results, traj, kind):
    lim = plant.UamConfig().controller.limits
    r = results[(traj, kind)]
    finite = bool(np.all(np.isfinite(r.thrust_n)) and np.all(np.isfinite(r.tilt_deg))) and not r.any_nan
    tilt_ok = bool(np.all(r.tilt_deg <= lim.max_tilt_deg + 1e-9))
    thrust_ok = bool(np.all((r.thrust_n >= lim.min_thrust_n - 1e-9) & (r.thrust_n <= lim.max_thrust_n + 1e-9)))
    assert finite and tilt_ok and thrust_ok


@pytest.mark.parametrize("traj", ("figure8", "spiral"))
def test_dnn_weights_stay_within_their_bound_in_closed_loop(results, traj):
    r = results[(traj, "dnn-rise")]
    bound = plant.UamConfig().controller.dnn.weight_bound_sq
    assert r.weight_norm_sq_max_exact.size == 4 and bool(np.all(r.weight_norm_sq_max_exact <= bound))


def test_paper_gain_preset_stays_bounded_and_finite():
    """Γ = 2·10⁶ (preset 'paper'): documented as not working well at 100 Hz; it must still never
    emit NaN or break the weight bound (the projection holds it)."""
    cfg = plant.make_config(preset="paper")
    ctrl = PositionController.from_config(cfg, "dnn-rise")
    assert ctrl.law.dnn.gammas == (2.0e6,) * 4
    r = plant.run(ctrl, "figure8", plant.PlantScenario(seed=0, duration_s=20.0, window_s=(5.0, 20.0)), cfg)
    bound = cfg.controller.dnn.weight_bound_sq
    assert not r.any_nan and bool(np.all(np.isfinite(r.thrust_n)))
    assert bool(np.all(r.weight_norm_sq_max_exact <= bound))
    assert math.isfinite(float(np.max(np.abs(r.err_m))))
