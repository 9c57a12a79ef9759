"""Compiled first-hit ray ∩ DEM (docs/model.md §6.2): max-height pyramid, exact block exits, a cell DDA.

Per ray:

1. Enter the DEM's height envelope 5 cm above its highest post with the exact constant-height solver.
2. Along the straight ray, (row, column, height) are smooth functions of the distance t: each is
   replaced by a cubic over segments of 20 km chained end to end, Hermite through the exact values and
   rates at the segment's ends (one geodetic conversion a segment, ≈ 80 ns: the rates are the exact Jacobian
   of geodetic coordinates).  Good to 7e-7 cells and 6e-6 m (tests/test_dem.py); the angles are taken
   relative to the DEM's centre by a short arctangent series, so the march makes no trigonometric call.
3. Empty-space skipping through a max-height pyramid (blocks of 128, 32 and 8 cells).  A
   straight ray's geodetic height is convex in t (it is the distance to a convex body), so the ray
   stays above its tangent: where it is above a block's top by *clear*, it is above it for
   clear / |dh/dt| more.  If that reaches the block's edge (solved on the whole cubic), the block is
   skipped whole and the next, coarser one is tried; otherwise the ray advances that far and the
   next finer level is tried.
4. Where a block of 8 cells cannot be skipped, a DDA walks the cells the ray crosses in it: a cell
   is passed when the ray is above its highest post, else the bilinear surface along the ray is
   sampled at the cell's entry, middle and exit and the first root of the quadratic through
   h − surface is the crossing (exact to the ray's curvature over one cell, < 1e-4 mm).  No crossing
   is missed, however thin (a ridge clipped by a grazing ray, a sub-millimetre crease).

Both builds take their rays 64 at a time (:func:`_march_batch`, in threads in the threaded build): steps 1–2 for the
whole batch, and the hits' geodetic coordinates, in loops without a branch that LLVM vectorises (:func:`_enter_batch`,
:func:`_positions_batch`; the one-ray code for a ray whose path differs), the same bits whatever rays share a batch.

Measured on the real relief of benchmarks/bench_dem_real.py (SRTM DTED1, 79° off nadir; docs/terrain.md): per hit
≈ 3.0 partial advances, 1.6 whole-block skips, 0.2 failed block tests and 1.0 cell walk testing 1.0 cell; per miss
4.8 whole-block skips (speed: docs/performance.md).  Tested against the brute-force march + bisection of
:func:`boresight.terrain.first_hit.first_hit_bruteforce` (tests/test_dem.py::
test_first_hit_agrees_with_bruteforce_on_rugged_terrain and ::test_grazing_rays_on_dted_agree_with_bruteforce: ≤ 1 mm).
"""

from __future__ import annotations

import math

import numpy as np

from boresight import status as st
from boresight._numba import inline, kernel, nb, parallel_kernel
from boresight.geodesy.ellipsoid import E2, A, B
from boresight.terrain._height_surface_kernel import _geodetic_sc, _scaled_root

__all__ = ["BLOCKS", "WINDOW_MISS", "build_pyramid", "grid_constants", "first_hit_kernel"]

# Only the one-line helpers are inlined by numba (inline="always"); the others are left to LLVM: inlining
# them all as well took the first-run compile from 9.8 s to 21.7 s for a gain within the machine's noise (≤ 5 %).

_OK = st.OK
_NO_INTERSECTION = st.NO_INTERSECTION
_OUTSIDE_DEM = st.OUTSIDE_DEM
_NODATA = st.NODATA
_NOT_CONVERGED = st.NOT_CONVERGED
#: A ray that reached a cell of the whole grid outside the posts held (a DEM read in part): the caller reads a
#: larger window and runs that ray again (never returned to a user).
WINDOW_MISS = -1

BLOCKS = (128, 32, 8)  # powers of two (block indices are taken by multiplying by 1/size)
_ENTRY_M = 0.05  # enter the envelope this far above its highest post (± 1.41e-6·h_max)
_MARGIN_M = (
    0.05  # block skip margin: ≫ the cubics' error, and the height change over a 1e-4-cell sliver
)
_CELL_MARGIN_M = 0.01  # cell skip margin: the chord of a ≤ 8-cell piece is within 1 mm of the ray
_SEG_M = 20000.0  # cubic segment length
_BACK_X = (
    1e-3  # a cell walk may start this far (in segments) before its segment, on the cubics extended
)
_CUBIC_CELLS = (
    1e-6  # a step on the quadratic part of a coordinate's cubic leaves out at most this much
)
_EPS_CELL = 1e-4  # a block step ends this far past the edge (cells), so that the next block is the one entered
_T_MAX_M = 2.0e6  # give up this far past the envelope entry
_MAX_STEPS = 1_000_000  # a safety net, never reached in practice: the ray is then not_converged
_BATCH = 64  # rays entered together (the first loop of a batch, vectorised)


