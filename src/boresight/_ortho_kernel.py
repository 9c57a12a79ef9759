"""Compiled kernels of :mod:`boresight.ortho`: output pixel → ground → image position, and resampling.

- :func:`lattice_kernel`: geodetic latitude/longitude of every output pixel centre, bilinear between the
  nodes of a lattice that PROJ transformed exactly (every ``step`` pixels; the error is measured in
  tests/test_ortho.py).
- :func:`project_kernel`: ground point → chord from the projection centre → apparent line of sight
  (refraction from a per-frame table of the deviation) → detector → distorted pixel, with the statuses of
  :mod:`boresight.ortho` (``ORTHO_*``); the occlusion test is the first-hit march of
  :mod:`boresight.terrain._first_hit_kernel`, run afterwards on the pixels still visible.
- :func:`resample_kernel`: nearest, bilinear (linear extrapolation over the outer half pixel, so a linear
  field is reproduced exactly up to the image edge) or cubic convolution (Keys, a = −0.5, edge pixels
  repeated).
"""

from __future__ import annotations

import math

import numpy as np

from boresight._formulas_nb import brown_conrady, ecef_xyz, prime_vertical_radius, quadratic_roots
from boresight._numba import inline, kernel, nb, parallel_kernel
from boresight.geodesy.ellipsoid import A, B

#: status codes of the ortho status band (docs/ortho.md)
ORTHO_NONE = 0
ORTHO_VISIBLE = 1
ORTHO_OCCLUDED = 2
ORTHO_OUTSIDE_IMAGE = 3
ORTHO_BEYOND_RANGE = 4
ORTHO_NO_TERRAIN = 5
#: internal: the point's (azimuth, height, nadir) lies outside the refraction table (rebuilt, never output)
TABLE_MISS = 255
_MISS = -999.0

_A = A
_B = B


@parallel_kernel(rows="out_lat")
def lattice_kernel(lat_nodes, lon_nodes, step, row0, col0, rows, cols, out_lat, out_lon):
    """Bilinear interpolation of the lattice (nodes every *step* pixels from pixel (row0, col0)) at the
    pixel centres of a rows × cols block; lon_nodes already unwrapped."""
    for r in nb.prange(rows):
        fr = (r + row0) / step
        i = min(int(fr), lat_nodes.shape[0] - 2)
        ti = fr - i
        for c in range(cols):
            fc = (c + col0) / step
            j = min(int(fc), lat_nodes.shape[1] - 2)
            tj = fc - j
            w00 = (1.0 - ti) * (1.0 - tj)
            w01 = (1.0 - ti) * tj
            w10 = ti * (1.0 - tj)
            w11 = ti * tj
            k = r * cols + c
            out_lat[k] = (
                w00 * lat_nodes[i, j]
                + w01 * lat_nodes[i, j + 1]
                + w10 * lat_nodes[i + 1, j]
                + w11 * lat_nodes[i + 1, j + 1]
            )
            out_lon[k] = (
                w00 * lon_nodes[i, j]
                + w01 * lon_nodes[i, j + 1]
                + w10 * lon_nodes[i + 1, j]
                + w11 * lon_nodes[i + 1, j + 1]
            )


#: |x − ref| (rad) up to which :func:`_sin_cos_near` sums its series; beyond it, the C library's sin and cos
_NEAR = 2e-3


@inline
def _sin_cos_near(x, ref, sin_ref, cos_ref):
    """(sin x, cos x) from those of a nearby *ref*: sin and cos of d = x − ref by their series (to d⁵ and d⁶:
    the first term left out is below 1e-22 where |d| ≤ 2e-3), then the angle sum — within an ulp of 1 of the C
    library's (tests/test_ortho.py), in a fraction of its time.  The C library's beyond |d| = 2e-3."""
    if abs(x - ref) > _NEAR:
        return math.sin(x), math.cos(x)
    sn, cs, _ = _sin_cos_series(x, ref, sin_ref, cos_ref)
    return sn, cs


@inline
def _sin_cos_series(x, ref, sin_ref, cos_ref):
    """:func:`_sin_cos_near`'s series without a branch: (sin x, cos x, whether |x − ref| ≤ 2e-3, where they are
    its values)."""
    d = x - ref
    d2 = d * d
    sd = d - d * d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0))
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)))
    return sin_ref * cd + cos_ref * sd, cos_ref * cd - sin_ref * sd, abs(d) <= _NEAR


