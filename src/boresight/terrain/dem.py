"""Digital elevation models (rasterio): GeoTIFF, DTED, SRTM .hgt, mosaics, any CRS, explicit vertical datum.

A :class:`DEM` holds terrain **ellipsoidal** heights on a regular geographic
(lat/lon) grid of posts: h = H_DEM + N, with N from the DEM's vertical datum
(docs/model.md §6.2).  The datum is a required property: DTED and SRTM define it
(EGM96 mean sea level) and GDAL reports it for DTED; for any other file it must
be given (``ellipsoid``, ``egm96``, ``egm2008`` or a geoid grid file), and a
missing one is an error, never a guess.

Grids in any CRS other than WGS-84 geographic — projected (UTM, …) or on another
horizontal datum (ED50, Tokyo, …) — are transformed once by PROJ, bilinearly, to a
WGS-84 geographic grid of the same post spacing (rasterio), so that the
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

__all__ = [
    "DEM",
    "DEMWindow",
    "read_dem",
    "dem_from_array",
    "dem_slope",
    "HEIGHT_UNITS",
    "PLAUSIBLE_HEIGHT_M",
]


from boresight.terrain._edge import EDGE_CELLS  # noqa: E402


def grid_lon(lon, lon0, span):
    """Longitude *lon* (rad) east of a grid's first column *lon0*, in the grid's own span: wrapped into
    [−π, π) as before and, for a grid wider than 180° (*span* = (m − 1)·Δλ), a point further east than π
    from *lon0* taken on its eastern side, so that every longitude the grid covers maps into [0, span]."""
    x = np.mod(lon - lon0 + np.pi, 2 * np.pi) - np.pi
    if span >= np.pi * (1 - 1e-12):
        with np.errstate(invalid="ignore"):
            x = np.where((x < 0) & (x + 2 * np.pi <= span * (1 + 1e-12)), x + 2 * np.pi, x)
    return x


def snap_to_edges(f, n):
    """Fractional post indices within :data:`EDGE_CELLS` of 0 or n − 1 put on those posts (the edge posts
    are inside the grid, whatever the rounding of their coordinates)."""
    with np.errstate(invalid="ignore"):
        f = np.where((f < 0) & (f >= -EDGE_CELLS), 0.0, f)
        return np.where((f > n - 1) & (f <= n - 1 + EDGE_CELLS), float(n - 1), f)


class WindowMiss(Exception):
    """A point or ray of a DEM window reached posts outside the window (internal: the caller reads more)."""


@dataclass(frozen=True)
class DEMWindow:
    """Where the posts of a DEM read in part sit in the whole DEM (:class:`boresight.terrain.DEMFile`).

    Attributes
    ----------
    row0, col0 : int
        Whole-grid index of the window's post (0, 0).
    rows, cols : int
        The whole grid's shape.
    lat0, lon0 : float
        Latitude and longitude of the whole grid's post (0, 0), rad.
    h_min, h_max, h_mean : float
        The whole DEM's envelope and mean height (:attr:`DEM.envelope`, :attr:`DEM.h_mean`), m.
    """

    row0: int
    col0: int
    rows: int
    cols: int
    lat0: float
    lon0: float
    h_min: float
    h_max: float
    h_mean: float


#: Rows per block of :func:`blocked_mean` (the same blocks whether the DEM is read whole or streamed).
MEAN_BLOCK_ROWS = 512


def blocked_sums(h: np.ndarray, row0: int = 0) -> list[tuple[float, int]]:
    """(nansum, count of finite posts) of each block of :data:`MEAN_BLOCK_ROWS` rows of *h*, whose row 0 is
    whole-grid row *row0* (a multiple of the block): the parts of :attr:`DEM.h_mean`, summed in the same
    order whether the DEM is held whole or read in strips."""
    out = []
    for k in range(0, h.shape[0], MEAN_BLOCK_ROWS):
        b = np.ascontiguousarray(h[k : k + MEAN_BLOCK_ROWS])
        out.append((float(np.nansum(b)), int(np.count_nonzero(np.isfinite(b)))))
    return out


def mean_of_sums(sums) -> float:
    total = 0.0
    count = 0
    for s, c in sums:
        total += s
        count += c
    return total / count if count else float("nan")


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
    window: DEMWindow | None = None

    @cached_property
    def envelope(self) -> tuple[float, float]:
        """(h_min, h_max) of the posts, m (ellipsoidal); of the whole DEM for a window."""
        if self.window is not None:
            return self.window.h_min, self.window.h_max
        return float(np.nanmin(self.h)), float(np.nanmax(self.h))

    @cached_property
    def h_mean(self) -> float:
        """Mean height of the posts, m (ellipsoidal; summed in blocks of rows, :func:`blocked_sums`); of the
        whole DEM for a window."""
        if self.window is not None:
            return self.window.h_mean
        return mean_of_sums(blocked_sums(self.h))

    @property
    def whole_grid(self) -> tuple[float, float, int, int, int, int]:
        """(lat0, lon0, rows, cols, row0, col0): the whole grid's post (0, 0) and shape, and where this DEM's
        post (0, 0) sits in it (0, 0 unless this is a window)."""
        w = self.window
        if w is None:
            return self.lat0, self.lon0, self.h.shape[0], self.h.shape[1], 0, 0
        return w.lat0, w.lon0, w.rows, w.cols, w.row0, w.col0

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(lat_min, lat_max, lon_min, lon_max) of the whole post grid, rad."""
        lat0, lon0, n, m, _, _ = self.whole_grid
        return (
            lat0,
            lat0 + (n - 1) * self.dlat,
            lon0,
            lon0 + (m - 1) * self.dlon,
        )

    @property
    def cell_m(self) -> float:
        """The smaller post spacing in metres (at the whole grid's mid-latitude)."""
        lat0, _, n, _, _, _ = self.whole_grid
        lat_mid = lat0 + 0.5 * (n - 1) * self.dlat
        return float(min(self.dlat * 6.36e6, self.dlon * 6.39e6 * np.cos(lat_mid)))

    def _cells_of(self, lat, lon):
        """(inside, local i0, local j0, ti, tj): the cell of each point in whole-grid coordinates, indexed into
        the posts held.  Raises :class:`WindowMiss` where a point inside the whole grid is outside a window."""
        lat0, lon0, n, m, row0, col0 = self.whole_grid
        fi = (lat - lat0) / self.dlat
        fj = grid_lon(lon, lon0, (m - 1) * self.dlon) / self.dlon
        fi, fj = snap_to_edges(fi, n), snap_to_edges(fj, m)
        with np.errstate(invalid="ignore"):
            inside = (fi >= 0) & (fi <= n - 1) & (fj >= 0) & (fj <= m - 1)
        fi = np.clip(np.nan_to_num(fi), 0, n - 1)
        fj = np.clip(np.nan_to_num(fj), 0, m - 1)
        i0 = np.minimum(np.floor(fi).astype(np.int64), n - 2)
        j0 = np.minimum(np.floor(fj).astype(np.int64), m - 2)
        ti, tj = fi - i0, fj - j0
        if self.window is not None:
            i0, j0 = i0 - row0, j0 - col0
            nw, mw = self.h.shape
            held = (i0 >= 0) & (i0 <= nw - 2) & (j0 >= 0) & (j0 <= mw - 2)
            if np.any(inside & ~held):
                raise WindowMiss
            i0 = np.clip(i0, 0, nw - 2)
            j0 = np.clip(j0, 0, mw - 2)
        return inside, i0, j0, ti, tj

    def height(self, lat, lon, engine: str = "auto"):
        """Bilinear terrain height at (lat, lon) in rad → (h in m, status code) per point.

        *engine*: ``numpy``, ``numba`` (compiled, identical results) or ``auto`` (compiled for ≥ 4096 points).

        Status: ``ok``, ``outside_dem`` (not between the outer posts), ``nodata`` (a void among the
        four posts).  Heights are 0 where the status is not ok.
        """
        lat = np.asarray(lat, dtype=float)
        lon = np.asarray(lon, dtype=float)
        if engine == "numba" or (engine == "auto" and lat.ndim == 1 and lat.size >= 4096):
            from boresight.terrain._dem_kernel import dem_height_kernel

            lat, lon = (np.ascontiguousarray(a).ravel() for a in np.broadcast_arrays(lat, lon))
            h = np.empty(lat.shape[0])
            status = np.empty(lat.shape[0], dtype=np.int8)
            g = np.ascontiguousarray(self.h, dtype=np.float64)
            lat0, lon0, n, m, row0, col0 = self.whole_grid
            dem_height_kernel(
                lat, lon, g, lat0, lon0, self.dlat, self.dlon, n, m, row0, col0, h, status
            )
            if np.any(status < 0):
                raise WindowMiss
            return h, status
        return self._height_in(self._cells_of(lat, lon))

    def _height_in(self, cells):
        """:meth:`height`'s numpy engine from the points' :meth:`_cells_of`."""
        from boresight import status as st

        inside, i0, j0, ti, tj = cells
        g = self.h
        val = (
            (1 - ti) * (1 - tj) * g[i0, j0]
            + (1 - ti) * tj * g[i0, j0 + 1]
            + ti * (1 - tj) * g[i0 + 1, j0]
            + ti * tj * g[i0 + 1, j0 + 1]
        )
        status = np.where(
            inside, np.where(np.isfinite(val), st.OK, st.NODATA), st.OUTSIDE_DEM
        ).astype(np.int8)
        return np.where(status == st.OK, val, 0.0), status