def build_pyramid(h: np.ndarray, blocks=BLOCKS):
    """Cell maxima and block maxima of a DEM, in float32 rounded up (never below the float64 value).

    Returns ``cell_max`` (rows − 1, cols − 1) — the highest of each cell's four posts, +inf for a
    cell touching a void — and the flat pyramid with per-level ``offsets``, ``rows``, ``cols`` and
    ``sizes``: level k holds the maxima of the blocks of ``blocks[k]`` cells (cells beyond the grid
    count as −inf: no terrain there).
    """
    hh = np.where(np.isnan(h), np.inf, h)
    cell = np.maximum(np.maximum(hh[:-1, :-1], hh[:-1, 1:]), np.maximum(hh[1:, :-1], hh[1:, 1:]))
    levels = []
    for b in blocks:
        if b & (b - 1):
            raise ValueError(f"pyramid block size {b} is not a power of two")
        nbi, nbj = -(-cell.shape[0] // b), -(-cell.shape[1] // b)
        pad = np.full((nbi * b, nbj * b), -np.inf)
        pad[: cell.shape[0], : cell.shape[1]] = cell
        levels.append(pad.reshape(nbi, b, nbj, b).max(axis=(1, 3)))
    offsets = np.cumsum([0] + [lv.size for lv in levels])[:-1]
    flat = np.concatenate([lv.ravel() for lv in levels])
    return (
        _up32(cell),
        _up32(flat),
        offsets.astype(np.int64),
        np.array([lv.shape[0] for lv in levels], np.int64),
        np.array([lv.shape[1] for lv in levels], np.int64),
        np.array(blocks, np.int64),
    )


def _up32(x: np.ndarray) -> np.ndarray:
    y = x.astype(np.float32)
    low = y.astype(np.float64) < x
    y[low] = np.nextafter(y[low], np.float32(np.inf))
    return y


def grid_constants(dem) -> np.ndarray:
    """The constants of :func:`_node` for a DEM: sin and cos of its centre's latitude and longitude, the
    centre's (row, column), 1/Δφ, 1/Δλ, the centre's latitude and longitude, and where the posts held sit in
    the whole grid (first row and column, the whole grid's rows and columns).  All of the *whole* grid: a
    window of a DEM (:class:`boresight.terrain.DEMFile`) marches every ray in the same coordinates, so that
    its hits are those of the whole DEM to the last bit."""
    lat0, lon0, n, m, row0, col0 = dem.whole_grid
    lat_c = lat0 + 0.5 * (n - 1) * dem.dlat
    lon_c = lon0 + 0.5 * (m - 1) * dem.dlon
    return np.array(
        [
            math.sin(lat_c),
            math.cos(lat_c),
            math.sin(lon_c),
            math.cos(lon_c),
            0.5 * (n - 1),
            0.5 * (m - 1),
            1.0 / dem.dlat,
            1.0 / dem.dlon,
            lat_c,
            lon_c,
            row0,
            col0,
            n,
            m,
        ]
    )


@inline
def _atan_series(u):
    """arctan(u) by its 15th-degree series (truncation < 1e-17 rad for |u| ≤ 0.1)."""
    u2 = u * u
    return u * (
        1.0
        + u2
        * (
            -1.0 / 3.0
            + u2
            * (
                1.0 / 5.0
                + u2
                * (
                    -1.0 / 7.0
                    + u2 * (1.0 / 9.0 + u2 * (-1.0 / 11.0 + u2 * (1.0 / 13.0 - u2 / 15.0)))
                )
            )
        )
    )


@inline
def _series_range(y, x):
    """Whether atan2(y, x) is within :func:`_atan_series`' range: |y| ≤ 0.1·x."""
    return (x > 0.0) & (abs(y) <= 0.1 * x)


@kernel
def _atan2_near(y, x):
    """atan2(y, x): a 15th-degree series where |y| ≤ 0.1·x (truncation < 1e-17 rad), else math.atan2."""
    if _series_range(y, x):
        return _atan_series(y / x)
    return math.atan2(y, x)


@inline
def _node_angles(x, y, sphi, cphi, geo):
    """(y, x) of the arctangents of :func:`_node`: the latitude's and the longitude's from the DEM's centre."""
    return (
        sphi * geo[1] - cphi * geo[0],
        cphi * geo[1] + sphi * geo[0],
        y * geo[3] - x * geo[2],
        x * geo[3] + y * geo[2],
    )


@inline
def _node_from(x, y, z, sphi, cphi, h, p, dx, dy, dz, geo, d_lat, d_lon):
    """:func:`_node` given its two angles from the DEM's centre."""
    w2 = 1.0 - E2 * sphi * sphi
    m_rad = A * (1.0 - E2) / (w2 * math.sqrt(w2))
    ip = 1.0 / p
    horiz = (x * dx + y * dy) * ip  # d · (cos λ, sin λ, 0)
    north = cphi * dz - sphi * horiz
    up = cphi * horiz + sphi * dz
    east = (x * dy - y * dx) * ip
    return (
        geo[4] + d_lat * geo[6],
        geo[5] + d_lon * geo[7],
        h,
        north / (m_rad + h) * geo[6],
        east * ip * geo[7],
        up,
    )


@kernel
def _node(x, y, z, sphi, cphi, h, p, dx, dy, dz, geo):
    """(row, column, height) of a ray point from its geodetic (sin φ, cos φ, h, p), and their rates per metre
    along the ray: the exact Jacobian of geodetic coordinates, dφ = north·dX/(M + h), dλ = east·dX/p,
    dh = up·dX."""
    ny, nx, ey, ex = _node_angles(x, y, sphi, cphi, geo)
    return _node_from(
        x, y, z, sphi, cphi, h, p, dx, dy, dz, geo, _atan2_near(ny, nx), _atan2_near(ey, ex)
    )


@inline
def _hermite(f0, g0, f1, g1):
    """Power-basis coefficients of the cubic with values f0, f1 and slopes g0, g1 at x = 0, 1."""
    return (f0, g0, 3.0 * (f1 - f0) - 2.0 * g0 - g1, 2.0 * (f0 - f1) + g0 + g1)


@inline
def _cubics(n0, n1, seg):
    """The cubics of (row, column, height) over a segment of *seg* metres from its end nodes."""
    return (
        _hermite(n0[0], n0[3] * seg, n1[0], n1[3] * seg),
        _hermite(n0[1], n0[4] * seg, n1[1], n1[4] * seg),
        _hermite(n0[2], n0[5] * seg, n1[2], n1[5] * seg),
    )


@kernel
def _node_at(ox, oy, oz, dx, dy, dz, t, geo):
    """:func:`_node` of the ray point at distance *t*."""
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p = _geodetic_sc(px, py, pz, 1)
    return _node(px, py, pz, sphi, cphi, h, p, dx, dy, dz, geo)


@kernel
def _segment(n0, n1, seg):
    """:func:`_cubics`, not inlined by numba (inlined into the parallel kernel, its tuples trip numba's array
    analysis)."""
    return _cubics(n0, n1, seg)


@kernel
def _fit_from(ox, oy, oz, dx, dy, dz, ta, seg, geo, n0):
    """Cubics in x = (t − ta)/seg of (row, column, height) over [ta, ta + seg]; *n0*: the :func:`_node` at ta.  What
    the march makes of its nodes (:func:`_node_at`, :func:`_segment`), for the tests."""
    return _segment(n0, _node_at(ox, oy, oz, dx, dy, dz, ta + seg, geo), seg)


@kernel
def _fit(ox, oy, oz, dx, dy, dz, ta, seg, geo):
    """:func:`_fit_from`, the node at ta computed here."""
    return _fit_from(
        ox, oy, oz, dx, dy, dz, ta, seg, geo, _node_at(ox, oy, oz, dx, dy, dz, ta, geo)
    )


@inline
def _ev(c, x):
    return c[0] + x * (c[1] + x * (c[2] + x * c[3]))


@inline
def _slope(c, x):
    return c[1] + x * (2.0 * c[2] + 3.0 * x * c[3])


@kernel
def _edge_x(c0, c1, c2, x, edge):
    """Smallest root > x of c0 + c1·s + c2·s² = edge (inf when none)."""
    c = c0 - edge
    disc = c1 * c1 - 4.0 * c2 * c
    if disc < 0.0:
        return math.inf
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    r1 = c / q if q != 0.0 else math.inf
    r2 = q / c2 if c2 != 0.0 else math.inf
    lo = min(r1, r2)
    hi = max(r1, r2)
    if lo > x:
        return lo
    if hi > x:
        return hi
    return math.inf


@kernel
def _dim_exit(c, x, lo, hi):
    """Smallest x' > x where the coordinate c(x') leaves [lo, hi] (inf when it never does), on the quadratic
    part of the cubic (:func:`_turning_step` bounds the step by the cubic term)."""
    c0, c1, c2 = c[0], c[1], c[2]
    rate = c1 + 2.0 * c2 * x
    if rate > 0.0:
        xe = _edge_x(c0, c1, c2, x, hi)
    elif rate < 0.0:
        xe = _edge_x(c0, c1, c2, x, lo)
    else:
        xe = math.inf
    if c2 != 0.0:  # the coordinate turns back before that edge: it may leave through the other one
        xs = -c1 / (2.0 * c2)
        if x < xs < xe:
            xe = min(xe, _edge_x(c0, c1, c2, x, lo if rate > 0.0 else hi))
    return xe


@kernel
def _turning_step(c, x, lo, hi):
    """:func:`_dim_exit` − x, at most as far as the cubic term stays < 1e-6 cells (it is up to ≈ 3e-3 cells over
    a segment: tests/test_dem.py): a shorter step is still a step inside the block."""
    d = _dim_exit(c, x, lo, hi) - x
    c3 = abs(c[3])
    if c3 * d * d * d > _CUBIC_CELLS:
        d = (_CUBIC_CELLS / c3) ** (1.0 / 3.0)
    return d


@inline
def _series_step(c, x, f, lo, hi):
    """(distance in x from x, where the coordinate is f, to where it leaves [lo, hi], True) by the series reversion
    of the cubic to third order where the coordinate's curvature over the step is small (relative error < 1e-8);
    (inf, False) where it is not (the coordinate turns, or stands still): :func:`_turning_step` then."""
    c2 = c[2] + 3.0 * c[3] * x
    r = _slope(c, x)
    if r == 0.0:
        return math.inf, False
    ir = 1.0 / r
    d1 = ((hi if r > 0.0 else lo) - f) * ir
    k = c2 * d1 * ir
    if abs(k) < 1e-3:
        # d + a·d² + b·d³ = d1 (a = c2/r, b = c3/r) reversed: d1·(1 − a·d1 + 2(a·d1)² − b·d1²); the next terms,
        # 5(a·d1)³ and 5·a·b·d1³, are < 5e-9 of d1 (the cubic term, up to 3e-3 cells over a segment, is kept)
        return d1 * (1.0 - k + 2.0 * k * k - c[3] * d1 * d1 * ir), True
    return math.inf, False


@inline
def _stays_inside(c, x, f, lo, hi, d):
    """Whether the coordinate surely stays inside (lo, hi) over [x, x + d]: |f(x + s) − f| ≤ |r|·s + |c2'|·s² +
    |c3|·s³ on the cubic (its Taylor expansion about x is exact)."""
    reach = d * (abs(_slope(c, x)) + d * (abs(c[2] + 3.0 * c[3] * x) + d * abs(c[3])))
    return (f - reach > lo) & (f + reach < hi)


@inline
def _dim_step(c, x, f, lo, hi):
    """Distance in x from x (where the coordinate is f) to where it leaves [lo, hi]: :func:`_series_step`, else
    :func:`_turning_step`."""
    d, ok = _series_step(c, x, f, lo, hi)
    return d if ok else _turning_step(c, x, lo, hi)


@kernel
def _block_step(ci, cj, x, fi, fj, bi, bj, blk, dmax):
    """Distance in x to just past the edge of block (bi, bj) of *blk* cells, or *dmax* if that is nearer.  A
    coordinate that turns (or stands still) is solved only if it can leave the block before the other one does
    (:func:`_stays_inside`): the ray runs along a row or column, and its exit is the other coordinate's."""
    lo_i, hi_i = bi * blk - _EPS_CELL, (bi + 1) * blk + _EPS_CELL
    lo_j, hi_j = bj * blk - _EPS_CELL, (bj + 1) * blk + _EPS_CELL
    dxi, ok_i = _series_step(ci, x, fi, lo_i, hi_i)
    dxj, ok_j = _series_step(cj, x, fj, lo_j, hi_j)
    d = min(dxi, dxj, dmax)
    if not ok_i and not _stays_inside(ci, x, fi, lo_i, hi_i, d):
        d = min(d, _turning_step(ci, x, lo_i, hi_i))
    if not ok_j and not _stays_inside(cj, x, fj, lo_j, hi_j, d):
        d = min(d, _turning_step(cj, x, lo_j, hi_j))
    return d


@kernel
def _first_root01(f0, fm, f1):
    """First root in [0, 1] of the quadratic through (0, f0), (½, fm), (1, f1), where f0 > 0; −1 if none."""
    a = 2.0 * f1 - 4.0 * fm + 2.0 * f0
    b = 4.0 * fm - f1 - 3.0 * f0
    c = f0
    if abs(a) < 1e-12 * (abs(b) + abs(c) + 1e-300):
        if b < 0.0:
            s = -c / b
            return s if s <= 1.0 else -1.0
        return -1.0
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return -1.0
    sq = math.sqrt(disc)
    q = -0.5 * (b + math.copysign(sq, b))
    r1 = q / a
    r2 = c / q if q != 0.0 else r1
    lo = min(r1, r2)
    hi = max(r1, r2)
    if 0.0 <= lo <= 1.0:
        return lo
    if 0.0 <= hi <= 1.0:
        return hi
    return -1.0


@inline
def _patch(g00, g01, g10, g11, ti, tj):
    """Bilinear value at fractional offsets (ti, tj) inside the cell with corner posts g00 … g11."""
    return (1 - ti) * (1 - tj) * g00 + (1 - ti) * tj * g01 + ti * (1 - tj) * g10 + ti * tj * g11


@inline
def _dda_axis(cell, f0, df):
    """One axis of the DDA: (step ±1 or 0, fraction of the piece at the first post line crossed, fraction per cell)."""
    if df > 0.0:
        return 1, (cell + 1 - f0) / df, 1.0 / df
    if df < 0.0:
        return -1, (cell - f0) / df, -1.0 / df
    return 0, math.inf, math.inf


@inline
def _dda_next(ii, jj, ui, uj, si, sj, dui, duj):
    """The DDA's next cell: across the nearer of the row and column post lines ahead (:func:`_dda_axis`)."""
    if ui <= uj:
        return ii + si, jj, ui + dui, uj
    return ii, jj + sj, ui, uj + duj


@kernel
def _cells(g, cmax, ci, cj, ch, x0, x1, row0, col0, n, m):
    """Walk the cells crossed by the ray between x0 and x1 (a 2-D DDA on the chord of the piece).

    A cell is passed when the chord is above its highest post by a margin that covers the ray's
    departure from the chord (≤ 1 mm over a piece); otherwise the ray itself (the cubics) is
    sampled at the cell's entry, middle and exit, and the first root of the quadratic through
    h − bilinear surface is the crossing.  Returns (x, flag): x the crossing (−1 none, −2 a void
    reached, −3 a cell of the whole grid (n × m posts) outside the posts held, which start at row0, col0);
    flag 1 when part of the piece lies outside the grid.
    """
    nw, mw = g.shape
    fi0, fj0, h0 = _ev(ci, x0), _ev(cj, x0), _ev(ch, x0)
    dfi = _ev(ci, x1) - fi0
    dfj = _ev(cj, x1) - fj0
    dh = _ev(ch, x1) - h0
    dx = x1 - x0
    ii = int(math.floor(fi0))
    jj = int(math.floor(fj0))
    si, ui, dui = _dda_axis(ii, fi0, dfi)
    sj, uj, duj = _dda_axis(jj, fj0, dfj)
    ua = 0.0
    outside = 0
    while True:
        ub = min(ui, uj, 1.0)
        if ub > ua:
            li = ii - row0
            lj = jj - col0
            if ii < 0 or jj < 0 or ii >= n - 1 or jj >= m - 1:
                outside = 1
            elif li < 0 or lj < 0 or li >= nw - 1 or lj >= mw - 1:
                return -3.0, outside
            elif min(h0 + ua * dh, h0 + ub * dh) - _CELL_MARGIN_M <= cmax[li, lj]:
                g00, g01, g10, g11 = g[li, lj], g[li, lj + 1], g[li + 1, lj], g[li + 1, lj + 1]
                if math.isnan(g00) or math.isnan(g01) or math.isnan(g10) or math.isnan(g11):
                    return -2.0, outside
                xa = x0 + ua * dx
                xb = x0 + ub * dx
                xm = 0.5 * (xa + xb)
                f0 = _ev(ch, xa) - _patch(g00, g01, g10, g11, _ev(ci, xa) - ii, _ev(cj, xa) - jj)
                if f0 <= 0.0:
                    return xa, outside
                fm = _ev(ch, xm) - _patch(g00, g01, g10, g11, _ev(ci, xm) - ii, _ev(cj, xm) - jj)
                f1 = _ev(ch, xb) - _patch(g00, g01, g10, g11, _ev(ci, xb) - ii, _ev(cj, xb) - jj)
                root = _first_root01(f0, fm, f1)
                if root >= 0.0:
                    return xa + root * (xb - xa), outside
        if ub >= 1.0:
            return -1.0, outside
        ua = ub
        ii, jj, ui, uj = _dda_next(ii, jj, ui, uj, si, sj, dui, duj)


@inline
def _node_series(ox, oy, oz, dx, dy, dz, t, geo):
    """:func:`_node` of the ray point at distance *t* without a branch, both angles by the series, and whether
    they are both in its range (where :func:`_node` takes them so too: the same bits); a flat tuple (LLVM does
    not vectorise a loop that unpacks nested ones)."""
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p = _geodetic_sc(px, py, pz, 1)
    ny, nx, ey, ex = _node_angles(px, py, sphi, cphi, geo)
    n = _node_from(
        px, py, pz, sphi, cphi, h, p, dx, dy, dz, geo, _atan_series(ny / nx), _atan_series(ey / ex)
    )
    return n[0], n[1], n[2], n[3], n[4], n[5], _series_range(ny, nx) & _series_range(ey, ex)


@kernel
def _enter_batch(origin, los, r0, nr, h_top, ia2, ib2, geo, ray, ent):
    """Where rays r0 … r0 + nr − 1 (nr ≤ _BATCH) enter the envelope from above (or 0 for an origin inside it:
    an occlusion test's chord started near the terrain), and their first cubics: the operations of
    :func:`first_hit_kernel`'s own entry in the same order, without a branch, so that LLVM runs them four rays
    to an AVX2 register.  ``ent`` (20·_BATCH) holds, row after row of _BATCH: t_top, the cubics of row, column
    and height (4 coefficients each), 1 where that entry takes this path (the origin inside the envelope or
    a root ahead, both nodes' angles in the series' range), so that these are its bits, 0 elsewhere (the ray is
    entered by the march itself), and the :func:`_node` at the first segment's end (the next segment's start).  ``ray`` (6·_BATCH): scratch.  Flat arrays with rows
    a constant apart and a constant trip count: with a 2-D array, or results returned in nested tuples, LLVM
    does not vectorise the loop (it cannot rule out that the rows overlap)."""
    for k in range(_BATCH):
        i = r0 + min(k, nr - 1)
        for q in range(3):
            ray[q * _BATCH + k] = origin[i, q]
            ray[(3 + q) * _BATCH + k] = los[i, q]
    for k in range(_BATCH):
        ox, oy, oz = ray[k], ray[_BATCH + k], ray[2 * _BATCH + k]
        dx, dy, dz = ray[3 * _BATCH + k], ray[4 * _BATCH + k], ray[5 * _BATCH + k]
        above = (ox * ox + oy * oy) * ia2 + oz * oz * ib2 > 1.0
        t_root, s_top = _scaled_root(ox, oy, oz, dx, dy, dz, h_top)
        t_top = t_root if above else 0.0  # an origin inside the envelope: the march starts there
        r0_, c0_, h0_, dr0, dc0, dh0, ok0 = _node_series(ox, oy, oz, dx, dy, dz, t_top, geo)
        r1_, c1_, h1_, dr1, dc1, dh1, ok1 = _node_series(
            ox, oy, oz, dx, dy, dz, t_top + _SEG_M, geo
        )
        ok = ((s_top == _OK) | (not above)) & ok0 & ok1
        n0 = (r0_, c0_, h0_, dr0, dc0, dh0)
        n1 = (r1_, c1_, h1_, dr1, dc1, dh1)
        ci, cj, ch = _cubics(n0, n1, _SEG_M)
        ent[k] = t_top
        ent[_BATCH + k], ent[2 * _BATCH + k], ent[3 * _BATCH + k], ent[4 * _BATCH + k] = ci
        ent[5 * _BATCH + k], ent[6 * _BATCH + k], ent[7 * _BATCH + k], ent[8 * _BATCH + k] = cj
        ent[9 * _BATCH + k], ent[10 * _BATCH + k], ent[11 * _BATCH + k], ent[12 * _BATCH + k] = ch
        ent[13 * _BATCH + k] = 1.0 if ok else 0.0
        ent[14 * _BATCH + k], ent[15 * _BATCH + k], ent[16 * _BATCH + k] = r1_, c1_, h1_
        ent[17 * _BATCH + k], ent[18 * _BATCH + k], ent[19 * _BATCH + k] = dr1, dc1, dh1


@inline
def _wrap_pi(lon):
    """A longitude in (−π, π]."""
    return (
        lon - 2.0 * math.pi if lon > math.pi else (lon + 2.0 * math.pi if lon <= -math.pi else lon)
    )


@kernel
def _positions_batch(ray, hit, r0, nr, geo, pos, out_lat, out_lon, out_h):
    """Geodetic latitude, longitude and height of the hits at distances ``hit`` (−1: none; 0 written) along the
    batch's rays ``ray`` (:func:`_enter_batch`'s scratch), into the outputs' rows r0 … r0 + nr − 1.  A first
    loop over the whole batch without a branch (vectorised; ``pos``: scratch of 4·_BATCH) takes both angles by
    the series; a hit where either is outside its range is converted again by the C library's atan2."""
    for k in range(_BATCH):
        th = hit[k]
        ox, oy, oz = ray[k], ray[_BATCH + k], ray[2 * _BATCH + k]
        px = ox + th * ray[3 * _BATCH + k]
        py = oy + th * ray[4 * _BATCH + k]
        pz = oz + th * ray[5 * _BATCH + k]
        sphi, cphi, hh, p = _geodetic_sc(px, py, pz, 2)
        ny, nx, ey, ex = _node_angles(px, py, sphi, cphi, geo)
        pos[k] = geo[8] + _atan_series(ny / nx)
        pos[_BATCH + k] = _wrap_pi(geo[9] + _atan_series(ey / ex))
        pos[2 * _BATCH + k] = hh
        pos[3 * _BATCH + k] = 1.0 if _series_range(ny, nx) & _series_range(ey, ex) else 0.0
    for k in range(nr):
        r = r0 + k
        th = hit[k]
        if th < 0.0:
            out_lat[r] = 0.0
            out_lon[r] = 0.0
            out_h[r] = 0.0
        elif pos[3 * _BATCH + k] != 0.0:
            out_lat[r] = pos[k]
            out_lon[r] = pos[_BATCH + k]
            out_h[r] = pos[2 * _BATCH + k]
        else:
            px = ray[k] + th * ray[3 * _BATCH + k]
            py = ray[_BATCH + k] + th * ray[4 * _BATCH + k]
            pz = ray[2 * _BATCH + k] + th * ray[5 * _BATCH + k]
            sphi, cphi, hh, p = _geodetic_sc(px, py, pz, 2)
            ny, nx, ey, ex = _node_angles(px, py, sphi, cphi, geo)
            out_lat[r] = geo[8] + _atan2_near(ny, nx)
            out_lon[r] = _wrap_pi(geo[9] + _atan2_near(ey, ex))
            out_h[r] = hh


@kernel
def _march_batch(b, origin, los, g, cmax, pyr, offs, rows, cols, blks, geo, h_min, cell_m, in_status, out_lat,
                 out_lon, out_h, out_t, out_status, inv_blk, blk_row0, blk_col0, cap_x, h_top, ia2, ib2):  # fmt: skip
    """:func:`first_hit_kernel` on its batch *b* of rays (rows b·_BATCH …): entered together (:func:`_enter_batch`),
    marched one by one, their hits converted together (:func:`_positions_batch`).  A function of its own, not the
    body of the threaded loop: LLVM optimises the march half as well again there (the threaded build's first
    hit took 337 ns a ray on one thread, this 232 ns; benchmarks/bench_dem_real.py).  ``inv_blk``, ``blk_row0``,
    ``blk_col0``, ``cap_x``: per pyramid level, 1 / its block size, the first block of the posts held, and the
    longest step (in segments); ``h_top``: the envelope's top, ``ia2``, ``ib2``: 1/(a + h_top)², 1/(b + h_top)²."""
    n_rays = origin.shape[0]
    row0, col0, n, m = int(geo[10]), int(geo[11]), int(geo[12]), int(geo[13])
    n_lev = blks.shape[0]
    r0 = b * _BATCH
    nr = min(_BATCH, n_rays - r0)
    # the entries and first cubics of a batch of rays, four to an AVX2 register (the loop has no branch the
    # compiler cannot turn into a select); a ray whose entry takes another path is entered below instead
    ent = np.empty(20 * _BATCH)
    ray = np.empty(6 * _BATCH)
    _enter_batch(origin, los, r0, nr, h_top, ia2, ib2, geo, ray, ent)
    hit = np.full(_BATCH, -1.0)  # the hits' distances (≥ 0)
    for k in range(nr):
        r = r0 + k
        out_t[r] = 0.0
        if in_status[r] != _OK:
            out_status[r] = in_status[r]
            continue
        ox, oy, oz = origin[r, 0], origin[r, 1], origin[r, 2]
        dx, dy, dz = los[r, 0], los[r, 1], los[r, 2]
        # the state: the ray is above the terrain up to t (x on the current segment [ta, ta + seg]), except
        # for *back* metres behind t just past the last block edge crossed, which the next cell walk re-covers
        seg = _SEG_M
        if ent[13 * _BATCH + k] != 0.0:  # entered by _enter_batch
            t_top = ent[k]
            ci = (
                ent[_BATCH + k],
                ent[2 * _BATCH + k],
                ent[3 * _BATCH + k],
                ent[4 * _BATCH + k],
            )
            cj = (
                ent[5 * _BATCH + k],
                ent[6 * _BATCH + k],
                ent[7 * _BATCH + k],
                ent[8 * _BATCH + k],
            )
            ch = (
                ent[9 * _BATCH + k],
                ent[10 * _BATCH + k],
                ent[11 * _BATCH + k],
                ent[12 * _BATCH + k],
            )
            # the node at the segment's end
            e_r, e_c, e_h = ent[14 * _BATCH + k], ent[15 * _BATCH + k], ent[16 * _BATCH + k]
            e_dr, e_dc, e_dh = ent[17 * _BATCH + k], ent[18 * _BATCH + k], ent[19 * _BATCH + k]
        else:
            # above the envelope: outside the scaled ellipsoid (a + h_top, b + h_top), which is within
            # 1.41e-6·h of height h_top — < 5 cm for any terrain below 35 km
            if (ox * ox + oy * oy) * ia2 + oz * oz * ib2 > 1.0:
                t_top, s_top = _scaled_root(ox, oy, oz, dx, dy, dz, h_top)
                if s_top != _OK:
                    out_status[r] = s_top
                    continue
                px, py, pz = ox + t_top * dx, oy + t_top * dy, oz + t_top * dz
                sphi, cphi, h_e, p = _geodetic_sc(px, py, pz, 1)
                n0 = _node(px, py, pz, sphi, cphi, h_e, p, dx, dy, dz, geo)
            else:
                t_top = 0.0
                sphi, cphi, h_o, p = _geodetic_sc(ox, oy, oz, 1)
                n0 = _node(ox, oy, oz, sphi, cphi, h_o, p, dx, dy, dz, geo)
            e_r, e_c, e_h, e_dr, e_dc, e_dh = _node_at(ox, oy, oz, dx, dy, dz, t_top + seg, geo)
            ci, cj, ch = _segment(n0, (e_r, e_c, e_h, e_dr, e_dc, e_dh), seg)
        ta = t_top
        t = t_top
        x = 0.0
        fi, fj, h = ci[0], cj[0], ch[0]
        back = 0.0
        status = _NO_INTERSECTION
        outside_seen = False
        level = 0
        steps = 0
        while True:
            if not (
                math.isfinite(h) and math.isfinite(t) and math.isfinite(fi) and math.isfinite(fj)
            ):
                status = _NOT_CONVERGED  # a numerical failure (never seen): said, not guessed
                break
            if h < h_min - 1.0:
                # below every post without a crossing: the ray passed that height outside the grid
                outside_seen = True
                break
            if t - t_top > _T_MAX_M or (h > h_top + 1.0 and _slope(ch, x) > 0.0):
                break
            steps += 1
            if steps > _MAX_STEPS:
                status = _NOT_CONVERGED
                break
            if not (0.0 <= fi <= n - 1 and 0.0 <= fj <= m - 1):
                outside_seen = True
            advanced = False
            # empty-space skipping: try one level coarser than the last success, refine on failure
            while level < n_lev:
                if (
                    x >= 1.0 - 1e-12
                ):  # the segment's end: the next one starts there, from the node there
                    ta += seg
                    q_r, q_c, q_h, q_dr, q_dc, q_dh = _node_at(
                        ox, oy, oz, dx, dy, dz, ta + seg, geo
                    )
                    ci, cj, ch = _segment(
                        (e_r, e_c, e_h, e_dr, e_dc, e_dh),
                        (q_r, q_c, q_h, q_dr, q_dc, q_dh),
                        seg,
                    )
                    e_r, e_c, e_h, e_dr, e_dc, e_dh = q_r, q_c, q_h, q_dr, q_dc, q_dh
                    x = max(x - 1.0, 0.0)
                    t = ta + x * seg
                    fi, fj, h = _ev(ci, x), _ev(cj, x), _ev(ch, x)
                blk = blks[level]
                bi = int(math.floor(fi * inv_blk[level]))
                bj = int(math.floor(fj * inv_blk[level]))
                if 0 <= bi * blk < n - 1 and 0 <= bj * blk < m - 1:  # a block of the whole grid
                    # the posts held start on a block boundary of every level (row0, col0: multiples of
                    # the coarsest block), so that their pyramid's blocks are the whole grid's
                    li = bi - blk_row0[level]
                    lj = bj - blk_col0[level]
                    if not (0 <= li < rows[level] and 0 <= lj < cols[level]):
                        status = WINDOW_MISS
                        break
                    bmax = pyr[offs[level] + li * cols[level] + lj]
                else:
                    bmax = -math.inf
                clear = h - _MARGIN_M - bmax
                if clear <= 0.0:
                    level += 1
                    continue
                # above this block's top here, hence over the sliver just behind too; convexity keeps the ray
                # above its tangent, so above the top for dxa more
                back = 0.0
                rh = _slope(ch, x)
                dxa = clear / -rh if rh < 0.0 else math.inf
                dxe = max(
                    _block_step(ci, cj, x, fi, fj, bi, bj, blk, min(cap_x[level], 1.0 - x)),
                    1e-12,
                )
                if dxe <= dxa:
                    # over the whole block: on to the next one, ending ≤ 1e-4 cells past the edge
                    back = min(
                        dxe * seg,
                        3.0 * _EPS_CELL * seg / max(abs(_slope(ci, x)), abs(_slope(cj, x)), 1e-300),
                    )
                    x += dxe
                    level = max(level - 1, 0)
                    advanced = True
                else:
                    x += dxa
                    level += 1
                t = ta + x * seg
                fi, fj, h = _ev(ci, x), _ev(cj, x), _ev(ch, x)
                if advanced:
                    break
            if status == WINDOW_MISS:
                break
            if advanced:
                continue
            # near the terrain: walk the cells of the finest block, from just behind the last edge crossed to
            # just past the block's exit
            level = n_lev - 1
            blk = blks[level]
            bi = int(math.floor(fi * inv_blk[level]))
            bj = int(math.floor(fj * inv_blk[level]))
            t0 = max(t_top, t - back)
            if t0 < ta - _BACK_X * seg:  # far behind this segment's start: a segment from there
                ta = t0
                e_r, e_c, e_h, e_dr, e_dc, e_dh = _node_at(ox, oy, oz, dx, dy, dz, ta + seg, geo)
                ci, cj, ch = _segment(
                    _node_at(ox, oy, oz, dx, dy, dz, ta, geo),
                    (e_r, e_c, e_h, e_dr, e_dc, e_dh),
                    seg,
                )
                x = (t - ta) / seg
                fi, fj, h = _ev(ci, x), _ev(cj, x), _ev(ch, x)
            x2 = x + max(
                _block_step(ci, cj, x, fi, fj, bi, bj, blk, min(cap_x[level], 1.0 - x)), 1e-12
            )
            xh, flag = _cells(g, cmax, ci, cj, ch, (t0 - ta) / seg, x2, row0, col0, n, m)
            if flag:
                outside_seen = True
            if xh == -3.0:
                status = WINDOW_MISS
                break
            if xh == -2.0:
                status = _NODATA
                break
            if xh >= 0.0:
                th = ta + xh * seg
                hit[k] = th
                out_t[r] = th
                status = _OK
                break
            x = x2
            t = ta + x * seg
            fi, fj, h = _ev(ci, x), _ev(cj, x), _ev(ch, x)
            back = 0.0
        if status == _NO_INTERSECTION and outside_seen:
            status = _OUTSIDE_DEM
        out_status[r] = status
    if out_lat.shape[0] > 0:
        _positions_batch(ray, hit, r0, nr, geo, ent, out_lat, out_lon, out_h)


@parallel_kernel
def first_hit_kernel(
    origin,
    los,
    g,
    cmax,
    pyr,
    offs,
    rows,
    cols,
    blks,
    geo,
    h_min,
    h_max,
    cell_m,
    in_status,
    out_lat,
    out_lon,
    out_h,
    out_t,
    out_status,
):
    """First crossing of each ray with the bilinear DEM surface ``g`` (ellipsoidal heights, row 0 south).

    ``cmax``, ``pyr``, ``offs``, ``rows``, ``cols``, ``blks``: :func:`build_pyramid`; ``geo``:
    :func:`grid_constants`.  ``out_lat``, ``out_lon`` and ``out_h`` of length 0: the hits' distances and
    statuses only (the same), their geodetic coordinates not computed (an occlusion test's march).  The rays
    go :data:`_BATCH` at a time to :func:`_march_batch`, in threads in the threaded build: the same bits.
    """
    n_rays = origin.shape[0]
    row0, col0 = int(geo[10]), int(geo[11])
    inv_blk = 1.0 / blks
    # per level, computed once: the first block the posts held, the cap of a step (in segments) for steep rays,
    # which cross blocks slowly
    blk_row0 = row0 // blks
    blk_col0 = col0 // blks
    cap_x = 2.0 * blks * cell_m / _SEG_M
    h_top = h_max + max(_ENTRY_M, 2e-6 * abs(h_max))
    ia2 = 1.0 / (A + h_top) ** 2
    ib2 = 1.0 / (B + h_top) ** 2
    for b in nb.prange((n_rays + _BATCH - 1) // _BATCH):
        _march_batch(b, origin, los, g, cmax, pyr, offs, rows, cols, blks, geo, h_min, cell_m, in_status,
                     out_lat, out_lon, out_h, out_t, out_status, inv_blk, blk_row0, blk_col0, cap_x, h_top,
                     ia2, ib2)  # fmt: skip


# --- the refracted passes' short walk (boresight.geolocate._dem_rays): a chord next to a hit already found ---

#: the codes of :func:`_local_walk` besides a hit (0)
LOCAL_NONE, LOCAL_VOID, LOCAL_MARCH = 1, 2, 3


@kernel
def _local_walk(g, cmax, r, c, hq, s_end, row0, col0, n, m):
    """The first crossing with the bilinear surface of the path (row, column, height) = (*r*, *c*, *hq*) over
    0 ≤ s ≤ *s_end*, each a quadratic in s (coefficients of 1, s, s²; the grid's rows and columns of posts; *g* and
    *cmax* the posts held, from row0, col0 of the whole grid of n × m).  The cells are those the path's linear part
    crosses (its quadratic part is < 1e-6 cells over 20 m); in each the crossing is the first root of the quadratic
    through h − surface at the cell's entry, middle and exit, as the march takes it.  Returns (s, code): code 0 a hit
    at s, :data:`LOCAL_NONE` none before *s_end*, :data:`LOCAL_VOID` a void reached, :data:`LOCAL_MARCH` a cell
    outside the posts held or the grid (the march then decides)."""
    nw, mw = g.shape
    ii = int(math.floor(r[0]))
    jj = int(math.floor(c[0]))
    si, ui, dui = _dda_axis(ii, r[0], r[1])
    sj, uj, duj = _dda_axis(jj, c[0], c[1])
    sa = 0.0
    while True:
        sb = min(ui, uj, s_end)
        if sb > sa:
            li = ii - row0
            lj = jj - col0
            if ii < 0 or jj < 0 or ii >= n - 1 or jj >= m - 1:
                return 0.0, LOCAL_MARCH
            if li < 0 or lj < 0 or li >= nw - 1 or lj >= mw - 1:
                return 0.0, LOCAL_MARCH
            ha = hq[0] + sa * (hq[1] + sa * hq[2])
            hb = hq[0] + sb * (hq[1] + sb * hq[2])
            if min(ha, hb) - _CELL_MARGIN_M <= cmax[li, lj]:
                g00, g01, g10, g11 = g[li, lj], g[li, lj + 1], g[li + 1, lj], g[li + 1, lj + 1]
                if math.isnan(g00) or math.isnan(g01) or math.isnan(g10) or math.isnan(g11):
                    return 0.0, LOCAL_VOID
                sm = 0.5 * (sa + sb)
                hm = hq[0] + sm * (hq[1] + sm * hq[2])
                f0 = ha - _patch(g00, g01, g10, g11, r[0] + sa * (r[1] + sa * r[2]) - ii,
                                 c[0] + sa * (c[1] + sa * c[2]) - jj)  # fmt: skip
                if f0 <= 0.0:
                    return sa, 0
                fm = hm - _patch(g00, g01, g10, g11, r[0] + sm * (r[1] + sm * r[2]) - ii,
                                 c[0] + sm * (c[1] + sm * c[2]) - jj)  # fmt: skip
                f1 = hb - _patch(g00, g01, g10, g11, r[0] + sb * (r[1] + sb * r[2]) - ii,
                                 c[0] + sb * (c[1] + sb * c[2]) - jj)  # fmt: skip
                root = _first_root01(f0, fm, f1)
                if root >= 0.0:
                    return sa + root * (sb - sa), 0
        if sb >= s_end:
            return s_end, LOCAL_NONE
        sa = sb
        ii, jj, ui, uj = _dda_next(ii, jj, ui, uj, si, sj, dui, duj)


@inline
def _sincos_series(c_sin, c_cos, d):
    """sin and cos of an angle *d* (|d| ≤ 0.1) from one whose are (*c_sin*, *c_cos*): *d*'s by their series of degree
    13 and 14 (truncation < 1e-24); arithmetic only."""
    d2 = d * d
    sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0 * (1.0 - d2 / 110.0 * (
        1.0 - d2 / 156.0))))))  # fmt: skip
    cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0 * (1.0 - d2 / 90.0 * (
        1.0 - d2 / 132.0 * (1.0 - d2 / 182.0))))))  # fmt: skip
    return sd * c_cos + cd * c_sin, cd * c_cos - sd * c_sin