@inline
def _lerp(table, ia, ih, jn, tn):
    return (1.0 - tn) * table[ia, ih, jn] + tn * table[ia, ih, jn + 1]


@inline
def _table_dev(table, grid, c2, h, cn):
    """Trilinear interpolation of the deviation table at (cos 2·azimuth, height, cos nadir); −999 outside."""
    na, nh, nn = table.shape
    fa = (c2 - grid[0]) / grid[1] if na > 1 else 0.0
    fh = (h - grid[2]) / grid[3] if nh > 1 else 0.0
    fn = (cn - grid[4]) / grid[5]
    if not (fa >= -1e-9 and fa <= na - 1 + 1e-9):
        return _MISS
    if not (fh >= -1e-9 and fh <= nh - 1 + 1e-9):
        return _MISS
    if not (fn >= -1e-9 and fn <= nn - 1 + 1e-9):
        return _MISS
    ia = min(max(int(fa), 0), max(na - 2, 0))
    ih = min(max(int(fh), 0), max(nh - 2, 0))
    jn = min(max(int(fn), 0), nn - 2)
    ta = fa - ia
    th = fh - ih
    tn = fn - jn
    ia1 = ia + 1 if na > 1 else ia
    ih1 = ih + 1 if nh > 1 else ih
    low = (1.0 - th) * _lerp(table, ia, ih, jn, tn) + th * _lerp(table, ia, ih1, jn, tn)
    if ta == 0.0:
        return low
    high = (1.0 - th) * _lerp(table, ia1, ih, jn, tn) + th * _lerp(table, ia1, ih1, jn, tn)
    return (1.0 - ta) * low + ta * high


@inline
def _dips(cx, cy, cz, rx, ry, rz, rng, h):
    """Whether the chord from the centre c to the point c + r (*rng* long, at height *h*) dips below the surface of
    the point's height before reaching it (the scaled ellipsoid's roots; without a branch)."""
    ia = 1.0 / (_A + h)
    ib = 1.0 / (_B + h)
    ox, oy, oz = cx * ia, cy * ia, cz * ib
    sx, sy, sz = rx * ia, ry * ia, rz * ib
    disc, t1, t2 = quadratic_roots(
        sx * sx + sy * sy + sz * sz,
        ox * sx + oy * sy + oz * sz,
        ox * ox + oy * oy + oz * oz - 1.0,
    )
    margin = 1.0 / max(rng, 1.0)
    t_near = min(t1, t2)
    t_far = max(t1, t2)
    return (disc >= 0.0) & (t_near > 0.0) & (t_near < 1.0 - margin) & (t_far > 1.0 - margin)


#: points projected together by the threaded build (_project_batch), and its scratch rows
_PB = 64
_PS = 20


