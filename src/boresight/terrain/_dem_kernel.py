"""Compiled first-hit ray ∩ DEM (MODEL.md §6.2), with a two-level max-height pyramid for empty space.

Per ray: enter the DEM's height envelope [h_min, h_max] with the exact
constant-height solver, then march.  A step is skipped whole while the ray,
at both ends of the step, is above the highest post of the 3 × 3
neighbourhood of pyramid blocks around it (blocks of 64 and 8 cells; the
step is at most half a block, so the ray cannot leave that neighbourhood).
Near the terrain the step is at most half a cell and is split where it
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

BLOCKS = (64, 8)


def pyramid(h: np.ndarray, block: int) -> np.ndarray:
    """Max over each block × block tile of posts (a tile shares its edge posts), dilated over 3 × 3 tiles.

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
    padded = np.pad(tiles, 1, constant_values=-np.inf)
    dil = np.full_like(tiles, -np.inf)
    for di in range(3):
        for dj in range(3):
            dil = np.maximum(dil, padded[di: di + nb_i, dj: dj + nb_j])
    return dil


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


@nb.njit(inline="always", cache=True, error_model="numpy")
def _cell_has_void(g, fi, fj):
    n, m = g.shape
    i0 = min(int(math.floor(fi)), n - 2)
    j0 = min(int(math.floor(fj)), m - 2)
    return (math.isnan(g[i0, j0]) or math.isnan(g[i0, j0 + 1]) or math.isnan(g[i0 + 1, j0])
            or math.isnan(g[i0 + 1, j0 + 1]))


@nb.njit(inline="always", cache=True, error_model="numpy")
def _block_max(pyr, block, fi, fj):
    nb_i, nb_j = pyr.shape
    bi = int(math.floor(fi / block))
    bj = int(math.floor(fj / block))
    if bi < -1 or bj < -1 or bi > nb_i or bj > nb_j:
        return -math.inf          # more than a block outside the grid: no terrain can be near
    bi = min(max(bi, 0), nb_i - 1)
    bj = min(max(bj, 0), nb_j - 1)
    return pyr[bi, bj]


