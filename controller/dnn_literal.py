"""Literal, slow transcription of (DNN:fd:hat), (DNN:dhatW) and the ι_i of the proof.

For tests only: every product is written in the order the paper prints it,
with the full matrices (Γ_i as a diagonal matrix, φ̂'_i with its zero bias
row), so that the fast path in dnn.py can be checked against the formula
itself rather than against a second clever implementation.

Shapes: V[i] is (N_i+1) × N_{i+1}; vectors are column vectors (n × 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import reduce

import numpy as np


def _col(v: Sequence[float]) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(-1, 1)


def sigma(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


def phi(z: np.ndarray) -> np.ndarray:
    """φ(z) = [σ(z); 1]."""
    return np.vstack([sigma(z), np.ones((1, 1))])


def phi_prime(z: np.ndarray) -> np.ndarray:
    """φ'(z) = ∂φ/∂z = [diag σ'(z); 0ᵀ], (N+1) × N."""
    s = sigma(z).ravel()
    return np.vstack([np.diag(s * (1.0 - s)), np.zeros((1, s.size))])


def forward(V: Sequence[np.ndarray], pd_dot: Sequence[float]) -> tuple[np.ndarray, list[np.ndarray]]:
    """f̂_d and [Φ̂_0 … Φ̂_k]: Φ̂_0 = V̂_0ᵀ x_d, Φ̂_j = V̂_jᵀ φ(Φ̂_{j−1})."""
    x_d = np.vstack([_col(pd_dot), np.ones((1, 1))])
    Phis = [V[0].T @ x_d]
    for j in range(1, len(V)):
        Phis.append(V[j].T @ phi(Phis[j - 1]))
    return Phis[-1], Phis


def rates(
    V: Sequence[np.ndarray],
    gammas: Sequence[float],
    pd_dot: Sequence[float],
    pd_ddot: Sequence[float],
    e2: Sequence[float],
) -> list[np.ndarray]:
    """−Γ_i φ̂'_i V̂_{i−1}ᵀ … φ̂'_1 V̂_0ᵀ ẋ_d e_2ᵀ V̂_kᵀ φ̂'_k … V̂_{i+1}ᵀ φ̂'_{i+1}, for i = 0..k (before proj)."""
    k = len(V) - 1
    _, Phis = forward(V, pd_dot)
    x_dot = np.vstack([_col(pd_ddot), np.zeros((1, 1))])
    e2c = _col(e2)
    dphi = {i: phi_prime(Phis[i - 1]) for i in range(1, k + 1)}  # φ̂'_i evaluated at Φ̂_{i−1}
    out = []
    for i in range(k + 1):
        Gamma = gammas[i] * np.eye(V[i].shape[0])
        left = [Gamma]
        for j in range(i, 0, -1):  # φ̂'_i V̂_{i−1}ᵀ φ̂'_{i−1} … φ̂'_1 V̂_0ᵀ
            left += [dphi[j], V[j - 1].T]
        left.append(x_dot)
        right = [e2c.T]
        for j in range(k, i, -1):  # V̂_kᵀ φ̂'_k … V̂_{i+1}ᵀ φ̂'_{i+1}
            right += [V[j].T, dphi[j]]
        out.append(-reduce(np.matmul, left + right))
    return out


def iota(
    V_hat: Sequence[np.ndarray], V_true: Sequence[np.ndarray], pd_dot: Sequence[float], pd_ddot: Sequence[float]
) -> list[np.ndarray]:
    """ι_i = V̂_kᵀ φ̂'_k … Ṽ_iᵀ φ̂'_i … V̂_1ᵀ φ̂'_1 V̂_0ᵀ ẋ_d with Ṽ_i = V_i − V̂_i (ι_k with Ṽ_k, see the notes)."""
    k = len(V_hat) - 1
    _, Phis = forward(V_hat, pd_dot)
    x_dot = np.vstack([_col(pd_ddot), np.zeros((1, 1))])
    dphi = {i: phi_prime(Phis[i - 1]) for i in range(1, k + 1)}
    out = []
    for i in range(k + 1):
        factors = []
        for j in range(k, -1, -1):
            Vj = (V_true[j] - V_hat[j]) if j == i else V_hat[j]
            factors.append(Vj.T)
            if j > 0:
                factors.append(dphi[j])
        factors.append(x_dot)
        out.append(reduce(np.matmul, factors))
    return out


def projection(theta: np.ndarray, Y: np.ndarray, bound_sq: float, epsilon: float) -> np.ndarray:
    """Lavretsky–Gibson smooth projection, matrix form, with ∇f written out."""
    f = ((1.0 + epsilon) * np.sum(theta * theta) - bound_sq) / (epsilon * bound_sq)
    grad = 2.0 * (1.0 + epsilon) * theta / (epsilon * bound_sq)
    g_dot_y = np.sum(grad * Y)
    if f > 0.0 and g_dot_y > 0.0:
        return Y - grad * (g_dot_y / np.sum(grad * grad)) * f
    return Y


def step(
    V: Sequence[np.ndarray], rates_: Sequence[np.ndarray], dt: float, bound_sq: Sequence[float], epsilon: float
) -> list[np.ndarray]:
    """V̂_i⁺ = Π_ball(V̂_i + dt · proj(V̂_i, rate_i)): Euler step, then the Euclidean projection onto the ball."""
    out = []
    for Vi, Yi, b in zip(V, rates_, bound_sq):
        W = Vi + dt * projection(Vi, Yi, b, epsilon)
        n2 = np.sum(W * W)
        if n2 > b:
            W = W * np.sqrt(b / n2)
        out.append(W)
    return out
