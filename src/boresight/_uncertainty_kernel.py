"""Compiled root finder of :func:`boresight.uncertainty.ellipse_radius` for the polar branch (axis ratio < 8):
the same operations in the same order as the numpy code — the start's Chebyshev recurrence, the 48-node sums in
numpy's own pairwise order (eight running sums, then combined in pairs), ``exp`` and ``log1p`` from the C library
as numpy's are — so the radii are the same bits (tests/test_uncertainty.py), without numpy's per-call cost on the
few dozen rows of a live packet."""

from __future__ import annotations

import math

import numpy as np

from boresight._numba import inline, kernel


@inline
def _pairwise(x):
    """numpy's sum of a contiguous row of 8 to 128 values (``pairwise_sum``: eight accumulators, combined in
    pairs, then the rest one by one)."""
    n = x.shape[0]
    whole = n - n % 8
    r0, r1, r2, r3 = x[0], x[1], x[2], x[3]
    r4, r5, r6, r7 = x[4], x[5], x[6], x[7]
    for i in range(8, whole, 8):
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        r4 += x[i + 4]
        r5 += x[i + 5]
        r6 += x[i + 6]
        r7 += x[i + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(whole, n):
        res += x[i]
    return res


@inline
def _start(a, b, target, start_p, start_lo, start_scale, start_coef):
    """``uncertainty._start_radius`` of one row."""
    for j in range(start_p.shape[0]):
        if target == start_p[j]:
            rho = b / a
            k = int(rho >= start_lo[1]) + int(rho >= start_lo[2]) + int(rho >= start_lo[3])
            x = (rho - start_lo[k]) * start_scale[k] - 1.0
            c = start_coef[j, k]
            m = c.shape[0]
            x2 = 2.0 * x
            c0, c1 = c[m - 2], c[m - 1]
            for i in range(3, m + 1):
                c0, c1 = c[m - i] - c1, c0 + c1 * x2
            return a * (c0 + c1 * x)
    return math.sqrt(0.5 * (a * a + b * b) * -2.0 * math.log1p(-target))


@kernel
def polar_radius_kernel(
    s1, s2, probability, cos2, sin2, weights, tol, start_p, start_lo, start_scale, start_coef, out
):
    """Each row's radius holding *probability* (axes s1 ≥ s2 > 0, s1/s2 < 8): ``_radius`` with
    ``_Inside``'s polar branch, row by row."""
    n_theta = weights.shape[0]
    q = np.empty(n_theta)
    a_term = np.empty(n_theta)
    b_term = np.empty(n_theta)
    for row in range(s1.shape[0]):
        a, b = s1[row], s2[row]
        aa, bb = a * a, b * b
        for k in range(n_theta):
            q[k] = cos2[k] / aa + sin2[k] / bb
        norm = math.pi * a * b
        target = probability[row]
        lo, hi = 0.0, 4.0 * a + 1e-12
        radius = _start(a, b, target, start_p, start_lo, start_scale, start_coef)
        for _ in range(100):
            r = radius
            half = -0.5 * (r * r)
            for k in range(n_theta):
                e = math.exp(half * q[k])
                a_term[k] = (1.0 - e) / q[k] * weights[k]
                b_term[k] = e * weights[k]
            p = _pairwise(a_term) / norm
            dp = r * _pairwise(b_term) / norm
            if p < target:
                lo = r
            else:
                hi = r
            new = r + (target - p) / dp
            if not (new >= lo and new <= hi):
                new = 0.5 * (lo + hi)
            radius = new
            if abs(new - r) <= tol * r or hi - lo <= tol * hi:
                break
        out[row] = radius
