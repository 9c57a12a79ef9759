"""The fused compiled kernel of :func:`boresight.geolocate.locate` on the ellipsoid: pixel → ray →
constant-height point in one pass (docs/model.md §3, §5, §6.1), tested against the numpy path
(tests/test_kernels.py).  Fused and trig-free, it avoids the numpy reference's ~40 passes over memory per
ray (speed: docs/performance.md).  Also the bookkeeping of the refracted first hit's passes on a DEM
(:func:`dem_pass_origin`, :func:`dem_pass_update`: one loop each instead of a dozen numpy passes)."""

from __future__ import annotations

import math

import numpy as np

from boresight import status as st
from boresight._formulas_nb import atan2
from boresight._numba import inline, kernel, nb, parallel_kernel
from boresight._pixel_kernel import _distortion, _pixel_ray
from boresight.refraction import chord_on_sphere, frame_theta
from boresight.terrain._first_hit_kernel import (
    LOCAL_MARCH,
    LOCAL_NONE,
    LOCAL_VOID,
    _local_walk,
    _wrap_pi,
    local_setup,
)
from boresight.terrain._height_surface_kernel import _geodetic_sc, _intersect_one, _scaled_root

_OK = st.OK
_INVALID_INPUT = st.INVALID_INPUT
_NO_INTERSECTION = st.NO_INTERSECTION
_NODATA = st.NODATA


@parallel_kernel(rows="u")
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


# --- the vectorised pass ------------------------------------------------------------------------------------
# The loop above runs one ray at a time: each ray's pixel → ray → root → Newton → geodetic chain is a few hundred
# dependent operations, so the core waits on latencies.  The loops below make the same first pass without a
# branch the compiler cannot turn into a select, so LLVM runs them four rays to an AVX2 register: the rays whose
# Newton step lands at once (99 %+: all but grazing, polar or above-12-km ones) are finished there, bit for bit
# as the loop above finishes them; the rest are flagged and located again by it (tests/test_kernels.py).


@inline
def _first_pass(r, k, ox, oy, oz, x, y, ht, s):
    """(lat, lon, h, t, status, redo) of one ray through pose column *k* of the rows-first matrix *r* (9, K): the
    operations of locate_ellipsoid_kernel in the same order, one Newton step; *redo* where it would take
    another (or its conditions for one Bowring update, a non-zero slope or a point off the axis fail)."""
    dx = r[0, k] * x + r[1, k] * y + r[2, k]
    dy = r[3, k] * x + r[4, k] * y + r[5, k]
    dz = r[6, k] * x + r[7, k] * y + r[8, k]
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    return _hit_first_pass(ox, oy, oz, dx / norm, dy / norm, dz / norm, ht, s)


@inline
def _hit_first_pass(ox, oy, oz, dx, dy, dz, ht, s):
    """The constant-height half of :func:`_first_pass`, for a unit direction (dx, dy, dz) from (ox, oy, oz)."""
    t, sr = _scaled_root(ox, oy, oz, dx, dy, dz, ht)
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p = _geodetic_sc(px, py, pz, 1)
    nx, ny = cphi * px / p, cphi * py / p
    slope = nx * dx + ny * dy + sphi * dz
    t -= (h - ht) / slope
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p2 = _geodetic_sc(px, py, pz, 1)
    good = s == _OK
    done = (
        (sr == _OK)
        & (p > 0.0)
        & (slope != 0.0)
        & (abs(h - ht) < 2e-9)
        & (t > 0.0)
        & (abs(ht) < 12_000.0)
    )
    if not good:
        return 0.0, 0.0, 0.0, 0.0, s, False
    return atan2(sphi, cphi), atan2(py, px), h, t, s, not done


@inline
def _pixel_xy(u, v, fu, fv, c_u, c_v, ht, s):
    """Normalised image coordinates of a pixel without distortion, and its status (*s*: the pose's)."""
    if s == _OK and not (math.isfinite(ht) and math.isfinite(u) and math.isfinite(v)):
        s = _INVALID_INPUT
    return (u - c_u) / fu, (v - c_v) / fv, s