@inline
def local_setup(ox, oy, oz, dx, dy, dz, lat, lon, h, geo):
    """The path of the ray from (ox, oy, oz) along the unit (dx, dy, dz) near a point (*lat*, *lon*, *h*) found on
    the terrain before, for :func:`_local_walk`: geodetic coordinates to second order in the offset (n, e, u) from
    that point (north, east, up; ρ_M = M + h, ρ_N = N + h) — ``dφ = n/ρ_M − n·u/ρ_M² − e² tan φ/(2 ρ_M ρ_N)``,
    ``dλ = (e/ρ_N − e·u/ρ_N² + e·n tan φ/(ρ_M ρ_N))/cos φ``, ``dh = u + (n²/ρ_M + e²/ρ_N)/2``, within 0.3 µm and
    3 nm of the exact conversion over 20 m (tests/test_dem.py) — so that along the ray each is a quadratic in the
    distance s.  Returns the (1, s, s²) coefficients of row, column and height, then of dφ and dλ (so that the
    hit's latitude is lat + dφ), and whether the point is within 0.1 rad of the DEM's centre (its sines and cosines
    then come from series about the centre's: arithmetic only, so that a loop of these vectorises)."""
    d_lat, d_lon = lat - geo[8], _wrap_pi(lon - geo[9])
    sp, cp = _sincos_series(geo[0], geo[1], d_lat)
    sl, cl = _sincos_series(geo[2], geo[3], d_lon)
    w2 = 1.0 - E2 * sp * sp
    w = math.sqrt(w2)
    n_rad = A / w
    km = 1.0 / (n_rad * (1.0 - E2) / w2 + h)  # 1 / ρ_M
    kn = 1.0 / (n_rad + h)  # 1 / ρ_N
    ic = 1.0 / cp
    kmn = sp * ic * km * kn
    # the offset of the ray's origin from the point, and the ray's direction, in the point's north, east and up
    ex = ox - (n_rad + h) * cp * cl
    ey = oy - (n_rad + h) * cp * sl
    ez = oz - (n_rad * (1.0 - E2) + h) * sp
    n0 = -sp * cl * ex - sp * sl * ey + cp * ez
    e0 = -sl * ex + cl * ey
    u0 = cp * cl * ex + cp * sl * ey + sp * ez
    vn = -sp * cl * dx - sp * sl * dy + cp * dz
    ve = -sl * dx + cl * dy
    vu = cp * cl * dx + cp * sl * dy + sp * dz
    f0 = n0 * km - n0 * u0 * km * km - 0.5 * kmn * e0 * e0
    f1 = vn * km - (n0 * vu + vn * u0) * km * km - kmn * e0 * ve
    f2 = -vn * vu * km * km - 0.5 * kmn * ve * ve
    l0 = (e0 * kn - e0 * u0 * kn * kn + kmn * e0 * n0) * ic
    l1 = (ve * kn - (e0 * vu + ve * u0) * kn * kn + kmn * (e0 * vn + ve * n0)) * ic
    l2 = (-ve * vu * kn * kn + kmn * ve * vn) * ic
    return (
        geo[4] + (d_lat + f0) * geo[6], f1 * geo[6], f2 * geo[6],
        geo[5] + (d_lon + l0) * geo[7], l1 * geo[7], l2 * geo[7],
        h + u0 + 0.5 * (n0 * n0 * km + e0 * e0 * kn), vu + n0 * vn * km + e0 * ve * kn,
        0.5 * (vn * vn * km + ve * ve * kn),
        f0, f1, f2, l0, l1, l2,
        (abs(d_lat) <= 0.1) & (abs(d_lon) <= 0.1),
    )  # fmt: skip
