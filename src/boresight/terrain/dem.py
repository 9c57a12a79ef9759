"""Digital elevation models (rasterio): GeoTIFF, DTED, SRTM .hgt, mosaics, any CRS, explicit vertical datum.

A :class:`DEM` holds terrain **ellipsoidal** heights on a regular geographic
(lat/lon) grid of posts: h = H_DEM + N, with N from the DEM's vertical datum
(MODEL.md §6.2).  The datum is a required property: DTED and SRTM define it
(EGM96 mean sea level) and GDAL reports it for DTED; for any other file it must
be given (``ellipsoid``, ``egm96``, ``egm2008`` or a geoid grid file), and a
missing one is an error, never a guess.

Grids in a projected CRS (UTM, …) are reprojected once, bilinearly, to a
geographic grid of the same post spacing (rasterio/PROJ), so that the
compiled intersection kernels sample every DEM the same way.  Pixel-is-area
and pixel-is-point files are both honoured: GDAL places every value at its
pixel centre (it shifts point-registered files by half a post), and posts are
interpolated bilinearly between centres.  Void and nodata posts are NaN; a
point whose four surrounding posts include a void has no height (status
``nodata``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from boresight.errors import FileFormatError, InputError
from boresight.geodesy.geoid import VERTICAL_DATUMS, Geoid, geoid_for_datum

__all__ = ["DEM", "read_dem", "dem_from_array", "dem_slope"]

_FORMAT_DATUM = {"DTED": "egm96", "SRTMHGT": "egm96"}


@dataclass(frozen=True)
class DEM:
    """Terrain heights above the WGS-84 ellipsoid on a geographic grid of posts.

    Attributes
    ----------
    h : ndarray, shape (nrows, ncols), float64
        Ellipsoidal height of each post (m); NaN = void / nodata.  Row 0 is the **southernmost** row.
    lat0, lon0 : float
        Latitude and longitude of post (0, 0), rad.
    dlat, dlon : float
        Post spacing, rad (positive).
    datum : str
        The vertical datum of the source heights (``ellipsoid``, ``egm96``, a geoid file name).
    name : str
        Source file(s).
    sigma_h : float
        1σ height error of the DEM, m (for uncertainty propagation; DTED1/SRTM: ≈ 8 m).
    """

    h: np.ndarray
    lat0: float
    lon0: float
    dlat: float
    dlon: float
    datum: str
    name: str
    sigma_h: float = 0.0

    @cached_property
    def envelope(self) -> tuple[float, float]:
        """(h_min, h_max) of the posts, m (ellipsoidal)."""
        return float(np.nanmin(self.h)), float(np.nanmax(self.h))

    @cached_property
    def h_mean(self) -> float:
        """Mean height of the posts, m (ellipsoidal)."""
        return float(np.nanmean(self.h))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(lat_min, lat_max, lon_min, lon_max) of the post grid, rad."""
        n, m = self.h.shape
        return self.lat0, self.lat0 + (n - 1) * self.dlat, self.lon0, self.lon0 + (m - 1) * self.dlon

    @property
    def cell_m(self) -> float:
        """The smaller post spacing in metres (at the grid's mid-latitude)."""
        lat_mid = self.lat0 + 0.5 * (self.h.shape[0] - 1) * self.dlat
        return float(min(self.dlat * 6.36e6, self.dlon * 6.39e6 * np.cos(lat_mid)))

    def height(self, lat, lon):
        """Bilinear terrain height at (lat, lon) in rad → (h in m, status code) per point.

        Status: ``ok``, ``outside_dem`` (not between the outer posts), ``nodata`` (a void among the
        four posts).  Heights are 0 where the status is not ok.
        """
        from boresight import status as st

        lat = np.asarray(lat, dtype=float)
        lon = np.asarray(lon, dtype=float)
        fi = (lat - self.lat0) / self.dlat
        fj = np.mod(lon - self.lon0 + np.pi, 2 * np.pi) - np.pi
        fj = fj / self.dlon
        n, m = self.h.shape
        with np.errstate(invalid="ignore"):
            inside = (fi >= 0) & (fi <= n - 1) & (fj >= 0) & (fj <= m - 1)
        fi = np.clip(np.nan_to_num(fi), 0, n - 1)
        fj = np.clip(np.nan_to_num(fj), 0, m - 1)
        i0 = np.minimum(np.floor(fi).astype(np.int64), n - 2)
        j0 = np.minimum(np.floor(fj).astype(np.int64), m - 2)
        ti, tj = fi - i0, fj - j0
        g = self.h
        val = ((1 - ti) * (1 - tj) * g[i0, j0] + (1 - ti) * tj * g[i0, j0 + 1]
               + ti * (1 - tj) * g[i0 + 1, j0] + ti * tj * g[i0 + 1, j0 + 1])
        status = np.where(inside, np.where(np.isfinite(val), st.OK, st.NODATA), st.OUTSIDE_DEM).astype(np.int8)
        return np.where(status == st.OK, val, 0.0), status