def write_dem_geotiff(
    path, h, lat0_deg, lon0_deg, dlat_deg, dlon_deg, crs="EPSG:4326", nodata=None, tags=None
):
    """Posts *h* (row 0 south, post (0, 0) at lat0, lon0; degrees) as a tiled, DEFLATE GeoTIFF at *path*, north
    up, cells centred on the posts (pixel-is-area), written atomically; *tags* (e.g. the vertical datum) added."""
    import rasterio
    from rasterio.transform import from_origin

    from boresight.io.atomic import atomic_path

    h = np.asarray(h)
    rows, cols = h.shape
    top = lat0_deg + (rows - 0.5) * dlat_deg  # the northern cells' edge
    with atomic_path(path) as tmp:
        with rasterio.open(
            tmp,
            "w",
            driver="GTiff",
            width=cols,
            height=rows,
            count=1,
            dtype="float32",
            crs=crs,
            transform=from_origin(lon0_deg - dlon_deg / 2, top, dlon_deg, dlat_deg),
            nodata=nodata,
            tiled=True,
            compress="deflate",
        ) as dst:
            dst.write(h[::-1].astype(np.float32)[None])
            if tags:
                dst.update_tags(**tags)
    return path


def posts_around(dem, lat, lon) -> DEM:
    """A :class:`DEM` holding the posts around points (rad): a DEM (or None) itself; for a
    :class:`~boresight.terrain.DEMFile` (a DEM read in windows), its window around them."""
    return dem if dem is None or isinstance(dem, DEM) else dem.around(lat, lon)


