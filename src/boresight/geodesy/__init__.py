"""Geodesy on WGS-84: constants, geodetic ⇄ ECEF, local frames."""

from boresight.geodesy.conversions import (
    ecef2geodetic,
    ecef2geodetic_paper,
    ecef_from_enu,
    ecef_from_ned,
    geodetic2ecef,
    up_ecef,
)
from boresight.geodesy.ellipsoid import WGS84, Ellipsoid

__all__ = [
    "WGS84",
    "Ellipsoid",
    "ecef2geodetic",
    "ecef2geodetic_paper",
    "ecef_from_enu",
    "ecef_from_ned",
    "geodetic2ecef",
    "up_ecef",
]
