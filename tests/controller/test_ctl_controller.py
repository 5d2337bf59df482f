"""The controller shell with each law: given/when/then for NaN inputs, reset, saturation, status."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.msgs.types import ControllerKind, ControllerStatus
from controller import ControlInput, PositionController
from controller.errors import ControllerConfigError, NotEngagedError
from controller.status import status_message
from controller.trajectories import Figure8, Hold, ReferenceSample
from uam.config import UamConfig
from uam.frames import quat_rotate

CFG = UamConfig()
M, G = CFG.vehicle.mass_kg, CFG.vehicle.gravity_mps2
KINDS = ("dnn-rise", "rise", "pd")


def sample(t: float, pos=(0.0, 0.0, 0.65), vel=(0.0, 0.0, 0.0), ref: ReferenceSample | None = None, **kw) -> ControlInput:
    ref = ref or Hold((0.0, 0.0, 0.65)).sample(t)
    fields = {
        "t_s": t,
        "pos_enu_m": pos,
        "vel_enu_mps": vel,
        "q_enu_flu_wxyz": (1.0, 0.0, 0.0, 0.0),
        "body_rate_flu_radps": (0.0, 0.0, 0.0),
        "right_joint_pos_rad": (0.0, 0.0, 0.0),
        "left_joint_pos_rad": (0.0, 0.0, 0.0),
        "reference": ref,
    }
    fields.update(kw)
    return ControlInput(**fields)


def output_is_finite(out) -> bool:
    return all(math.isfinite(v) for v in (*out.q_enu_flu_wxyz, out.thrust_n))


@pytest.mark.parametrize("kind", KINDS)
def test_given_hover_on_reference_when_updated_then_hover_thrust_level(kind):
    c = PositionController.from_config(CFG, kind)
    c.engage()
    out = c.update(sample(0.0))
    assert abs(out.thrust_n - M * G) < 1e-9
    assert np.allclose(out.q_enu_flu_wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-12)
    assert c.status().mu_n == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "bad",
    [
        {"pos_enu_m": (math.nan, 0.0, 0.65)},
        {"vel_enu_mps": (0.0, math.inf, 0.0)},
        {"q_enu_flu_wxyz": (math.nan, 0.0, 0.0, 0.0)},
        {"body_rate_flu_radps": (0.0, 0.0, -math.inf)},
        {"right_joint_pos_rad": (math.nan, 0.0, 0.0)},
        {"left_joint_pos_rad": (0.0, 0.0, math.nan)},
        {"t_s": math.nan},
        {"reference": ReferenceSample((0.0, math.nan, 0.65), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0)},
        {"reference": ReferenceSample((0.0, 0.0, 0.65), (0.0,) * 3, (math.inf, 0.0, 0.0), (0.0,) * 3, 0.0)},
        {"reference": ReferenceSample((0.0, 0.0, 0.65), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, math.nan)},
    ],
)
def test_given_nonfinite_input_when_updated_then_refused_last_safe_output_kept_and_flagged(kind, bad):
    c = PositionController.from_config(CFG, kind)
    c.engage()
    c.update(sample(0.0))
    good = c.update(sample(0.01, pos=(0.1, -0.2, 0.6)))
    before = c.status()
    out = c.update(sample(0.02, pos=(0.1, -0.2, 0.6), **bad))
    after = c.status()
    assert out.refused and output_is_finite(out)
    assert out.q_enu_flu_wxyz == good.q_enu_flu_wxyz and out.thrust_n == good.thrust_n
    assert after.rejected_samples == before.rejected_samples + 1 and after.last_sample_rejected
    assert after.reject_reason.startswith("non-finite")
    # no state change: the integral and the weights are where they were
    assert after.rise_integral_n == before.rise_integral_n
    assert after.layer_weight_norms == before.layer_weight_norms
    # the next good sample is accepted again and clears the flag
    nxt = c.update(sample(0.03, pos=(0.1, -0.2, 0.6)))
    assert not nxt.refused and not c.status().last_sample_rejected
    msg = status_message(c.status(), 30_000, 3, kind)
    assert isinstance(msg, ControllerStatus) and msg.rejected_samples == 1


def test_given_nan_before_any_good_sample_when_updated_then_level_hover_default():
    c = PositionController.from_config(CFG, "dnn-rise")
    c.engage()
    out = c.update(sample(0.0, pos=(math.nan, 0.0, 0.0)))
    assert out.refused and output_is_finite(out)
    assert abs(out.thrust_n - M * G) < 1e-9
    assert np.allclose(quat_rotate(out.q_enu_flu_wxyz, (0.0, 0.0, 1.0)), (0.0, 0.0, 1.0))


def test_given_time_that_does_not_advance_when_updated_then_refused():
    c = PositionController.from_config(CFG, "dnn-rise")
    c.engage()
    c.update(sample(1.0))
    out = c.update(sample(1.0))
    assert out.refused and "time" in c.status().reject_reason
    out = c.update(sample(0.5))
    assert out.refused and c.status().rejected_samples == 2


def test_given_zero_quaternion_when_updated_then_refused():
    c = PositionController.from_config(CFG, "pd")
    c.engage()
    out = c.update(sample(0.0, q_enu_flu_wxyz=(0.0, 0.0, 0.0, 0.0)))
    assert out.refused and "quaternion" in c.status().reject_reason


def test_update_before_engage_is_a_typed_error():
    c = PositionController.from_config(CFG, "dnn-rise")
    with pytest.raises(NotEngagedError):
        c.update(sample(0.0))


def test_unknown_kind_is_a_typed_error():
    with pytest.raises(ControllerConfigError):
        PositionController.from_config(CFG, "lqr")


@pytest.mark.parametrize("kind", ("dnn-rise", "rise"))
def test_given_integral_built_up_when_disengaged_and_reengaged_then_reset_and_mu_zero(kind):
    c = PositionController.from_config(CFG, kind)
    c.engage()
    for n in range(200):
        c.update(sample(0.01 * n, pos=(0.3, 0.0, 0.5)))
    assert max(abs(x) for x in c.status().rise_integral_n) > 0.5
    weights_before = c.status().layer_weight_norms
    c.disengage()
    st = c.status()
    assert not st.engaged and st.rise_integral_n == (0.0, 0.0, 0.0) and st.mu_n == (0.0, 0.0, 0.0)
    c.engage()
    c.update(sample(5.0, pos=(-0.4, 0.2, 0.9)))
    st = c.status()
    assert st.mu_n == (0.0, 0.0, 0.0)  # e2(0) recaptured at the new engage sample
    assert st.rise_integral_n == (0.0, 0.0, 0.0)
    assert st.layer_weight_norms == weights_before  # learned weights survive a disengage


def test_reset_weights_returns_the_dnn_to_its_initial_state():
    c = PositionController.from_config(CFG, "dnn-rise")
    initial = c.law.dnn.weights()
    c.engage()
    for n in range(100):
        c.update(sample(0.01 * n, pos=(0.3, 0.0, 0.5), ref=Figure8().sample(0.01 * n)))
    assert any(not np.array_equal(a, b) for a, b in zip(initial, c.law.dnn.weights()))
    c.reset_weights(CFG)
    assert all(np.array_equal(a, b) for a, b in zip(initial, c.law.dnn.weights()))


@pytest.mark.parametrize("kind", KINDS)
def test_given_huge_position_errors_when_flown_then_every_output_is_within_limits(kind):
    """Saturation: references 50 m away in every direction, the recorded outputs never break the limits."""
    lim = CFG.controller.limits
    c = PositionController.from_config(CFG, kind)
    rng = np.random.default_rng(1)
    tilts, thrusts, finite, sat_flags = [], [], [], []
    c.engage()
    for n in range(2000):
        pos = tuple(float(x) for x in rng.uniform(-50.0, 50.0, 3))
        out = c.update(sample(0.01 * n, pos=pos, vel=tuple(float(x) for x in rng.uniform(-10, 10, 3))))
        z = quat_rotate(out.q_enu_flu_wxyz, (0.0, 0.0, 1.0))
        tilts.append(math.degrees(math.acos(max(-1.0, min(1.0, z[2])))))
        thrusts.append(out.thrust_n)
        finite.append(output_is_finite(out))
        st = c.status()
        sat_flags.append(st.tilt_saturated or st.thrust_saturated)
    assert all(finite)
    assert max(tilts) <= lim.max_tilt_deg + 1e-9
    assert min(thrusts) >= lim.min_thrust_n - 1e-9 and max(thrusts) <= lim.max_thrust_n + 1e-9
    assert sum(sat_flags) > 1000  # the test really was in saturation


def test_given_downward_saturation_when_flown_then_anti_windup_stops_the_rise_integral_at_the_limit():
    """39 m too high and still: μ starts at 0 (engage), the integral pulls U_c,z down until the
    thrust floor cuts it; from then on the integral must stop growing instead of winding up."""
    c = PositionController.from_config(CFG, "rise")
    c.engage()
    integral_z, blocked_z = [], []
    for n in range(300):
        c.update(sample(0.01 * n, pos=(0.0, 0.0, 40.0)))
        st = c.status()
        integral_z.append(st.rise_integral_n[2])
        blocked_z.append(st.thrust_saturated and st.windup_blocked[2])
    lim = CFG.controller.limits
    floor = lim.min_thrust_n * math.cos(math.radians(lim.max_tilt_deg))
    rise = CFG.controller.rise
    one_step = 0.01 * ((rise.ks[2] + 1.0) * rise.k2 * rise.k1 * 39.35 + rise.b1[2])
    assert sum(blocked_z) > 250
    assert max(integral_z) <= (M * G - floor) + one_step + 1e-9  # stopped at the limit
    assert integral_z[-1] == integral_z[-200]  # and stays there (no wind-up)


def test_given_zero_thrust_demand_through_the_controller_then_min_thrust_level_no_nan():
    """A vehicle far above and falling onto its reference: U_c,z ≤ 0 is demanded."""
    lim = CFG.controller.limits
    c = PositionController.from_config(CFG, "pd")
    c.engage()
    out = c.update(sample(0.0, pos=(0.0, 0.0, 10.0), vel=(0.0, 0.0, 0.0)))
    st = c.status()
    assert st.u_c_n[2] <= 0.0 and st.thrust_saturated and output_is_finite(out)
    assert abs(out.thrust_n - lim.min_thrust_n) < 1e-9


def test_pd_is_the_paper_formula():
    pd = CFG.controller.pd
    c = PositionController.from_config(CFG, "pd")
    c.engage()
    ref = Figure8().sample(3.0)
    p = (ref.pos_enu_m[0] + 0.1, ref.pos_enu_m[1] - 0.05, ref.pos_enu_m[2] + 0.02)
    v = (0.2, -0.1, 0.05)
    c.update(sample(3.0, pos=p, vel=v, ref=ref))
    st = c.status()
    for j in range(3):
        e1 = p[j] - ref.pos_enu_m[j]
        e1d = v[j] - ref.vel_enu_mps[j]
        expected = -pd.kp[j] * e1 - pd.kd[j] * e1d + M * ref.acc_enu_mps2[j] + (M * G if j == 2 else 0.0)
        assert abs(st.u_c_n[j] - expected) < 1e-12


def test_dnn_rise_control_input_is_mu_plus_fd_plus_feedforward_plus_fc():
    c = PositionController.from_config(CFG, "dnn-rise")
    c.engage()
    traj = Figure8()
    for n in range(300):
        t = 0.01 * n
        ref = traj.sample(t)
        p = (ref.pos_enu_m[0] + 0.05 * math.sin(t), ref.pos_enu_m[1], ref.pos_enu_m[2] - 0.02)
        c.update(sample(t, pos=p, vel=(0.1, 0.0, 0.0), ref=ref, body_rate_flu_radps=(0.1, -0.2, 0.3),
                        right_joint_pos_rad=(0.5, 0.3, 0.0), left_joint_pos_rad=(0.2, 0.1, 0.0)))
    st = c.status()
    k1 = CFG.controller.rise.k1
    e1 = st.e1_m
    assert np.allclose(st.e2_mps, np.array((0.1, 0.0, 0.0)) - ref.vel_enu_mps + k1 * np.array(e1), atol=1e-12)
    u = np.array(st.mu_n) + np.array(st.fd_hat_n) + M * np.array(ref.acc_enu_mps2) + np.array(st.f_c_n)
    assert np.allclose(u, st.u_c_n, atol=1e-12)
    assert np.linalg.norm(st.fd_hat_n) > 0.0  # the DNN is live


def test_status_message_carries_every_field():
    c = PositionController.from_config(CFG, "dnn-rise")
    c.engage()
    c.update(sample(0.0, pos=(0.1, 0.0, 0.6)))
    c.update(sample(0.01, pos=(0.1, 0.0, 0.6)))
    st = c.status()
    msg = status_message(st, 10_000, 2, ControllerKind.DNN_RISE, stale_reason="")
    assert msg.e1_m == st.e1_m and msg.e2_mps == st.e2_mps and msg.mu_n == st.mu_n
    assert msg.fd_hat_n == st.fd_hat_n and msg.u_c_n == st.u_c_n
    assert len(msg.layer_weight_norms) == 4 and len(msg.projection_active) == 4
    assert msg.engaged and msg.controller is ControllerKind.DNN_RISE


def test_given_finite_but_absurd_input_when_updated_then_no_nan_leaves_and_law_restarts():
    """5e307 m errors are finite inputs, but K_p e_1 overflows to inf: refused, nothing non-finite emitted."""
    c = PositionController.from_config(CFG, "pd")
    c.engage()
    good = c.update(sample(0.0))
    out = c.update(sample(0.01, pos=(5e307, 5e307, 0.0)))
    assert out.refused and output_is_finite(out) and out.thrust_n == good.thrust_n
    assert "non-finite command" in c.status().reject_reason
    assert not c.update(sample(0.02)).refused


def test_given_huge_finite_errors_when_updated_then_a_saturated_finite_command():
    lim = CFG.controller.limits
    c = PositionController.from_config(CFG, "dnn-rise")
    c.engage()
    outs = [c.update(sample(0.01 * n, pos=(1e300, -1e300, 1e300), vel=(1e300, 1e300, -1e300))) for n in range(5)]
    assert all(output_is_finite(o) and not o.refused for o in outs)
    assert all(lim.min_thrust_n - 1e-9 <= o.thrust_n <= lim.max_thrust_n + 1e-9 for o in outs)