@parallel_kernel(rows="u")
def locate_ellipsoid_first_pass(
    r,
    c,
    u,
    v,
    f_u,
    f_v,
    c_u,
    c_v,
    h_t,
    pose_status,
    out_lat,
    out_lon,
    out_h,
    out_t,
    out_status,
    redo,
):
    """The vectorised first pass of :func:`locate_ellipsoid_kernel` for a camera without distortion.

    ``r`` (9, K) holds ecef_from_det row-major down its rows and ``c`` (3, K) the projection centre, K = 1 (one
    pose, one focal length: ``f_u, f_v`` length 1) or N (every argument per row); ``h_t`` has length N.  Rows
    with ``redo`` set must be located again by :func:`locate_ellipsoid_kernel`; the others are final."""
    n = u.shape[0]
    if r.shape[1] == 1:
        # one pose: every pose quantity a register for the whole loop
        ox, oy, oz, fu, fv, s0 = c[0, 0], c[1, 0], c[2, 0], f_u[0], f_v[0], pose_status[0]
        for i in nb.prange(n):
            x, y, s = _pixel_xy(u[i], v[i], fu, fv, c_u, c_v, h_t[i], s0)
            lat, lon, h, t, s, again = _first_pass(r, 0, ox, oy, oz, x, y, h_t[i], s)
            out_lat[i], out_lon[i], out_h[i], out_t[i], out_status[i], redo[i] = (
                lat,
                lon,
                h,
                t,
                s,
                again,
            )
    else:
        for i in nb.prange(n):
            x, y, s = _pixel_xy(u[i], v[i], f_u[i], f_v[i], c_u, c_v, h_t[i], pose_status[i])
            lat, lon, h, t, s, again = _first_pass(r, i, c[0, i], c[1, i], c[2, i], x, y, h_t[i], s)
            out_lat[i], out_lon[i], out_h[i], out_t[i], out_status[i], redo[i] = (
                lat,
                lon,
                h,
                t,
                s,
                again,
            )


@inline
def _apparent_ray(x, y, s, rot, cam):
    """The apparent ray through normalised image point (x, y) and what its refraction needs: (dx, dy, dz, the
    cosine of its nadir angle (clamped to 0…1), its osculating radius at mean sea level, the sine of its nadir
    angle, w (its incidence at the target on the reduced sphere), whether it is refracted (ok and downwards),
    whether its path reaches the height).  Arithmetic and selects only: no call, no branch the compiler keeps."""
    sl, cl, so, co, m_r, n_r, n_geoid, h0m, htm, n0, n_t = cam
    dx = rot[0] * x + rot[1] * y + rot[2]
    dy = rot[3] * x + rot[4] * y + rot[5]
    dz = rot[6] * x + rot[7] * y + rot[8]
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / norm, dy / norm, dz / norm
    d_comp = -cl * co * dx - cl * so * dy - sl * dz
    refracted = (s == _OK) & (d_comp > 0.0)  # downwards (the camera is above the height)
    north = -sl * co * dx - sl * so * dy + cl * dz
    east = -so * dx + co * dy
    hn = north * north + east * east
    # cos² and sin² of the azimuth atan2(east, north) without it (straight down: azimuth 0)
    c2 = north * north / hn if hn > 0.0 else 1.0
    s2 = east * east / hn if hn > 0.0 else 0.0
    rad = 1.0 / (c2 / m_r + s2 / n_r) + n_geoid
    dc = min(max(d_comp, 0.0), 1.0)
    sin_nadir = math.sqrt(1.0 - dc * dc)
    sigma = n0 * (rad + h0m) * sin_nadir / (n_t * (rad + htm))  # sin w
    reaches = sigma < 1.0  # else the path turns back above the height
    sg = min(sigma, 1.0) if sigma == sigma else 0.0
    wi = atan2(sg, math.sqrt((1.0 - sg) * (1.0 + sg)))
    return dx, dy, dz, dc, rad, sin_nadir, wi, refracted, reaches


@inline
def _chord(dx, dy, dz, dc, rad, sin_nadir, theta, cam):
    """:func:`boresight.refraction.chord_on_sphere` for the pose's camera and height."""
    sl, cl, so, co, _, _, _, h0m, htm, _, _ = cam
    return chord_on_sphere(dx, dy, dz, dc, sin_nadir, rad, h0m, htm, theta, sl, cl, so, co)