#: whether :func:`dem_slope` of fewer than 4096 points runs compiled (the same bits:
#: tests/test_dem.py) — turned on by the live locator, whose packets are small calls (a packet's 25 slopes 0.3 ms
#: through numpy's few dozen calls); off for batch work unless already compiled in the process, so that a first
#: run does not compile it
compiled_slope = False


def _slope_compiled() -> bool:
    import sys

    if compiled_slope:
        return True
    compiled = sys.modules.get("boresight.terrain._dem_kernel")
    return compiled is not None and bool(compiled.dem_slope_kernel.signatures)


def dem_slope(dem: DEM, lat, lon):
    """Terrain slope (∂h/∂east, ∂h/∂north), dimensionless, at points where the DEM has a height.

    Central differences over one post spacing, converted to metres with the ellipsoid's meridian and
    prime-vertical radii of curvature at the point; a neighbour that is void or outside the DEM is never
    read as a height: the difference is then taken one-sided against the point itself, and where both
    neighbours in a direction are missing, from the gradient of the bilinear cell that holds the point.
    Points that have no height themselves (status not ``ok``) get NaN.
    """
    from boresight import status as st
    from boresight.geodesy.ellipsoid import E2, A

    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    dem = posts_around(dem, lat, lon)  # a DEMFile: its window around the points (the same slopes)
    sl2 = np.sin(lat) ** 2
    w = np.sqrt(1.0 - E2 * sl2)
    m_radius = A * (1.0 - E2) / w**3  # meridian
    n_radius = A / w  # prime vertical
    lat, lon = np.broadcast_arrays(lat, lon)
    g = dem.h
    if (
        lat.ndim == 1
        and 0 < lat.size < 4096
        and g.dtype == np.float64
        and g.flags.c_contiguous
        and _slope_compiled()
    ):
        from boresight.terrain._dem_kernel import dem_slope_kernel

        out = np.empty((lat.size, 2))
        lat0, lon0, n, m, row0, col0 = dem.whole_grid
        n_cos = np.ascontiguousarray(np.broadcast_to(n_radius, lat.shape) * np.cos(lat))
        m_rad = np.ascontiguousarray(np.broadcast_to(m_radius, lat.shape))
        la, lo = np.ascontiguousarray(lat), np.ascontiguousarray(lon)
        args = (la, lo, g, lat0, lon0, dem.dlat, dem.dlon, n, m, row0, col0, m_rad, n_cos, out)
        if dem_slope_kernel(*args):
            return out
        # a cell not held (a window): the numpy code below says so (WindowMiss)
    # the point and its four neighbours in one call (the heights are point by point: the same numbers as five
    # calls, with the engine those would choose, and a fifth of the per-call cost — a live packet pays it)
    steps = ((dem.dlat, (1.0, 0.0)), (dem.dlon, (0.0, 1.0)))
    at_lat, at_lon = [lat], [lon]
    for d, (a, b) in steps:
        at_lat += [lat + a * d, lat - a * d]
        at_lon += [lon + b * d, lon - b * d]
    engine = "numba" if lat.ndim == 1 and lat.size >= 4096 else "numpy"
    if engine == "numba":
        hs, ss = dem.height(np.concatenate(at_lat), np.concatenate(at_lon), engine)
        hs, ss = hs.reshape(5, -1), ss.reshape(5, -1)
        cell = _cell_gradient(dem, dem._cells_of(lat, lon))
    else:
        # the cells of the five points found once: the point's own (row 0) give the cell's gradient too
        cells = dem._cells_of(np.stack(at_lat), np.stack(at_lon))
        hs, ss = dem._height_in(cells)
        cell = _cell_gradient(dem, tuple(c[0] for c in cells))
    # cell: (∂h/∂lat, ∂h/∂lon) per radian, always defined where the point has a height
    h0, s0 = hs[0], ss[0]
    grads = []
    for k, (d, _) in enumerate(steps):
        hp, sp, hm, sm = hs[1 + 2 * k], ss[1 + 2 * k], hs[2 + 2 * k], ss[2 + 2 * k]
        okp, okm = sp == st.OK, sm == st.OK
        g = np.where(
            okp & okm,
            (hp - hm) / (2 * d),
            np.where(okp, (hp - h0) / d, np.where(okm, (h0 - hm) / d, cell[k])),
        )
        grads.append(g)
    north = grads[0] / m_radius
    with np.errstate(divide="ignore", invalid="ignore"):
        east = grads[1] / (n_radius * np.cos(lat))
    out = np.stack([east, north], axis=-1)
    out[s0 != st.OK] = np.nan
    return out