def dem_slope(dem: "DEM", lat, lon):
    """Terrain slope (∂h/∂east, ∂h/∂north), dimensionless, by central differences over one post spacing."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    r = 6.371e6
    d_lat = dem.dlat
    d_lon = dem.dlon
    hn, _ = dem.height(lat + d_lat, lon)
    hs, _ = dem.height(lat - d_lat, lon)
    he, _ = dem.height(lat, lon + d_lon)
    hw, _ = dem.height(lat, lon - d_lon)
    north = (hn - hs) / (2 * d_lat * r)
    east = (he - hw) / (2 * d_lon * r * np.cos(lat))
    return np.stack([east, north], axis=-1)


def dem_from_array(h_msl, lat0_deg, lon0_deg, dlat_deg, dlon_deg, datum="ellipsoid", name="array",
                   sigma_h=0.0, geoid: Geoid | None = None) -> DEM:
    """A DEM from an array of posts (row 0 = south), e.g. synthetic terrain; heights in *datum*."""
    h = np.array(h_msl, dtype=float)
    if h.ndim != 2 or min(h.shape) < 2:
        raise InputError(f"expected DEM heights of shape (rows ≥ 2, cols ≥ 2), got {h.shape}")
    lat = np.radians(lat0_deg + dlat_deg * np.arange(h.shape[0]))
    lon = np.radians(lon0_deg + dlon_deg * np.arange(h.shape[1]))
    g = geoid if geoid is not None else geoid_for_datum(datum)
    if g is not None:
        n = g.undulation(lat[:, None], lon[None, :])
        h = h + n
    return DEM(h, float(np.radians(lat0_deg)), float(np.radians(lon0_deg)), float(np.radians(dlat_deg)),
               float(np.radians(dlon_deg)), datum, name, float(sigma_h))


def _datum_of(src, given: str | None, path: str) -> str:
    from_format = _FORMAT_DATUM.get(src.driver)
    if src.driver == "DTED":
        vd = src.tags().get("DTED_VerticalDatum", "E96").strip()
        from_format = {"E96": "egm96", "MSL": "egm96"}.get(vd, from_format)
    if given is None:
        if from_format is None:
            raise InputError(f"{path}: the vertical datum of this DEM ({src.driver}) is not defined by its format; "
                             f"give it: one of {', '.join(VERTICAL_DATUMS)} or a geoid grid file (--dem-datum)")
        return from_format
    return given


def read_dem(paths, datum: str | None = None, sigma_h: float | None = None) -> DEM:
    """Read one DEM file or a mosaic of several (same CRS), into ellipsoidal heights on a geographic grid.

    Parameters
    ----------
    paths : path or list of paths
        GeoTIFF, DTED (.dt0/.dt1/.dt2), SRTM .hgt — anything GDAL reads as a single-band raster.
    datum : str, optional
        Vertical datum of the heights; required unless the format defines it (DTED, SRTM: EGM96).
    sigma_h : float, optional
        1σ height error (m); default from the format (DTED/SRTM: 8 m, else 0).

    Raises
    ------
    FileFormatError
        The file is not a raster GDAL can read, or has no georeferencing.
    InputError
        Unknown or missing vertical datum; tiles with different CRSs.
    """
    import rasterio
    from rasterio.merge import merge
    from rasterio.warp import Resampling, calculate_default_transform, reproject

    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise InputError("DEM: no file given")
    sources = []
    try:
        for p in paths:
            if not p.exists():
                raise InputError(f"DEM file {str(p)!r} not found")
            try:
                sources.append(rasterio.open(p))
            except rasterio.errors.RasterioIOError as exc:
                raise FileFormatError(f"{p}: not a DEM raster GDAL can read ({exc})") from None
        first = sources[0]
        name = ", ".join(str(p) for p in paths)
        if first.crs is None:
            raise FileFormatError(f"{paths[0]}: the raster has no coordinate reference system")
        for s, p in zip(sources, paths):
            if s.crs != first.crs:
                raise InputError(f"{p}: CRS {s.crs} differs from {paths[0]}'s {first.crs}: mosaic tiles must share one")
        used = {_datum_of(s, datum, str(p)) for s, p in zip(sources, paths)}
        if len(used) > 1:
            raise InputError(f"DEM tiles have different vertical datums {sorted(used)}")
        the_datum = used.pop()
        geoid = geoid_for_datum(the_datum)     # validates the name before any heavy work
        nodata = first.nodata
        if len(sources) == 1:
            data = first.read(1, masked=True).astype(float).filled(np.nan)
            transform = first.transform
        else:
            mosaic, transform = merge(sources, nodata=nodata if nodata is not None else -32767.0)
            data = mosaic[0].astype(float)
            data[data == (nodata if nodata is not None else -32767.0)] = np.nan
        crs = first.crs
        if not crs.is_geographic:
            dst_transform, width, height = calculate_default_transform(crs, "EPSG:4326", data.shape[1], data.shape[0],
                                                                       *rasterio.transform.array_bounds(
                                                                           data.shape[0], data.shape[1], transform))
            out = np.full((height, width), np.nan)
            reproject(data, out, src_transform=transform, src_crs=crs, dst_transform=dst_transform,
                      dst_crs="EPSG:4326", resampling=Resampling.bilinear, src_nodata=np.nan, dst_nodata=np.nan)
            data, transform = out, dst_transform
        if sigma_h is None:
            sigma_h = 8.0 if first.driver in _FORMAT_DATUM else 0.0
    finally:
        for s in sources:
            s.close()
    if transform.b != 0 or transform.d != 0:
        raise FileFormatError(f"{name}: rotated rasters are not supported")
    # pixel centres; flip north-up rasters so that row 0 is the south edge
    dlon = transform.a
    dlat = -transform.e
    lon0 = transform.c + dlon / 2
    lat_top = transform.f + transform.e / 2
    if dlat > 0:
        data = data[::-1]
        lat0 = lat_top - dlat * (data.shape[0] - 1)
    else:
        dlat = -dlat
        lat0 = lat_top
    return dem_from_array(data, lat0, lon0, dlat, dlon, the_datum, name, sigma_h, geoid)
