"""Where a ray meets the surface of constant geodetic height h_T (docs/model.md §6.1).

``intersect_height`` solves ``height(S + t·d) = h_T`` for the smallest
t > 0, exact to 1 mm: the closed-form intersection with the ellipsoid of
semi-axes (a + h_T, a + h_T, b + h_T) — within 13 mm of the true surface up
to 9 km — refined by Newton's method along the ray on the true geodetic
height (whose gradient is the ellipsoid normal).

``method="paper"`` is eq. 2 as printed: polar semi-axis (a + h_T)·sqrt(1 − e²),
short by ≈ h_T·e²/2, and the point converted by the paper's 4 fixed-point
iterations (eqs. 3–4).  For comparison only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from boresight import status as st
from boresight._formulas import HEIGHT_TOL_M, quadratic_roots
from boresight._numba import select
from boresight.errors import InputError, shape_error
from boresight.geodesy import ecef2geodetic, ecef2geodetic_paper, up_ecef
from boresight.geodesy.ellipsoid import SQRT_ONE_MINUS_E2, A, B

__all__ = ["METHODS", "intersect_height", "ray_ellipsoid_roots"]

METHODS = ("exact", "paper")

#: Newton refinement stops at this height residual, m; a ray that does not
#: get there (a grazing ray whose tangent point moved) is ``not_converged``.

_NEWTON_STEPS = 3


class Hit(NamedTuple):
    """Where rays meet a surface, per ray (shape (N,) each): what every intersection routine returns.

    ``lat``, ``lon`` (rad), ``h`` (m, ellipsoidal), ``t`` (m along the ray) — 0 where ``status`` is not ok —
    and ``status`` (int8 codes of :mod:`boresight.status`).  A tuple: ``lat, lon, h, t, status = hit`` works.
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    t: np.ndarray
    status: np.ndarray


def check_rays(origin_ecef, los_ecef):
    """Contiguous float arrays of ray origins and directions, shape (N, 3) each, or a shape error."""
    origin = np.ascontiguousarray(origin_ecef, dtype=float)
    los = np.ascontiguousarray(los_ecef, dtype=float)
    if origin.ndim != 2 or origin.shape[1] != 3:
        raise shape_error("origin_ecef", "(N, 3)", origin.shape)
    if los.shape != origin.shape:
        raise shape_error("los_ecef", f"({origin.shape[0]}, 3)", los.shape)
    return origin, los


def ray_ellipsoid_roots(origin, direction, semi_a, semi_b):
    """Both ray parameters t where ``origin + t·direction`` meets an ellipsoid of revolution.

    Parameters
    ----------
    origin, direction : ndarray, shape (N, 3)
        ECEF, m; direction need not be unit (t is then in its units).
    semi_a, semi_b : ndarray or float
        Equatorial and polar semi-axes, m.

    Returns
    -------
    t_near, t_far : ndarray, shape (N,)
        t_near ≤ t_far; NaN where the line misses (discriminant < 0).

    Notes
    -----
    Coordinates are scaled to the unit sphere first and the quadratic is
    solved in the cancellation-free form (q = −(b + sign(b)·sqrt(Δ))).
    """
    sa = np.asarray(semi_a, dtype=float)
    sb = np.asarray(semi_b, dtype=float)
    inv = np.stack(np.broadcast_arrays(1.0 / sa, 1.0 / sa, 1.0 / sb), axis=-1)
    o = origin * inv
    d = direction * inv
    qa = np.einsum("...i,...i->...", d, d)
    qb = np.einsum("...i,...i->...", o, d)
    qc = np.einsum("...i,...i->...", o, o) - 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        disc, t1, t2 = quadratic_roots(qa, qb, qc)
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    miss = ~(disc >= 0)
    t_near[miss] = np.nan
    t_far[miss] = np.nan
    return t_near, t_far


def _first_positive(t_near, t_far):
    """Smallest positive root and the status that goes with it."""
    status = np.full(t_near.shape, st.OK, dtype=np.int8)
    t = np.where(t_near > 0, t_near, t_far)
    status[np.isnan(t_near)] = st.NO_INTERSECTION
    status[~np.isnan(t_near) & ~(t > 0)] = st.BEHIND_CAMERA
    return np.where(status == st.OK, t, 0.0), status


