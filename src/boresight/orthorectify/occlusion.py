"""Occlusion: the first-hit march of each visible pixel's chord through the DEM, every pixel (exact) or sampled.

A chord's march from the projection centre spends most of its time in its last few hundred metres, where it
grazes the terrain it ends on; the far part is where neighbouring chords run side by side.  So the chords of a
tile of pixels are first marched as one *beam*: its central ray through the DEM raised by what the tile's
spread can hide (:func:`beam_window`), and each chord is then marched from where that ray first met it — the
same first hits, from a nearer origin (docs/ortho.md, "Beams").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from boresight import status as st
from boresight._ortho_kernel import (
    ORTHO_NO_TERRAIN,
    ORTHO_OCCLUDED,
    ORTHO_VISIBLE,
    beam_origins_kernel,
    beam_tiles_kernel,
    fill_from_samples_kernel,
)

if TYPE_CHECKING:
    from boresight.orthorectify.frame import FrameGeometry
    from boresight.terrain.dem import DEM

#: the beam's DEM: each post the highest within this many posts of it (k), raised by what (k − 1) posts of
#: spread can hide
BEAM_POSTS = 2
#: the largest tile of pixels marched as one beam (a power of two), and the smallest worth one: on the benchmark
#: frame's grid at 2× and 3× its pixel size (tiles of 8 and 4) the beams made the occlusion test 3 % and 73 %
#: slower, at its own (tiles of 16) 16 % faster (docs/performance.md)
BEAM_TILE_MAX, BEAM_TILE_MIN = 32, 16
#: the pyramid's coarsest block, cells: a window of posts starts and ends on its edges
_ALIGN = 128
#: lower bounds of the ellipsoid's meridian and prime-vertical radii less 1 km (terrain below the ellipsoid)
_M_LOW = 6_335_439.0 - 1000.0
_N_LOW = 6_378_137.0 - 1000.0


def march_chords(g: FrameGeometry, chord, rng, dem, idx, status, rays=None):
    """First-hit march of the chords *idx*: occluded where the terrain is met more than 1 m (or 1e-5 of the
    range) before the point; no_terrain where a void lies on the line of sight (visibility unknown).  With
    *rays* (:func:`beam_starts`: origins, directions, and how far along its chord each origin is), a chord is
    marched from a point up to which the terrain is known not to be met."""
    from boresight.terrain import intersect_dem

    if idx.size == 0:
        return
    if rays is None:
        origin = np.ascontiguousarray(np.broadcast_to(g.centre, (idx.size, 3)))
        los, t0 = chord[idx], 0.0
    else:
        origin, los, t0 = rays
    hit = intersect_dem(origin, los, dem, positions=False)  # the distance is all it reads
    d = rng[idx]
    before = t0 + hit.t < d - np.maximum(1.0, 1e-5 * d)
    status[idx[(hit.status == st.OK) & before]] = ORTHO_OCCLUDED
    status[idx[hit.status == st.NODATA]] = ORTHO_NO_TERRAIN


def beam_budget(dem: DEM) -> float:
    """How far apart (m) two points may be for :func:`beam_window`'s DEM over one to be above the terrain
    under the other: (k − 1) post spacings at the grid's widest latitude, less 2 %."""
    lat0, _, n, _, _, _ = dem.whole_grid
    k = BEAM_POSTS
    lat_far = max(abs(lat0 - k * dem.dlat), abs(lat0 + (n - 1 + k) * dem.dlat))
    if lat_far >= 0.5 * math.pi - 1e-6:
        return 0.0
    return 0.98 * (k - 1) * min(dem.dlat * _M_LOW, dem.dlon * _N_LOW * math.cos(lat_far))