def cell_slope(dem, lat, lon):
    """Slope (∂h/∂east, ∂h/∂north) of the bilinear interpolant :meth:`DEM.height` itself, in the cell holding
    each point: the exact derivative of the heights a fit is given (a Gauss–Newton step on a DEM height
    converges on it), where :func:`dem_slope` smooths over two post spacings.  NaN where there is no height."""
    from boresight import status as st
    from boresight.geodesy.ellipsoid import E2, A

    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    dem = posts_around(dem, lat, lon)
    _, s0 = dem.height(lat, lon)
    d_lat, d_lon = _cell_gradient(dem, dem._cells_of(lat, lon))
    w = np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([d_lon / (A / w * np.cos(lat)), d_lat / (A * (1.0 - E2) / w**3)], axis=-1)
    out[s0 != st.OK] = np.nan
    return out


def _cell_gradient(dem: DEM, cells):
    """(∂h/∂lat, ∂h/∂lon) per radian of the bilinear interpolant in the cell holding each point (its
    :meth:`DEM._cells_of`)."""
    _, i0, j0, ti, tj = cells
    g = dem.h
    d_i = (1 - tj) * (g[i0 + 1, j0] - g[i0, j0]) + tj * (g[i0 + 1, j0 + 1] - g[i0, j0 + 1])
    d_j = (1 - ti) * (g[i0, j0 + 1] - g[i0, j0]) + ti * (g[i0 + 1, j0 + 1] - g[i0 + 1, j0])
    return d_i / dem.dlat, d_j / dem.dlon