def intersect_height(origin_ecef, los_ecef, h_target, method: str = "exact", engine: str = "numba"):
    """First point along each ray at ellipsoidal height ``h_target``.

    Parameters
    ----------
    origin_ecef : ndarray, shape (N, 3)
        Ray origins (projection centres), ECEF, m.
    los_ecef : ndarray, shape (N, 3)
        Unit directions, ECEF.
    h_target : float or ndarray, shape (N,)
        Height of the surface above WGS-84, m.
    method : {"exact", "paper"}
        ``exact``: the surface of constant geodetic height, to 0.1 mm.
        ``paper``: eq. 2's inflated ellipsoid and eqs. 3–4's conversion.
    engine : {"numba", "numpy"}
        The compiled kernel (default) or the pure-numpy reference it is tested against.

    Returns
    -------
    lat, lon, h : ndarray, shape (N,)
        Geodetic point (rad, rad, m); zeros where status is not ``ok``.
    t : ndarray, shape (N,)
        Distance along the ray (slant range), m.
    status : ndarray of int8, shape (N,)
        ``ok``, ``no_intersection`` (the line misses the surface),
        ``behind_camera`` (the surface is only behind the origin) or
        ``not_converged``.

    Notes
    -----
    Accuracy (``exact``): |h − h_T| < 0.1 mm at the returned point, which
    lies on the ray to rounding (≈ 1e-9 m).  Tested against NASA SPICE
    ``surfpt`` vectors (``tests/test_geolocate.py::test_ray_ellipsoid_matches_spice``, ≤ 5.4 µm) and pymap3d's ``lookAtSpheroid``
    (``tests/test_geodesy.py::test_ray_ellipsoid_against_pymap3d_look_at_spheroid``, ≤ 3e-8 m) for h_T = 0.
    """
    if method not in METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(METHODS)}")
    origin, los = check_rays(origin_ecef, los_ecef)
    if method == "exact" and select(engine) == "numba":
        from boresight.terrain._height_surface_kernel import intersect_height_kernel

        h_arr = np.ascontiguousarray(np.atleast_1d(np.asarray(h_target, dtype=float)))
        if h_arr.ndim != 1 or h_arr.shape[0] not in (1, origin.shape[0]):
            raise shape_error("h_target", f"() or ({origin.shape[0]},)", h_arr.shape)
        n = origin.shape[0]
        lat, lon, h, t = (np.empty(n) for _ in range(4))
        status = np.empty(n, dtype=np.int8)
        intersect_height_kernel(origin, los, h_arr, lat, lon, h, t, status)
        return Hit(lat, lon, h, t, status)
    h_t = np.broadcast_to(np.asarray(h_target, dtype=float), origin.shape[:-1])
    polar = B + h_t if method == "exact" else (A + h_t) * SQRT_ONE_MINUS_E2
    t_near, t_far = ray_ellipsoid_roots(origin, los, A + h_t, polar)
    t, status = _first_positive(t_near, t_far)
    if method == "paper":
        p = origin + t[:, None] * los
        lat, lon, h = ecef2geodetic_paper(p)
    else:
        for _ in range(_NEWTON_STEPS):
            p = origin + t[:, None] * los
            lat, lon, h = ecef2geodetic(p)
            slope = np.einsum("...i,...i->...", up_ecef(lat, lon), los)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = (h - h_t) / slope
            t = t - np.where(np.isfinite(step), step, 0.0)
        p = origin + t[:, None] * los
        lat, lon, h = ecef2geodetic(p)
        status[(status == st.OK) & ~(np.abs(h - h_t) < HEIGHT_TOL_M)] = st.NOT_CONVERGED
        status[(status == st.OK) & ~(t > 0)] = st.BEHIND_CAMERA
    bad = status != st.OK
    for arr in (lat, lon, h, t):
        arr[bad] = 0.0
    return Hit(lat, lon, h, t, status)
