"""Closed loop on the point-mass plant (ctl_pointmass.py): DNN-RISE vs the paper's PD, and RISE alone.

Plant: m p̈ = U − m g e3 − F_f(ṗ) − F(t), true mass = nominal, the vehicle's
linear + quadratic drag, a bounded smooth disturbance (seeded bias ≤ 0.3 N
plus 3 × 0.3 N sinusoids at 0.05–0.31 Hz), the arms' CoM reaction for a
periodic arm motion, 15 ms latency, mocap noise. 100 Hz control, the paper's
figure-eight and spiral, 60 s, errors over [10, 50] s (DESIGN.md's window).

Claim (issue 5): DNN-RISE's mean and max error are each ≥ 30 % below PD's on
every axis. RISE alone (f̂_d ≡ 0) flies too, so the table shows what the DNN
itself adds; run with ``-s`` to see it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import PositionController
from sitl import pointmass as plant

SCENARIO = plant.PlantScenario(seed=0)
KINDS = ("dnn-rise", "rise", "pd")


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
def test_dnn_rise_beats_pd_by_30_percent_on_every_axis_mean_and_max(results, traj):
    d, p = results[(traj, "dnn-rise")], results[(traj, "pd")]
    assert not d.diverged and not p.diverged
    max_ok = [bool(d.max_m[ax] <= 0.7 * p.max_m[ax]) for ax in range(3)]
    mean_ok = [bool(d.mean_m[ax] <= 0.7 * p.mean_m[ax]) for ax in range(3)]
    assert max_ok == [True] * 3 and mean_ok == [True] * 3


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
