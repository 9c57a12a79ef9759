"""Surfaces a ray can meet: constant ellipsoidal height, DEMs (first hit)."""

from boresight.terrain.dem import DEM, DEMWindow, dem_from_array, read_dem
from boresight.terrain.dem_file import DEMFile, open_dem
from boresight.terrain.first_hit import DEM_METHODS, first_hit_bruteforce, intersect_dem
from boresight.terrain.height_surface import METHODS, Hit, intersect_height, ray_ellipsoid_roots

__all__ = [
    "DEM",
    "DEMFile",
    "DEMWindow",
    "DEM_METHODS",
    "Hit",
    "METHODS",
    "dem_from_array",
    "first_hit_bruteforce",
    "intersect_dem",
    "intersect_height",
    "open_dem",
    "ray_ellipsoid_roots",
    "read_dem",
]
