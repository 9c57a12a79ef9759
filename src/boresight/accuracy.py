"""Accuracy figures of a set of located points (MODEL.md §10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight.geodesy import ecef_from_enu, geodetic2ecef

__all__ = ["position_errors", "ErrorSummary", "summarize"]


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


def summarize(horizontal_m) -> ErrorSummary:
    """Statistics of a set of horizontal errors; CEP is the median, CE90 the 90th percentile."""
    e = np.asarray(horizontal_m, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        nan = float("nan")
        return ErrorSummary(0, nan, nan, nan, nan, nan, nan)
    return ErrorSummary(int(e.size), float(e.mean()), float(np.sqrt(np.mean(e * e))), float(e.min()),
                        float(e.max()), float(np.median(e)), float(np.percentile(e, 90)))
