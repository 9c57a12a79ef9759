"""Compiled first-hit ray ∩ DEM (MODEL.md §6.2), with a two-level max-height pyramid for empty space.

Per ray: enter the DEM's height envelope [h_min, h_max] with the exact
constant-height solver, then march through a max-height pyramid (blocks of
256, 64, 16 and 4 cells): a block is skipped whole while the ray is above
its highest post where it enters and where it leaves it (the ray's sag
inside a block is ≪ the 0.5 m margin).  Near the terrain the step is at most half a cell and is split where it
crosses a post row or column, so that each piece lies in one cell, where the
bilinear surface along the (locally straight) ray is exactly quadratic: three
samples give the quadratic and its first root.  No crossing is missed by
stepping, however thin (a ridge clipped by a grazing ray), and the root is
exact to the linearisation of the ray over ≤ half a cell (< 1e-4 m).

Tested against the brute-force 1 m march + bisection of
:func:`boresight.terrain.first_hit.first_hit_bruteforce` (tests/test_dem.py).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from boresight import status as st
from boresight.terrain._kernels import _geodetic_sc, _intersect_one

__all__ = ["first_hit_kernel", "pyramid"]

_OK = st.OK
_NO_INTERSECTION = st.NO_INTERSECTION
_BEHIND_CAMERA = st.BEHIND_CAMERA
_OUTSIDE_DEM = st.OUTSIDE_DEM
_NODATA = st.NODATA
_INVALID_INPUT = st.INVALID_INPUT
_MARGIN_M = 0.5           # ray-above-max safety margin (the ray's sag over a skipped step is ≪ 0.1 m)

BLOCKS = (256, 64, 16, 4)


def pyramid(h: np.ndarray, block: int) -> np.ndarray:
    """Max over each block × block tile of cells (its (block + 1)² posts, edges shared with neighbours).

    NaN posts count as +inf (a void is never empty space).
    """
    n, m = h.shape
    hh = np.where(np.isnan(h), np.inf, h)
    nb_i = (n - 2) // block + 1
    nb_j = (m - 2) // block + 1
    tiles = np.full((nb_i, nb_j), -np.inf)
    for bi in range(nb_i):
        for bj in range(nb_j):
            tiles[bi, bj] = hh[bi * block: min((bi + 1) * block + 1, n), bj * block: min((bj + 1) * block + 1, m)].max()
    return tiles


@nb.njit(inline="always", cache=True, error_model="numpy")
def _point(ox, oy, oz, dx, dy, dz, t, lat0, lon0, dlat, dlon):
    """Grid coordinates (fi, fj) and height h of the ray point at t."""
    px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
    sphi, cphi, h, p = _geodetic_sc(px, py, pz, 1)
    lat = math.atan2(sphi, cphi)
    lon = math.atan2(py, px)
    dl = lon - lon0
    if dl < -math.pi:
        dl += 2.0 * math.pi
    elif dl > math.pi:
        dl -= 2.0 * math.pi
    return (lat - lat0) / dlat, dl / dlon, h


# Along a straight ray, (row, column, height) are smooth functions of t: a degree-4 interpolant on 5
# Chebyshev nodes over a 20 km segment is good to ≈ 1e-4 m (the next term scales as (L/R)⁵·R), so the
# march evaluates polynomials instead of a geodetic conversion and two arctangents per step.
_SEG_M = 20_000.0
_CHEB = np.cos(np.pi * (np.arange(5) + 0.5) / 5)[::-1].copy()
_VINV = np.linalg.inv(np.vander(_CHEB, 5, increasing=True))


# not inlined (nor _first_root01, _sub_step): inlining them everywhere tripled the first-run compile time
# (37.6 s → 13.9 s measured) for a 2 % gain in speed
@nb.njit(cache=True, error_model="numpy")
def _fit(ox, oy, oz, dx, dy, dz, ta, tb, lat0, lon0, dlat, dlon, cheb, vinv, coef):
    """Fill coef (3, 5) with power-basis coefficients of (fi, fj, h) in x = (2t − ta − tb)/(tb − ta)."""
    vals = np.empty((3, 5))
    for k in range(5):
        t = 0.5 * (ta + tb) + 0.5 * (tb - ta) * cheb[k]
        fi, fj, h = _point(ox, oy, oz, dx, dy, dz, t, lat0, lon0, dlat, dlon)
        vals[0, k] = fi
        vals[1, k] = fj
        vals[2, k] = h
    for q in range(3):
        for a in range(5):
            acc = 0.0
            for b in range(5):
                acc += vinv[a, b] * vals[q, b]
            coef[q, a] = acc


@nb.njit(inline="always", cache=True, error_model="numpy")
def _eval(coef, ta, tb, t):
    x = (2.0 * t - ta - tb) / (tb - ta)
    fi = coef[0, 4]
    fj = coef[1, 4]
    h = coef[2, 4]
    for a in range(3, -1, -1):
        fi = fi * x + coef[0, a]
        fj = fj * x + coef[1, a]
        h = h * x + coef[2, a]
    return fi, fj, h


@nb.njit(inline="always", cache=True, error_model="numpy")
def _block_max(pyr, bi, bj):
    nb_i, nb_j = pyr.shape
    if bi < 0 or bj < 0 or bi >= nb_i or bj >= nb_j:
        return -math.inf          # outside the grid: no terrain
    return pyr[bi, bj]


@nb.njit(inline="always", cache=True, error_model="numpy")
def _exit_distance(f, rate, lo, hi):
    """t to leave [lo, hi] moving at *rate* from f (inf when not moving)."""
    if rate > 0.0:
        return (hi - f) / rate
    if rate < 0.0:
        return (lo - f) / rate
    return math.inf


@nb.njit(cache=True, error_model="numpy")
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


@nb.njit(parallel=True, cache=True, error_model="numpy")
def first_hit_kernel(origin, los, g, lat0, lon0, dlat, dlon, h_min, h_max, pyr0, pyr1, pyr2, pyr3, cell_m,
                     in_status, out_lat, out_lon, out_h, out_t, out_status, cheb, vinv):
    """First crossing of each ray with the bilinear DEM surface ``g`` (ellipsoidal heights, row 0 south).

    ``pyr0…pyr3`` are the block maxima for the blocks of :data:`BLOCKS` cells.  A block is skipped
    when the ray is above its maximum where it enters and where it leaves; the finest blocks that
    cannot be skipped are walked in steps of ≤ half a cell.
    """
    n_rays = origin.shape[0]
    n, m = g.shape
    fine = 0.5 * cell_m
    for r in nb.prange(n_rays):
        out_lat[r] = 0.0
        out_lon[r] = 0.0
        out_h[r] = 0.0
        out_t[r] = 0.0
        if in_status[r] != _OK:
            out_status[r] = in_status[r]
            continue
        ox, oy, oz = origin[r, 0], origin[r, 1], origin[r, 2]
        dx, dy, dz = los[r, 0], los[r, 1], los[r, 2]
        # enter the envelope from above; leave it through its floor or back up through its ceiling
        _, _, h_o, _ = _geodetic_sc(ox, oy, oz, 1)
        if h_o > h_max:
            _, _, _, t_top, s_top = _intersect_one(ox, oy, oz, dx, dy, dz, h_max)
            if s_top != _OK:
                out_status[r] = _NO_INTERSECTION if s_top != _BEHIND_CAMERA else _BEHIND_CAMERA
                continue
        else:
            t_top = 0.0
        # no need to find the floor crossing: the march stops below the floor, above the ceiling, or at the
        # straight-line limit
        t_end = t_top + 2.0e6
        status = _NO_INTERSECTION
        outside_seen = False
        t = t_top
        coef = np.empty((3, 5))
        ta = t_top
        tb = t_top + _SEG_M
        _fit(ox, oy, oz, dx, dy, dz, ta, tb, lat0, lon0, dlat, dlon, cheb, vinv, coef)
        fi, fj, h = _eval(coef, ta, tb, t)
        fi1, fj1, h1 = _eval(coef, ta, tb, t + 1.0)
        rate_i, rate_j, rate_h = fi1 - fi, fj1 - fj, h1 - h      # per metre along the ray
        level = 0
        while t < t_end:
            if (h > h_max + 1.0 and t > t_top + fine) or h < h_min - 1.0:
                break                                 # climbed out of the envelope, or below its floor
            if not (0.0 <= fi <= n - 1 and 0.0 <= fj <= m - 1):
                outside_seen = True
            advanced = False
            # mipmap traversal: start one level coarser than the last success, refine on failure
            level = max(level - 1, 0)
            while level < 4:
                blk = 256 if level == 0 else (64 if level == 1 else (16 if level == 2 else 4))
                bi = int(math.floor(fi / blk))
                bj = int(math.floor(fj / blk))
                if level == 0:
                    bmax = _block_max(pyr0, bi, bj)
                elif level == 1:
                    bmax = _block_max(pyr1, bi, bj)
                elif level == 2:
                    bmax = _block_max(pyr2, bi, bj)
                else:
                    bmax = _block_max(pyr3, bi, bj)
                if h - _MARGIN_M <= bmax:
                    level += 1
                    continue
                te = min(_exit_distance(fi, rate_i, bi * blk, (bi + 1) * blk),
                         _exit_distance(fj, rate_j, bj * blk, (bj + 1) * blk))
                # 2 % short of the predicted exit (the linear prediction is good to ≪ 1 %), never less than a
                # hundredth of a cell, never more than twice the block's size
                stp = min(max(0.98 * te, 0.01 * cell_m), 2.0 * blk * cell_m, t_end - t)
                # a cheap look ahead (not a safety decision): clearly below the block's top at the exit → finer
                if h + rate_h * stp + 2.0 + stp * stp * 2e-7 - _MARGIN_M <= bmax:
                    level += 1
                    continue
                t2 = t + stp
                if t2 > tb:
                    ta, tb = t, t + max(_SEG_M, 2.0 * stp)
                    _fit(ox, oy, oz, dx, dy, dz, ta, tb, lat0, lon0, dlat, dlon, cheb, vinv, coef)
                fi2, fj2, h2 = _eval(coef, ta, tb, t2)
                if h2 - _MARGIN_M > bmax:
                    rate_i, rate_j, rate_h = (fi2 - fi) / stp, (fj2 - fj) / stp, (h2 - h) / stp
                    t, fi, fj, h = t2, fi2, fj2, h2
                    advanced = True
                    break
                level += 1
            if level >= 4:
                level = 3
            if advanced:
                continue
            # near the terrain: walk to the exit of the finest block in steps of at most half a cell on the
            # linear interpolation of (row, column, height) between exact end points — the ray's sag over a
            # block of 4 cells (≤ 0.3 mm at 30 m posts) is far below the 1 cm refinement target
            bi = int(math.floor(fi / 4))
            bj = int(math.floor(fj / 4))
            te = min(_exit_distance(fi, rate_i, bi * 4, (bi + 1) * 4), _exit_distance(fj, rate_j, bj * 4, (bj + 1) * 4))
            span = min(max(te + 0.01 * cell_m, fine), 8.0 * cell_m, t_end - t)
            t2 = t + span
            if t2 > tb:
                ta, tb = t, t + max(_SEG_M, 2.0 * span)
                _fit(ox, oy, oz, dx, dy, dz, ta, tb, lat0, lon0, dlat, dlon, cheb, vinv, coef)
            fi2, fj2, h2 = _eval(coef, ta, tb, t2)
            n_sub = max(1, int(math.ceil(span / fine)))
            hit_u = -1.0
            for q in range(n_sub):
                ua = q / n_sub
                ub = (q + 1) / n_sub
                sfi, sfj, sh = fi + ua * (fi2 - fi), fj + ua * (fj2 - fj), h + ua * (h2 - h)
                efi, efj, eh = fi + ub * (fi2 - fi), fj + ub * (fj2 - fj), h + ub * (h2 - h)
                s_hit = _sub_step(g, n, m, sfi, sfj, sh, efi, efj, eh)
                if s_hit == -3.0:
                    outside_seen = True
                    continue
                if s_hit == -2.0:
                    hit_u = -2.0
                    break
                if s_hit >= 0.0:
                    hit_u = ua + s_hit * (ub - ua)
                    break
            if hit_u == -2.0:
                status = _NODATA
                break
            if hit_u >= 0.0:
                th = t + hit_u * (t2 - t)
                px, py, pz = ox + th * dx, oy + th * dy, oz + th * dz
                sphi, cphi, hh, p = _geodetic_sc(px, py, pz, 2)
                out_lat[r] = math.atan2(sphi, cphi)
                out_lon[r] = math.atan2(py, px)
                out_h[r] = hh
                out_t[r] = th
                status = _OK
                break
            if span > 0.0:
                rate_i, rate_j, rate_h = (fi2 - fi) / span, (fj2 - fj) / span, (h2 - h) / span
            t, fi, fj, h = t2, fi2, fj2, h2
        if status == _NO_INTERSECTION and outside_seen:
            status = _OUTSIDE_DEM
        out_status[r] = status


@nb.njit(cache=True, error_model="numpy")
def _sub_step(g, n, m, fi, fj, h, fi2, fj2, h2):
    """First crossing on one fine step (linear in row, column, height), as a fraction in [0, 1].

    The step is split where it crosses a post row or column, so each piece lies in one cell and the
    bilinear surface along it is exactly quadratic (three samples).  Returns the fraction, −1 for no
    crossing, −2 for a void cell reached, −3 when the step is outside the grid.
    """
    # up to two cuts (a post row and a post column), kept in scalars: no allocation in the inner loop
    c1 = 2.0
    c2 = 2.0
    if math.floor(fi) != math.floor(fi2) and fi2 != fi:
        c1 = (math.floor(max(fi, fi2)) - fi) / (fi2 - fi)
    if math.floor(fj) != math.floor(fj2) and fj2 != fj:
        c2 = (math.floor(max(fj, fj2)) - fj) / (fj2 - fj)
    if c2 < c1:
        c1, c2 = c2, c1
    any_inside = False
    s0 = 0.0
    for k in range(3):
        if k == 0:
            s1 = min(c1, 1.0)
        elif k == 1:
            s1 = min(c2, 1.0)
        else:
            s1 = 1.0
        if s1 <= s0:
            continue
        sm = 0.5 * (s0 + s1)
        m_i, m_j = fi + sm * (fi2 - fi), fj + sm * (fj2 - fj)
        if not (0.0 <= m_i <= n - 1 and 0.0 <= m_j <= m - 1):
            s0 = s1
            continue
        any_inside = True
        i0 = min(int(math.floor(m_i)), n - 2)
        j0 = min(int(math.floor(m_j)), m - 2)
        g00, g01, g10, g11 = g[i0, j0], g[i0, j0 + 1], g[i0 + 1, j0], g[i0 + 1, j0 + 1]
        if math.isnan(g00) or math.isnan(g01) or math.isnan(g10) or math.isnan(g11):
            return -2.0
        ha = h + s0 * (h2 - h)
        hb = h + s1 * (h2 - h)
        # the bilinear patch never exceeds its highest post, and the ray is straight over the piece
        if min(ha, hb) > max(max(g00, g01), max(g10, g11)):
            s0 = s1
            continue
        a_i = min(max(fi + s0 * (fi2 - fi), 0.0), n - 1.0) - i0
        a_j = min(max(fj + s0 * (fj2 - fj), 0.0), m - 1.0) - j0
        b_i = min(max(fi + s1 * (fi2 - fi), 0.0), n - 1.0) - i0
        b_j = min(max(fj + s1 * (fj2 - fj), 0.0), m - 1.0) - j0
        f0 = ha - _patch4(g00, g01, g10, g11, a_i, a_j)
        fm = h + sm * (h2 - h) - _patch4(g00, g01, g10, g11, m_i - i0, m_j - j0)
        f1 = hb - _patch4(g00, g01, g10, g11, b_i, b_j)
        if f0 <= 0.0:
            return s0
        root = _first_root01(f0, fm, f1)
        if root >= 0.0:
            return s0 + root * (s1 - s0)
        s0 = s1
    return -1.0 if any_inside else -3.0


@nb.njit(inline="always", cache=True, error_model="numpy")
def _patch4(g00, g01, g10, g11, ti, tj):
    """Bilinear value at fractional offsets (ti, tj) inside the cell with corner posts g00 … g11."""
    return (1 - ti) * (1 - tj) * g00 + (1 - ti) * tj * g01 + ti * (1 - tj) * g10 + ti * tj * g11


@nb.njit(inline="always", cache=True, error_model="numpy")
def _patch(g, i0, j0, fi, fj):
    ti = fi - i0
    tj = fj - j0
    return ((1 - ti) * (1 - tj) * g[i0, j0] + (1 - ti) * tj * g[i0, j0 + 1]
            + ti * (1 - tj) * g[i0 + 1, j0] + ti * tj * g[i0 + 1, j0 + 1])
