"""Compiled :meth:`boresight.terrain.DEM.height` (bilinear between posts), the numpy method being its
reference (tests/test_ortho.py: identical to the last bit)."""

from __future__ import annotations

import math

import numba as nb

from boresight import status as st
from boresight._numba import inline, parallel_kernel
from boresight.terrain.dem import EDGE_CELLS

_OK = st.OK
_NODATA = st.NODATA
_OUTSIDE_DEM = st.OUTSIDE_DEM


@inline
def _snap(f, n):
    if f < 0.0 and f >= -EDGE_CELLS:
        return 0.0
    if f > n - 1 and f <= n - 1 + EDGE_CELLS:
        return float(n - 1)
    return f


@parallel_kernel
def dem_height_kernel(lat, lon, g, lat0, lon0, dlat, dlon, n, m, row0, col0, out_h, out_status):
    """Bilinear height at (lat, lon) rad of a grid of n × m posts (row 0 south, post (0, 0) at lat0, lon0) of
    which *g* holds those from (row0, col0) on: status ok, nodata (a void among the four posts) or
    outside_dem, −1 where the cell is not held; height 0 where not ok."""
    nw, mw = g.shape
    two_pi = 2.0 * math.pi
    span = (m - 1) * dlon
    for k in nb.prange(lat.shape[0]):
        fi = (lat[k] - lat0) / dlat
        x = lon[k] - lon0 + math.pi
        x = (x - two_pi * math.floor(x / two_pi)) - math.pi
        if span >= math.pi * (1 - 1e-12) and x < 0.0 and x + two_pi <= span * (1 + 1e-12):
            x += two_pi
        fj = x / dlon
        fi = _snap(fi, n)
        fj = _snap(fj, m)
        if not (fi >= 0.0 and fi <= n - 1 and fj >= 0.0 and fj <= m - 1):
            out_h[k] = 0.0
            out_status[k] = _OUTSIDE_DEM
            continue
        i0 = min(int(math.floor(fi)), n - 2)
        j0 = min(int(math.floor(fj)), m - 2)
        ti = fi - i0
        tj = fj - j0
        i0 -= row0
        j0 -= col0
        if i0 < 0 or j0 < 0 or i0 > nw - 2 or j0 > mw - 2:
            out_h[k] = 0.0
            out_status[k] = -1
            continue
        val = (
            (1 - ti) * (1 - tj) * g[i0, j0]
            + (1 - ti) * tj * g[i0, j0 + 1]
            + ti * (1 - tj) * g[i0 + 1, j0]
            + ti * tj * g[i0 + 1, j0 + 1]
        )
        if math.isfinite(val):
            out_h[k] = val
            out_status[k] = _OK
        else:
            out_h[k] = 0.0
            out_status[k] = _NODATA
