"""Geodetic ⇄ ECEF on WGS-84, and the local NED/ENU frames.

Angles in radians, lengths in metres, heights above the ellipsoid.  All
functions broadcast their inputs (numpy) and never loop in Python.

Accuracy
--------
:func:`ecef2geodetic` is converged, not approximate: for every point from
10 km below to 10 000 km above the ellipsoid, poles and equator included, the
error is below 1e-7 m in height and 1e-13 rad in latitude (tested against
GeographicLib's vectors and pyproj: tests/test_geodesy.py::test_ecef2geodetic_matches_geographiclib,
::test_ecef2geodetic_matches_pyproj_million_points; the full domain by round trip,
::test_roundtrip_million_points_full_domain — a regression test of our own inverse; docs/model.md §6 asks for
0.1 mm and 1e-11 rad).
"""

from __future__ import annotations

import numpy as np

from boresight import _formulas  # a module import: _formulas itself imports geodesy.ellipsoid
from boresight.geodesy.ellipsoid import E2, ONE_MINUS_E2, A, B

__all__ = [
    "geodetic2ecef",
    "ecef2geodetic",
    "ecef2geodetic_paper",
    "ecef_from_ned",
    "ecef_from_enu",
    "up_ecef",
]

# Bowring's update converges cubically; from Bowring's own start value two
# updates already reach 1e-15 rad near the surface.  Three make the 10 000 km
# and 10 km-deep ends safe too (checked in tests/test_geodesy.py).
_BOWRING_ITERATIONS = 3


def geodetic2ecef(lat, lon, h):
    """Geodetic (lat, lon, h) → ECEF (x, y, z).

    Parameters
    ----------
    lat, lon : array_like
        Geodetic latitude and longitude, rad.
    h : array_like
        Height above the WGS-84 ellipsoid, m.

    Returns
    -------
    ndarray, shape (..., 3)
        ECEF position, m.  Exact to rounding (≈ 1e-9 m).

    Examples
    --------
    >>> geodetic2ecef(0.0, 0.0, 0.0).tolist()
    [6378137.0, 0.0, 0.0]
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    h = np.asarray(h, dtype=float)
    slat, clat = np.sin(lat), np.cos(lat)
    n = _formulas.prime_vertical_radius(slat)
    return np.stack(
        np.broadcast_arrays(*_formulas.ecef_xyz(n, slat, clat, np.sin(lon), np.cos(lon), h)),
        axis=-1,
    )


def ecef2geodetic(xyz):
    """ECEF → geodetic (lat, lon, h), converged (Bowring's iteration).

    Parameters
    ----------
    xyz : array_like, shape (..., 3)
        ECEF position, m.

    Returns
    -------
    lat, lon, h : ndarray, shape (...)
        Latitude and longitude in rad (lon in (−π, π]), height in m.

    Notes
    -----
    Bowring's parametric-latitude iteration (Bowring 1976, as refined by
    Fukushima), three updates from Bowring's start value; height from the
    well-conditioned ``h = p·cosφ + z·sinφ − a·sqrt(1 − e² sin²φ)``.  On the
    polar axis the latitude is ±π/2 exactly and the longitude 0.  Accuracy:
    see the module docstring (< 1e-7 m, < 1e-13 rad for −10 km ≤ h ≤ 10 000 km).

    Examples
    --------
    >>> lat, lon, h = ecef2geodetic([6378137.0, 0.0, 0.0])
    >>> float(lat), float(lon), round(float(h), 9)
    (0.0, 0.0, 0.0)
    """
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    # parametric latitude beta, start value of Bowring
    beta = np.arctan2(z * A, p * B)
    for _ in range(_BOWRING_ITERATIONS):
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(*_formulas.bowring_step(z, p, sb, cb))
        beta = np.arctan2(B * np.sin(lat), A * np.cos(lat))
    h = _formulas.geodetic_height(p, z, np.sin(lat), np.cos(lat))
    return lat, lon, h


def lat_lon_near(x, y, z, h):
    """Geodetic latitude and longitude (rad) of ECEF points (x, y, z), taken as if at height *h* (one step from
    the geocentric latitude): within ≈ 1e-7 rad of their own for points within a few km of *h* — for the bounds
    of a window of DEM posts, which have a margin, not for a position."""
    q = np.hypot(x, y)
    lat = np.arctan2(z, q * (1.0 - E2))
    n_r = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    return np.arctan2(z, q * (1.0 - E2 * n_r / (n_r + h))), np.arctan2(y, x)


def ecef2geodetic_paper(xyz, iterations: int = 4):
    """ECEF → geodetic by the paper's fixed-point scheme (eqs. 3–4), for comparison only.

    Starts from R_N = a, h = |r| − sqrt(a·b) and iterates
    ``N_i = a / sqrt(1 − e² sin²φ_{i−1}); h_i = p / cosφ_{i−1} − N_{i−1};
    tanφ_i = z (N_{i−1} + h_{i−1}) / (p (N_{i−1} (1 − e²) + h_{i−1}))`` (eq. 4 as
    printed, lagged) *iterations* times (the paper uses 4).  Not converged in general: the
    error grows with altitude (see tests/test_geodesy.py); use
    :func:`ecef2geodetic`.
    """
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    # eq. 3: start values R_N0 = a, h0 = |r| − sqrt(a·b), φ0 from them
    n = np.full_like(p, A)
    h = np.sqrt(p * p + z * z) - np.sqrt(A * B)
    lat = np.arctan2(z * (n + h), p * (n * ONE_MINUS_E2 + h))
    for _ in range(iterations):
        # eq. 4 as printed: every right-hand side uses the previous step's values
        n_new = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
        h_new = p / np.cos(lat) - n
        lat = np.arctan2(z * (n + h), p * (n * ONE_MINUS_E2 + h))
        n, h = n_new, h_new
    return lat, np.arctan2(y, x), h


def ecef_from_ned(lat, lon):
    """Rotation matrix ``C_E_N``: NED vectors at (lat, lon) → ECEF (docs/model.md §1).

    Columns are north, east, down expressed in ECEF.

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Examples
    --------
    >>> (ecef_from_ned(0.0, 0.0) @ [0.0, 0.0, 1.0]).tolist()   # down at (0°, 0°) is −X
    [-1.0, 0.0, 0.0]
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    sp, cp = np.sin(lat), np.cos(lat)
    sl, cl = np.sin(lon), np.cos(lon)
    sp, cp, sl, cl = np.broadcast_arrays(sp, cp, sl, cl)
    m = np.empty(sp.shape + (3, 3))
    for k, value in enumerate(_formulas.ecef_from_ned_entries(sp, cp, sl, cl)):
        m[..., k // 3, k % 3] = value
    return m


def ecef_from_enu(lat, lon):
    """Rotation matrix ``C_E_ENU``: columns east, north, up in ECEF."""
    ned = ecef_from_ned(lat, lon)
    return np.stack([ned[..., :, 1], ned[..., :, 0], -ned[..., :, 2]], axis=-1)


def up_ecef(lat, lon):
    """Unit ellipsoid normal (up) at (lat, lon), ECEF, shape (..., 3)."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    cp = np.cos(lat)
    return np.stack(np.broadcast_arrays(cp * np.cos(lon), cp * np.sin(lon), np.sin(lat)), axis=-1)