@parallel_kernel(rows="u")
def locate_refracted_first_pass(
    u, v, fu, fv, c_u, c_v, ht, s0, origin, rot, cam, tw, r_nodes, r_den, coef, out_lat, out_lon, out_h, out_t,
    out_status, redo,
):  # fmt: skip
    """The first pass with refraction for one pose, one height and a camera without distortion: pixel → apparent
    ray → the chord (:func:`_refracted_ray`) → the constant-height point, what :func:`boresight.chain.pixel2ray`,
    :func:`boresight.refraction.vertical_frame`, :func:`~boresight.refraction.refract_los` and
    :func:`boresight.terrain.intersect_height` make in four passes.  Every quantity of the pose, the camera and
    the polynomial is a scalar or a tuple (no array LLVM must check against the outputs): the loop runs several
    rays to a register.  *origin*: the projection centre; *rot*: ecef_from_det row-major; *cam*: the camera's
    sin/cos of latitude and longitude, the meridian and prime-vertical radii, N, its MSL height, the target's,
    n there and at the target; *tw*, *r_nodes*, *r_den*, *coef*: :func:`boresight.refraction.frame_polynomial`.
    ``redo``: 1 where the height needs more than one Newton step — (lat, lon, h) then hold the chord, for
    :func:`boresight.terrain.intersect_height` — and 2 where the polynomial does not hold the ray (the general
    path)."""
    ox, oy, oz = origin
    for i in nb.prange(u.shape[0]):
        x, y, s = _pixel_xy(u[i], v[i], fu, fv, c_u, c_v, ht, s0)
        dx, dy, dz, dc, rad, sin_nadir, wi, refracted, reaches = _apparent_ray(x, y, s, rot, cam)
        theta = frame_theta(wi, rad, tw, r_nodes, r_den, coef)
        qx, qy, qz = _chord(dx, dy, dz, dc, rad, sin_nadir, theta, cam)
        use = refracted & reaches
        dx, dy, dz = (qx if use else dx), (qy if use else dy), (qz if use else dz)
        s = _NO_INTERSECTION if refracted & ~reaches else s
        # an incidence outside the polynomial's span, or a central angle beyond the series: the general path
        fails = use & ((wi < tw[0]) | (wi > tw[1]) | ~(theta <= 0.12))
        lat, lon, h, t, s, again = _hit_first_pass(ox, oy, oz, dx, dy, dz, ht, s)
        # a row whose height needs more Newton steps keeps its chord in (lat, lon, h): the caller finishes it on
        # the constant-height kernel, with no kernel of its own to compile (one cost seconds of a first run)
        out_lat[i] = dx if again else lat
        out_lon[i] = dy if again else lon
        out_h[i] = dz if again else h
        out_t[i], out_status[i] = t, s
        redo[i] = 2 if fails else (1 if again else 0)


# --- a pass of the refracted first hit on a DEM (boresight.geolocate._dem_rays), the bookkeeping in one loop each ---


@inline
def _rise(chord, i, centre, j):
    """The chord's component along the camera's geocentric radius."""
    cx, cy, cz = centre[j, 0], centre[j, 1], centre[j, 2]
    return (chord[i, 0] * cx + chord[i, 1] * cy + chord[i, 2] * cz) / math.sqrt(
        cx * cx + cy * cy + cz * cz
    )


@parallel_kernel(rows="chord")
def dem_pass_origin(chord, reaches, rows, todo, centre, rise, status):
    """Before a pass's march from the camera, for each of its rays (*rows*: their rows of the whole job; those not
    *todo* are given a status that is not ``ok``, so that the march passes them by): the chord's rise
    (:func:`_rise`) and its status (``ok`` where the path reaches its height)."""
    for i in nb.prange(chord.shape[0]):
        j = rows[i]
        if not todo[j]:
            status[i] = _INVALID_INPUT
            rise[i] = math.nan
            continue
        rise[i] = _rise(chord, i, centre, j)
        status[i] = _OK if reaches[i] else _NO_INTERSECTION


_WALK_BATCH = 64


