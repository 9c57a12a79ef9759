"""Compiled :meth:`boresight.terrain.DEM.height` (bilinear between posts) and :func:`boresight.terrain.dem_slope`,
the numpy code being their reference (tests/test_ortho.py, tests/test_dem.py: identical to the last bit)."""

from __future__ import annotations

import math

import numpy as np

from boresight import status as st
from boresight._numba import inline, kernel, nb, parallel_kernel
from boresight.terrain._edge import EDGE_CELLS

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


@inline
def _post_height(lat, lon, g, lat0, lon0, dlat, dlon, n, m, row0, col0):
    """(height, status, i0, j0, ti, tj) at (lat, lon): :meth:`DEM._cells_of` and :meth:`DEM._height_in` of one
    point — status −1 where its cell is not held (i0, j0 local to the posts held)."""
    nw, mw = g.shape
    two_pi = 2.0 * math.pi
    span = (m - 1) * dlon
    fi = (lat - lat0) / dlat
    x = lon - lon0 + math.pi
    x = (x - two_pi * math.floor(x / two_pi)) - math.pi
    if span >= math.pi * (1 - 1e-12) and x < 0.0 and x + two_pi <= span * (1 + 1e-12):
        x += two_pi
    fj = x / dlon
    fi = _snap(fi, n)
    fj = _snap(fj, m)
    if not (fi >= 0.0 and fi <= n - 1 and fj >= 0.0 and fj <= m - 1):
        return 0.0, _OUTSIDE_DEM, 0, 0, 0.0, 0.0
    i0 = min(int(math.floor(fi)), n - 2)
    j0 = min(int(math.floor(fj)), m - 2)
    ti = fi - i0
    tj = fj - j0
    i0 -= row0
    j0 -= col0
    if i0 < 0 or j0 < 0 or i0 > nw - 2 or j0 > mw - 2:
        return 0.0, -1, 0, 0, 0.0, 0.0
    val = (
        (1 - ti) * (1 - tj) * g[i0, j0]
        + (1 - ti) * tj * g[i0, j0 + 1]
        + ti * (1 - tj) * g[i0 + 1, j0]
        + ti * tj * g[i0 + 1, j0 + 1]
    )
    if math.isfinite(val):
        return val, _OK, i0, j0, ti, tj
    return 0.0, _NODATA, i0, j0, ti, tj


@parallel_kernel
def dem_height_kernel(lat, lon, g, lat0, lon0, dlat, dlon, n, m, row0, col0, out_h, out_status):
    """Bilinear height at (lat, lon) rad of a grid of n × m posts (row 0 south, post (0, 0) at lat0, lon0) of
    which *g* holds those from (row0, col0) on: status ok, nodata (a void among the four posts) or
    outside_dem, −1 where the cell is not held; height 0 where not ok."""
    for k in nb.prange(lat.shape[0]):
        h, status, _, _, _, _ = _post_height(
            lat[k], lon[k], g, lat0, lon0, dlat, dlon, n, m, row0, col0
        )
        out_h[k] = h
        out_status[k] = status


@inline
def _difference(hp, sp, hm, sm, h0, d, cell):
    """One direction's height difference of :func:`dem_slope`: central, else one-sided, else the cell's."""
    okp, okm = sp == _OK, sm == _OK
    if okp and okm:
        return (hp - hm) / (2 * d)
    if okp:
        return (hp - h0) / d
    if okm:
        return (h0 - hm) / d
    return cell


@kernel
def dem_slope_kernel(lat, lon, g, lat0, lon0, dlat, dlon, n, m, row0, col0, m_radius, n_cos, out):
    """:func:`boresight.terrain.dem_slope` (east, north) at each point, its radii of curvature given
    (*m_radius*, and *n_cos* = the prime-vertical radius × cos lat, as numpy computes them): NaN where the
    point has no height; False (nothing trusted) when a point or a neighbour's cell is not held."""
    for k in range(lat.shape[0]):
        la, lo = lat[k], lon[k]
        h0, s0, i0, j0, ti, tj = _post_height(la, lo, g, lat0, lon0, dlat, dlon, n, m, row0, col0)
        hn, sn, _, _, _, _ = _post_height(
            la + dlat, lo + 0.0 * dlat, g, lat0, lon0, dlat, dlon, n, m, row0, col0
        )
        hs, ss, _, _, _, _ = _post_height(
            la - dlat, lo - 0.0 * dlat, g, lat0, lon0, dlat, dlon, n, m, row0, col0
        )
        he, se, _, _, _, _ = _post_height(
            la + 0.0 * dlon, lo + dlon, g, lat0, lon0, dlat, dlon, n, m, row0, col0
        )
        hw, sw, _, _, _, _ = _post_height(
            la - 0.0 * dlon, lo - dlon, g, lat0, lon0, dlat, dlon, n, m, row0, col0
        )
        if s0 == -1 or sn == -1 or ss == -1 or se == -1 or sw == -1:
            return False
        if s0 != _OK:
            out[k, 0] = np.nan
            out[k, 1] = np.nan
            continue
        d_i = (1 - tj) * (g[i0 + 1, j0] - g[i0, j0]) + tj * (g[i0 + 1, j0 + 1] - g[i0, j0 + 1])
        d_j = (1 - ti) * (g[i0, j0 + 1] - g[i0, j0]) + ti * (g[i0 + 1, j0 + 1] - g[i0 + 1, j0])
        north = _difference(hn, sn, hs, ss, h0, dlat, d_i / dlat)
        east = _difference(he, se, hw, sw, h0, dlon, d_j / dlon)
        out[k, 0] = east / n_cos[k]
        out[k, 1] = north / m_radius[k]
    return True
