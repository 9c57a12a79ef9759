"""Compiled per-row rotation chain (docs/model.md §5) for large stacks of distinct poses.

:func:`boresight.chain.ecef_from_det` and :func:`~boresight.chain.projection_centre_ecef`
build their matrices with numpy, which for 10⁶ distinct poses materialises a
dozen (N, 3, 3) temporaries (memory-bound: docs/performance.md).  This kernel computes
both per row in registers from the angles — the same formulas, in the same
order — and is tested against the numpy path (tests/test_kernels.py).
"""

from __future__ import annotations

import math

from boresight import status as st
from boresight._formulas_nb import (
    SINCOS_MAX,
    ecef_from_ned_entries,
    ecef_xyz,
    prime_vertical_radius,
    sincos,
    ypr_entries,
)
from boresight._numba import inline, nb, parallel_kernel

__all__ = ["chain_kernel", "rows_first_to_stacks", "pose_status_kernel"]

_OK = st.OK
_INVALID_INPUT = st.INVALID_INPUT


# --- the packed sensor array: every constant of the chain, at named indices, for both compiled chains -----
#: (boresight.chain.pack_sensor builds it; chain_kernel and jacobian_kernel read it)
P_SCALE0, P_SCALE1, P_OFFSET0, P_OFFSET1, P_AZEL = 0, 1, 2, 3, 4  # encoder map; az-el/absolute flag
P_LEVER = 5  # lever arm (3), body frame, m
P_GIMBAL_FROM_DET = 8  # gimbal_from_det (9, row-major)
P_BIAS = 17  # R(attitude bias) (9)
P_BORESIGHT = 26  # body_from_housing = R(boresight) (9)
P_MISALIGNMENT = 35  # Rx(δα)·Ry(δβ) (9)
P_FACTORS = 44  # the same one axis at a time: bias z/y/x, boresight z/y/x, misalignment x/y (8 × 9)
P_SIZE = 116


@inline
def mat(packed, start):
    """The 3 × 3 matrix stored row-major at *start* of the packed sensor array (a view)."""
    return packed[start : start + 9].reshape((3, 3))


@inline
def _mul(a, b, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]


@inline
def _ypr(y, p, r, m):
    cy, sy, cp, sp, cr, sr = (
        math.cos(y),
        math.sin(y),
        math.cos(p),
        math.sin(p),
        math.cos(r),
        math.sin(r),
    )
    (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2]) = ypr_entries(
        cy, sy, cp, sp, cr, sr
    )


@inline
def _elem(axis, a, m):
    c, s = math.cos(a), math.sin(a)
    for i in range(3):
        for j in range(3):
            m[i, j] = 0.0
    if axis == 0:
        m[0, 0] = 1.0
        m[1, 1] = c
        m[1, 2] = -s
        m[2, 1] = s
        m[2, 2] = c
    elif axis == 1:
        m[1, 1] = 1.0
        m[0, 0] = c
        m[0, 2] = s
        m[2, 0] = -s
        m[2, 2] = c
    else:
        m[2, 2] = 1.0
        m[0, 0] = c
        m[0, 1] = -s
        m[1, 0] = s
        m[1, 1] = c


@inline
def _sc(x):
    """(sin x, cos x) of an angle below SINCOS_MAX rad."""
    return sincos(x)


@inline
def _mul9(a, b):
    """The 3 × 3 product of two row-major 9-tuples, each entry summed in the order of :func:`_mul`."""
    return (
        a[0] * b[0] + a[1] * b[3] + a[2] * b[6],
        a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
        a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
        a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
        a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
        a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
        a[6] * b[0] + a[7] * b[3] + a[8] * b[6],
        a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
        a[6] * b[2] + a[7] * b[5] + a[8] * b[8],
    )


@inline
def _elem9(axis, a):
    """:func:`_elem` as a row-major 9-tuple."""
    s, c = _sc(a)
    if axis == 0:
        return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    if axis == 1:
        return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    return (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)


