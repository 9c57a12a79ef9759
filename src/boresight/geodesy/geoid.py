"""Geoid undulation N: orthometric (MSL) ⇄ ellipsoidal heights, h = H + N.

The default model is EGM96 on its 15′ grid (public domain, shipped in the
package: ``boresight/data/egm96_15.gtx``, from Debian's proj-data).  Any other
grid — EGM2008 1′, a national geoid — loads from a GTX or a GeoTIFF file.

Interpolation is bilinear on the grid, vectorised: ≤ 0.06 m from the NGA
EGM96 reference undulations (tests/test_geoid.py; the 15′ grid itself
limits that — the 5′ grid or bicubic interpolation is needed for 0.02 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
import math
from pathlib import Path

import numpy as np

from boresight.errors import FileFormatError, InputError

__all__ = ["Geoid", "egm96", "load_geoid", "VERTICAL_DATUMS", "geoid_for_datum"]

#: up to this many points :meth:`Geoid.undulation` interpolates one by one (the same bits as its arrays): faster
#: than the twenty-odd numpy calls of the arrays below ≈ 35 points here (25 points, a live packet's targets:
#: 48 against 66 µs)
FEW_POINTS = 32

#: Vertical datums a height can be given in.  ``ellipsoid`` = WGS-84 ellipsoidal (h).
VERTICAL_DATUMS = ("ellipsoid", "egm96", "egm2008")


@dataclass(frozen=True)
class Geoid:
    """A geoid grid: N (m, geoid above the WGS-84 ellipsoid) on a regular lat/lon grid.

    Attributes
    ----------
    name : str
        ``egm96``, or the file name it was loaded from.
    lat0, lon0 : float
        Latitude and longitude of grid node (0, 0), degrees (south-west corner, node-registered).
    dlat, dlon : float
        Grid spacing, degrees.
    grid : ndarray, shape (nrows, ncols), float32
        Row 0 = southernmost; columns increase eastwards.
    wraps : bool
        True when the columns cover 360° of longitude (the east edge interpolates to column 0).
    """

    name: str
    lat0: float
    lon0: float
    dlat: float
    dlon: float
    grid: np.ndarray
    wraps: bool

    def undulation(self, lat, lon):
        """N at (lat, lon) in radians → metres; NaN outside a regional grid.

        >>> round(float(egm96().undulation(np.radians(38.628155), np.radians(269.779155))), 1)
        -31.6
        """
        lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
        if lat.size <= FEW_POINTS and lon.size <= FEW_POINTS:
            # a few points (a live packet's sensor): the same arithmetic on Python floats, the same bits
            # (tests/test_geoid.py) — some twenty numpy calls cost ten times the sums on one point
            lat, lon = np.broadcast_arrays(lat, lon)
            values = [self._one(a, b) for a, b in zip(lat.ravel().tolist(), lon.ravel().tolist())]
            return np.array(values, dtype=float).reshape(lat.shape)
        return self._many(lat, lon)

    def _many(self, lat, lon) -> np.ndarray:
        """:meth:`undulation` of arrays, vectorised."""
        lat_d = np.degrees(lat)
        lon_d = np.degrees(lon)
        fi = (lat_d - self.lat0) / self.dlat
        nrows, ncols = self.grid.shape
        # longitudes in any convention (−180…180, 0…360): measured eastwards from the grid's west edge
        fj = np.mod(lon_d - self.lon0, 360.0) / self.dlon
        inside = (fi >= 0) & (fi <= nrows - 1) & (self.wraps | ((fj >= 0) & (fj <= ncols - 1)))
        fi = np.clip(np.nan_to_num(fi), 0, nrows - 1)
        fj = np.nan_to_num(fj)
        i0 = np.minimum(np.floor(fi).astype(np.int64), nrows - 2)
        ti = fi - i0
        if self.wraps:
            j0 = np.floor(fj).astype(np.int64) % ncols
            tj = fj - np.floor(fj)
            j1 = (j0 + 1) % ncols
        else:
            fj = np.clip(fj, 0, ncols - 1)
            j0 = np.minimum(np.floor(fj).astype(np.int64), ncols - 2)
            tj = fj - j0
            j1 = j0 + 1
        g = self.grid
        n = (
            (1 - ti) * (1 - tj) * g[i0, j0]
            + (1 - ti) * tj * g[i0, j1]
            + ti * (1 - tj) * g[i0 + 1, j0]
            + ti * tj * g[i0 + 1, j1]
        )
        return np.where(inside & np.isfinite(lat_d) & np.isfinite(lon_d), n, np.nan)

    def _one(self, lat: float, lon: float) -> float:
        """:meth:`_many` of one point (radians), step for step on Python floats."""
        lat_d, lon_d = math.degrees(lat), math.degrees(lon)
        if not (math.isfinite(lat_d) and math.isfinite(lon_d)):
            return math.nan
        nrows, ncols = self.grid.shape
        fi = (lat_d - self.lat0) / self.dlat
        fj = ((lon_d - self.lon0) % 360.0) / self.dlon
        if not (0 <= fi <= nrows - 1 and (self.wraps or 0 <= fj <= ncols - 1)):
            return math.nan
        i0 = min(math.floor(fi), nrows - 2)
        ti = fi - i0
        if self.wraps:
            j0 = math.floor(fj) % ncols
            tj = fj - math.floor(fj)
            j1 = (j0 + 1) % ncols
        else:
            j0 = min(math.floor(fj), ncols - 2)
            tj = fj - j0
            j1 = j0 + 1
        g = self.grid
        return (
            (1 - ti) * (1 - tj) * float(g[i0, j0])
            + (1 - ti) * tj * float(g[i0, j1])
            + ti * (1 - tj) * float(g[i0 + 1, j0])
            + ti * tj * float(g[i0 + 1, j1])
        )

    def ellipsoidal(self, lat, lon, h_msl):
        """h = H + N (MSL → ellipsoid), m."""
        return np.asarray(h_msl, dtype=float) + self.undulation(lat, lon)

    def orthometric(self, lat, lon, h):
        """H = h − N (ellipsoid → MSL), m."""
        return np.asarray(h, dtype=float) - self.undulation(lat, lon)


#: The GTX format's no-data value (NOAA VDatum, PROJ): −88.8888 m.
GTX_NODATA = -88.8888


def _is_gtx_nodata(grid: np.ndarray) -> np.ndarray:
    """Posts that hold GTX's no-data value −88.8888 (stored as float32) or an older < −1000 sentinel."""
    return (np.abs(grid - np.float32(GTX_NODATA)) < 1e-3) | (grid < -1e3) | ~np.isfinite(grid)


