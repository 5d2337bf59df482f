"""docs/controller.md: "`disengage()` and `engage()` reset the integral and e₂(0)".

Pure unit test of the control law (no I/O): a controller that flew with a built-up RISE
integral, then was disengaged (or re-engaged without a disengage), must from then on
answer every sample exactly as a fresh controller does. The DNN's learned weights are
kept by design (position_controller.py), so the fresh DNN-RISE controller is given the
weights the used one had at the reset; everything else must start over. Equality is
exact (==): the law is deterministic floating point, the same operations on the same
numbers; any state left over (integral, e₂(0), the previous sample's integrand or time)
changes the bits.
"""

from __future__ import annotations

import math

import pytest

from controller import ControlInput, ControlOutput, PositionController
from controller.trajectories import Figure8, ReferenceSample
from uam.config import UamConfig

CFG = UamConfig()
REF = Figure8()
DT_S = 0.01  # the 100 Hz mocap period


def sample(t: float) -> ControlInput:
    """Off the reference by a smooth, time-varying error, so e₂ ≠ 0, its sign changes and the integral grows."""
    ref: ReferenceSample = REF.sample(t)
    p, v = ref.pos_enu_m, ref.vel_enu_mps
    err = (0.25 * math.sin(0.7 * t) + 0.1, -0.15 * math.cos(1.1 * t), 0.08 * math.sin(0.3 * t) - 0.05)
    err_rate = (0.175 * math.cos(0.7 * t), 0.165 * math.sin(1.1 * t), 0.024 * math.cos(0.3 * t))
    return ControlInput(
        t,
        (p[0] + err[0], p[1] + err[1], p[2] + err[2]),
        (v[0] + err_rate[0], v[1] + err_rate[1], v[2] + err_rate[2]),
        (1.0, 0.0, 0.0, 0.0),
        (0.01, -0.02, 0.0),
        (0.2, -0.3, 0.0),
        (0.2, -0.3, 0.0),
        ref,
    )


def fly(ctrl: PositionController, t0_s: float, n: int) -> list[tuple[ControlOutput, tuple, tuple, tuple]]:
    """n samples from t0_s: each output with the status the reset is about (integral, e₂, μ)."""
    out = []
    for k in range(n):
        o = ctrl.update(sample(t0_s + k * DT_S))
        st = ctrl.status()
        out.append((o, st.rise_integral_n, st.e2_mps, st.mu_n))
    return out


def fresh_like(used: PositionController, kind: str) -> PositionController:
    """A new controller of ``kind``; for DNN-RISE with the used one's learned weights (kept across a reset)."""
    ctrl = PositionController.from_config(CFG, kind)
    if getattr(used.law, "dnn", None) is not None:
        ctrl.law.dnn.set_weights(used.law.dnn.weights())
    return ctrl


def used_controller(kind: str) -> PositionController:
    """Engaged and flown for 3 s off the reference: a RISE integral of several newtons."""
    ctrl = PositionController.from_config(CFG, kind)
    ctrl.engage()
    fly(ctrl, 0.0, 300)
    assert max(abs(x) for x in ctrl.status().rise_integral_n) > 1.0, "the integral must really be built up"
    return ctrl


@pytest.mark.parametrize("kind", ("dnn-rise", "rise"))
@pytest.mark.parametrize("how", ("disengage, engage", "engage again"))
def test_after_a_reset_every_output_equals_a_fresh_controllers(kind, how):
    used = used_controller(kind)
    fresh = fresh_like(used, kind)
    if how == "disengage, engage":
        used.disengage()
        st = used.status()
        assert not st.engaged and st.rise_integral_n == (0.0, 0.0, 0.0) and st.mu_n == (0.0, 0.0, 0.0)
    used.engage()  # "engage again": re-engaging while engaged restarts the integral too
    fresh.engage()
    # 7 s later (a gap far above max_integration_dt_s: nothing may be integrated across it)
    # and 2 s of samples, long enough for a leftover integrand or time to show.
    after = fly(used, 10.0, 200)
    expected = fly(fresh, 10.0, 200)
    first, first_fresh = after[0], expected[0]
    assert first[3] == (0.0, 0.0, 0.0) and first[1] == (0.0, 0.0, 0.0), "μ and the integral start from zero"
    assert first == first_fresh, "the first output after the reset is a fresh controller's"
    differ = [k for k, (a, b) in enumerate(zip(after, expected)) if a != b]
    assert differ == [], f"outputs differ from a fresh controller's from sample {differ[:1]} on"


@pytest.mark.parametrize("kind", ("dnn-rise", "rise"))
def test_without_a_reset_the_output_differs(kind):
    """The comparison above can see a leftover integral: the same samples, flown on by the used
    controller without any reset, give other outputs than a fresh controller's."""
    used = used_controller(kind)
    fresh = fresh_like(used, kind)
    fresh.engage()
    on = fly(used, 3.0, 50)
    expected = fly(fresh, 3.0, 50)
    assert on[0][0] != expected[0][0] and on[0][1] != expected[0][1]
