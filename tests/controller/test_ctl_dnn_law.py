"""The DNN and its adaptation law (DNN:fd:hat, DNN:dhatW) against the paper's formula.

Per single update, never over long closed loops (at large Γ the loop is
chaotic and 1e-15 differences grow): the fast paths must equal the literal
transcription in controller/dnn_literal.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller import dnn_literal as lit
from controller.dnn import AdaptiveDnn, initial_weights

BACKENDS = ("fused", "generic")


def random_case(rng: np.random.Generator, scale: float = 0.7):
    depth = int(rng.integers(1, 6))  # hidden layers 1..5
    sizes = [3] + [int(n) for n in rng.integers(2, 9, size=depth)] + [3]  # widths 2..8
    V = [rng.normal(0.0, scale, (sizes[i] + 1, sizes[i + 1])) for i in range(len(sizes) - 1)]
    gammas = [float(g) for g in rng.uniform(0.1, 10.0, len(V))]
    v, a, e2 = (rng.normal(size=3).tolist() for _ in range(3))
    return sizes, V, gammas, v, a, e2


@pytest.mark.parametrize("backend", BACKENDS)
def test_efficient_law_equals_literal_transcription_per_update(backend):
    rng = np.random.default_rng(20240501)
    worst_rate = worst_out = 0.0
    for _ in range(150):
        sizes, V, gammas, v, a, e2 = random_case(rng)
        net = AdaptiveDnn(sizes, gammas, 1e12, 0.1, V, backend=backend)
        out = net.evaluate(v, a, e2)
        out_lit, _ = lit.forward(V, v)
        worst_out = max(worst_out, float(np.max(np.abs(np.asarray(out) - out_lit.ravel()))))
        for fast, slow in zip(net.pending_rates(), lit.rates(V, gammas, v, a, e2)):
            assert fast.shape == slow.shape  # V̂̇_i has V̂_i's shape (N_i+1) × N_{i+1}
            worst_rate = max(worst_rate, float(np.max(np.abs(fast - slow))))
    assert worst_out <= 1e-12
    assert worst_rate <= 1e-12


@pytest.mark.parametrize("backend", BACKENDS)
def test_efficient_projected_step_equals_literal_step(backend):
    """Interior, smooth-projection band and clamp: the applied step equals Euler + proj + ball projection."""
    rng = np.random.default_rng(7)
    worst = 0.0
    hit = {"interior": 0, "band": 0, "clamp": 0}
    for trial in range(240):
        sizes, V, gammas, v, a, e2 = random_case(rng)
        norms = [float(np.sum(Vi * Vi)) for Vi in V]
        mode = ("interior", "band", "clamp")[trial % 3]
        if mode == "interior":
            bounds, dt = [10.0 * n + 10.0 for n in norms], 1e-3
        elif mode == "band":
            bounds, dt = [1.05 * n for n in norms], 1e-3  # inside (V̄/(1+ε), V̄]: smooth projection acts
        else:
            bounds, dt = [1.0001 * n for n in norms], 0.5  # a big Euler step leaves the ball
        net = AdaptiveDnn(sizes, gammas, bounds, 0.1, V, backend=backend)
        net.evaluate(v, a, e2)
        net.adapt(dt)
        expected = lit.step(V, lit.rates(V, gammas, v, a, e2), dt, bounds, 0.1)
        for W, E in zip(net.weights(), expected):
            worst = max(worst, float(np.max(np.abs(W - E))))
        hit[mode] += any(net.projection_active)
    assert worst <= 1e-12
    assert hit["band"] > 0 and hit["clamp"] > 0  # the cases really exercised the projection


def test_fused_and_generic_backends_agree_over_many_updates():
    rng = np.random.default_rng(3)
    sizes = [3, 4, 4, 4, 3]
    V = initial_weights(sizes, 0.5, 1)
    V[-1] = rng.normal(0.0, 0.3, V[-1].shape)
    nets = [AdaptiveDnn(sizes, [50.0] * 4, 25.0, 0.1, V, backend=b) for b in BACKENDS]
    for _ in range(300):
        v, a, e2 = (rng.normal(size=3).tolist() for _ in range(3))
        outs = [n.evaluate(v, a, e2) for n in nets]
        assert np.allclose(outs[0], outs[1], rtol=0.0, atol=1e-12)
        for n in nets:
            n.adapt(0.01)
    for W, G in zip(nets[0].weights(), nets[1].weights()):
        assert np.allclose(W, G, rtol=0.0, atol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
def test_input_jacobian_chain_equals_finite_differences(backend):
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(40):
        sizes, V, gammas, v, _, _ = random_case(rng, scale=1.0)
        net = AdaptiveDnn(sizes, gammas, 1e12, 0.1, V, backend=backend)
        jac = net.input_jacobian(v)
        fd = np.zeros_like(jac)
        for j in range(3):
            vp, vm = list(v), list(v)
            vp[j] += h
            vm[j] -= h
            fd[:, j] = (np.asarray(net.predict(vp)) - np.asarray(net.predict(vm))) / (2 * h)
        assert np.max(np.abs(jac - fd)) <= 1e-7 * max(1.0, np.max(np.abs(fd)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_suffix_chain_is_gradient_of_e2_dot_output_wrt_each_layer(backend):
    """b_iᵀ = e_2ᵀ ∂f̂_d/∂Φ̂_i, by central differences through the remaining layers."""
    rng = np.random.default_rng(12)
    h = 1e-6
    for _ in range(30):
        sizes, V, gammas, v, a, e2 = random_case(rng, scale=1.0)
        net = AdaptiveDnn(sizes, gammas, 1e12, 0.1, V, backend=backend)
        net.evaluate(v, a, e2)
        _, b_all = net.law_terms()
        _, Phis = lit.forward(V, v)
        k = len(V) - 1

        def from_layer(i: int, phi_i: np.ndarray, V=V, k=k) -> np.ndarray:
            z = phi_i
            for j in range(i + 1, k + 1):
                z = V[j].T @ lit.phi(z)
            return z

        for i in range(k + 1):
            grad = np.zeros(Phis[i].size)
            for c in range(Phis[i].size):
                dp = np.zeros_like(Phis[i])
                dp[c] = h
                grad[c] = (float(np.asarray(e2) @ from_layer(i, Phis[i] + dp).ravel())
                           - float(np.asarray(e2) @ from_layer(i, Phis[i] - dp).ravel())) / (2 * h)
            assert np.max(np.abs(b_all[i] - grad)) <= 1e-7 * max(1.0, np.max(np.abs(grad)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_lyapunov_cross_term_identity_pins_sign_and_orientation(backend):
    """Σ_i tr(Ṽ_iᵀ Γ_i⁻¹ V̂̇_i) = −e_2ᵀ Σ_i ι_i for arbitrary true weights V (Ṽ = V − V̂)."""
    rng = np.random.default_rng(13)
    for _ in range(60):
        sizes, V_hat, gammas, v, a, e2 = random_case(rng)
        V_true = [rng.normal(0.0, 0.7, Vi.shape) for Vi in V_hat]
        net = AdaptiveDnn(sizes, gammas, 1e12, 0.1, V_hat, backend=backend)
        net.evaluate(v, a, e2)
        rates = net.pending_rates()
        lhs = sum(
            np.trace((Vt - Vh).T @ np.linalg.inv(g * np.eye(Vh.shape[0])) @ R)
            for Vt, Vh, g, R in zip(V_true, V_hat, gammas, rates)
        )
        rhs = -float(np.asarray(e2) @ sum(lit.iota(V_hat, V_true, v, a)).ravel())
        assert abs(lhs - rhs) <= 1e-10 * max(1.0, abs(rhs))
        # The identity is not trivially satisfied: it is not 0 = 0.
        assert abs(rhs) > 1e-9


def test_smooth_projection_only_adds_a_nonpositive_lyapunov_term():
    """tr(Ṽᵀ (Proj(θ, Y) − Y)) ≥ 0 whenever the true weights satisfy ‖V‖² ≤ V̄."""
    rng = np.random.default_rng(14)
    acted = 0
    for _ in range(2000):
        shape = (5, 4)
        bound = 4.0
        theta = rng.normal(size=shape)
        theta *= np.sqrt(rng.uniform(bound / 1.1, bound) / np.sum(theta**2))  # in the projection band
        V = rng.normal(size=shape)
        V *= np.sqrt(rng.uniform(0.0, bound) / np.sum(V**2))
        Y = rng.normal(size=shape)
        P = lit.projection(theta, Y, bound, 0.1)
        acted += not np.array_equal(P, Y)
        assert np.sum((V - theta) * (P - Y)) >= -1e-12
    assert acted > 100


@pytest.mark.parametrize("backend", BACKENDS)
def test_projection_bound_holds_under_adversarial_sequence(backend):
    """10^5 steps chosen to push the weights outwards, huge Γ: ‖V̂_i‖_F² never exceeds V̄_i."""
    rng = np.random.default_rng(15)
    sizes = [3, 4, 4, 4, 3]
    V = initial_weights(sizes, 1.0, 0)
    V[-1] = rng.normal(0.0, 1.0, V[-1].shape)
    bound = 9.0
    net = AdaptiveDnn(sizes, [2e6] * 4, bound, 0.1, V, backend=backend)
    worst = 0.0
    clamped_steps = 0
    for step in range(100_000):
        v = (rng.normal(size=3) * 3.0).tolist()
        a = (rng.normal(size=3) * 5.0).tolist()
        e2 = (rng.normal(size=3) * 10.0 ** rng.uniform(-6, 2)).tolist()
        net.evaluate(v, a, e2)
        # Outward for the last layer: ⟨V̂_k, −Γ a_k e2ᵀ⟩ = −Γ (V̂_kᵀ a_k)·e2 > 0.
        if float(np.dot(net.output_rate, e2)) > 0.0:
            e2 = [-x for x in e2]
            net.evaluate(v, a, e2)
        dt = (1e-4, 1e-2, 0.05)[step % 3]
        net.adapt(dt)
        clamped_steps += any(net.projection_active)
        worst = max(worst, max(net.weight_norms_sq_exact()) / bound)  # every step, exact sums
        if step % 100 == 0:  # and, independently, numpy's sum over the exported matrices
            worst = max(worst, max(float(np.sum(W * W)) for W in net.weights()) / bound)
    assert worst <= 1.0
    assert clamped_steps > 10_000  # the sequence really lived on the bound


def test_bias_rows_never_move_without_projection():
    rng = np.random.default_rng(16)
    sizes = [3, 5, 4, 3]
    V = [rng.normal(0.0, 0.5, (sizes[i] + 1, sizes[i + 1])) for i in range(3)]
    net = AdaptiveDnn(sizes, [10.0] * 3, 1e9, 0.1, V)
    for _ in range(100):
        net.evaluate(rng.normal(size=3).tolist(), rng.normal(size=3).tolist(), rng.normal(size=3).tolist())
        net.adapt(0.01)
    W = net.weights()
    moved = [float(np.max(np.abs(W[i][:-1] - V[i][:-1]))) for i in range(3)]
    assert all(np.array_equal(W[i][-1], V[i][-1]) for i in range(3))  # bias rows: bit-identical
    assert min(moved) > 1e-6  # and the other rows did adapt


def test_zero_output_layer_init_gives_zero_feedforward_and_only_last_layer_moves_first():
    sizes = [3, 4, 4, 4, 3]
    V = initial_weights(sizes, 0.5, 0)
    assert np.all(V[-1] == 0.0) and all(np.any(Vi != 0.0) for Vi in V[:-1])
    net = AdaptiveDnn(sizes, [1e4] * 4, 25.0, 0.1, V)
    assert net.evaluate([0.1, 0.2, 0.0], [0.1, 0.0, 0.0], [0.5, 0.5, 0.5]) == (0.0, 0.0, 0.0)
    net.adapt(0.01)
    W = net.weights()
    assert all(np.array_equal(W[i], V[i]) for i in range(3)) and np.any(W[3] != 0.0)
