"""Compiled (numba) pixel → ray of :mod:`boresight.chain` (docs/model.md §3, §5): the per-row rotation chain is
``chain_kernel`` in :mod:`boresight._chain_kernel`; this module turns pixels into ECEF lines of sight
through it (distortion inverted by Newton's method to 1e-6 px), tested against the numpy path
(tests/test_kernels.py)."""

from __future__ import annotations

import math

from boresight import status as st
from boresight._formulas import UNDISTORT_MAX_ITER, UNDISTORT_TOL_PX
from boresight._formulas_nb import brown_conrady, brown_conrady_jacobian
from boresight._numba import inline, nb, parallel_kernel

_OK = st.OK
_NOT_CONVERGED = st.NOT_CONVERGED
_INVALID_INPUT = st.INVALID_INPUT
_UNDISTORT_TOL_PX = UNDISTORT_TOL_PX
_UNDISTORT_MAX_ITER = UNDISTORT_MAX_ITER


@inline
def _undistort_one(xd, yd, k1, k2, k3, p1, p2, tol):
    x, y = xd, yd
    for _ in range(_UNDISTORT_MAX_ITER):
        xm, ym, r2, radial = brown_conrady(x, y, k1, k2, k3, p1, p2)
        fx = xm - xd
        fy = ym - yd
        if math.sqrt(fx * fx + fy * fy) < tol * 1e-3:
            return x, y, True
        jxx, jxy, jyy = brown_conrady_jacobian(x, y, r2, radial, k1, k2, k3, p1, p2)
        det = jxx * jyy - jxy * jxy
        if det == 0.0:
            break
        x -= (jyy * fx - jxy * fy) / det
        y -= (-jxy * fx + jxx * fy) / det
    xm, ym, _, _ = brown_conrady(x, y, k1, k2, k3, p1, p2)
    fx = xm - xd
    fy = ym - yd
    return x, y, math.sqrt(fx * fx + fy * fy) < tol


@inline
def _distortion(dist):
    """(k1, k2, k3, p1, p2, any non-zero) of a Brown–Conrady coefficient array."""
    k1, k2, k3, p1, p2 = dist[0], dist[1], dist[2], dist[3], dist[4]
    return k1, k2, k3, p1, p2, (k1 != 0.0 or k2 != 0.0 or k3 != 0.0 or p1 != 0.0 or p2 != 0.0)


@inline
def _pixel_ray(rot, j, u, v, fu, fv, c_u, c_v, k1, k2, k3, p1, p2, has_dist, s):
    """Unit LOS (ECEF) of pixel (u, v) through pose j, and its status (*s*: the pose's)."""
    if s == _OK and not (math.isfinite(u) and math.isfinite(v)):
        s = _INVALID_INPUT
    x = (u - c_u) / fu
    y = (v - c_v) / fv
    if s == _OK and has_dist:
        x, y, conv = _undistort_one(x, y, k1, k2, k3, p1, p2, _UNDISTORT_TOL_PX / min(fu, fv))
        if not conv:
            s = _NOT_CONVERGED
    if s != _OK:
        return 0.0, 0.0, 1.0, s
    dx = rot[j, 0, 0] * x + rot[j, 0, 1] * y + rot[j, 0, 2]
    dy = rot[j, 1, 0] * x + rot[j, 1, 1] * y + rot[j, 1, 2]
    dz = rot[j, 2, 0] * x + rot[j, 2, 1] * y + rot[j, 2, 2]
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx / norm, dy / norm, dz / norm, s


@parallel_kernel(rows="u")
def pixel2ray_kernel(
    rot, centre, u, v, f_u, f_v, c_u, c_v, dist, pose_status, out_centre, out_los, out_status
):
    """Compiled :func:`boresight.chain.pixel2ray` (arguments as :func:`locate_ellipsoid_kernel`'s).

    Rows that are not ``ok`` get centre 0 and LOS (0, 0, 1), like the numpy path.
    """
    n = u.shape[0]
    pose_stride = 0 if rot.shape[0] == 1 else 1  # see locate_ellipsoid_kernel
    one_f = f_u.shape[0] == 1
    k1, k2, k3, p1, p2, has_dist = _distortion(dist)
    for i in nb.prange(n):
        j = i * pose_stride
        fu = f_u[0] if one_f else f_u[i]
        fv = f_v[0] if one_f else f_v[i]
        dx, dy, dz, s = _pixel_ray(
            rot, j, u[i], v[i], fu, fv, c_u, c_v, k1, k2, k3, p1, p2, has_dist, pose_status[j]
        )
        ok = s == _OK
        out_centre[i, 0] = centre[j, 0] if ok else 0.0
        out_centre[i, 1] = centre[j, 1] if ok else 0.0
        out_centre[i, 2] = centre[j, 2] if ok else 0.0
        out_los[i, 0] = dx
        out_los[i, 1] = dy
        out_los[i, 2] = dz
        out_status[i] = s
