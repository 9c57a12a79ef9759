"""Compiled (numba) kernels for the hot paths of ray → ground on the ellipsoid.

Each kernel sits behind a numpy-level function with the same contract and
is tested against that pure-numpy reference (tests/test_kernels.py):

- :func:`locate_ellipsoid_kernel` — the fused pixel → ray → constant-height
  point of :func:`boresight.geolocate.locate` (MODEL.md §3, §5, §6.1);
- :func:`intersect_height_kernel` — :func:`boresight.terrain.intersect_height`.

Why compiled: the numpy reference makes ~40 passes over memory per ray
(0.6 M rays/s on this machine); fused and trig-free it is ≈ 20× faster.
The geodetic conversion inside is Bowring's iteration written with square
roots only (no sin/cos/atan2 until the final latitude and longitude).  One
update from Bowring's start gives the height to 5e-9 m anywhere from −12 km
to 10 000 km and the latitude to ≤ 3e-13 rad (2 µm) below 12 km; above 12 km
two updates are made (4e-16 rad).  Measured in tests/test_kernels.py.
"""

from __future__ import annotations

import math

import numba as nb

from boresight import status as st
from boresight.geodesy.ellipsoid import E2, EP2, A, B

__all__ = ["locate_ellipsoid_kernel", "intersect_height_kernel"]

_OK = st.OK
_NO_INTERSECTION = st.NO_INTERSECTION
_BEHIND_CAMERA = st.BEHIND_CAMERA
_NOT_CONVERGED = st.NOT_CONVERGED
_INVALID_INPUT = st.INVALID_INPUT
_HEIGHT_TOL_M = 1e-4
_UNDISTORT_TOL_PX = 1e-6
_UNDISTORT_MAX_ITER = 30


@nb.njit(inline="always", cache=True, error_model="numpy")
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
        num = z + EP2 * B * sb * sb * sb
        den = p - E2 * A * cb * cb * cb
        rr = math.sqrt(num * num + den * den)
        sphi = num / rr
        cphi = den / rr
        cb = A * cphi
        sb = B * sphi
        r = math.sqrt(cb * cb + sb * sb)
        cb /= r
        sb /= r
    h = p * cphi + z * sphi - A * math.sqrt(1.0 - E2 * sphi * sphi)
    return sphi, cphi, h, p


@nb.njit(inline="always", cache=True, error_model="numpy")
def _intersect_one(ox, oy, oz, dx, dy, dz, h_t):
    """First t > 0 with geodetic height h_t along o + t·d: (lat, lon, h, t, status)."""
    sphi, cphi, h, t, px, py, s = _intersect_t(ox, oy, oz, dx, dy, dz, h_t)
    if s != _OK:
        return 0.0, 0.0, 0.0, 0.0, s
    return math.atan2(sphi, cphi), math.atan2(py, px), h, t, _OK


@nb.njit(inline="always", cache=True, error_model="numpy")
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
    q = -(qb + math.copysign(math.sqrt(disc), qb))
    t1 = q / qa
    t2 = qc / q if q != 0.0 else t1
    t_near = min(t1, t2)
    t_far = max(t1, t2)
    t = t_near if t_near > 0.0 else t_far
    if not t > 0.0:
        return 0.0, _BEHIND_CAMERA
    return t, _OK


@nb.njit(inline="always", cache=True, error_model="numpy")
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


@nb.njit(parallel=True, cache=True, error_model="numpy")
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


@nb.njit(inline="always", cache=True, error_model="numpy")
def _undistort_one(xd, yd, k1, k2, k3, p1, p2, tol):
    x, y = xd, yd
    for _ in range(_UNDISTORT_MAX_ITER):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        if math.sqrt(fx * fx + fy * fy) < tol * 1e-3:
            return x, y, True
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        jxx = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
        jxy = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
        jyy = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
        det = jxx * jyy - jxy * jxy
        if det == 0.0:
            break
        x -= (jyy * fx - jxy * fy) / det
        y -= (-jxy * fx + jxx * fy) / det
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
    fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
    return x, y, math.sqrt(fx * fx + fy * fy) < tol


@nb.njit(inline="always", cache=True, error_model="numpy")
def _distortion(dist):
    """(k1, k2, k3, p1, p2, any non-zero) of a Brown–Conrady coefficient array."""
    k1, k2, k3, p1, p2 = dist[0], dist[1], dist[2], dist[3], dist[4]
    return k1, k2, k3, p1, p2, (k1 != 0.0 or k2 != 0.0 or k3 != 0.0 or p1 != 0.0 or p2 != 0.0)


@nb.njit(inline="always", cache=True, error_model="numpy")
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


@nb.njit(parallel=True, cache=True, error_model="numpy")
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


@nb.njit(parallel=True, cache=True, error_model="numpy")
def locate_ellipsoid_kernel(
    rot,
    centre,
    u,
    v,
    f_u,
    f_v,
    c_u,
    c_v,
    dist,
    h_t,
    pose_status,
    out_lat,
    out_lon,
    out_h,
    out_t,
    out_status,
):
    """Fused pixel → ground on the constant-height surface.

    ``rot`` (K, 3, 3) is ecef_from_det and ``centre`` (K, 3) the projection
    centre, K = 1 (one pose for every pixel) or N; ``f_u, f_v`` have length 1
    or N; ``h_t`` length 1 or N; ``pose_status`` (K,) from the chain's input
    checks of the pose.  Non-finite u, v or h_t give ``invalid_input``.  Mirrors :func:`boresight.chain.pixel2ray` followed by
    :func:`boresight.terrain.intersect_height`.
    """
    n = u.shape[0]
    # an index, not a ternary: numba would unify 0 (int64) with the prange index (uint64) as float64
    pose_stride = 0 if rot.shape[0] == 1 else 1
    one_f = f_u.shape[0] == 1
    one_h = h_t.shape[0] == 1
    k1, k2, k3, p1, p2, has_dist = _distortion(dist)
    for i in nb.prange(n):
        j = i * pose_stride
        ht = h_t[0] if one_h else h_t[i]
        fu = f_u[0] if one_f else f_u[i]
        fv = f_v[0] if one_f else f_v[i]
        s = pose_status[j]
        if s == _OK and not math.isfinite(ht):
            s = _INVALID_INPUT
        dx, dy, dz, s = _pixel_ray(
            rot, j, u[i], v[i], fu, fv, c_u, c_v, k1, k2, k3, p1, p2, has_dist, s
        )
        lat = lon = h = t = 0.0
        if s == _OK:
            lat, lon, h, t, s = _intersect_one(
                centre[j, 0], centre[j, 1], centre[j, 2], dx, dy, dz, ht
            )
        out_lat[i] = lat
        out_lon[i] = lon
        out_h[i] = h
        out_t[i] = t
        out_status[i] = s