def _read_gtx(path: Path, name: str) -> Geoid:
    raw = path.read_bytes()
    if len(raw) < 40:
        raise FileFormatError(f"{path}: too short for a GTX geoid grid (40-byte header)")
    lat0, lon0, dlat, dlon = np.frombuffer(raw[:32], dtype=">f8")
    nrows, ncols = np.frombuffer(raw[32:40], dtype=">i4")
    if (
        not (nrows > 1 and ncols > 1 and dlat > 0 and dlon > 0)
        or len(raw) != 40 + 4 * nrows * ncols
    ):
        raise FileFormatError(
            f"{path}: not a GTX grid (header {lat0}, {lon0}, {dlat}, {dlon}, {nrows}×{ncols}, "
            f"{len(raw)} bytes)"
        )
    grid = np.frombuffer(raw[40:], dtype=">f4").reshape(nrows, ncols).astype(np.float32)
    grid = np.where(_is_gtx_nodata(grid), np.nan, grid).astype(np.float32)
    lon0 = float(lon0)
    if lon0 > 180:
        lon0 -= 360.0
    wraps = abs(ncols * dlon - 360.0) < 1e-9
    return Geoid(name, float(lat0), lon0, float(dlat), float(dlon), grid, wraps)


def _read_geotiff(path: Path, name: str) -> Geoid:
    import rasterio

    with rasterio.open(path) as src:
        if src.crs is None or not src.crs.is_geographic:
            raise FileFormatError(
                f"{path}: a geoid GeoTIFF must be on a geographic (lat/lon) grid, got CRS {src.crs}"
            )
        data = src.read(1, masked=True).astype(np.float32).filled(np.nan)
        t = src.transform
    # pixel centres: rows go south → north in a Geoid (flip a north-up raster)
    dlon, dlat = t.a, -t.e
    lon0 = t.c + dlon / 2
    lat_top = t.f - dlat / 2
    grid = data[::-1].copy()
    lat0 = lat_top - dlat * (grid.shape[0] - 1)
    wraps = abs(grid.shape[1] * dlon - 360.0) < 1e-6
    return Geoid(name, float(lat0), float(lon0), float(dlat), float(dlon), grid, wraps)


def load_geoid(path) -> Geoid:
    """A geoid grid from a GTX file or a GeoTIFF (e.g. EGM2008 1′)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"geoid file {str(path)!r} not found")
    if path.suffix.lower() == ".gtx":
        return _read_gtx(path, path.name)
    if path.suffix.lower() in (".tif", ".tiff"):
        return _read_geotiff(path, path.name)
    raise InputError(f"geoid file {str(path)!r}: expected a .gtx or .tif grid")


@lru_cache(maxsize=1)
def egm96() -> Geoid:
    """The shipped EGM96 15′ grid."""
    with resources.as_file(resources.files("boresight") / "data" / "egm96_15.gtx") as path:
        return _read_gtx(Path(path), "egm96")


def geoid_for_datum(datum: str) -> Geoid | None:
    """The geoid a vertical datum name stands for: None for ``ellipsoid``, EGM96 built in; ``egm2008`` or a
    file path loads that grid."""
    if datum == "ellipsoid":
        return None
    if datum == "egm96":
        return egm96()
    if datum == "egm2008":
        raise InputError(
            "vertical datum 'egm2008': no EGM2008 grid is shipped (86 MB); pass the grid file "
            "itself (GTX or GeoTIFF) as the datum"
        )
    return load_geoid(datum)