@kernel
def _project_batch(lat, lon, h, ground_ok, r0, nr, centre, rt, fa, intr, dist, width, height, max_range, table,
                   table_grid, refract, ref, scr):  # fmt: skip
    """:func:`project_kernel`'s points r0 … r0 + nr − 1 (nr ≤ _PB) in loops without a branch (vectorised; the
    table's lookups, a gather, in a loop of their own): its operations in its order, so that its bits.  ``scr``
    (_PS·_PB) rows: 0–2 the chord, 3 the range, 4 u, 5 v, 6 the status, 7 1 where these are final — 0 where the
    point takes a path this does not follow (the sines of a point far from the block's first, a table miss or a
    deviation not finite or not small, a chord without a tilt) and :func:`project_kernel` projects it itself."""
    P = _PB
    k1, k2, k3, p1, p2 = dist[0], dist[1], dist[2], dist[3], dist[4]
    fu, fv, cu, cv, h_cam = intr[0], intr[1], intr[2], intr[3], intr[4]
    cx, cy, cz = centre[0], centre[1], centre[2]
    lat0, lon0, sin_lat0, cos_lat0, sin_lon0, cos_lon0 = (
        ref[0],
        ref[1],
        ref[2],
        ref[3],
        ref[4],
        ref[5],
    )
    for k in range(P):
        i = r0 + min(k, nr - 1)
        hi = h[i]
        sl, cl, near_lat = _sin_cos_series(lat[i], lat0, sin_lat0, cos_lat0)
        so, co, near_lon = _sin_cos_series(lon[i], lon0, sin_lon0, cos_lon0)
        x, y, z = ecef_xyz(prime_vertical_radius(sl), sl, cl, so, co, hi)
        rx = x - cx
        ry = y - cy
        rz = z - cz
        rng = math.sqrt(rx * rx + ry * ry + rz * rz)
        dx = rx / rng
        dy = ry / rng
        dz = rz / rng
        dips = _dips(cx, cy, cz, rx, ry, rz, rng, hi)
        d_comp = dx * fa[0, 0] + dy * fa[0, 1] + dz * fa[0, 2]
        north = dx * fa[1, 0] + dy * fa[1, 1] + dz * fa[1, 2]
        east = dx * fa[2, 0] + dy * fa[2, 1] + dz * fa[2, 2]
        hz = north * north + east * east
        c2 = (north * north - east * east) / hz if hz > 0.0 else 1.0
        scr[k] = dx
        scr[P + k] = dy
        scr[2 * P + k] = dz
        scr[3 * P + k] = rng
        scr[8 * P + k] = c2
        scr[9 * P + k] = d_comp
        scr[10 * P + k] = hi
        scr[11 * P + k] = 1.0 if ground_ok[i] else 0.0
        scr[12 * P + k] = 1.0 if near_lat & near_lon else 0.0
        scr[13 * P + k] = 1.0 if rng > max_range else 0.0
        scr[14 * P + k] = 1.0 if dips else 0.0
        scr[15 * P + k] = 1.0 if refract & (d_comp > 0.0) & (h_cam > hi) else 0.0
    for k in range(P):  # the table's lookups
        scr[16 * P + k] = (
            _table_dev(table, table_grid, scr[8 * P + k], scr[10 * P + k], scr[9 * P + k])
            if scr[15 * P + k] != 0.0
            else 0.0
        )
    for k in range(P):
        dx, dy, dz = scr[k], scr[P + k], scr[2 * P + k]
        d_comp = scr[9 * P + k]
        tilt = scr[15 * P + k] != 0.0
        dev = scr[16 * P + k]
        px = fa[0, 0] - d_comp * dx
        py = fa[0, 1] - d_comp * dy
        pz = fa[0, 2] - d_comp * dz
        pn = math.sqrt(px * px + py * py + pz * pz)
        sd, cd, small = _sin_cos_series(dev, 0.0, 0.0, 1.0)
        turn = tilt & (pn > 1e-12)
        ax = cd * dx - sd * px / pn if turn else dx
        ay = cd * dy - sd * py / pn if turn else dy
        az_ = cd * dz - sd * pz / pn if turn else dz
        zd = rt[2, 0] * ax + rt[2, 1] * ay + rt[2, 2] * az_
        xd = (rt[0, 0] * ax + rt[0, 1] * ay + rt[0, 2] * az_) / zd
        yd = (rt[1, 0] * ax + rt[1, 1] * ay + rt[1, 2] * az_) / zd
        xm, ym, _, _ = brown_conrady(xd, yd, k1, k2, k3, p1, p2)
        u = cu + fu * xm
        v = cv + fv * ym
        ground = scr[11 * P + k] != 0.0
        beyond = (scr[13 * P + k] != 0.0) | (scr[14 * P + k] != 0.0)
        behind = not zd > 0.0
        off = (u < -0.5) | (u > width - 0.5) | (v < -0.5) | (v > height - 0.5)
        if not ground:
            status = ORTHO_NO_TERRAIN
        elif beyond:
            status = ORTHO_BEYOND_RANGE
        elif behind | off:
            status = ORTHO_OUTSIDE_IMAGE
        else:
            status = ORTHO_VISIBLE
        projected = ground & (not beyond)
        # final unless the point's path differs: its sines far from the block's first; where it is projected, a
        # table miss, a deviation not finite or not small, or no tilt to turn about
        plain = (not tilt) | ((dev != _MISS) & (abs(dev) < math.inf) & small & (pn > 1e-12))
        final = (not ground) | ((scr[12 * P + k] != 0.0) & ((not projected) | plain))
        scr[4 * P + k] = u if projected & (not behind) else math.nan
        scr[5 * P + k] = v if projected & (not behind) else math.nan
        scr[6 * P + k] = status
        scr[7 * P + k] = 1.0 if final else 0.0


#: the threaded build projects its points a batch at a time (_project_batch); the serial build one at a time
_BATCHED = True


