"""The formulas of :mod:`boresight._formulas`, compiled for use inside kernels (inlined where called)."""

from __future__ import annotations

from boresight import _formulas as f
from boresight._numba import inline

__all__ = [
    "brown_conrady",
    "brown_conrady_jacobian",
    "ypr_entries",
    "ecef_from_ned_entries",
    "ecef_xyz",
    "prime_vertical_radius",
    "bowring_step",
    "geodetic_height",
    "quadratic_roots",
]

brown_conrady = inline(f.brown_conrady)
brown_conrady_jacobian = inline(f.brown_conrady_jacobian)
ypr_entries = inline(f.ypr_entries)
ecef_from_ned_entries = inline(f.ecef_from_ned_entries)
ecef_xyz = inline(f.ecef_xyz)
prime_vertical_radius = inline(f.prime_vertical_radius)
bowring_step = inline(f.bowring_step)
geodetic_height = inline(f.geodetic_height)
quadratic_roots = inline(f.quadratic_roots)