def dem_from_array(
    h_msl,
    lat0_deg,
    lon0_deg,
    dlat_deg,
    dlon_deg,
    datum="ellipsoid",
    name="array",
    sigma_h=0.0,
    geoid: Geoid | None = None,
) -> DEM:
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
    return DEM(
        h,
        float(np.radians(lat0_deg)),
        float(np.radians(lon0_deg)),
        float(np.radians(dlat_deg)),
        float(np.radians(dlon_deg)),
        datum,
        name,
        float(sigma_h),
    )


def datum_of(src, given: str | None, path: str) -> str:
    from_format = _FORMAT_DATUM.get(src.driver)
    if src.driver == "DTED" and given is None:
        vd = (src.tags().get("DTED_VerticalDatum") or "E96").strip()
        if vd not in ("E96", "MSL"):
            raise InputError(
                f"{path}: DTED vertical datum tag {vd!r} is not one this reader knows (E96, MSL); "
                f"give the datum of the heights (--dem-datum)"
            )
    if given is None:
        if from_format is None:
            raise InputError(
                f"{path}: the vertical datum of this DEM ({src.driver}) is not defined by its format; "
                f"give it: one of {', '.join(VERTICAL_DATUMS)} or a geoid grid file (--dem-datum)"
            )
        return from_format
    return given


#: Height units a DEM band may declare (GDAL's band unit type), as metres per unit.  "" = not declared:
#: metres, as GDAL and every DEM format assume.
HEIGHT_UNITS = {
    "": 1.0,
    "m": 1.0,
    "metre": 1.0,
    "meter": 1.0,
    "metres": 1.0,
    "meters": 1.0,
    "ft": 0.3048,
    "foot": 0.3048,
    "feet": 0.3048,
    "international foot": 0.3048,
    "us-ft": 1200.0 / 3937.0,
    "ftus": 1200.0 / 3937.0,
    "us survey foot": 1200.0 / 3937.0,
    "us_survey_foot": 1200.0 / 3937.0,
    "foot_us": 1200.0 / 3937.0,
}

#: Posts outside this range (m, after scale, offset and unit) are not terrain — an undeclared no-data value such
#: as 1e30 or −3.4e38 — and become voids, with a warning.
PLAUSIBLE_HEIGHT_M = (-12_000.0, 10_000.0)


def is_wgs84_geographic(crs) -> bool:
    """True for a geographic CRS on the WGS-84 datum (any realisation), Greenwich, in degrees."""
    from pyproj import CRS

    c = CRS.from_user_input(crs.to_wkt())
    if not c.is_geographic or c.datum is None:
        return False
    datum = c.datum.name
    units = {a.unit_name for a in c.axis_info[:2]}
    return (
        datum.startswith("World Geodetic System 1984")
        and c.prime_meridian.longitude == 0.0
        and units == {"degree"}
    )