def beam_window(dem: DEM, box) -> DEM:
    """The beam's DEM over *box* (whole-grid post indices i_lo, i_hi, j_lo, j_hi of a grid padded by k posts
    on every side), as a window of that padded grid.

    Each post holds the highest post of *dem* within k posts of it in row and column (a void if any is one),
    raised by :func:`beam_budget` + 1 m.  A point within the budget of a ray point above this surface is then
    above *dem*'s: its cell's posts are within k of each post of the ray point's cell, and the surface of a
    cell is at most its highest post and at least its lowest.  The window starts and ends on the pyramid's
    128-cell blocks (its block maxima are the padded grid's); a ray that goes past it ends ``WINDOW_MISS``."""
    from scipy import ndimage

    from boresight.terrain.dem import DEM, DEMWindow

    k = BEAM_POSTS
    lat0, lon0, n, m, _, _ = dem.whole_grid
    if dem.window is not None:
        raise ValueError("beam_window: the DEM must be held whole, not a window of one")
    pn, pm = n + 2 * k, m + 2 * k  # the padded grid
    i_lo, i_hi, j_lo, j_hi = (int(b) for b in box)
    i_lo = min(max(i_lo, 0), pn - 2) // _ALIGN * _ALIGN
    j_lo = min(max(j_lo, 0), pm - 2) // _ALIGN * _ALIGN
    i_hi = min(-(-(min(max(i_hi, 0), pn - 2) + 1) // _ALIGN) * _ALIGN, pn - 1)
    j_hi = min(-(-(min(max(j_hi, 0), pm - 2) + 1) // _ALIGN) * _ALIGN, pm - 1)
    # padded post P is post P − k of dem; frame row f is padded row i_lo − k + f
    frame = np.full((i_hi - i_lo + 1 + 2 * k, j_hi - j_lo + 1 + 2 * k), -np.inf)
    r_lo, r_hi = max(i_lo - 2 * k, 0), min(i_hi, n - 1)
    c_lo, c_hi = max(j_lo - 2 * k, 0), min(j_hi, m - 1)
    part = dem.h[r_lo : r_hi + 1, c_lo : c_hi + 1]
    fr, fc = r_lo - (i_lo - 2 * k), c_lo - (j_lo - 2 * k)
    frame[fr : fr + part.shape[0], fc : fc + part.shape[1]] = part
    void = np.isnan(frame)
    size = 2 * k + 1
    top = ndimage.maximum_filter(
        np.where(void, -np.inf, frame), size=size, mode="constant", cval=-np.inf
    )
    rise = beam_budget(dem) + 1.0
    h = top[k:-k, k:-k] + rise
    if void.any():
        h[ndimage.maximum_filter(void, size=size, mode="constant", cval=False)[k:-k, k:-k]] = np.nan
    h_min, h_max = dem.envelope
    return DEM(
        h,
        lat0 + (i_lo - k) * dem.dlat,
        lon0 + (j_lo - k) * dem.dlon,
        dem.dlat,
        dem.dlon,
        dem.datum,
        f"beam({dem.name})",
        0.0,
        DEMWindow(
            i_lo,
            j_lo,
            pn,
            pm,
            lat0 - k * dem.dlat,
            lon0 - k * dem.dlon,
            h_min + rise,
            h_max + rise,
            dem.h_mean + rise,
        ),
    )


def beam_starts(g: FrameGeometry, chord, rng, dem, idx, shape):
    """Where each chord *idx* may start its march (m along it): the chords of each tile of pixels are within
    :func:`beam_budget` of their central ray up to where that ray meets :func:`beam_window`'s DEM, so none
    meets the terrain before (less 1 m, and never within 2 tolerances + 1 m of its own point).  0 for a tile
    too wide or whose ray ends otherwise (a void, past the window).  None where no beam applies: a DEM read
    in windows, a grid wider than 180° or reaching a pole, pixels too far apart."""
    from boresight.geodesy.conversions import lat_lon_near
    from boresight.geodesy.ellipsoid import A, B
    from boresight.terrain import intersect_dem
    from boresight.terrain.dem import DEM, grid_lon
    from boresight.terrain.height_surface import ray_ellipsoid_roots

    if not isinstance(dem, DEM) or dem.window is not None or idx.size == 0:
        return None
    lat0, lon0, n, m, _, _ = dem.whole_grid
    budget = beam_budget(dem)
    if budget <= 0.0 or (m - 1 + 2 * BEAM_POSTS) * dem.dlon >= math.pi:
        return None
    rows, cols = shape
    # the tile: the largest power of two whose chords stay within 0.8 of the budget of their centre
    step = _pixel_step(chord, rng, rows, cols)
    if not step > 0.0:
        return None
    tile = BEAM_TILE_MAX
    while tile >= BEAM_TILE_MIN and tile * step * math.sqrt(2.0) > 1.6 * budget:
        tile //= 2
    if tile < BEAM_TILE_MIN:
        return None
    tr, tc = -(-rows // tile), -(-cols // tile)
    d0, spread, r_max = np.empty((tr * tc, 3)), np.empty(tr * tc), np.empty(tr * tc)
    shift = tile.bit_length() - 1
    beam_tiles_kernel(chord, rng, idx, cols, shift, tc, d0, spread, r_max)
    used = r_max > 0.0
    # every chord of the tile within the budget of the beam's ray up to r_max
    near = used & (r_max * spread * 1.01 + 1e-3 <= budget)
    s0 = np.zeros(tr * tc)
    if near.any():
        beams = np.flatnonzero(near)
        centre = np.ascontiguousarray(np.broadcast_to(g.centre, (beams.size, 3)))
        los = np.ascontiguousarray(d0[beams])
        # the window: where the beams run below the raised grid's top, from its entry to their ends
        top = dem.envelope[1] + budget + 3.0
        x, y, z = g.centre
        inside = (x * x + y * y) / (A + top) ** 2 + z * z / (B + top) ** 2 <= 1.0
        t_in = 0.0 if inside else ray_ellipsoid_roots(centre, los, A + top, B + top)[0]
        t_in = np.where(np.isfinite(t_in), np.maximum(t_in, 0.0), 0.0)
        t = t_in[:, None] + (r_max[beams] - t_in)[:, None] * np.linspace(0.0, 1.0, 5)[None, :]
        pts = g.centre + t[..., None] * los[:, None, :]
        lat, lon = lat_lon_near(
            pts[..., 0], pts[..., 1], pts[..., 2], 0.5 * (dem.envelope[0] + top)
        )
        k = BEAM_POSTS
        fi = (lat - lat0) / dem.dlat + k
        fj = grid_lon(lon, lon0 - k * dem.dlon, (m - 1 + 2 * k) * dem.dlon) / dem.dlon
        margin = 3 + 2e-3 * (np.ptp(fi) + np.ptp(fj))
        box = (np.floor(fi.min() - margin), np.ceil(fi.max() + margin),
               np.floor(fj.min() - margin), np.ceil(fj.max() + margin))  # fmt: skip
        if box[1] >= 0 and box[3] >= 0 and box[0] <= n - 1 + 2 * k and box[2] <= m - 1 + 2 * k:
            hit = intersect_dem(centre, los, _window_for(dem, box), positions=False)
            met = hit.status == st.OK
            s0[beams[met]] = np.maximum(hit.t[met] - 1.0, 0.0)
    origin, los, t0 = np.empty((idx.size, 3)), np.empty((idx.size, 3)), np.empty(idx.size)
    beam_origins_kernel(chord, rng, idx, cols, shift, tc, s0, g.centre, origin, los, t0)
    return origin, los, t0


def _window_for(dem, box) -> DEM:
    """:func:`beam_window` over *box*: the one last built for *dem* where it holds the box (the blocks of a
    frame reach much the same posts), else a new one — over both boxes where that is at most 4× the new one."""
    last = dem.__dict__.get("_beam_window")
    if last is not None:
        w = last.window
        held = (w.row0, w.row0 + last.h.shape[0] - 1, w.col0, w.col0 + last.h.shape[1] - 1)
        inner = (max(box[0], 0), min(box[1], w.rows - 1), max(box[2], 0), min(box[3], w.cols - 1))
        if (
            held[0] <= inner[0]
            and inner[1] <= held[1]
            and held[2] <= inner[2]
            and inner[3] <= held[3]
        ):
            return last
        both = (
            min(held[0], box[0]),
            max(held[1], box[1]),
            min(held[2], box[2]),
            max(held[3], box[3]),
        )
        if (both[1] - both[0]) * (both[3] - both[2]) <= 4 * (box[1] - box[0]) * (box[3] - box[2]):
            box = both
    last = beam_window(dem, box)
    object.__setattr__(dem, "_beam_window", last)
    return last


def _pixel_step(chord, rng, rows, cols) -> float:
    """The largest distance (m) between neighbouring pixels' chords at their range, on a few rows and columns."""
    c3 = chord.reshape(rows, cols, 3)
    r2 = rng.reshape(rows, cols)
    i = np.unique(np.linspace(0, rows - 1, 5).astype(int))
    j = np.unique(np.linspace(0, cols - 1, 5).astype(int))
    steps = []
    if cols > 1:
        steps.append(np.linalg.norm(c3[i, 1:] - c3[i, :-1], axis=-1) * r2[i, 1:])
    if rows > 1:
        steps.append(np.linalg.norm(c3[1:, j] - c3[:-1, j], axis=-1) * r2[1:, j])
    with np.errstate(invalid="ignore"):
        vals = np.concatenate([s.ravel() for s in steps]) if steps else np.empty(0)
    vals = vals[np.isfinite(vals)]
    return float(vals.max()) if vals.size else math.nan


#: occlusion tests: every visible pixel marched, or the 2-pixel lattice marched and the rest filled where
#: their cell's samples agree (docs/ortho.md)
OCCLUSION = ("sampled", "exact")


def occlusion_test(g: FrameGeometry, chord, rng, dem, status, shape, mode: str):
    """Occlusion of the block's visible pixels (*status* updated in place).

    ``exact``: every pixel's chord is marched.  ``sampled``: the pixels of every other row and column (and the
    last ones) are marched; a pixel between them takes their class where the (up to four) samples of its cell
    all agree and are visible or occluded, and is marched otherwise.  A pixel given the wrong class is then
    always next to a pixel of the other class (the sample it was given the class of): it is within one output
    pixel of a visibility boundary, the tolerance tests/test_ortho.py checks against a brute-force march.
    """
    vis = status == ORTHO_VISIBLE
    rows, cols = shape
    if mode == "exact" or rows < 3 or cols < 3:
        _march(g, chord, rng, dem, np.flatnonzero(vis), status, shape)
        return
    r_s = np.zeros(rows, dtype=bool)
    r_s[::2] = True
    r_s[-1] = True
    c_s = np.zeros(cols, dtype=bool)
    c_s[::2] = True
    c_s[-1] = True
    sample = vis.reshape(rows, cols) & r_s[:, None] & c_s[None, :]
    _march(g, chord, rng, dem, np.flatnonzero(sample), status, shape)
    # in place on the samples' results (the kernel reads only sample pixels, which it does not change)
    march = np.empty(status.shape[0], dtype=bool)
    fill_from_samples_kernel(status, rows, cols, ORTHO_VISIBLE, ORTHO_OCCLUDED, march)
    _march(g, chord, rng, dem, np.flatnonzero(march), status, shape)


def _march(g, chord, rng, dem, idx, status, shape):
    """:func:`march_chords` of *idx*, from their beams' starts where a beam applies."""
    march_chords(g, chord, rng, dem, idx, status, beam_starts(g, chord, rng, dem, idx, shape))
