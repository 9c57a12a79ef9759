"""The formulas of :mod:`boresight._formulas`, compiled for use inside kernels (inlined where called)."""

from __future__ import annotations

import math

import numpy as np

from boresight import _formulas as f
from boresight._numba import inline

__all__ = [
    "atan2",
    "sincos",
    "SINCOS_MAX",
    "brown_conrady",
    "brown_conrady_jacobian",
    "ypr_entries",
    "ecef_from_ned_entries",
    "ecef_xyz",
    "prime_vertical_radius",
    "bowring_step",
    "geodetic_height",
    "quadratic_roots",
]

brown_conrady = inline(f.brown_conrady)
brown_conrady_jacobian = inline(f.brown_conrady_jacobian)
ypr_entries = inline(f.ypr_entries)
ecef_from_ned_entries = inline(f.ecef_from_ned_entries)
ecef_xyz = inline(f.ecef_xyz)
prime_vertical_radius = inline(f.prime_vertical_radius)
bowring_step = inline(f.bowring_step)
geodetic_height = inline(f.geodetic_height)
quadratic_roots = inline(f.quadratic_roots)


# atan(t) = t + t·t²·P(t²) on |t| ≤ tan(π/8): P's 12 coefficients (highest first) fitted in 50-digit arithmetic
# (mpmath.chebyfit, 2026-12-17), truncation 2e-19 relative — far below the double rounding (1.1e-16)
_ATAN_P = (
    0.016285756855221028,
    -0.034570561981427744,
    0.04551593220626549,
    -0.05230454270650244,
    0.05878928997834775,
    -0.06666424885738255,
    0.07692296375032143,
    -0.09090908753500877,
    0.11111111105155447,
    -0.14285714285659828,
    0.19999999999999804,
    -0.3333333333333333,
)
_TAN_PI_8 = 0.41421356237309503
# π/4 as a double plus the double nearest to what it misses
_PIO4, _PIO4_LO = 0.7853981633974483, 3.061616997868383e-17


