"""Straight-line kernels of the DNN law for one network shape, generated once.

Same mathematics as the generic path in dnn.py (prefix products a_i, suffix
products b_i, outer-product update, projection.py's step), unrolled into
plain-float Python for a fixed [N0, N1..Nk, N_out]: every weight is a local
variable, every product one multiply. At the paper's size that removes the
per-element list/iterator overhead that dominates the generic path (≈ 55 µs
→ ≈ 10 µs per update on this machine). Generated source is readable
(``FusedKernel.source``); tests hold both paths equal to the literal formula.

Flat weight order: layer i, then row r (0..N_i, the bias row last), then
column c (0..N_{i+1}−1): W[off_i + r·N_{i+1} + c] = V̂_i[r, c].

Pending tuple P (the law's direction at the evaluated weights), per layer in
order: a_i[0..N_i−1] (the zero bias entry dropped), then b_i[0..N_{i+1}−1],
then for every layer (u_i·b_i, ‖a_i‖², ‖b_i‖²) with u_i = V̂_iᵀ a_i.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from controller.projection import projected_step

# Above this many weights the generated function gets long to compile and the
# generic path's per-element overhead is no longer dominant: use dnn.py's.
FUSED_MAX_WEIGHTS = 1200


def _w(i: int, r: int, c: int) -> str:
    return f"w{i}_{r}_{c}"


def _sum(terms: list[str]) -> str:
    return " + ".join(terms) if terms else "0.0"


class FusedKernel:
    def __init__(self, sizes: Sequence[int]) -> None:
        self.sizes = tuple(int(n) for n in sizes)
        n = self.sizes
        self.n_layers = len(n) - 1
        self.offsets = []
        off = 0
        for i in range(self.n_layers):
            self.offsets.append(off)
            off += (n[i] + 1) * n[i + 1]
        self.n_weights = off
        self.source = self._generate()
        ns: dict = {"exp": math.exp, "projected_step": projected_step, "OverflowError": OverflowError, "INF": math.inf}
        exec(compile(self.source, f"<dnn_fused {list(n)}>", "exec"), ns)  # noqa: S102 - our own generated code
        self.evaluate = ns["evaluate"]
        self.adapt = ns["adapt"]

    # ----------------------------------------------------------- generator
    def _weight_names(self) -> list[str]:
        n = self.sizes
        return [_w(i, r, c) for i in range(self.n_layers) for r in range(n[i] + 1) for c in range(n[i + 1])]

    def _pending_names(self) -> list[str]:
        n = self.sizes
        names = []
        for i in range(self.n_layers):
            names += [f"a{i}_{r}" for r in range(n[i])]
            names += [f"b{i}_{c}" for c in range(n[i + 1])]
        for i in range(self.n_layers):
            names += [f"ub{i}", f"aa{i}", f"bb{i}"]
        return names

    def _generate(self) -> str:
        n = self.sizes
        k = self.n_layers - 1
        wn = self._weight_names()
        L: list[str] = []
        emit = L.append
        # ---------------- evaluate(W, v, acc, e) -> (out, rate, P)
        emit("def evaluate(W, v, acc, e):")
        emit(f"    ({', '.join(wn)},) = W")
        emit(f"    ({', '.join(f'h0_{r}' for r in range(n[0]))},) = v")
        emit(f"    ({', '.join(f'a0_{r}' for r in range(n[0]))},) = acc")
        emit(f"    ({', '.join(f'b{k}_{c}' for c in range(n[-1]))},) = e")
        for i in range(self.n_layers):
            for c in range(n[i + 1]):
                z = [f"{_w(i, r, c)} * h{i}_{r}" for r in range(n[i])] + [_w(i, n[i], c)]
                emit(f"    z{i}_{c} = {_sum(z)}")
                emit(f"    u{i}_{c} = {_sum([f'{_w(i, r, c)} * a{i}_{r}' for r in range(n[i])])}")
            if i == k:
                break
            emit("    try:")
            for c in range(n[i + 1]):
                emit(f"        h{i + 1}_{c} = 1.0 / (1.0 + exp(-z{i}_{c}))")
            emit("    except OverflowError:")
            emit("        return None")
            for c in range(n[i + 1]):
                emit(f"    s{i + 1}_{c} = h{i + 1}_{c} - h{i + 1}_{c} * h{i + 1}_{c}")
                emit(f"    a{i + 1}_{c} = s{i + 1}_{c} * u{i}_{c}")
        # suffix products b_{i-1} = φ'_iᵀ V̂_i b_i (bias row dropped)
        for i in range(k, 0, -1):
            for r in range(n[i]):
                t = _sum([f"{_w(i, r, c)} * b{i}_{c}" for c in range(n[i + 1])])
                emit(f"    b{i - 1}_{r} = s{i}_{r} * ({t})")
        for i in range(self.n_layers):
            emit(f"    ub{i} = {_sum([f'u{i}_{c} * b{i}_{c}' for c in range(n[i + 1])])}")
            emit(f"    aa{i} = {_sum([f'a{i}_{r} * a{i}_{r}' for r in range(n[i])])}")
            emit(f"    bb{i} = {_sum([f'b{i}_{c} * b{i}_{c}' for c in range(n[i + 1])])}")
        out = ", ".join(f"z{k}_{c}" for c in range(n[-1]))
        rate = ", ".join(f"u{k}_{c}" for c in range(n[-1]))
        emit(f"    return ({out},), ({rate},), ({', '.join(self._pending_names())},)")
        emit("")
        # ---------------- adapt(W, N, P, dt, G, BND, eps, INNER, NEAR) -> (W', N', active, faults, near)
        # INNER[i] = V̄_i/(1+ε): below it the smooth projection is inactive, so
        # unless the Euler step leaves the ball (then projected_step clamps) the
        # step is the plain θ + dt·Y, inlined to skip a call per layer.
        # NEAR[i] = V̄_i(1 − 1e-9): at or above it the caller re-checks exactly.
        emit("def adapt(W, N, P, dt, G, BND, eps, INNER, NEAR):")
        emit(f"    ({', '.join(wn)},) = W")
        emit(f"    ({', '.join(self._pending_names())},) = P")
        emit("    N = list(N)")
        emit(f"    act = [False] * {self.n_layers}")
        emit("    faults = 0")
        for i in range(self.n_layers):
            emit(f"    g = G[{i}]")
            emit(f"    y2 = g * g * aa{i} * bb{i}")
            emit(f"    n2 = N[{i}]")
            emit(f"    if aa{i} == 0.0 or bb{i} == 0.0 or y2 != y2 or y2 == INF:")
            emit(f"        faults += not (aa{i} == 0.0 or bb{i} == 0.0)")
            emit(f"        al{i} = 1.0")
            emit(f"        k{i} = 0.0")
            emit("    else:")
            emit(f"        ip = -g * ub{i}")
            emit("        new2 = n2 + 2.0 * dt * ip + dt * dt * y2")
            emit(f"        if (n2 <= INNER[{i}] or ip <= 0.0) and new2 <= BND[{i}]:")
            emit(f"            al{i} = 1.0")
            emit(f"            k{i} = -dt * g")
            emit(f"            N[{i}] = new2")
            emit("        else:")
            emit(f"            al{i}, be, N[{i}], sm, cl = projected_step(n2, ip, y2, BND[{i}], eps, dt)")
            emit(f"            k{i} = -be * g")
            emit(f"            act[{i}] = sm or cl")
            for c in range(n[i + 1]):
                emit(f"    kb{i}_{c} = k{i} * b{i}_{c}")
        near = " or ".join(f"N[{i}] > NEAR[{i}]" for i in range(self.n_layers))
        new = []
        for i in range(self.n_layers):
            for r in range(n[i] + 1):
                for c in range(n[i + 1]):
                    if r == n[i]:
                        new.append(f"al{i} * {_w(i, r, c)}")  # bias row: a_i's last entry is 0
                    else:
                        new.append(f"al{i} * {_w(i, r, c)} + kb{i}_{c} * a{i}_{r}")
        emit("    return (")
        for expr in new:
            emit(f"        {expr},")
        emit(f"    ), N, act, faults, {near}")
        return "\n".join(L) + "\n"

    # ---------------------------------------------------------- decoding
    def unpack_pending(self, P: tuple) -> tuple[list[list[float]], list[list[float]]]:
        """(a_i with its zero bias entry restored, b_i) from a pending tuple."""
        n = self.sizes
        a_all, b_all = [], []
        j = 0
        for i in range(self.n_layers):
            a_all.append(list(P[j : j + n[i]]) + [0.0])
            j += n[i]
            b_all.append(list(P[j : j + n[i + 1]]))
            j += n[i + 1]
        return a_all, b_all
