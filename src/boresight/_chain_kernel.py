"""Compiled per-row rotation chain (docs/model.md §5) for large stacks of distinct poses.

:func:`boresight.chain.ecef_from_det` and :func:`~boresight.chain.projection_centre_ecef`
build their matrices with numpy, which for 10⁶ distinct poses materialises a
dozen (N, 3, 3) temporaries (memory-bound: docs/performance.md).  This kernel computes
both per row in registers from the angles — the same formulas, in the same
order — and is tested against the numpy path (tests/test_kernels.py).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from boresight._formulas_nb import (
    ecef_from_ned_entries,
    ecef_xyz,
    prime_vertical_radius,
    ypr_entries,
)
from boresight._numba import inline, parallel_kernel

__all__ = ["chain_kernel"]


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


@parallel_kernel
def chain_kernel(
    lat,
    lon,
    h,
    yaw,
    pitch,
    roll,
    gimbal,
    packed,
    out_rot,
    out_centre,
):
    """Per row: ``out_rot = ecef_from_det``, ``out_centre`` = projection centre (ECEF, m).

    ``azel`` selects housing_from_gimbal = Rz·Ry·Rx (az-el, absolute) instead of Rx·Ry (roll-pitch).
    """
    azel = packed[P_AZEL] != 0.0
    bias, body_from_housing = mat(packed, P_BIAS), mat(packed, P_BORESIGHT)
    misalignment, gimbal_from_det = mat(packed, P_MISALIGNMENT), mat(packed, P_GIMBAL_FROM_DET)
    scale0, scale1 = packed[P_SCALE0], packed[P_SCALE1]
    offset0, offset1 = packed[P_OFFSET0], packed[P_OFFSET1]
    lever = packed[P_LEVER : P_LEVER + 3]
    n = lat.shape[0]
    for k in nb.prange(n):
        e_n = np.empty((3, 3))
        sl, cl = math.sin(lat[k]), math.cos(lat[k])
        so, co = math.sin(lon[k]), math.cos(lon[k])
        (
            e_n[0, 0],
            e_n[0, 1],
            e_n[0, 2],
            e_n[1, 0],
            e_n[1, 1],
            e_n[1, 2],
            e_n[2, 0],
            e_n[2, 1],
            e_n[2, 2],
        ) = ecef_from_ned_entries(sl, cl, so, co)
        att = np.empty((3, 3))
        _ypr(yaw[k], pitch[k], roll[k], att)
        n_b = np.empty((3, 3))
        _mul(bias, att, n_b)
        e_b = np.empty((3, 3))
        _mul(e_n, n_b, e_b)
        g0 = scale0 * gimbal[k, 0] + offset0
        g1 = scale1 * gimbal[k, 1] + offset1
        r1 = np.empty((3, 3))
        r2 = np.empty((3, 3))
        t1 = np.empty((3, 3))
        t2 = np.empty((3, 3))
        if azel:
            _elem(2, g0, r1)
            _elem(1, g1, r2)
            _mul(r1, r2, t1)
            _elem(0, gimbal[k, 2], r1)
            _mul(t1, r1, t2)
        else:
            _elem(0, g0, r1)
            _elem(1, g1, r2)
            _mul(r1, r2, t2)
        _mul(misalignment, t2, t1)  # housing_from_gimbal′
        _mul(t1, gimbal_from_det, t2)  # housing_from_det
        _mul(body_from_housing, t2, t1)  # body_from_det
        _mul(e_b, t1, t2)
        for i in range(3):
            for j in range(3):
                out_rot[k, i, j] = t2[i, j]
        nn = prime_vertical_radius(sl)
        x0, y0, z0 = ecef_xyz(nn, sl, cl, so, co, h[k])
        out_centre[k, 0] = x0 + e_b[0, 0] * lever[0] + e_b[0, 1] * lever[1] + e_b[0, 2] * lever[2]
        out_centre[k, 1] = y0 + e_b[1, 0] * lever[0] + e_b[1, 1] * lever[1] + e_b[1, 2] * lever[2]
        out_centre[k, 2] = z0 + e_b[2, 0] * lever[0] + e_b[2, 1] * lever[1] + e_b[2, 2] * lever[2]