@kernel
def _walk_setup(chord, rows, centre, base, before_m, r0, nr, out, geo):
    """The rays r0 … r0 + nr − 1 (nr ≤ 64) of a pass after the first, started *before_m* before their base hit:
    their origins and :func:`~boresight.terrain._first_hit_kernel.local_setup`, into *out* (rows of 64 apart: the
    origin's three, the setup's fifteen, 1 where the point is in the series' range).  The rays' numbers are first
    copied to rows of *out* (a flat array: LLVM cannot rule out that a 2-D array's rows overlap the outputs), then
    a loop without a branch over a constant count does the arithmetic, which LLVM vectorises (four rays to an AVX2
    register); the rows not started from a base hit are set up too, and passed by."""
    w = _WALK_BATCH
    for k in range(w):
        i = r0 + min(k, nr - 1)
        j = rows[i]
        out[19 * w + k] = max(base[j, 3] - before_m, 0.0)
        for c in range(3):
            out[(20 + c) * w + k] = chord[i, c]
            out[(23 + c) * w + k] = centre[j, c]
            out[(26 + c) * w + k] = base[j, c]
    for k in range(w):
        s = out[19 * w + k]
        dx, dy, dz = out[20 * w + k], out[21 * w + k], out[22 * w + k]
        ox, oy, oz = out[23 * w + k] + s * dx, out[24 * w + k] + s * dy, out[25 * w + k] + s * dz
        q = local_setup(
            ox, oy, oz, dx, dy, dz, out[26 * w + k], out[27 * w + k], out[28 * w + k], geo
        )
        out[k], out[w + k], out[2 * w + k] = ox, oy, oz
        out[3 * w + k] = q[0]
        out[4 * w + k] = q[1]
        out[5 * w + k] = q[2]
        out[6 * w + k] = q[3]
        out[7 * w + k] = q[4]
        out[8 * w + k] = q[5]
        out[9 * w + k] = q[6]
        out[10 * w + k] = q[7]
        out[11 * w + k] = q[8]
        out[12 * w + k] = q[9]
        out[13 * w + k] = q[10]
        out[14 * w + k] = q[11]
        out[15 * w + k] = q[12]
        out[16 * w + k] = q[13]
        out[17 * w + k] = q[14]
        out[18 * w + k] = 1.0 if q[15] else 0.0


