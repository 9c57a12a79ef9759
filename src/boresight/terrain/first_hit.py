"""Ray ∩ DEM: the first crossing along the line of sight (docs/model.md §6.2), and the common scheme for comparison.

- :func:`intersect_dem` (``method="first-hit"``, default): the compiled march of
  :mod:`boresight.terrain._first_hit_kernel` — the first crossing, never a hidden valley behind a ridge.
- ``method="iterate"``: the fixed-point "h_T ← DEM(lat(h_T), lon(h_T))" most tools use; it does not
  guarantee the first hit and may oscillate (status ``not_converged``).  Kept only for comparison.
- :func:`first_hit_bruteforce`: a pure-numpy 1 m march + bisection, the reference the kernel is tested against.
"""

from __future__ import annotations

import numpy as np

from boresight import status as st
from boresight.errors import InputError
from boresight.geodesy import ecef2geodetic
from boresight.terrain.dem import DEM
from boresight.terrain.height_surface import Hit, check_rays, intersect_height

__all__ = [
    "DEM_METHODS",
    "intersect_dem",
    "first_hit_bruteforce",
    "dem_pyramid",
    "dem_grid_constants",
]

DEM_METHODS = ("first-hit", "iterate")
_ITERATE_MAX = 30
_ITERATE_TOL_M = 0.01


def dem_pyramid(dem: DEM):
    """The DEM's cell and block maxima (:func:`boresight.terrain._first_hit_kernel.build_pyramid`), built once per DEM."""
    from boresight.terrain._first_hit_kernel import build_pyramid

    cache = dem.__dict__.get("_pyramid")
    if cache is None:
        cache = build_pyramid(dem.h)
        object.__setattr__(dem, "_pyramid", cache)
    return cache


def dem_grid_constants(dem: DEM) -> np.ndarray:
    """:func:`boresight.terrain._first_hit_kernel.grid_constants` of the DEM, computed once per DEM."""
    from boresight.terrain._first_hit_kernel import grid_constants

    cache = dem.__dict__.get("_grid_constants")
    if cache is None:
        cache = grid_constants(dem)
        object.__setattr__(dem, "_grid_constants", cache)
    return cache


def intersect_dem(
    origin_ecef,
    los_ecef,
    dem: DEM,
    method: str = "first-hit",
    in_status=None,
    surface: str = "exact",
    out=None,
    positions: bool = True,
):
    """Where each ray first meets the DEM surface.

    Parameters
    ----------
    origin_ecef, los_ecef : ndarray, shape (N, 3)
        Ray origins (m) and unit directions, ECEF.
    dem : DEM or DEMFile
        A :class:`~boresight.terrain.DEMFile` is marched in the windows the rays reach (the same hits).
    method : {"first-hit", "iterate"}
    in_status : ndarray of int8, optional
        Rays already not ``ok`` are passed through.
    surface : {"exact", "paper"}
        For ``iterate`` only: the constant-height solver of each step (``paper`` = eq. 2, for the paper's
        pipeline in the flight-test replica).
    out : tuple of 5 ndarrays, optional
        Arrays (float64 × 4, int8) of length N to write the results into (and return).
    positions : bool
        False: the distances and statuses only (the same numbers), ``lat``, ``lon`` and ``h`` empty — what an
        occlusion test needs of a first-hit march on a DEM held in memory (elsewhere they are computed anyway).

    Returns
    -------
    lat, lon, h, t, status : ndarray, shape (N,)
        The hit (rad, rad, m ellipsoidal), its distance along the ray (m), and ``ok``,
        ``no_intersection``, ``outside_dem`` (the ray leaves the DEM before meeting it), ``nodata``
        (a void where the ray reaches the terrain), ``behind_camera`` or ``not_converged`` (iterate).

    Notes
    -----
    Accuracy (first-hit): the crossing of the ray with the bilinear surface through the posts to
    < 1 mm (exact quadratic per cell), including rays that clip a ridge.
    """
    origin, los = check_rays(origin_ecef, los_ecef)
    n = origin.shape[0]
    status_in = (
        np.zeros(n, dtype=np.int8)
        if in_status is None
        else np.ascontiguousarray(in_status, dtype=np.int8)
    )
    from boresight.terrain.dem_file import DEMFile

    if isinstance(dem, DEMFile):  # each group of rays on the window of posts it can reach
        if method != "first-hit":
            raise InputError(f"method={method!r}: a DEM read in windows is marched first-hit only")
        if out is None:
            out = (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.empty(n, dtype=np.int8))
        for a in out[:4]:
            a[:] = 0.0
        out[4][:] = status_in
        ok = status_in == st.OK
        box = dem.reach(origin, los)
        box[~ok] = np.nan
        dem.march(
            (box, ok),
            out,
            lambda rows, window: intersect_dem(origin[rows], los[rows], window),
        )
        return Hit(*out)
    if method == "iterate":
        result = _iterate(origin, los, dem, status_in, surface)
        if out is None:
            return result
        for a, b in zip(out, result):
            a[:] = b
        return Hit(*out)
    if method != "first-hit":
        raise InputError(f"method={method!r}: expected one of {', '.join(DEM_METHODS)}")
    from boresight._numba import PARALLEL_MIN_ROWS
    from boresight.terrain._first_hit_kernel import first_hit_kernel

    h_min, h_max = dem.envelope
    if out is None and not positions:
        none = np.empty(0)
        out = (none, none, none, np.empty(n), np.empty(n, dtype=np.int8))
    if out is None:
        out = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int8))
    lat, lon, h, t, status = out
    args = (origin, los, np.ascontiguousarray(dem.h), *dem_pyramid(dem), dem_grid_constants(dem), h_min,
            h_max, dem.cell_m, status_in, lat, lon, h, t, status)  # fmt: skip
    if n < PARALLEL_MIN_ROWS:  # the serial build: no threads to balance
        first_hit_kernel(*args)
        return Hit(*out)
    import numba

    # rays differ in cost (near/far range, grazing): chunks of 1024 balance the threads
    with numba.parallel_chunksize(1024):
        first_hit_kernel(*args)
    return Hit(*out)