def height_scale(src, path) -> tuple[float, float, str]:
    """(scale, offset, unit) that turn the band's stored values into metres."""
    scale = float(src.scales[0]) if src.scales and src.scales[0] is not None else 1.0
    offset = float(src.offsets[0]) if src.offsets and src.offsets[0] is not None else 0.0
    unit = (src.units[0] or "").strip() if src.units else ""
    if not (np.isfinite(scale) and scale != 0 and np.isfinite(offset)):
        raise FileFormatError(
            f"{path}: band scale={scale!r}, offset={offset!r}: expected a finite, non-zero "
            f"scale and a finite offset"
        )
    factor = HEIGHT_UNITS.get(unit.lower())
    if factor is None:
        raise InputError(
            f"{path}: height unit {unit!r} is not known here; expected metres or feet "
            f"({', '.join(repr(u) for u in HEIGHT_UNITS if u)})"
        )
    return scale * factor, offset * factor, unit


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

    Notes
    -----
    Every horizontal CRS other than WGS-84 geographic — projected (UTM, …) or geographic on another datum
    (ED50, Tokyo, NAD27, …) — is transformed by PROJ (through rasterio) onto a WGS-84 geographic grid of
    the same post spacing, bilinearly.  The band's scale and offset are applied, and a band unit of feet is
    converted to metres (with a :class:`~boresight.errors.BoresightWarning`); any other unit is refused.
    Posts outside :data:`PLAUSIBLE_HEIGHT_M` become voids (with a warning).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np, rasterio
    >>> from rasterio.transform import from_origin
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "dem.tif"
    >>> with rasterio.open(path, "w", driver="GTiff", width=3, height=3, count=1, dtype="float32",
    ...                    crs="EPSG:4326", transform=from_origin(10.0, 50.0, 0.01, 0.01)) as f:
    ...     f.write(np.full((1, 3, 3), 250.0, dtype="float32"))
    >>> dem = read_dem(path, datum="ellipsoid")           # the vertical datum is never guessed
    >>> dem.h.shape, float(dem.h[0, 0])
    ((3, 3), 250.0)

    Raises
    ------
    FileFormatError
        The file is not a raster GDAL can read, or has no georeferencing.
    InputError
        Unknown or missing vertical datum; tiles with different CRSs, scales or units; an unknown height
        unit; no valid height at all.
    """
    import warnings

    import rasterio
    from rasterio.merge import merge
    from rasterio.warp import Resampling, calculate_default_transform, reproject

    from boresight.errors import BoresightWarning
    from boresight.io.remote import raster_exists, raster_name

    paths = [raster_name(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise InputError("DEM: no file given")
    if sigma_h is not None and not (np.isfinite(sigma_h) and sigma_h >= 0):
        raise InputError(f"DEM sigma_h={sigma_h!r}: expected a non-negative number of metres")
    sources = []
    try:
        for p in paths:
            if not raster_exists(p):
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
                raise InputError(
                    f"{p}: CRS {s.crs} differs from {paths[0]}'s {first.crs}: mosaic tiles must share one"
                )
        scales = [height_scale(s, p) for s, p in zip(sources, paths)]
        if len(set(scales)) > 1:
            raise InputError(
                f"DEM tiles have different height scales, offsets or units: {sorted(set(scales))}"
            )
        scale, offset, unit = scales[0]
        used = {datum_of(s, datum, str(p)) for s, p in zip(sources, paths)}
        if len(used) > 1:
            raise InputError(f"DEM tiles have different vertical datums {sorted(used)}")
        the_datum = used.pop()
        geoid = geoid_for_datum(the_datum)  # validates the name before any heavy work
        nodata = first.nodata
        if len(sources) == 1:
            data = first.read(1, masked=True).astype(float).filled(np.nan)
            transform = first.transform
        else:
            fill = nodata if nodata is not None else -32767.0
            mosaic, transform = merge(sources, nodata=fill)
            data = mosaic[0].astype(float)
            data[data == fill] = np.nan
        data, implausible = to_metres(data, scale, offset)
        if HEIGHT_UNITS.get(unit.lower(), 1.0) != 1.0:
            warnings.warn(
                f"{name}: heights in {unit!r} converted to metres (× {HEIGHT_UNITS[unit.lower()]:.7g})",
                BoresightWarning,
                stacklevel=2,
            )
        if implausible[0]:
            warn_implausible(name, *implausible)
        if not np.isfinite(data).any():
            raise InputError(f"{name}: no valid height in the DEM (every post is void or no-data)")
        crs = first.crs
        if not is_wgs84_geographic(crs):
            dst_transform, width, height = calculate_default_transform(
                crs,
                "EPSG:4326",
                data.shape[1],
                data.shape[0],
                *rasterio.transform.array_bounds(data.shape[0], data.shape[1], transform),
            )
            out = np.full((height, width), np.nan)
            reproject(
                data,
                out,
                src_transform=transform,
                src_crs=crs,
                dst_transform=dst_transform,
                dst_crs="EPSG:4326",
                resampling=Resampling.bilinear,
                src_nodata=np.nan,
                dst_nodata=np.nan,
            )
            if not np.isfinite(out).any():  # bilinear resampling needs valid neighbours
                raise InputError(
                    f"{name}: no valid height left after reprojecting from {crs} to WGS-84: its "
                    f"{int(np.isfinite(data).sum())} valid post(s) lie among voids"
                )
            data, transform = out, dst_transform
        if sigma_h is None:
            sigma_h = 8.0 if first.driver in _FORMAT_DATUM else 0.0
    finally:
        for s in sources:
            s.close()
    if transform.b != 0 or transform.d != 0:
        raise FileFormatError(f"{name}: rotated rasters are not supported")
    if min(data.shape) < 2:
        raise InputError(
            f"{name}: a DEM needs at least 2 × 2 posts, got {data.shape[0]} × {data.shape[1]}"
        )
    lat0, lon0, dlat, dlon, flip = grid_of(transform, data.shape[0])
    if flip:
        data = data[::-1]
    return dem_from_array(data, lat0, lon0, dlat, dlon, the_datum, name, sigma_h, geoid)


def grid_of(transform, rows: int) -> tuple[float, float, float, float, bool]:
    """(lat0, lon0, dlat, dlon in degrees, flip) of a geographic raster's posts: pixel centres, post (0, 0)
    the south-west one; *flip*: the raster is north-up, so its rows are reversed to put row 0 south."""
    dlon = transform.a
    dlat = -transform.e
    lon0 = transform.c + dlon / 2
    lat_top = transform.f + transform.e / 2
    if dlat > 0:
        return lat_top - dlat * (rows - 1), lon0, dlat, dlon, True
    return lat_top, lon0, -dlat, dlon, False


def to_metres(data, scale, offset):
    """Stored values → metres; posts outside :data:`PLAUSIBLE_HEIGHT_M` become voids.  Returns (heights,
    (count of those posts, one of their values))."""
    data = data * scale + offset
    with np.errstate(invalid="ignore"):
        implausible = np.isfinite(data) & ~(
            (data >= PLAUSIBLE_HEIGHT_M[0]) & (data <= PLAUSIBLE_HEIGHT_M[1])
        )
    count = int(implausible.sum())
    example = float(data[implausible].flat[0]) if count else 0.0
    data[implausible] = np.nan
    return data, (count, example)


def warn_implausible(name, count, example, stacklevel=3):
    import warnings

    from boresight.errors import BoresightWarning

    warnings.warn(
        f"{name}: {count} posts outside {PLAUSIBLE_HEIGHT_M[0]:g}…"
        f"{PLAUSIBLE_HEIGHT_M[1]:g} m (e.g. {example:g}) taken as voids (undeclared no-data?)",
        BoresightWarning,
        stacklevel=stacklevel,
    )
