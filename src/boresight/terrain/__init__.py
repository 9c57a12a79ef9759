"""Surfaces a ray can meet: constant ellipsoidal height (and, later, DEMs with refraction)."""

from boresight.terrain.ellipsoid import METHODS, intersect_height, ray_ellipsoid_roots

__all__ = ["METHODS", "intersect_height", "ray_ellipsoid_roots"]