@inline
def atan2(y, x):
    """math.atan2 without the library call: within 2 units in the last place of the true angle for finite
    (y, x), signed zeros and the axes included (tests/test_kernels.py), with no call and no branch the
    compiler cannot turn into a select — so it inlines, overlaps with the arithmetic around it and
    vectorises.  The library's atan2 is a call that spills every register: in the ellipsoid kernel its two
    calls were 45 % of a ray's time (docs/performance.md).  Non-finite input gives NaN."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    hi = ay if swap else ax
    lo = ax if swap else ay
    big = lo > _TAN_PI_8 * hi
    # atan(lo/hi) = π/4 + atan((lo − hi)/(lo + hi)) brings (tan π/8, 1] to (−tan π/8, 0]: one division,
    # from the inputs themselves (lo − hi is exact where lo ≥ hi/2)
    num = lo - hi if big else lo
    den = lo + hi if big else hi
    t = num / den if den > 0.0 else 0.0  # atan2(±0, ±0): the angle of the axis
    z = t * t
    # Estrin's scheme: four dependent multiply-adds instead of Horner's eleven (a scalar loop waits on them)
    z2 = z * z
    z4 = z2 * z2
    q0 = _ATAN_P[11] + _ATAN_P[10] * z
    q1 = _ATAN_P[9] + _ATAN_P[8] * z
    q2 = _ATAN_P[7] + _ATAN_P[6] * z
    q3 = _ATAN_P[5] + _ATAN_P[4] * z
    q4 = _ATAN_P[3] + _ATAN_P[2] * z
    q5 = _ATAN_P[1] + _ATAN_P[0] * z
    p = (q0 + q1 * z2) + (q2 + q3 * z2) * z4 + (q4 + q5 * z2) * (z4 * z4)
    a = t + t * z * p  # atan(t), |a| ≤ π/8
    # the angle is k·π/4 ± a: (big, swap, x < 0) give k ∈ {0…4} and the sign; k·fl(π/4) is exact for these k,
    # and the part of k·π/4 a double misses is added to a first, so only the last addition rounds
    k = 1.0 if big else 0.0
    sign = 1.0
    if swap:
        k = 2.0 - k
        sign = -sign
    if math.copysign(1.0, x) < 0.0:
        k = 4.0 - k
        sign = -sign
    r = k * _PIO4 + (k * _PIO4_LO + sign * a)
    if not (math.isfinite(x) and math.isfinite(y)):
        r = math.nan
    return math.copysign(r, y)


# sin r = r + r·r²·S(r²), cos r = 1 − r²/2 + r⁴·C(r²) on |r| ≤ π/4: 7 coefficients each (highest first) fitted in
# 50-digit arithmetic (mpmath.chebyfit, 2026-12-17), truncation ≤ 7e-21 relative
_SIN_S = (
    -7.586697117706918e-13,
    1.6058531618986147e-10,
    -2.5052106232447578e-08,
    2.7557319219339167e-06,
    -0.00019841269841265065,
    0.008333333333333331,
    -0.16666666666666666,
)
_COS_C = (
    4.7458719020432915e-14,
    -1.1470460887609959e-11,
    2.087675579108042e-09,
    -2.7557319221402824e-07,
    2.4801587301584645e-05,
    -0.0013888888888888887,
    0.041666666666666664,
)
_TWO_OVER_PI = 0.6366197723675814
# π/2 in three parts (Cody–Waite): the first two of 33 significant bits, so that k·part is exact for |k| < 2²⁰
_PIO2_1 = 1.5707963267341256
_PIO2_2 = 6.077100506303966e-11
_PIO2_3 = 2.0222662487959506e-21
#: |x| below which :func:`sincos`'s reduction is exact (2¹⁹·π/2): larger angles must go to the C library
SINCOS_MAX = 823550.0


@inline
def _poly7(c, z):
    """c[0]·z⁶ + … + c[6] by Estrin's scheme (three dependent multiply-adds)."""
    z2 = z * z
    return (c[6] + c[5] * z) + (c[4] + c[3] * z) * z2 + ((c[2] + c[1] * z) + c[0] * z2) * (z2 * z2)


@inline
def sincos(x):
    """(sin x, cos x) without the library calls, for |x| < :data:`SINCOS_MAX` (callers check the bound): within
    1 unit in the last place of the true values (tests/test_kernels.py), no call and no branch the compiler cannot
    turn into a select, so a loop calling it vectorises.  Reduction by k = round(2x/π) with π/2 in three parts,
    then the polynomials on |r| ≤ π/4 and the quadrant k mod 4."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)  # a float: AVX2 has no packed double → int64 conversion
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * _poly7(_SIN_S, z)
    s = (
        r if abs(r) < 7.450580596923828e-09 else s
    )  # below 2⁻²⁷ sin r rounds to r (and keeps sin(−0) = −0)
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * _poly7(_COS_C, z))  # 1 − z/2 with its rounding put back
    q = k - 4.0 * np.floor(0.25 * k)  # k mod 4, exact
    sin_x = c if q == 1.0 else (-s if q == 2.0 else (-c if q == 3.0 else s))
    cos_x = -s if q == 1.0 else (-c if q == 2.0 else (s if q == 3.0 else c))
    return sin_x, cos_x


@inline
def versin_sin(a):
    """(1 − cos a, sin a) from their series, for |a| ≤ 0.12 rad (a central angle to 760 km; the first term left
    out is below 3e-20): no call, and 1 − cos a without the cancellation of 1 − cos(a)."""
    a2 = a * a
    return (
        a2
        * (
            0.5
            - a2 * (1.0 / 24.0 - a2 * (1.0 / 720.0 - a2 * (1.0 / 40320.0 - a2 * (1.0 / 3628800.0))))
        ),
        a
        * (
            1.0
            - a2 * (1.0 / 6.0 - a2 * (1.0 / 120.0 - a2 * (1.0 / 5040.0 - a2 * (1.0 / 362880.0))))
        ),
    )