def _iterate(origin, los, dem: DEM, status_in, surface: str = "exact"):
    """h_T ← DEM(lat(h_T), lon(h_T)), from the mean terrain height, up to 30 times to 1 cm."""
    n = origin.shape[0]
    h_t = np.full(n, dem.h_mean)
    status = status_in.copy()
    converged = np.zeros(n, dtype=bool)
    lat = lon = h = t = np.zeros(n)
    for _ in range(_ITERATE_MAX):
        lat, lon, h, t, s = intersect_height(origin, los, h_t, method=surface)
        terrain, ts = dem.height(lat, lon)
        active = (status == st.OK) & ~converged
        stop = active & ((s != st.OK) | (ts != st.OK))
        status[stop] = np.where(s[stop] != st.OK, s[stop], ts[stop])
        active &= ~stop
        done = active & (np.abs(terrain - h_t) < _ITERATE_TOL_M)
        converged |= done
        h_t = np.where(active & ~done, terrain, h_t)
        if not np.any(active & ~done):
            break
    status[(status == st.OK) & ~converged] = st.NOT_CONVERGED
    bad = status != st.OK
    for a in (lat, lon, h, t):
        a[bad] = 0.0
    return Hit(lat, lon, h, t, status)


def first_hit_bruteforce(origin, los, dem: DEM, step_m: float = 1.0, t_max_m: float = 3e5):
    """Reference: march every ray in *step_m* steps from where it enters the envelope, bisect the first sign
    change to 1 mm.  Pure numpy, slow (for tests on a few hundred rays).

    Returns (lat, lon, h, t, status) like :func:`intersect_dem` (status ok / no_intersection / nodata /
    outside_dem).
    """
    origin = np.asarray(origin, dtype=float)
    los = np.asarray(los, dtype=float)
    n = origin.shape[0]
    h_min, h_max = dem.envelope
    out = [np.zeros(n) for _ in range(4)]
    status = np.full(n, st.NO_INTERSECTION, dtype=np.int8)
    _, _, _, t_top, s_top = intersect_height(origin, los, h_max, engine="numpy")
    _, _, h_o = ecef2geodetic(origin)
    t_top = np.where(h_o <= h_max, 0.0, t_top)

    def f(i, t):
        lat, lon, h = ecef2geodetic(origin[i] + np.multiply.outer(t, los[i]))
        terrain, ts = dem.height(lat, lon)
        return h - terrain, ts, h

    for i in range(n):
        if h_o[i] > h_max and s_top[i] != st.OK:
            continue
        t0 = t_top[i]
        found = False
        outside = False
        while t0 < t_top[i] + t_max_m and not found:
            ts_ = t0 + step_m * np.arange(0, 20001)
            val, s, hh = f(i, ts_)
            outside |= bool(np.any(s == st.OUTSIDE_DEM))
            below = (s == st.OK) & (val <= 0)
            void = s == st.NODATA
            first = np.flatnonzero(below | void)
            if first.size:
                k = first[0]
                if void[k]:
                    status[i] = st.NODATA
                    break
                lo, hi = (ts_[k - 1], ts_[k]) if k > 0 else (ts_[0], ts_[0])
                for _ in range(60):
                    if hi - lo < 1e-3:
                        break
                    mid = 0.5 * (lo + hi)
                    v, s_m, _ = f(i, np.array([mid]))
                    if s_m[0] == st.OK and v[0] <= 0:
                        hi = mid
                    else:
                        lo = mid
                lat, lon, h = ecef2geodetic(origin[i] + hi * los[i])
                out[0][i], out[1][i], out[2][i], out[3][i] = lat, lon, h, hi
                status[i] = st.OK
                found = True
                break
            if (
                np.all(hh[-100:] > h_max + 1.0)
                or np.all(s[-100:] == st.OUTSIDE_DEM)
                and ts_[-1] > t_top[i] + 5e4
            ):
                break
            t0 = ts_[-1]
        if status[i] == st.NO_INTERSECTION and outside:
            status[i] = st.OUTSIDE_DEM
    return Hit(*out, status)
