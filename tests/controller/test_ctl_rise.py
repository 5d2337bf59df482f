"""RISE feedback μ (DNN:mu) in discrete time: engage, the sgn integral, anti-windup, reset."""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np

from controller.rise import RiseFeedback

KS = (10.0, 10.0, 14.5)
K2 = 0.5
B1 = (4.0, 4.0, 4.0)


def test_mu_is_zero_at_engage_even_with_large_error():
    rise = RiseFeedback(KS, K2, B1)
    e2 = (0.7, -1.3, 2.0)
    rise.start(e2)
    assert rise.output(e2) == (0.0, 0.0, 0.0)
    # and again after an engagement that had built up an integral
    for _ in range(100):
        rise.advance(0.01)
        rise.output((0.5, 0.5, 0.5))
    assert max(abs(x) for x in rise.integral) > 1.0
    rise.start((-0.2, 0.1, 0.3))
    assert rise.output((-0.2, 0.1, 0.3)) == (0.0, 0.0, 0.0)


def test_mu_matches_the_analytic_integral_on_a_known_e2():
    """e2(t) = A sin(ωt) + c: ∫e2 and ∫sgn(e2) have closed forms (a triangle-like wave for the sgn part)."""
    amp, w, c = (0.3, 0.2, 0.1), 2.0 * math.pi * 0.5, (0.05, -0.1, 0.0)
    dt = 1e-3
    rise = RiseFeedback(KS, K2, B1)

    def e2(t: float) -> tuple[float, float, float]:
        return tuple(amp[j] * math.sin(w * t) + c[j] for j in range(3))

    def int_sgn(t: float, j: int) -> float:
        # ∫_0^t sgn(A sin(ws) + c) ds on a fine grid of exact crossings
        roots = []
        x0 = -c[j] / amp[j]
        base = math.asin(x0)
        k = 0
        while True:
            r1 = (base + 2 * math.pi * k) / w
            r2 = (math.pi - base + 2 * math.pi * k) / w
            if min(r1, r2) > t:
                break
            roots += [r for r in (r1, r2) if 0.0 < r < t]
            k += 1
        edges = [0.0, *sorted(roots), t]
        total = 0.0
        for a, b in pairwise(edges):
            mid = 0.5 * (a + b)
            total += (b - a) * math.copysign(1.0, amp[j] * math.sin(w * mid) + c[j])
        return total

    def int_e2(t: float, j: int) -> float:
        return amp[j] * (1.0 - math.cos(w * t)) / w + c[j] * t

    rise.start(e2(0.0))
    rise.output(e2(0.0))
    t = 0.0
    worst = 0.0
    for n in range(1, 3001):
        t = n * dt
        rise.advance(dt)
        mu = rise.output(e2(t))
        for j in range(3):
            g = KS[j] + 1.0
            expected = -g * (e2(t)[j] - e2(0.0)[j]) - g * K2 * int_e2(t, j) - B1[j] * int_sgn(t, j)
            worst = max(worst, abs(mu[j] - expected))
    # Left Riemann sums: O(dt) per unit time for ∫e2, ≤ 2 B1 dt per sign change for ∫sgn
    # (3 s at 0.5 Hz: ≤ 6 crossings per axis).
    bound = (KS[2] + 1.0) * K2 * 3.0 * dt * max(amp) * w + 6 * 2 * max(B1) * dt
    assert worst <= bound
    assert worst > 0.0


def test_sgn_sits_inside_the_integral_mu_is_continuous():
    """With sgn inside the integral μ changes by at most O(dt) per step when e2 crosses zero."""
    rise = RiseFeedback(KS, K2, B1)
    dt = 0.01
    rise.start((0.0, 0.0, 0.0))
    rise.output((0.0, 0.0, 0.0))
    prev = None
    jumps = []
    for n in range(1, 400):
        x = 1e-3 * math.sin(0.3 * n)  # tiny e2 crossing zero often
        rise.advance(dt)
        mu = rise.output((x, -x, x))
        if prev is not None:
            jumps.append(max(abs(m - p) for m, p in zip(mu, prev)))
        prev = mu
    # a sgn outside the integral would jump by 2·B1 = 8 N
    assert max(jumps) <= max(B1) * dt + (KS[2] + 1.0) * 2.1e-3 + 1e-12


def test_given_saturation_when_integrating_then_integral_stops_growing_into_the_limit():
    rise = RiseFeedback(KS, K2, B1)
    rise.start((0.0, 0.0, 0.0))
    rise.output((0.0, 0.0, 0.0))
    hist = []
    for n in range(300):
        rise.advance(0.01)
        # Persistent negative e2 in x: integrand < 0, so μ_x grows (μ moves by −dt·g).
        rise.output((-0.5, 0.2, 0.0))
        saturated = 100 <= n < 200
        # demanded − achieved: the +x demand is cut while saturated
        rise.limit_feedback((3.0, 0.0, 0.0) if saturated else (0.0, 0.0, 0.0))
        hist.append(list(rise.integral))
    h = np.array(hist)
    frozen_x = np.all(np.diff(h[101:200, 0]) == 0.0)
    y_kept_integrating = np.all(np.diff(h[101:200, 1]) > 0.0)
    x_resumed = np.all(np.diff(h[201:, 0]) < 0.0)
    assert frozen_x and y_kept_integrating and x_resumed


def test_given_saturation_when_the_increment_points_back_then_it_is_not_blocked():
    rise = RiseFeedback(KS, K2, B1)
    rise.start((0.0, 0.0, 0.0))
    rise.output((0.5, 0.0, 0.0))  # integrand > 0: μ_x decreases
    rise.limit_feedback((3.0, 0.0, 0.0))  # +x cut: decreasing μ_x unwinds it
    before = rise.integral[0]
    rise.advance(0.01)
    assert rise.integral[0] > before


def test_reset_clears_integral_and_e2_0():
    rise = RiseFeedback(KS, K2, B1)
    rise.start((1.0, 1.0, 1.0))
    for _ in range(10):
        rise.output((1.0, 1.0, 1.0))
        rise.advance(0.01)
    rise.reset()
    assert rise.integral == [0.0, 0.0, 0.0] and rise.e2_0 == (0.0, 0.0, 0.0) and not rise.started
    rise.advance(0.01)  # no integrand after reset: nothing to integrate
    assert rise.integral == [0.0, 0.0, 0.0]