@nb.njit(inline="always", cache=True, error_model="numpy")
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
def first_hit_kernel(origin, los, g, lat0, lon0, dlat, dlon, h_min, h_max, pyr_a, pyr_b, block_a, block_b,
                     cell_m, in_status, out_lat, out_lon, out_h, out_t, out_status):
    """First crossing of each ray with the bilinear DEM surface ``g`` (ellipsoidal heights, row 0 south)."""
    n_rays = origin.shape[0]
    n, m = g.shape
    fine = 0.5 * cell_m
    step_a = 0.5 * block_a * cell_m
    step_b = 0.5 * block_b * cell_m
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
        _, _, _, t_end, s_end = _intersect_one(ox, oy, oz, dx, dy, dz, h_min - 1.0)
        if s_end != _OK:
            # the ray does not reach the floor: it leaves through the ceiling (far root of h_max), bound by a
            # generous straight-line limit
            t_end = t_top + 2.0e6
        status = _NO_INTERSECTION
        outside_seen = False
        t = t_top
        fi, fj, h = _point(ox, oy, oz, dx, dy, dz, t, lat0, lon0, dlat, dlon)
        while t < t_end:
            if h > h_max + 1.0 and t > t_top + fine:
                # climbed back out of the envelope: nothing further along can be hit
                break
            # empty-space skipping, coarse level then fine level
            advanced = False
            for level in range(2):
                blk = block_a if level == 0 else block_b
                stp = step_a if level == 0 else step_b
                bmax = _block_max(pyr_a, blk, fi, fj) if level == 0 else _block_max(pyr_b, blk, fi, fj)
                if h - _MARGIN_M <= bmax:
                    continue
                t2 = min(t + stp, t_end)
                fi2, fj2, h2 = _point(ox, oy, oz, dx, dy, dz, t2, lat0, lon0, dlat, dlon)
                if h2 - _MARGIN_M > bmax:
                    if not (0.0 <= fi2 <= n - 1 and 0.0 <= fj2 <= m - 1):
                        outside_seen = True
                    t, fi, fj, h = t2, fi2, fj2, h2
                    advanced = True
                    break
            if advanced:
                continue
            # fine step, split at post rows/columns so that each piece lies in one cell
            t2 = min(t + fine, t_end)
            fi2, fj2, h2 = _point(ox, oy, oz, dx, dy, dz, t2, lat0, lon0, dlat, dlon)
            cuts = np.empty(4)
            cuts[0] = 0.0
            nc = 1
            if math.floor(fi) != math.floor(fi2) and fi2 != fi:
                cuts[nc] = (math.floor(max(fi, fi2)) - fi) / (fi2 - fi)
                nc += 1
            if math.floor(fj) != math.floor(fj2) and fj2 != fj:
                cuts[nc] = (math.floor(max(fj, fj2)) - fj) / (fj2 - fj)
                nc += 1
            if nc == 3 and cuts[2] < cuts[1]:
                cuts[1], cuts[2] = cuts[2], cuts[1]
            cuts[nc] = 1.0
            hit_s = -1.0
            for k in range(nc):
                s0, s1 = cuts[k], cuts[k + 1]
                if s1 <= s0:
                    continue
                sm = 0.5 * (s0 + s1)
                a_i, a_j = fi + s0 * (fi2 - fi), fj + s0 * (fj2 - fj)
                m_i, m_j = fi + sm * (fi2 - fi), fj + sm * (fj2 - fj)
                b_i, b_j = fi + s1 * (fi2 - fi), fj + s1 * (fj2 - fj)
                if not (0.0 <= m_i <= n - 1 and 0.0 <= m_j <= m - 1):
                    outside_seen = True
                    continue
                if _cell_has_void(g, m_i, m_j):
                    status = _NODATA
                    hit_s = -2.0
                    break
                a_i = min(max(a_i, 0.0), n - 1.0)
                a_j = min(max(a_j, 0.0), m - 1.0)
                b_i = min(max(b_i, 0.0), n - 1.0)
                b_j = min(max(b_j, 0.0), m - 1.0)
                ha = h + s0 * (h2 - h)
                hm = h + sm * (h2 - h)
                hb = h + s1 * (h2 - h)
                # evaluate the cell's bilinear patch with the cell fixed by the midpoint
                i0 = min(int(math.floor(m_i)), n - 2)
                j0 = min(int(math.floor(m_j)), m - 2)
                f0 = ha - _patch(g, i0, j0, a_i, a_j)
                fm = hm - _patch(g, i0, j0, m_i, m_j)
                f1 = hb - _patch(g, i0, j0, b_i, b_j)
                if f0 <= 0.0:
                    hit_s = s0
                    break
                root = _first_root01(f0, fm, f1)
                if root >= 0.0:
                    hit_s = s0 + root * (s1 - s0)
                    break
            if hit_s == -2.0:
                break
            if hit_s >= 0.0:
                th = t + hit_s * (t2 - t)
                px, py, pz = ox + th * dx, oy + th * dy, oz + th * dz
                sphi, cphi, hh, p = _geodetic_sc(px, py, pz, 2)
                out_lat[r] = math.atan2(sphi, cphi)
                out_lon[r] = math.atan2(py, px)
                out_h[r] = hh
                out_t[r] = th
                status = _OK
                break
            t, fi, fj, h = t2, fi2, fj2, h2
        if status == _NO_INTERSECTION and outside_seen:
            status = _OUTSIDE_DEM
        out_status[r] = status


@nb.njit(inline="always", cache=True, error_model="numpy")
def _patch(g, i0, j0, fi, fj):
    ti = fi - i0
    tj = fj - j0
    return ((1 - ti) * (1 - tj) * g[i0, j0] + (1 - ti) * tj * g[i0, j0 + 1]
            + ti * (1 - tj) * g[i0 + 1, j0] + ti * tj * g[i0 + 1, j0 + 1])