@parallel_kernel(rows="chord")
def dem_pass_walk(chord, reaches, rows, todo, centre, base, before_m, g, cmax, geo, walk_m, moved_m, origin, start,
                  rise, march, out_lat, out_lon, out_h, out_t, out_status, h_guess):  # fmt: skip
    """A pass after the first: each ray raised above its base chord starts *before_m* before its base hit and is
    walked from there, *walk_m* at most, on the geodetic coordinates about that hit
    (:func:`~boresight.terrain._first_hit_kernel.local_setup`, ``_local_walk``); its hit (or a void), as the march
    finds it, is written to the job as :func:`dem_pass_update` writes a march's.  *march* True, with the chord's
    *origin*, *start* and *rise*, where the march must decide instead: a ray from the camera, none within *walk_m*,
    a cell outside the posts held, a hit more than 0.1 rad from the DEM's centre.  A pass's chord moves the hit by
    centimetres to metres from the base hit, so this is the pass for most rays, at a fraction of a march's cost."""
    row0, col0, n, m = int(geo[10]), int(geo[11]), int(geo[12]), int(geo[13])
    for b in nb.prange((chord.shape[0] + _WALK_BATCH - 1) // _WALK_BATCH):
        _walk_batch(b, chord, reaches, rows, todo, centre, base, before_m, g, cmax, geo, walk_m, moved_m, origin,
                    start, rise, march, out_lat, out_lon, out_h, out_t, out_status, h_guess, row0, col0, n,
                    m)  # fmt: skip


@kernel
def _walk_batch(b, chord, reaches, rows, todo, centre, base, before_m, g, cmax, geo, walk_m, moved_m, origin, start,
                rise, march, out_lat, out_lon, out_h, out_t, out_status, h_guess, row0, col0, n, m):  # fmt: skip
    """:func:`dem_pass_walk` on its batch *b* of rays."""
    r0 = b * _WALK_BATCH
    nr = min(_WALK_BATCH, chord.shape[0] - r0)
    q = np.empty(29 * _WALK_BATCH)
    _walk_setup(chord, rows, centre, base, before_m, r0, nr, q, geo)
    w = _WALK_BATCH
    for k in range(nr):
        i = r0 + k
        j = rows[i]
        march[i] = False
        start[i] = 0.0
        if not todo[j]:
            rise[i] = math.nan
            continue
        r = _rise(chord, i, centre, j)
        rise[i] = r
        # the row's result (written once, below, unless it is to be marched)
        lat = lon = h = t = 0.0
        status = _NO_INTERSECTION
        s = 0.0
        code = LOCAL_NONE
        if reaches[i]:
            s = max(base[j, 3] - before_m, 0.0) if r >= base[j, 4] else 0.0
            start[i] = s
            code = LOCAL_MARCH
            if s != 0.0 and q[18 * w + k] != 0.0:
                t, code = _local_walk(g, cmax, (q[3 * w + k], q[4 * w + k], q[5 * w + k]),
                                      (q[6 * w + k], q[7 * w + k], q[8 * w + k]),
                                      (q[9 * w + k], q[10 * w + k], q[11 * w + k]), walk_m, row0, col0, n, m)  # fmt: skip
            if code == 0:
                lat = base[j, 0] + q[12 * w + k] + t * (q[13 * w + k] + t * q[14 * w + k])
                lon = _wrap_pi(base[j, 1] + q[15 * w + k] + t * (q[16 * w + k] + t * q[17 * w + k]))
                h = q[9 * w + k] + t * (q[10 * w + k] + t * q[11 * w + k])
                status = _OK
            elif code == LOCAL_VOID:
                t = 0.0
                status = _NODATA
            else:  # the march decides
                march[i] = True
                if s != 0.0:
                    origin[i, 0], origin[i, 1], origin[i, 2] = q[k], q[w + k], q[2 * w + k]
                else:
                    origin[i, 0], origin[i, 1], origin[i, 2] = (
                        centre[j, 0],
                        centre[j, 1],
                        centre[j, 2],
                    )
                continue
        _update_one(j, lat, lon, h, t, status, s, r, moved_m, out_lat, out_lon, out_h, out_t, out_status, h_guess,
                    base, todo)  # fmt: skip


@inline
def _update_one(j, lat, lon, h, t, s, start, rise, moved_m, out_lat, out_lon, out_h, out_t, out_status, h_guess,
                base, todo):  # fmt: skip
    """:func:`dem_pass_update` of one ray, row *j* of the job: its pass's hit (lat, lon, h, t from the march's
    origin, status s), the march's start and the chord's rise."""
    hit = s == _OK
    out_lat[j] = lat
    out_lon[j] = lon
    out_h[j] = h
    out_t[j] = t + start if hit else t
    out_status[j] = s
    moved = hit and abs(h - h_guess[j]) > moved_m
    if hit:
        h_guess[j] = h
        if not rise >= base[j, 4]:  # lower than the base, or no base yet
            base[j, 0], base[j, 1], base[j, 2] = lat, lon, h
            base[j, 3], base[j, 4] = out_t[j], rise
    todo[j] = moved


@parallel_kernel(rows="sub_t")
def dem_pass_update(sub_lat, sub_lon, sub_h, sub_t, sub_status, start, rise, rows, todo, moved_m, out_lat,
                    out_lon, out_h, out_t, out_status, h_guess, base):  # fmt: skip
    """After a pass's march: the hit of each of its rays that is *todo* written to its row of the job (*rows*), its
    distance counted from the camera; the hit height becomes the next guess, and the row stays *todo* where it
    moved more than *moved_m* from the guess.  A hit on a chord lower than the row's *base* becomes its base."""
    for i in nb.prange(sub_t.shape[0]):
        j = rows[i]
        if todo[j]:
            _update_one(j, sub_lat[i], sub_lon[i], sub_h[i], sub_t[i], sub_status[i], start[i], rise[i], moved_m,
                        out_lat, out_lon, out_h, out_t, out_status, h_guess, base, todo)  # fmt: skip
