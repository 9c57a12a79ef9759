"""The fused compiled kernel of :func:`boresight.geolocate.locate` on the ellipsoid: pixel → ray →
constant-height point in one pass (docs/model.md §3, §5, §6.1), tested against the numpy path
(tests/test_kernels.py).  Fused and trig-free, it avoids the numpy reference's ~40 passes over memory per
ray (speed: docs/performance.md)."""

from __future__ import annotations

import math

import numba as nb

from boresight import status as st
from boresight._numba import parallel_kernel
from boresight._pixel_kernel import _distortion, _pixel_ray
from boresight.terrain._height_surface_kernel import _intersect_one

_OK = st.OK
_INVALID_INPUT = st.INVALID_INPUT


@parallel_kernel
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
