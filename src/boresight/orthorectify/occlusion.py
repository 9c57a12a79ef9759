"""Occlusion: the first-hit march of each visible pixel's chord through the DEM, every pixel (exact) or sampled."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from boresight import status as st
from boresight._ortho_kernel import (
    ORTHO_NO_TERRAIN,
    ORTHO_OCCLUDED,
    ORTHO_VISIBLE,
    fill_from_samples_kernel,
)

if TYPE_CHECKING:
    from boresight.orthorectify.geometry import FrameGeometry


def march_chords(g: FrameGeometry, chord, rng, dem, idx, status):
    """First-hit march of the chords *idx*: occluded where the terrain is met more than 1 m (or 1e-5 of the
    range) before the point; no_terrain where a void lies on the line of sight (visibility unknown)."""
    from boresight.terrain import intersect_dem

    if idx.size == 0:
        return
    centre = np.ascontiguousarray(np.broadcast_to(g.centre, (idx.size, 3)))
    hit = intersect_dem(centre, chord[idx], dem, positions=False)  # the distance is all it reads
    d = rng[idx]
    before = hit.t < d - np.maximum(1.0, 1e-5 * d)
    status[idx[(hit.status == st.OK) & before]] = ORTHO_OCCLUDED
    status[idx[hit.status == st.NODATA]] = ORTHO_NO_TERRAIN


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
        march_chords(g, chord, rng, dem, np.flatnonzero(vis), status)
        return
    r_s = np.zeros(rows, dtype=bool)
    r_s[::2] = True
    r_s[-1] = True
    c_s = np.zeros(cols, dtype=bool)
    c_s[::2] = True
    c_s[-1] = True
    sample = vis.reshape(rows, cols) & r_s[:, None] & c_s[None, :]
    march_chords(g, chord, rng, dem, np.flatnonzero(sample), status)
    # in place on the samples' results (the kernel reads only sample pixels, which it does not change)
    march = np.empty(status.shape[0], dtype=bool)
    fill_from_samples_kernel(status, rows, cols, ORTHO_VISIBLE, ORTHO_OCCLUDED, march)
    march_chords(g, chord, rng, dem, np.flatnonzero(march), status)
