"""Compiled (numba) kernels of :mod:`boresight.terrain.height_surface`: ray ∩ the surface of constant
ellipsoidal height, and the trig-free geodetic conversion the other kernels share.

Each kernel sits behind a numpy-level function with the same contract and is tested against that
pure-numpy reference (tests/test_kernels.py).  The geodetic conversion is Bowring's iteration written
with square roots only (no sin/cos/atan2 until the final latitude and longitude).  One update from
Bowring's start gives the height to 5e-9 m anywhere from −12 km to 10 000 km and the latitude to
≤ 3e-13 rad (2 µm) below 12 km; above 12 km two updates are made (4e-16 rad).  Measured in
tests/test_kernels.py.
"""

from __future__ import annotations

import math

from boresight import status as st
from boresight._formulas import HEIGHT_TOL_M
from boresight._formulas_nb import atan2, bowring_step, geodetic_height, quadratic_roots
from boresight._numba import inline, nb, parallel_kernel
from boresight.geodesy.ellipsoid import A, B

_OK = st.OK
_NO_INTERSECTION = st.NO_INTERSECTION
_BEHIND_CAMERA = st.BEHIND_CAMERA
_NOT_CONVERGED = st.NOT_CONVERGED
_HEIGHT_TOL_M = HEIGHT_TOL_M


@inline
def _geodetic_sc(x, y, z, updates):
    """(sin φ, cos φ, h, p) of an ECEF point: Bowring, *updates* algebraic updates.

    The height is stationary in the latitude error: one update gives h to 5e-9 m anywhere in
    −12 km…10 000 km (measured), enough for Newton steps; two give φ to 4e-16 rad.
    """
    p = math.sqrt(x * x + y * y)
    cb = p * B
    sb = z * A
    # sqrt(a² + b²) rather than math.hypot: 5× cheaper, and no over/underflow is possible for
    # coordinates of metres to 1e8 m
    r = math.sqrt(cb * cb + sb * sb)
    cb /= r
    sb /= r
    sphi = 0.0
    cphi = 1.0
    for _ in range(updates):
        num, den = bowring_step(z, p, sb, cb)
        rr = math.sqrt(num * num + den * den)
        sphi = num / rr
        cphi = den / rr
        cb = A * cphi
        sb = B * sphi
        r = math.sqrt(cb * cb + sb * sb)
        cb /= r
        sb /= r
    h = geodetic_height(p, z, sphi, cphi)
    return sphi, cphi, h, p


@inline
def _intersect_one(ox, oy, oz, dx, dy, dz, h_t):
    """First t > 0 with geodetic height h_t along o + t·d: (lat, lon, h, t, status)."""
    sphi, cphi, h, t, px, py, s = _intersect_t(ox, oy, oz, dx, dy, dz, h_t)
    if s != _OK:
        return 0.0, 0.0, 0.0, 0.0, s
    return atan2(sphi, cphi), atan2(py, px), h, t, _OK


@inline
def _scaled_root(ox, oy, oz, dx, dy, dz, h_t):
    """(t, status): the first t > 0 where o + t·d meets the scaled ellipsoid of semi-axes (a + h_t, b + h_t),
    whose geodetic height is h_t to within 1.41e-6·|h_t| (2.8 mm at 2 km, 12.7 mm at 9 km; measured)."""
    ia = 1.0 / (A + h_t)
    ib = 1.0 / (B + h_t)
    sox, soy, soz = ox * ia, oy * ia, oz * ib
    sdx, sdy, sdz = dx * ia, dy * ia, dz * ib
    qa = sdx * sdx + sdy * sdy + sdz * sdz
    qb = sox * sdx + soy * sdy + soz * sdz
    qc = sox * sox + soy * soy + soz * soz - 1.0
    disc = qb * qb - qa * qc
    if not disc >= 0.0:
        return 0.0, _NO_INTERSECTION
    _, t1, t2 = quadratic_roots(qa, qb, qc)
    if qb + math.copysign(math.sqrt(disc), qb) == 0.0:  # q = 0: one root only
        t2 = t1
    t_near = min(t1, t2)
    t_far = max(t1, t2)
    t = t_near if t_near > 0.0 else t_far
    if not t > 0.0:
        return 0.0, _BEHIND_CAMERA
    return t, _OK


@inline
def _intersect_t(ox, oy, oz, dx, dy, dz, h_t):
    """:func:`_intersect_one` without the angles: (sin φ, cos φ, h, t, x, y, status)."""
    t, s = _scaled_root(ox, oy, oz, dx, dy, dz, h_t)
    if s != _OK:
        return 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, s
    # Newton along the ray on the true geodetic height (its gradient is the normal).  The scaled
    # ellipsoid is within 13 mm of the surface, so one step lands within ~1e-9 m; a second is
    # taken only where the first did not reach the tolerance (grazing rays).
    # one Bowring update gives h to 5e-9 m and φ to ≤ 3e-13 rad (2 µm) below 12 km; above, two
    updates = 1 if abs(h_t) < 12_000.0 else 2
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p = _geodetic_sc(px, py, pz, updates)
    for _ in range(3):
        if p > 0.0:
            nx, ny = cphi * px / p, cphi * py / p
        else:
            nx, ny = 0.0, 0.0
        slope = nx * dx + ny * dy + sphi * dz
        if slope != 0.0:
            t -= (h - h_t) / slope
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
        sphi, cphi, h, p = _geodetic_sc(px, py, pz, updates)
        if abs(h - h_t) < 2e-9:  # metres; ~ the rounding of a 6e6 m coordinate
            break
    if not t > 0.0:
        return 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, _BEHIND_CAMERA
    if not abs(h - h_t) < _HEIGHT_TOL_M:
        return 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, _NOT_CONVERGED
    return sphi, cphi, h, t, px, py, _OK


@parallel_kernel
def intersect_height_kernel(origin, los, h_t, out_lat, out_lon, out_h, out_t, out_status):
    """Kernel of :func:`boresight.terrain.intersect_height` (method exact); h_t has length 1 or N."""
    n = origin.shape[0]
    one_h = h_t.shape[0] == 1
    for i in nb.prange(n):
        ht = h_t[0] if one_h else h_t[i]
        lat, lon, h, t, s = _intersect_one(
            origin[i, 0], origin[i, 1], origin[i, 2], los[i, 0], los[i, 1], los[i, 2], ht
        )
        out_lat[i] = lat
        out_lon[i] = lon
        out_h[i] = h
        out_t[i] = t
        out_status[i] = s
