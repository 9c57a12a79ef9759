"""Compiled projection + parameter Jacobian per observation (the estimator's inner loop).

Same formulas as :func:`boresight.jacobian.projection_jacobian` (which is the
pure-numpy reference it is tested against in tests/test_jacobian.py): the
chain is a product of 3 × 3 factors, the derivative of the detector-frame
vector with respect to the angle of factor k is ``Mᵀ ((T − S [+ L]) × a_k)``
with ``a_k`` the factor's axis in ECEF, then the pinhole and distortion chain
rule.  Everything per observation stays in registers: one pass over memory.
"""

from __future__ import annotations

import math

import numpy as np

from boresight._chain_kernel import (
    P_AZEL,
    P_FACTORS,
    P_GIMBAL_FROM_DET,
    P_LEVER,
    P_OFFSET0,
    P_OFFSET1,
    P_SCALE0,
    P_SCALE1,
    _elem,
    _mul,
    mat,
)
from boresight._formulas_nb import (
    brown_conrady,
    brown_conrady_jacobian,
    ecef_from_ned_entries,
    ecef_xyz,
    prime_vertical_radius,
)
from boresight._numba import kernel, nb, parallel_kernel
from boresight.geodesy.ellipsoid import E2, A

__all__ = [
    "jacobian_kernel",
    "N_FACTORS",
    "F_E",
    "F_BIAS",
    "F_ATT",
    "F_BORE",
    "F_MIS",
    "F_GIMBAL",
    "F_DET",
    "N_LEVER_FACTORS",
    "MEAS_FACTORS",
]

#: The chain's factors, in order (docs/model.md §5): ecef_from_ned; attitude bias z, y, x; attitude z, y, x;
#: boresight z, y, x; gimbal misalignment x, y; gimbal axes 1, 2, 3; gimbal_from_det.  Each name is the
#: index of its first factor.
F_E, F_BIAS, F_ATT, F_BORE, F_MIS, F_GIMBAL, F_DET = 0, 1, 4, 7, 10, 12, 15
N_FACTORS = 16
#: the factors before the boresight turn the lever arm with them (it is fixed in the body frame)
N_LEVER_FACTORS = F_BORE
#: the factors of the measured angles: yaw, pitch, roll, gimbal 1, gimbal 2
MEAS_FACTORS = (F_ATT, F_ATT + 1, F_ATT + 2, F_GIMBAL, F_GIMBAL + 1)


@kernel
def _copy33(src, dst):
    """dst[:] = src for 3 × 3 arrays, element by element (a slice assignment compiles numba's shape-mismatch
    message formatting: ≈ 6 s of a first run).  This and the two below are left to LLVM to inline (numba's
    inlining copied them into each call site: 0.5–1.4 s more to compile, the same machine code speed)."""
    for r in range(3):
        for c in range(3):
            dst[r, c] = src[r, c]


@kernel
def _axis_cross(pre, k, ax, rx_, ry_, rz_, lx, ly, lz):
    """(T − S [+ L for the factors that turn the lever arm]) × a_k, with a_k = pre[k]·e_axis (ECEF)."""
    px, py, pz = pre[k, 0, ax], pre[k, 1, ax], pre[k, 2, ax]
    wx, wy, wz = rx_, ry_, rz_
    if k < N_LEVER_FACTORS:
        wx += lx
        wy += ly
        wz += lz
    return wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px


@kernel
def _pixel_rate(m, vx, vy, vz, x, y, gz, fu, fv, jxx, jxy, jyy):
    """(∂u, ∂v) for a change v (ECEF) of T − S: through d = Mᵀ(T − S), the pinhole and the distortion."""
    dgx = m[0, 0] * vx + m[1, 0] * vy + m[2, 0] * vz
    dgy = m[0, 1] * vx + m[1, 1] * vy + m[2, 1] * vz
    dgz = m[0, 2] * vx + m[1, 2] * vy + m[2, 2] * vz
    dx = (dgx - x * dgz) / gz
    dy = (dgy - y * dgz) / gz
    return fu * (jxx * dx + jxy * dy), fv * (jxy * dx + jyy * dy)


