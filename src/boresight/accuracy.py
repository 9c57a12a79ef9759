"""Accuracy figures of a set of located points (docs/model.md §10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight.geodesy import ecef_from_enu, geodetic2ecef

__all__ = ["position_errors", "ErrorSummary", "summarize", "order_statistic", "along_across"]


def position_errors(lat_true, lon_true, h_true, lat, lon, h):
    """Horizontal and vertical error of located points against the truth.

    The horizontal error is the distance in the local horizontal plane at
    the true point (east/north components of the ECEF difference), m; the
    vertical error is h − h_true, m.  Angles in rad.
    """
    d = geodetic2ecef(lat, lon, h) - geodetic2ecef(lat_true, lon_true, h_true)
    enu = (np.swapaxes(ecef_from_enu(lat_true, lon_true), -1, -2) @ d[..., None])[..., 0]
    return np.hypot(enu[..., 0], enu[..., 1]), np.asarray(h, float) - np.asarray(h_true, float)


@dataclass(frozen=True)
class ErrorSummary:
    """Set statistics of horizontal errors (m): n, mean, RMS, min, max, CEP (median), CE90."""

    n: int
    mean: float
    rms: float
    min: float
    max: float
    cep: float
    ce90: float

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("n", "mean", "rms", "min", "max", "cep", "ce90")}


def order_statistic(values, fraction: float) -> float:
    """The smallest value with at least *fraction* of the set at or below it (⌈fraction·n⌉-th smallest)."""
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        return float("nan")
    return float(v[max(int(np.ceil(fraction * v.size)) - 1, 0)])


def summarize(horizontal_m) -> ErrorSummary:
    """Statistics of a set of horizontal errors: CEP the median, CE90 the 90 % order statistic (NaNs dropped)."""
    e = np.asarray(horizontal_m, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        nan = float("nan")
        return ErrorSummary(0, nan, nan, nan, nan, nan, nan)
    return ErrorSummary(
        int(e.size),
        float(e.mean()),
        float(np.sqrt(np.mean(e * e))),
        float(e.min()),
        float(e.max()),
        float(np.median(e)),
        order_statistic(e, 0.9),
    )


def along_across(lat_true, lon_true, h_true, lat, lon, h, centre_ecef):
    """Horizontal error split into along-range (away from the camera, +) and across-range (to its right, +), m."""
    d = geodetic2ecef(lat, lon, h) - geodetic2ecef(lat_true, lon_true, h_true)
    enu_from_ecef = np.swapaxes(ecef_from_enu(lat_true, lon_true), -1, -2)
    err = (enu_from_ecef @ d[..., None])[..., 0]
    look = (enu_from_ecef @ (geodetic2ecef(lat_true, lon_true, h_true) - centre_ecef)[..., None])[
        ..., 0
    ]
    az = np.arctan2(look[..., 0], look[..., 1])
    along = err[..., 0] * np.sin(az) + err[..., 1] * np.cos(az)
    across = err[..., 0] * np.cos(az) - err[..., 1] * np.sin(az)
    return along, across
