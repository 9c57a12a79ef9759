"""Geometry across the antimeridian (±180°): continuous longitudes, and the split RFC 7946 §3.1.9 asks for.

A footprint or a track that straddles 180° has vertices at +179.99° and −179.99°; drawn as they are, the
polygon is 359.98° wide.  :func:`continuous` puts each vertex within 180° of the one before (or of a
reference), so the geometry is right in a plane of longitudes that may pass ±180°; :func:`split` then cuts
it at the antimeridian into a Multi* whose parts all lie within [−180°, 180°] — what GeoJSON and GeoPackage
readers expect.
"""

from __future__ import annotations

import numpy as np

__all__ = ["continuous", "near", "split", "crosses"]


def continuous(lon_deg, axis: int = -1) -> np.ndarray:
    """Longitudes (deg) made continuous along *axis*: each within 180° of the one before it."""
    lon = np.asarray(lon_deg, dtype=float)
    if lon.size == 0:
        return lon.copy()
    return np.degrees(np.unwrap(np.radians(lon), axis=axis))


def near(lon_deg, ref_deg: float) -> np.ndarray:
    """Longitudes (deg) moved by whole turns to within 180° of *ref_deg*."""
    lon = np.asarray(lon_deg, dtype=float)
    return ref_deg + np.mod(lon - ref_deg + 180.0, 360.0) - 180.0


def crosses(geom) -> bool:
    """True where a geometry of continuous longitudes reaches past ±180°."""
    import shapely

    if geom is None or shapely.is_empty(geom):
        return False
    x0, _, x1, _ = shapely.bounds(geom)
    return bool(x0 < -180.0 or x1 > 180.0)


def split(geom):
    """A geometry of continuous longitudes cut at the antimeridian: each part shifted by whole turns into
    [−180°, 180°]; a Multi* of the parts (Z kept, heights interpolated on the cut), or *geom* itself where it
    does not cross.  Polygons become MultiPolygons, lines MultiLineStrings."""
    import shapely

    if not crosses(geom):
        return geom
    polygonal = shapely.get_type_id(geom) in (3, 6)
    parts = []
    x0, _, x1, _ = shapely.bounds(geom)
    for k in range(int(np.floor((x0 + 180.0) / 360.0)), int(np.floor((x1 + 180.0) / 360.0)) + 1):
        west = -180.0 + 360.0 * k
        piece = shapely.intersection(geom, shapely.box(west, -90.0, west + 360.0, 90.0))
        if shapely.is_empty(piece):
            continue
        piece = shapely.transform(piece, lambda c, d=360.0 * k: c - [d, 0.0, 0.0], include_z=True)
        parts += [
            g
            for g in shapely.get_parts(piece)
            if shapely.get_type_id(g) == (3 if polygonal else 1) and not shapely.is_empty(g)
        ]
    return shapely.multipolygons(parts) if polygonal else shapely.multilinestrings(parts)