@parallel_kernel
def jacobian_kernel(
    lat,
    lon,
    h,
    yaw,
    pitch,
    roll,
    gimbal,
    target,
    packed,
    axes,
    f_u,
    f_v,
    c_u,
    c_v,
    dist,
    factor_col,
    factor_coef,
    col_pp_u,
    col_pp_v,
    col_focal,
    focal_scale,
    col_lever,
    meas,
    meas_coef,
    out_u,
    out_v,
    out_jac,
    out_meas,
    out_depth,
):
    """Per observation: predicted (u, v), ∂(u, v)/∂θ into ``out_jac`` (N, 2, P), depth.

    ``packed``: :func:`boresight.chain.pack_sensor` (named indices ``P_*`` of :mod:`boresight._chain_kernel`).
    ``axes`` (16,): the
    rotation axis of each factor (−1: constant).  ``factor_col`` / ``factor_coef`` (16,): output column
    of each factor's angle (−1: not free) and d(angle)/d(parameter).  ``col_lever`` (3,) columns of the
    lever-arm components (−1: not free).  ``f_u, f_v`` length 1 or N.  With ``meas`` the derivatives
    with respect to the measurements (yaw, pitch, roll, gimbal 1–2, antenna north/east/down) go to
    ``out_meas`` (N, 2, 8); ``meas_coef`` (2,) are the encoder scales of the gimbal angles.
    """
    const_mats = packed[P_FACTORS : P_FACTORS + 72].reshape((8, 3, 3))
    azel = packed[P_AZEL] != 0.0
    scale0, scale1 = packed[P_SCALE0], packed[P_SCALE1]
    offset0, offset1 = packed[P_OFFSET0], packed[P_OFFSET1]
    gimbal_from_det = mat(packed, P_GIMBAL_FROM_DET)
    lever = packed[P_LEVER : P_LEVER + 3]
    n = lat.shape[0]
    n_p = out_jac.shape[2]
    one_f = f_u.shape[0] == 1
    k1, k2, k3, p1, p2 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for i in nb.prange(n):
        fac = np.empty((N_FACTORS, 3, 3))
        sl, cl = math.sin(lat[i]), math.cos(lat[i])
        so, co = math.sin(lon[i]), math.cos(lon[i])
        e = fac[F_E]
        (e[0, 0], e[0, 1], e[0, 2], e[1, 0], e[1, 1], e[1, 2], e[2, 0], e[2, 1], e[2, 2]) = (
            ecef_from_ned_entries(sl, cl, so, co)
        )
        for q in range(3):
            _copy33(const_mats[q], fac[F_BIAS + q])
        _elem(2, yaw[i], fac[F_ATT])
        _elem(1, pitch[i], fac[F_ATT + 1])
        _elem(0, roll[i], fac[F_ATT + 2])
        for q in range(3):
            _copy33(const_mats[3 + q], fac[F_BORE + q])
        _copy33(const_mats[6], fac[F_MIS])
        _copy33(const_mats[7], fac[F_MIS + 1])
        g0 = scale0 * gimbal[i, 0] + offset0
        g1 = scale1 * gimbal[i, 1] + offset1
        if azel:
            _elem(2, g0, fac[F_GIMBAL])
            _elem(1, g1, fac[F_GIMBAL + 1])
            _elem(0, gimbal[i, 2], fac[F_GIMBAL + 2])
        else:
            _elem(0, g0, fac[F_GIMBAL])
            _elem(1, g1, fac[F_GIMBAL + 1])
            for r in range(3):
                for c in range(3):
                    fac[F_GIMBAL + 2, r, c] = 1.0 if r == c else 0.0
        _copy33(gimbal_from_det, fac[F_DET])
        # prefix products: pre[k] = fac[0] ... fac[k-1]
        pre = np.empty((N_FACTORS + 1, 3, 3))
        for r in range(3):
            for c in range(3):
                pre[0, r, c] = 1.0 if r == c else 0.0
        for k in range(N_FACTORS):
            _mul(pre[k], fac[k], pre[k + 1])
        m = pre[N_FACTORS]
        eb = pre[N_LEVER_FACTORS]  # ecef_from_body′
        lx = eb[0, 0] * lever[0] + eb[0, 1] * lever[1] + eb[0, 2] * lever[2]
        ly = eb[1, 0] * lever[0] + eb[1, 1] * lever[1] + eb[1, 2] * lever[2]
        lz = eb[2, 0] * lever[0] + eb[2, 1] * lever[1] + eb[2, 2] * lever[2]
        nn = prime_vertical_radius(sl)
        x0, y0, z0 = ecef_xyz(nn, sl, cl, so, co, h[i])
        rx_ = target[i, 0] - (x0 + lx)
        ry_ = target[i, 1] - (y0 + ly)
        rz_ = target[i, 2] - (z0 + lz)
        gx = m[0, 0] * rx_ + m[1, 0] * ry_ + m[2, 0] * rz_
        gy = m[0, 1] * rx_ + m[1, 1] * ry_ + m[2, 1] * rz_
        gz = m[0, 2] * rx_ + m[1, 2] * ry_ + m[2, 2] * rz_
        out_depth[i] = gz
        x = gx / gz
        y = gy / gz
        xd, yd, r2, radial = brown_conrady(x, y, k1, k2, k3, p1, p2)
        jxx, jxy, jyy = brown_conrady_jacobian(x, y, r2, radial, k1, k2, k3, p1, p2)
        fu = f_u[0] if one_f else f_u[i]
        fv = f_v[0] if one_f else f_v[i]
        out_u[i] = c_u + fu * xd
        out_v[i] = c_v + fv * yd
        for j in range(n_p):
            out_jac[i, 0, j] = 0.0
            out_jac[i, 1, j] = 0.0
        for k in range(N_FACTORS):
            j = factor_col[k]
            if j < 0:
                continue
            vx, vy, vz = _axis_cross(pre, k, axes[k], rx_, ry_, rz_, lx, ly, lz)
            du, dv = _pixel_rate(m, vx, vy, vz, x, y, gz, fu, fv, jxx, jxy, jyy)
            out_jac[i, 0, j] += factor_coef[k] * du
            out_jac[i, 1, j] += factor_coef[k] * dv
        for q in range(3):
            j = col_lever[q]
            if j < 0:
                continue
            # d(T − S)/d lever_q = −eb[:, q]
            du, dv = _pixel_rate(
                m, -eb[0, q], -eb[1, q], -eb[2, q], x, y, gz, fu, fv, jxx, jxy, jyy
            )
            out_jac[i, 0, j] += du
            out_jac[i, 1, j] += dv
        if meas:
            for q in range(8):
                if q < 5:
                    k = MEAS_FACTORS[q]
                    vx, vy, vz = _axis_cross(pre, k, axes[k], rx_, ry_, rz_, lx, ly, lz)
                    cf = 1.0 if q < 3 else meas_coef[q - 3]
                    du, dv = _pixel_rate(
                        m, cf * vx, cf * vy, cf * vz, x, y, gz, fu, fv, jxx, jxy, jyy
                    )
                else:
                    # antenna moved along NED axis j: the centre moves by E[:, j], and the level frame
                    # turns with latitude (north) or longitude (east)
                    j = q - 5
                    dsx, dsy, dsz = e[0, j], e[1, j], e[2, j]
                    dgx = -(m[0, 0] * dsx + m[1, 0] * dsy + m[2, 0] * dsz)
                    dgy = -(m[0, 1] * dsx + m[1, 1] * dsy + m[2, 1] * dsz)
                    dgz = -(m[0, 2] * dsx + m[1, 2] * dsy + m[2, 2] * dsz)
                    if j < 2:
                        w = math.sqrt(1.0 - E2 * sl * sl)
                        de = np.empty((3, 3))
                        if j == 0:
                            rate = 1.0 / (A * (1.0 - E2) / (w * w * w) + h[i])
                            de[0, 0], de[0, 1], de[0, 2] = -cl * co, 0.0, sl * co
                            de[1, 0], de[1, 1], de[1, 2] = -cl * so, 0.0, sl * so
                            de[2, 0], de[2, 1], de[2, 2] = -sl, 0.0, -cl
                        else:
                            rate = 1.0 / ((A / w + h[i]) * cl)
                            de[0, 0], de[0, 1], de[0, 2] = sl * so, -co, cl * so
                            de[1, 0], de[1, 1], de[1, 2] = -sl * co, -so, -cl * co
                            de[2, 0], de[2, 1], de[2, 2] = 0.0, 0.0, 0.0
                        # dM = dE·(Eᵀ M), dS = dE·(Eᵀ eb)·lever
                        et_m = np.empty((3, 3))
                        et_b = np.empty((3, 3))
                        for r in range(3):
                            for c in range(3):
                                et_m[r, c] = (
                                    e[0, r] * m[0, c] + e[1, r] * m[1, c] + e[2, r] * m[2, c]
                                )
                                et_b[r, c] = (
                                    e[0, r] * eb[0, c] + e[1, r] * eb[1, c] + e[2, r] * eb[2, c]
                                )
                        dm = np.empty((3, 3))
                        db = np.empty((3, 3))
                        _mul(de, et_m, dm)
                        _mul(de, et_b, db)
                        dsx = rate * (
                            db[0, 0] * lever[0] + db[0, 1] * lever[1] + db[0, 2] * lever[2]
                        )
                        dsy = rate * (
                            db[1, 0] * lever[0] + db[1, 1] * lever[1] + db[1, 2] * lever[2]
                        )
                        dsz = rate * (
                            db[2, 0] * lever[0] + db[2, 1] * lever[1] + db[2, 2] * lever[2]
                        )
                        dgx += rate * (dm[0, 0] * rx_ + dm[1, 0] * ry_ + dm[2, 0] * rz_) - (
                            m[0, 0] * dsx + m[1, 0] * dsy + m[2, 0] * dsz
                        )
                        dgy += rate * (dm[0, 1] * rx_ + dm[1, 1] * ry_ + dm[2, 1] * rz_) - (
                            m[0, 1] * dsx + m[1, 1] * dsy + m[2, 1] * dsz
                        )
                        dgz += rate * (dm[0, 2] * rx_ + dm[1, 2] * ry_ + dm[2, 2] * rz_) - (
                            m[0, 2] * dsx + m[1, 2] * dsy + m[2, 2] * dsz
                        )
                    dx = (dgx - x * dgz) / gz
                    dy = (dgy - y * dgz) / gz
                    du, dv = fu * (jxx * dx + jxy * dy), fv * (jxy * dx + jyy * dy)
                out_meas[i, 0, q] = du
                out_meas[i, 1, q] = dv
        if col_pp_u >= 0:
            out_jac[i, 0, col_pp_u] += 1.0
            out_jac[i, 1, col_pp_v] += 1.0
        if col_focal >= 0:
            out_jac[i, 0, col_focal] += fu / (1.0 + focal_scale) * xd
            out_jac[i, 1, col_focal] += fv / (1.0 + focal_scale) * yd
