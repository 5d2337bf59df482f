"""The DNN feed-forward f̂_d (DNN:fd:hat) and its adaptation law (DNN:dhatW), fast path.

Network (paper notation; sizes [N0, N1, …, Nk, N_{k+1}], layers i = 0..k):

    Φ̂_0 = V̂_0ᵀ x_d,   Φ̂_j = V̂_jᵀ φ(Φ̂_{j−1}),   f̂_d = Φ̂_k,
    x_d = [ṗ_dᵀ, 1]ᵀ,  φ(z) = [σ(z); 1] (bias last),  V̂_i ∈ R^{(N_i+1)×N_{i+1}},
    φ'(z) = [diag σ'(z); 0ᵀ] ∈ R^{(N_i+1)×N_i}.

Adaptation, for every layer i (Γ_i = γ_i I, scalar per layer in the config):

    V̂̇_i = proj(−Γ_i a_i b_iᵀ)
    a_0 = ẋ_d = [p̈_dᵀ, 0]ᵀ,         a_i = φ̂'_i V̂_{i−1}ᵀ a_{i−1}     (prefix products)
    b_k = e_2,                      b_{i} = φ̂'_{i+1}ᵀ V̂_{i+1} b_{i+1}  (suffix products)

a_i is the chain φ̂'_i V̂_{i−1}ᵀ … φ̂'_1 V̂_0ᵀ ẋ_d and b_iᵀ the chain
e_2ᵀ V̂_kᵀ φ̂'_k … V̂_{i+1}ᵀ φ̂'_{i+1} of (DNN:dhatW); forming both once per
update makes the cost O(k) instead of O(k²) (dnn_literal.py has the formula
term by term; tests hold the two equal). The bias rows of every V̂_i never move
under the law itself (last entries of ẋ_d and of each a_i are zero), only by
the projection's rescaling.

Discretisation: explicit Euler on the sample intervals. ``evaluate`` computes
f̂_d and the law's direction at the current weights; the next ``adapt(dt)``
applies that direction over the interval dt that followed, then projection.py
keeps ‖V̂_i‖_F² ≤ V̄_i.

Plain-float Python on purpose: for these 4×5 matrices every numpy call costs
more than the arithmetic (≈ 1 µs each, ≈ 70 of them per update). Two
backends compute the same thing:

* "fused" (dnn_fused.py): straight-line code generated for the network's
  shape, every weight a local; used up to FUSED_MAX_WEIGHTS weights (the
  paper's network has 71). This is what meets the 30 µs budget.
* "generic": layer i as a list of its N_{i+1} columns (each N_i + 1 floats,
  column c feeds output neuron c), V̂_iᵀ h as one sum(map(mul, …)) per
  column; for any size.

Tests hold both to the literal transcription (dnn_literal.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import mul

import numpy as np

from controller.dnn_fused import FUSED_MAX_WEIGHTS, FusedKernel
from controller.errors import ControllerConfigError
from controller.projection import projected_step

# Re-synchronise the running ‖V̂_i‖² with an exact sum every this many steps:
# the running value is exact up to rounding, this only stops drift over hours.
_RESYNC_EVERY = 256


def _sigmoid_safe(z: float) -> float:
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def initial_weights(sizes: Sequence[int], init_std: float, seed: int) -> list[np.ndarray]:
    """Seeded N(0, init_std²) hidden layers, zero output layer.

    The paper gives no initial weights. All-zero is a fixed point of the law
    (every b_i with i < k and every a_i with i > 0 vanish), so the hidden layers
    start random; a zero output layer gives f̂_d = 0 at start, so engaging
    DNN-RISE starts exactly like RISE.
    """
    rng = np.random.default_rng(seed)
    out = []
    last = len(sizes) - 2
    for i in range(len(sizes) - 1):
        shape = (sizes[i] + 1, sizes[i + 1])
        out.append(np.zeros(shape) if i == last else rng.normal(0.0, init_std, size=shape))
    return out


class AdaptiveDnn:
    """f̂_d and the adaptation of every V̂_i, on plain floats."""

    def __init__(
        self,
        sizes: Sequence[int],
        gammas: Sequence[float],
        bound_sq: float | Sequence[float],
        epsilon: float,
        weights: Sequence[np.ndarray],
        backend: str = "auto",
    ) -> None:
        sizes = [int(n) for n in sizes]
        if len(sizes) < 2 or min(sizes) < 1:
            raise ControllerConfigError(f"sizes must be [N0, N1..Nk, N_out] with every N >= 1, got {sizes}")
        n_layers = len(sizes) - 1
        if len(gammas) != n_layers:
            raise ControllerConfigError(f"need one Γ per layer ({n_layers}), got {len(gammas)}")
        if isinstance(bound_sq, (int, float)):
            bound_sq = [float(bound_sq)] * n_layers
        if len(bound_sq) != n_layers or min(bound_sq) <= 0.0:
            raise ControllerConfigError(f"need one positive V̄_i per layer ({n_layers}), got {bound_sq}")
        if not 0.0 < epsilon <= 1.0:
            raise ControllerConfigError(f"projection epsilon must be in (0, 1], got {epsilon}")
        if any(not (g > 0.0 and math.isfinite(g)) for g in gammas):
            raise ControllerConfigError(f"every Γ_i must be positive and finite, got {list(gammas)}")
        n_weights = sum((sizes[i] + 1) * sizes[i + 1] for i in range(n_layers))
        if backend == "auto":
            backend = "fused" if n_weights <= FUSED_MAX_WEIGHTS else "generic"
        if backend not in ("fused", "generic"):
            raise ControllerConfigError(f"backend must be auto, fused or generic, got {backend!r}")
        self.backend = backend
        self.sizes = tuple(sizes)
        self.n_layers = n_layers
        self.gammas = tuple(float(g) for g in gammas)
        self.bound_sq = tuple(float(b) for b in bound_sq)
        self.epsilon = float(epsilon)
        self._inner_sq = tuple(b / (1.0 + self.epsilon) for b in self.bound_sq)  # smooth projection starts here
        self._near_sq = tuple(b * (1.0 - 1e-9) for b in self.bound_sq)  # re-check the exact norm from here
        self._kernel = FusedKernel(sizes) if backend == "fused" else None
        self._W: tuple[float, ...] = ()  # fused storage (flat, see dnn_fused.py)
        self._cols: list[list[list[float]]] = [[] for _ in range(n_layers)]  # generic storage
        self._norm_sq = [0.0] * n_layers
        # Generic law direction at the last evaluate(): a_i, b_i, u_i = V̂_iᵀ a_i per layer.
        self._a: list[list[float]] = [[] for _ in range(n_layers)]
        self._b: list[list[float]] = [[] for _ in range(n_layers)]
        self._u: list[list[float]] = [[] for _ in range(n_layers)]
        self._s: list[list[float]] = [[] for _ in range(n_layers + 1)]  # σ'(Φ̂_{i−1}) for φ̂'_i
        self._P: tuple = ()  # fused law direction
        self._pending = False
        self._steps = 0
        self.projection_active = [False] * n_layers  # smooth operator or clamp acted on the last step
        self.faults = 0  # layer steps skipped because the law's step was not finite
        self.output: list[float] | tuple[float, ...] = [0.0] * sizes[-1]
        self.output_rate: list[float] | tuple[float, ...] = [0.0] * sizes[-1]  # df̂_d/dt along ẋ_d, weights frozen
        self.set_weights(weights)

    # ------------------------------------------------------------ weights
    def set_weights(self, weights: Sequence[np.ndarray]) -> None:
        if len(weights) != self.n_layers:
            raise ControllerConfigError(f"need {self.n_layers} weight matrices, got {len(weights)}")
        cols_all = []
        for i, w in enumerate(weights):
            w = np.asarray(w, dtype=float)
            shape = (self.sizes[i] + 1, self.sizes[i + 1])
            if w.shape != shape:
                raise ControllerConfigError(f"V̂_{i} must be {shape}, got {w.shape}")
            if not np.all(np.isfinite(w)):
                raise ControllerConfigError(f"V̂_{i} has non-finite entries")
            n2 = float(np.sum(w * w))
            if n2 > self.bound_sq[i]:
                # An initial guess outside the bound would be projected at once anyway.
                w = w * math.sqrt(self.bound_sq[i] / n2)
            cols_all.append([list(map(float, col)) for col in w.T])
        self._store(cols_all)
        for i in range(self.n_layers):
            self._norm_sq[i] = self._exact_norm_sq(i)
            self._enforce_bound(i)
        self._pending = False

    def _store(self, cols_all: list[list[list[float]]]) -> None:
        if self._kernel is None:
            self._cols = cols_all
        else:
            flat: list[float] = []
            for cols in cols_all:
                for r in range(len(cols[0])):
                    flat.extend(col[r] for col in cols)
            self._W = tuple(flat)

    def _layer_cols(self) -> list[list[list[float]]]:
        if self._kernel is None:
            return self._cols
        out = []
        n = self.sizes
        for i, off in enumerate(self._kernel.offsets):
            nc = n[i + 1]
            block = self._W[off : off + (n[i] + 1) * nc]
            out.append([list(block[c::nc]) for c in range(nc)])
        return out

    def weights(self) -> list[np.ndarray]:
        """V̂_i as (N_i+1)×N_{i+1} arrays (copies)."""
        return [np.array(cols, dtype=float).T.copy() for cols in self._layer_cols()]

    def weight_norms(self) -> list[float]:
        """‖V̂_i‖_F per layer."""
        return [math.sqrt(n2) for n2 in self._norm_sq]

    def weight_norms_sq_exact(self) -> list[float]:
        return [self._exact_norm_sq(i) for i in range(self.n_layers)]

    def _exact_norm_sq(self, i: int) -> float:
        """‖V̂_i‖² by a correctly rounded sum (math.fsum), not the running value."""
        if self._kernel is None:
            return math.fsum(math.fsum(map(mul, c, c)) for c in self._cols[i])
        off = self._kernel.offsets[i]
        block = self._W[off : off + (self.sizes[i] + 1) * self.sizes[i + 1]]
        return math.fsum(map(mul, block, block))

    def _rescale(self, i: int, s: float) -> None:
        scale = s.__mul__
        if self._kernel is None:
            self._cols[i] = [list(map(scale, c)) for c in self._cols[i]]
        else:
            off = self._kernel.offsets[i]
            end = off + (self.sizes[i] + 1) * self.sizes[i + 1]
            W = self._W
            self._W = W[:off] + tuple(map(scale, W[off:end])) + W[end:]
        self._norm_sq[i] = self._exact_norm_sq(i)

    def _enforce_bound(self, i: int) -> None:
        """‖V̂_i‖² ≤ V̄_i by any summation. The running norm is exact only up to rounding, so
        a layer the step left on the bound may sit a hair above it; a layer within 1e-14 of
        the bound is pulled 2e-14 inside, far more than any float sum of these sizes errs
        (numpy's pairwise sum, a plain sum and math.fsum then all agree)."""
        bound = self.bound_sq[i]
        limit = bound * (1.0 - 1e-14)
        while self._norm_sq[i] > limit:
            self._rescale(i, math.sqrt(bound * (1.0 - 2e-14) / self._norm_sq[i]))

    # ------------------------------------------------------------ forward
    def predict(self, pd_dot: Sequence[float]) -> list[float]:
        """f̂_d(x_d) only: no chains, no state change (checks and tools)."""
        h = [float(x) for x in pd_dot]
        h.append(1.0)
        last = self.n_layers - 1
        for i, cols in enumerate(self._layer_cols()):
            phi = [sum(map(mul, c, h)) for c in cols]
            if i == last:
                return phi
            h = [_sigmoid_safe(z) for z in phi]
            h.append(1.0)
        raise AssertionError("unreachable")  # pragma: no cover

    def evaluate(self, pd_dot: Sequence[float], pd_ddot: Sequence[float], e2: Sequence[float]) -> Sequence[float]:
        """f̂_d at x_d = [ṗ_dᵀ, 1]ᵀ, and the law's direction for the next adapt()."""
        if self._kernel is not None:
            res = self._kernel.evaluate(self._W, pd_dot, pd_ddot, e2)
            if res is None:  # a sigmoid argument below −709: the safe, generic path
                self._evaluate_generic(self._layer_cols(), pd_dot, pd_ddot, e2)
                self._P = self._pack_pending()
            else:
                self.output, self.output_rate, self._P = res
            self._pending = True
            return self.output
        self._evaluate_generic(self._cols, pd_dot, pd_ddot, e2)
        self._pending = True
        return self.output

    def _evaluate_generic(self, cols_all, pd_dot, pd_ddot, e2) -> None:
        exp = math.exp
        h = list(pd_dot)
        h.append(1.0)
        a = list(pd_ddot)
        a.append(0.0)
        last = self.n_layers - 1
        A, U, S = self._a, self._u, self._s
        for i in range(last):
            cols = cols_all[i]
            phi = [sum(map(mul, c, h)) for c in cols]
            u = [sum(map(mul, c, a)) for c in cols]
            A[i] = a
            U[i] = u
            try:
                h = [1.0 / (1.0 + exp(-z)) for z in phi]
            except OverflowError:  # z < −709: only with extreme weights or inputs
                h = [_sigmoid_safe(z) for z in phi]
            s = [q - q * q for q in h]  # σ' = σ(1 − σ)
            S[i + 1] = s
            h.append(1.0)
            a = [x * y for x, y in zip(s, u)]
            a.append(0.0)
        cols = cols_all[last]
        out = [sum(map(mul, c, h)) for c in cols]
        u = [sum(map(mul, c, a)) for c in cols]
        A[last] = a
        U[last] = u
        # Suffix products: b_{i−1} = φ̂'_iᵀ V̂_i b_i. zip(*cols) walks the rows of
        # V̂_i; zip with σ' (N_i long) drops the bias row, which φ̂'ᵀ zeroes.
        b = list(e2)
        B = self._b
        B[last] = b
        for i in range(last, 0, -1):
            w = [sum(map(mul, row, b)) for row in zip(*cols_all[i])]
            b = [x * y for x, y in zip(S[i], w)]
            B[i - 1] = b
        self.output = tuple(out)
        self.output_rate = tuple(u)

    def _pack_pending(self) -> tuple:
        """The generic direction (self._a, _b, _u) in the fused kernel's pending layout."""
        P: list[float] = []
        for a, b in zip(self._a, self._b):
            P.extend(a[:-1])
            P.extend(b)
        for a, b, u in zip(self._a, self._b, self._u):
            P += [sum(map(mul, u, b)), sum(map(mul, a, a)), sum(map(mul, b, b))]
        return tuple(P)

    def clear_pending(self) -> None:
        self._pending = False

    # ---------------------------------------------------------- adaptation
    def adapt(self, dt: float) -> None:
        """Apply the last evaluate()'s law over dt: V̂_i ← clamp(V̂_i + dt·proj(−Γ_i a_i b_iᵀ))."""
        if not self._pending or dt <= 0.0:
            self._pending = False
            return
        self._pending = False
        self._steps += 1
        if self._kernel is not None:
            self._W, self._norm_sq, self.projection_active, faults, near = self._kernel.adapt(
                self._W, self._norm_sq, self._P, dt, self.gammas, self.bound_sq, self.epsilon,
                self._inner_sq, self._near_sq,
            )
            self.faults += faults
        else:
            self._adapt_generic(dt)
            near = True
        if near or self._steps % _RESYNC_EVERY == 0:
            # The running ‖V̂_i‖² is exact up to rounding; where rounding could
            # matter (at the bound) or once in a while, use the exact sum.
            for i in range(self.n_layers):
                if self._norm_sq[i] > self._near_sq[i] or self._steps % _RESYNC_EVERY == 0:
                    self._norm_sq[i] = self._exact_norm_sq(i)
                    self._enforce_bound(i)

    def _adapt_generic(self, dt: float) -> None:
        eps = self.epsilon
        active = self.projection_active
        for i in range(self.n_layers):
            a = self._a[i]
            b = self._b[i]
            g = self.gammas[i]
            a2 = sum(map(mul, a, a))
            b2 = sum(map(mul, b, b))
            active[i] = False
            if a2 == 0.0 or b2 == 0.0:
                continue  # Y = 0: nothing moves
            # ⟨V̂, a bᵀ⟩ = aᵀ V̂ b = (V̂ᵀ a)·b, and V̂ᵀ a was formed in evaluate().
            inner = -g * sum(map(mul, self._u[i], b))
            y2 = g * g * a2 * b2
            if not math.isfinite(y2):
                self.faults += 1
                continue
            alpha, beta, n2, smooth, clamped = projected_step(self._norm_sq[i], inner, y2, self.bound_sq[i], eps, dt)
            k = -beta * g  # θ⁺ = α θ + β Y = α θ + (−β γ) a bᵀ
            cols = self._cols[i]
            for c, bc in enumerate(b):
                kb = k * bc
                cols[c] = [alpha * w + kb * x for w, x in zip(cols[c], a)]
            active[i] = smooth or clamped
            self._norm_sq[i] = n2

    # ------------------------------------------------------ test/tool views
    def law_terms(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """(a_i, b_i) of the last evaluate() as arrays."""
        if self._kernel is not None:
            a_all, b_all = self._kernel.unpack_pending(self._P)
            return [np.array(a) for a in a_all], [np.array(b) for b in b_all]
        return [np.array(a) for a in self._a], [np.array(b) for b in self._b]

    def pending_rates(self) -> list[np.ndarray]:
        """Unprojected V̂̇_i = −Γ_i a_i b_iᵀ of the last evaluate() (tests compare it with the literal formula)."""
        a_all, b_all = self.law_terms()
        return [-g * np.outer(a, b) for g, a, b in zip(self.gammas, a_all, b_all)]

    def input_jacobian(self, pd_dot: Sequence[float]) -> np.ndarray:
        """∂f̂_d/∂ṗ_d (N_out × N0) through the prefix chain V̂_kᵀ φ̂'_k … V̂_0ᵀ, one unit ẋ per column."""
        n0 = self.sizes[0]
        jac = np.zeros((self.sizes[-1], n0))
        saved = (
            self._pending, self._P, list(self._a), list(self._b), list(self._u), list(self._s),
            self.output, self.output_rate,
        )
        try:
            for j in range(n0):
                unit = [0.0] * n0
                unit[j] = 1.0
                self.evaluate(pd_dot, unit, [0.0] * self.sizes[-1])
                jac[:, j] = self.output_rate
        finally:
            (self._pending, self._P, self._a, self._b, self._u, self._s, self.output, self.output_rate) = saved
        return jac