@parallel_kernel(serial_globals={"_BATCHED": False})
def project_kernel(
    lat,
    lon,
    h,
    ground_ok,
    centre,
    rt,
    frame_axes,
    intr,
    dist,
    width,
    height,
    max_range,
    table,
    table_grid,
    refract,
    out_u,
    out_v,
    out_chord,
    out_range,
    out_status,
):
    """Ground points (rad, rad, m ellipsoidal) → (u, v), unit chord, range and ortho status per point.

    *rt*: detector ← ECEF rotation (3 × 3); *frame_axes*: rows down, north, east at the projection centre;
    *intr*: (f_u, f_v, c_u, c_v, camera height h0); *table*, *table_grid*: the refraction deviation
    (apparent − true nadir angle, rad) on a regular grid of (cos 2·azimuth — the normal section's radius of
    curvature depends on the azimuth only through it —, height, cos nadir angle) given by
    (c0, dc, h0, dh, k0, dk); *refract*: False → no deviation.
    """
    k1, k2, k3, p1, p2 = dist[0], dist[1], dist[2], dist[3], dist[4]
    fu, fv, cu, cv, h_cam = intr[0], intr[1], intr[2], intr[3], intr[4]
    cx, cy, cz = centre[0], centre[1], centre[2]
    # a block's points are near one another: their sines and cosines from those of its first point
    lat0 = lat[0] if lat.shape[0] else 0.0
    lon0 = lon[0] if lat.shape[0] else 0.0
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    sin_lon0, cos_lon0 = math.sin(lon0), math.cos(lon0)
    ref = np.array([lat0, lon0, sin_lat0, cos_lat0, sin_lon0, cos_lon0])
    n_pts = lat.shape[0]
    for b in nb.prange((n_pts + _PB - 1) // _PB):
        r0 = b * _PB
        nr = min(_PB, n_pts - r0)
        if _BATCHED:
            scr = np.empty(_PS * _PB)
            _project_batch(lat, lon, h, ground_ok, r0, nr, centre, rt, frame_axes, intr, dist, width, height,
                       max_range, table, table_grid, refract, ref, scr)  # fmt: skip
        for k in range(nr):
            i = r0 + k
            if _BATCHED:
                if scr[7 * _PB + k] != 0.0:
                    st = int(scr[6 * _PB + k])
                    out_status[i] = st
                    out_u[i] = scr[4 * _PB + k]
                    out_v[i] = scr[5 * _PB + k]
                    if st == ORTHO_NO_TERRAIN:
                        out_range[i] = math.nan
                        out_chord[i, 0] = 0.0
                        out_chord[i, 1] = 0.0
                        out_chord[i, 2] = 1.0
                    else:
                        out_range[i] = scr[3 * _PB + k]
                        out_chord[i, 0] = scr[k]
                        out_chord[i, 1] = scr[_PB + k]
                        out_chord[i, 2] = scr[2 * _PB + k]
                    continue
            out_u[i] = math.nan
            out_v[i] = math.nan
            out_range[i] = math.nan
            out_chord[i, 0] = 0.0
            out_chord[i, 1] = 0.0
            out_chord[i, 2] = 1.0
            if not ground_ok[i]:
                out_status[i] = ORTHO_NO_TERRAIN
                continue
            sl, cl = _sin_cos_near(lat[i], lat0, sin_lat0, cos_lat0)
            so, co = _sin_cos_near(lon[i], lon0, sin_lon0, cos_lon0)
            x, y, z = ecef_xyz(prime_vertical_radius(sl), sl, cl, so, co, h[i])
            rx = x - cx
            ry = y - cy
            rz = z - cz
            rng = math.sqrt(rx * rx + ry * ry + rz * rz)
            out_range[i] = rng
            dx = rx / rng
            dy = ry / rng
            dz = rz / rng
            out_chord[i, 0] = dx
            out_chord[i, 1] = dy
            out_chord[i, 2] = dz
            if rng > max_range:
                out_status[i] = ORTHO_BEYOND_RANGE
                continue
            if _dips(cx, cy, cz, rx, ry, rz, rng, h[i]):
                out_status[i] = ORTHO_BEYOND_RANGE
                continue
            ax, ay, az_ = dx, dy, dz
            if refract:
                d_comp = dx * frame_axes[0, 0] + dy * frame_axes[0, 1] + dz * frame_axes[0, 2]
                if d_comp > 0.0 and h_cam > h[i]:
                    north = dx * frame_axes[1, 0] + dy * frame_axes[1, 1] + dz * frame_axes[1, 2]
                    east = dx * frame_axes[2, 0] + dy * frame_axes[2, 1] + dz * frame_axes[2, 2]
                    hz = north * north + east * east
                    c2 = (north * north - east * east) / hz if hz > 0.0 else 1.0
                    dev = _table_dev(table, table_grid, c2, h[i], d_comp)
                    if dev == _MISS:
                        out_status[i] = TABLE_MISS
                        continue
                    if not math.isfinite(dev):
                        out_status[i] = ORTHO_BEYOND_RANGE
                        continue
                    px = frame_axes[0, 0] - d_comp * dx
                    py = frame_axes[0, 1] - d_comp * dy
                    pz = frame_axes[0, 2] - d_comp * dz
                    pn = math.sqrt(px * px + py * py + pz * pz)
                    if pn > 1e-12:
                        sd, cd = _sin_cos_near(dev, 0.0, 0.0, 1.0)
                        ax = cd * dx - sd * px / pn
                        ay = cd * dy - sd * py / pn
                        az_ = cd * dz - sd * pz / pn
            zd = rt[2, 0] * ax + rt[2, 1] * ay + rt[2, 2] * az_
            if not zd > 0.0:
                out_status[i] = ORTHO_OUTSIDE_IMAGE
                continue
            xd = (rt[0, 0] * ax + rt[0, 1] * ay + rt[0, 2] * az_) / zd
            yd = (rt[1, 0] * ax + rt[1, 1] * ay + rt[1, 2] * az_) / zd
            xm, ym, _, _ = brown_conrady(xd, yd, k1, k2, k3, p1, p2)
            u = cu + fu * xm
            v = cv + fv * ym
            out_u[i] = u
            out_v[i] = v
            if u < -0.5 or u > width - 0.5 or v < -0.5 or v > height - 0.5:
                out_status[i] = ORTHO_OUTSIDE_IMAGE
            else:
                out_status[i] = ORTHO_VISIBLE


@inline
def _keys(t):
    """Keys' cubic convolution weight (a = −0.5) at distance t."""
    t = abs(t)
    if t <= 1.0:
        return (1.5 * t - 2.5) * t * t + 1.0
    if t < 2.0:
        return ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
    return 0.0


@parallel_kernel(rows="u")
def resample_kernel(image, u, v, valid, method, lo, hi, out):
    """Sample *image* (bands, rows, cols) at (u, v) where *valid*; method 0 nearest, 1 bilinear, 2 cubic.
    Results are clipped to [lo, hi] (the output type's range) before being stored in *out* (bands, N)."""
    nb_, nr, nc = image.shape
    for i in nb.prange(u.shape[0]):
        if not valid[i]:
            continue
        x = u[i]
        y = v[i]
        if method == 0:
            c = min(max(int(math.floor(x + 0.5)), 0), nc - 1)
            r = min(max(int(math.floor(y + 0.5)), 0), nr - 1)
            for b in range(nb_):
                out[b, i] = image[b, r, c]
            continue
        if method == 1:
            c0 = min(max(int(math.floor(x)), 0), max(nc - 2, 0))
            r0 = min(max(int(math.floor(y)), 0), max(nr - 2, 0))
            c1 = min(c0 + 1, nc - 1)
            r1 = min(r0 + 1, nr - 1)
            tx = x - c0 if nc > 1 else 0.0
            ty = y - r0 if nr > 1 else 0.0
            for b in range(nb_):
                val = (1.0 - ty) * ((1.0 - tx) * image[b, r0, c0] + tx * image[b, r0, c1]) + ty * (
                    (1.0 - tx) * image[b, r1, c0] + tx * image[b, r1, c1]
                )
                out[b, i] = min(max(val, lo), hi)
            continue
        cf = math.floor(x)
        rf = math.floor(y)
        ci = int(cf)
        ri = int(rf)
        wx0, wx1, wx2, wx3 = (
            _keys(x - cf + 1.0),
            _keys(x - cf),
            _keys(x - cf - 1.0),
            _keys(x - cf - 2.0),
        )
        wy0, wy1, wy2, wy3 = (
            _keys(y - rf + 1.0),
            _keys(y - rf),
            _keys(y - rf - 1.0),
            _keys(y - rf - 2.0),
        )
        c_0, c_1 = min(max(ci - 1, 0), nc - 1), min(max(ci, 0), nc - 1)
        c_2, c_3 = min(max(ci + 1, 0), nc - 1), min(max(ci + 2, 0), nc - 1)
        r_0, r_1 = min(max(ri - 1, 0), nr - 1), min(max(ri, 0), nr - 1)
        r_2, r_3 = min(max(ri + 1, 0), nr - 1), min(max(ri + 2, 0), nr - 1)
        for b in range(nb_):
            val = 0.0
            for r, wy in ((r_0, wy0), (r_1, wy1), (r_2, wy2), (r_3, wy3)):
                row = (
                    wx0 * image[b, r, c_0]
                    + wx1 * image[b, r, c_1]
                    + wx2 * image[b, r, c_2]
                    + wx3 * image[b, r, c_3]
                )
                val += wy * row
            out[b, i] = min(max(val, lo), hi)


@parallel_kernel(rows="status")
def fill_from_samples_kernel(status, rows, cols, visible, occluded, out_march):
    """The ``sampled`` occlusion's fill (:func:`boresight.orthorectify.occlusion.occlusion_test`): for each visible pixel that
    is not a sample (every other row and column, and the last), take the class of its cell's samples where they
    all agree and are visible or occluded, else flag it in *out_march* to be marched."""
    last_r = rows - 1
    last_c = cols - 1
    for r in nb.prange(rows):
        ro = 0 if r == last_r else r & 1
        r0 = r - ro
        r1 = r + ro
        for c in range(cols):
            k = r * cols + c
            out_march[k] = False
            if status[k] != visible:
                continue
            co = 0 if c == last_c else c & 1
            if ro == 0 and co == 0:
                continue
            c0 = c - co
            c1 = c + co
            a = status[r0 * cols + c0]
            if (
                (a == visible or a == occluded)
                and status[r0 * cols + c1] == a
                and status[r1 * cols + c0] == a
                and status[r1 * cols + c1] == a
            ):
                status[k] = a
            else:
                out_march[k] = True


@inline
def _tile_of(i, row, cols, shift, tc):
    """(tile number, row) of pixel *i* of a block *cols* wide, given the row of a pixel before it (the pixels
    ascend): no integer division (tiles are 2**shift pixels on a side)."""
    while i >= (row + 1) * cols:
        row += 1
    return (row >> shift) * tc + ((i - row * cols) >> shift), row


@kernel
def beam_tiles_kernel(chord, rng, idx, cols, shift, tc, d0, spread, r_max):
    """The occlusion's beams (:func:`boresight.orthorectify.occlusion.beam_starts`): per square tile of pixels
    2**shift on a side (number (r >> shift)·tc + (c >> shift) in a block *cols* wide), the unit mean *d0* of
    the chords of pixels *idx* (ascending), the largest distance *spread* of one of them from it and their
    largest range *r_max* (zero for a tile without any)."""
    nt = spread.shape[0]
    for t in range(nt):
        d0[t, 0] = 0.0
        d0[t, 1] = 0.0
        d0[t, 2] = 0.0
        spread[t] = 0.0
        r_max[t] = 0.0
    row = 0
    for k in range(idx.shape[0]):
        i = idx[k]
        t, row = _tile_of(i, row, cols, shift, tc)
        d0[t, 0] += chord[i, 0]
        d0[t, 1] += chord[i, 1]
        d0[t, 2] += chord[i, 2]
        r_max[t] = max(r_max[t], rng[i])
    for t in range(nt):
        norm = math.sqrt(d0[t, 0] * d0[t, 0] + d0[t, 1] * d0[t, 1] + d0[t, 2] * d0[t, 2])
        if norm > 0.0:
            d0[t, 0] /= norm
            d0[t, 1] /= norm
            d0[t, 2] /= norm
    row = 0
    for k in range(idx.shape[0]):
        i = idx[k]
        t, row = _tile_of(i, row, cols, shift, tc)
        ox = chord[i, 0] - d0[t, 0]
        oy = chord[i, 1] - d0[t, 1]
        oz = chord[i, 2] - d0[t, 2]
        spread[t] = max(spread[t], ox * ox + oy * oy + oz * oz)
    for t in range(nt):
        spread[t] = math.sqrt(spread[t])


@kernel
def beam_origins_kernel(chord, rng, idx, cols, shift, tc, s0, centre, origin, los, t0):
    """Each chord *idx*'s march: its direction *los*, its start *t0* (m along it: its tile's *s0*, but never
    within 2 tolerances + 1 m of its own point, ≥ 0) and the point *origin* there (the projection centre
    where *t0* is 0)."""
    row = 0
    for k in range(idx.shape[0]):
        i = idx[k]
        t, row = _tile_of(i, row, cols, shift, tc)
        ri = rng[i]
        s = max(min(s0[t], ri - 2.0 * max(1.0, 1e-5 * ri) - 1.0), 0.0)
        t0[k] = s
        for q in range(3):
            los[k, q] = chord[i, q]
            origin[k, q] = centre[q] + s * chord[i, q]
