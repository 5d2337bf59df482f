"""The projection of (DNN:dhatW), discretised: a smooth operator plus a clamp.

The paper says "continuous projection" keeping ‖V̂_i‖_F² ≤ V̄_i and leaves the
operator open. Choice: the Lavretsky–Gibson smooth projection on the convex
function

    f(θ) = ((1 + ε) ‖θ‖² − V̄) / (ε V̄),

which is ≤ 0 inside the inner ball ‖θ‖² ≤ V̄/(1+ε), 1 on the bound ‖θ‖² = V̄,
and Proj(θ, Y) = Y − f (⟨θ,Y⟩/‖θ‖²) θ when f > 0 and ⟨θ,Y⟩ > 0 (Y pointing
out), else Y. In continuous time this keeps ‖θ‖² ≤ V̄ and adds only a
non-positive term to the Lyapunov derivative: with Ṽ = V − θ and ‖V‖² ≤ V̄,
tr(Ṽᵀ (Proj − Y)) ≥ 0, and Ė contains −k2 tr(Ṽᵀ Γ⁻¹ V̂̇). With Γ_i = γ_i I (the
config's scalar per layer) the Γ-weighted operator reduces to this Frobenius
form.

Discretisation: explicit Euler at the control rate, θ⁺ = θ + dt·Proj(θ, Y),
then — because a finite step can still leave the ball — the exact Euclidean
projection onto the ball (a radial rescale when ‖θ⁺‖² > V̄). The bound then
holds at every sample, not only in the continuous-time limit.

Everything here works on scalars: the DNN passes ‖θ‖², ⟨θ,Y⟩ and ‖Y‖², which
it gets from products it has already formed, and applies θ⁺ = α θ + β Y
itself, so no extra pass over the weights is needed.
"""

from __future__ import annotations

import math


def projected_step(
    norm_sq: float, inner: float, y_norm_sq: float, bound_sq: float, epsilon: float, dt: float
) -> tuple[float, float, float, bool, bool]:
    """One Euler step of θ̇ = Proj(θ, Y), clamped to ‖θ⁺‖² ≤ bound_sq.

    Inputs: norm_sq = ‖θ‖², inner = ⟨θ, Y⟩, y_norm_sq = ‖Y‖² (Frobenius).
    Returns (α, β, ‖θ⁺‖², smooth_active, clamped) with θ⁺ = α θ + β Y; a plain
    tuple because this runs once per layer per control update.
    """
    c = 0.0
    smooth = False
    if norm_sq > 0.0 and inner > 0.0:
        f = ((1.0 + epsilon) * norm_sq - bound_sq) / (epsilon * bound_sq)
        if f > 0.0:
            c = f * inner / norm_sq
            smooth = True
    alpha = 1.0 - dt * c
    beta = dt
    # ‖αθ + βY‖² from the three scalars.
    new_sq = alpha * alpha * norm_sq + 2.0 * alpha * beta * inner + beta * beta * y_norm_sq
    clamped = False
    if new_sq > bound_sq:
        s = math.sqrt(bound_sq / new_sq)
        alpha *= s
        beta *= s
        new_sq = bound_sq
        clamped = True
    return alpha, beta, max(new_sq, 0.0), smooth, clamped