@inline
def _tuple9(m):
    return (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@parallel_kernel
def chain_kernel(
    lat,
    lon,
    h,
    yaw,
    pitch,
    roll,
    gimbal0,
    gimbal1,
    gimbal2,
    packed,
    out_r,
    out_c,
    out_far,
):
    """Per row k: ecef_from_det row-major down ``out_r[:, k]`` (9, K) and the projection centre (ECEF, m) down
    ``out_c[:, k]`` (3, K) — rows first, so that every load and store is unit-stride and the loop vectorises.

    ``azel`` selects housing_from_gimbal = Rz·Ry·Rx (az-el, absolute) instead of Rx·Ry (roll-pitch).  Every
    matrix is a tuple of nine registers (no temporary arrays) and the sines and cosines are
    :func:`boresight._formulas_nb.sincos` (no library call).  ``out_far[k]`` is set where a finite angle of
    the row reaches ``SINCOS_MAX`` rad, beyond that sine's range: the caller computes those rows again in numpy.
    """
    azel = packed[P_AZEL] != 0.0
    bias = _tuple9(mat(packed, P_BIAS))
    body_from_housing = _tuple9(mat(packed, P_BORESIGHT))
    misalignment = _tuple9(mat(packed, P_MISALIGNMENT))
    gimbal_from_det = _tuple9(mat(packed, P_GIMBAL_FROM_DET))
    scale0, scale1 = packed[P_SCALE0], packed[P_SCALE1]
    offset0, offset1 = packed[P_OFFSET0], packed[P_OFFSET1]
    lever0, lever1, lever2 = packed[P_LEVER], packed[P_LEVER + 1], packed[P_LEVER + 2]
    n = lat.shape[0]
    for k in nb.prange(n):
        sl, cl = _sc(lat[k])
        so, co = _sc(lon[k])
        e_n = ecef_from_ned_entries(sl, cl, so, co)
        sy, cy = _sc(yaw[k])
        sp, cp = _sc(pitch[k])
        sr, cr = _sc(roll[k])
        e_b = _mul9(e_n, _mul9(bias, ypr_entries(cy, sy, cp, sp, cr, sr)))
        g0 = scale0 * gimbal0[k] + offset0
        g1 = scale1 * gimbal1[k] + offset1
        if azel:
            t2 = _mul9(_mul9(_elem9(2, g0), _elem9(1, g1)), _elem9(0, gimbal2[k]))
        else:
            t2 = _mul9(_elem9(0, g0), _elem9(1, g1))
        # housing_from_gimbal′, housing_from_det, body_from_det, ecef_from_det
        r = _mul9(e_b, _mul9(body_from_housing, _mul9(_mul9(misalignment, t2), gimbal_from_det)))
        out_r[0, k], out_r[1, k], out_r[2, k] = r[0], r[1], r[2]
        out_r[3, k], out_r[4, k], out_r[5, k] = r[3], r[4], r[5]
        out_r[6, k], out_r[7, k], out_r[8, k] = r[6], r[7], r[8]
        nn = prime_vertical_radius(sl)
        x0, y0, z0 = ecef_xyz(nn, sl, cl, so, co, h[k])
        out_c[0, k] = x0 + e_b[0] * lever0 + e_b[1] * lever1 + e_b[2] * lever2
        out_c[1, k] = y0 + e_b[3] * lever0 + e_b[4] * lever1 + e_b[5] * lever2
        out_c[2, k] = z0 + e_b[6] * lever0 + e_b[7] * lever1 + e_b[8] * lever2
        far = max(abs(lat[k]), abs(lon[k]), abs(yaw[k]), abs(pitch[k]), abs(roll[k]))
        far = max(far, abs(g0), abs(g1), abs(gimbal2[k]))
        out_far[k] = far >= SINCOS_MAX and far < math.inf


@parallel_kernel
def rows_first_to_stacks(r, c, out_rot, out_centre):
    """(9, K) and (3, K) → (K, 3, 3) and (K, 3): the layout the other kernels and numpy take."""
    for k in nb.prange(r.shape[1]):
        for a in range(3):
            for b in range(3):
                out_rot[k, a, b] = r[3 * a + b, k]
            out_centre[k, a] = c[a, k]


@parallel_kernel(rows="out")
def pose_status_kernel(lat, lon, h, yaw, pitch, roll, gimbal, u, v, f_u, f_v, h_lo, h_hi, out):
    """:func:`boresight.chain.row_status` in one pass: ``out`` (N,) ``ok`` or ``invalid_input``.  Each input
    has length 1 (broadcast) or N; ``u, v`` and ``f_u, f_v`` may have length 0 (not checked)."""
    n = out.shape[0]
    # an index, not a ternary: numba would unify 0 (int64) with the prange index (uint64) as float64
    g_stride = 0 if gimbal.shape[0] == 1 else 1
    for i in nb.prange(n):
        la = lat[0] if lat.shape[0] == 1 else lat[i]
        lo = lon[0] if lon.shape[0] == 1 else lon[i]
        hh = h[0] if h.shape[0] == 1 else h[i]
        ya = yaw[0] if yaw.shape[0] == 1 else yaw[i]
        pi = pitch[0] if pitch.shape[0] == 1 else pitch[i]
        ro = roll[0] if roll.shape[0] == 1 else roll[i]
        g = i * g_stride
        bad = not (
            math.isfinite(la)
            and math.isfinite(lo)
            and math.isfinite(hh)
            and math.isfinite(ya)
            and math.isfinite(pi)
            and math.isfinite(ro)
            and math.isfinite(gimbal[g, 0])
            and math.isfinite(gimbal[g, 1])
            and math.isfinite(gimbal[g, 2])
        )
        bad = bad or abs(la) > 0.5 * math.pi or abs(pi) > 0.5 * math.pi or hh < h_lo or hh > h_hi
        if u.shape[0] > 0:
            uu = u[0] if u.shape[0] == 1 else u[i]
            vv = v[0] if v.shape[0] == 1 else v[i]
            bad = bad or not (math.isfinite(uu) and math.isfinite(vv))
        for f in (f_u, f_v):
            if f.shape[0] > 0:
                fi = f[0] if f.shape[0] == 1 else f[i]
                bad = bad or not (math.isnan(fi) or fi > 0.0)
        out[i] = _INVALID_INPUT if bad else _OK
