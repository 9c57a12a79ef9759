"""The output grid: its CRS, pixel size on the ground, extent (the footprint, the DEM), the default grid."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np

from boresight import status as st
from boresight.chain import projection_centre_ecef
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.sensor import Frames, SensorModel

#: default processing block, output pixels a side
BLOCK = 1024


@dataclass(frozen=True)
class OrthoGrid:
    """An output raster grid: CRS, affine transform (pixel corner → CRS x, y), size.

    Attributes
    ----------
    crs : str
        Any CRS PROJ knows (``EPSG:32633``, WKT); projected, in metres, for the default grid.
    transform : affine.Affine
        rasterio's convention: (col, row) of a pixel's upper-left corner → (x, y).
    width, height : int
    """

    crs: str
    transform: object
    width: int
    height: int

    def __post_init__(self):
        if not (0 < self.width <= 1 << 20 and 0 < self.height <= 1 << 20):
            raise InputError(f"ortho grid {self.width} × {self.height}: expected 1…1048576 a side")

    @property
    def resolution(self) -> tuple[float, float]:
        """Pixel size (x, y) in the CRS's units (metres, US feet, degrees …)."""
        return abs(self.transform.a), abs(self.transform.e)

    @cached_property
    def ground_resolution(self) -> tuple[float, float]:
        """Pixel size (x, y) on the ground at the grid's centre, m (the CRS's units × its scale there)."""
        x = self.transform.c + self.transform.a * self.width / 2
        y = self.transform.f + self.transform.e * self.height / 2
        mx, my = metres_per_unit(self.crs, x, y, self.resolution)
        return mx * self.resolution[0], my * self.resolution[1]

    def tags(self) -> dict:
        """What the pixel size is, for a product's tags: on the ground at the centre and in CRS units."""
        gx, gy = self.ground_resolution
        rx, ry = self.resolution
        return {
            "GROUND_PIXEL_SIZE_M": f"{gx:.6g} {gy:.6g}",
            "PIXEL_SIZE_CRS_UNITS": f"{rx:.12g} {ry:.12g} {crs_unit(self.crs)}",
        }

    def windows(self, block: int = BLOCK) -> Iterator[tuple[int, int, int, int]]:
        """(row0, col0, rows, cols) blocks covering the grid, row by row."""
        for r in range(0, self.height, block):
            for c in range(0, self.width, block):
                yield r, c, min(block, self.height - r), min(block, self.width - c)


def single_frame(frame: Frames) -> Frames:
    if len(frame) != 1:
        raise InputError(f"ortho: one frame (pose) at a time, got {len(frame)} rows")
    return frame


def check_surface(dem, height):
    if (dem is None) == (height is None):
        raise InputError("ortho: give exactly one of a DEM or a constant height")
    if height is not None and not (math.isfinite(height) and -12_000 <= height <= 10_000):
        raise InputError(f"height={height!r}: expected an ellipsoidal height in [-12000, 10000] m")


def utm_crs(lat_deg: float, lon_deg: float) -> str:
    """The WGS 84 UTM zone (EPSG:326zz north, 327zz south) of a point (standard 6° zones)."""
    zone = int(math.floor(((lon_deg + 180.0) % 360.0) / 6.0)) + 1
    zone = min(max(zone, 1), 60)
    return f"EPSG:{32600 + zone if lat_deg >= 0 else 32700 + zone}"


def surface_points(sensor, frame, u, v, dem, height, refraction):
    from boresight.geolocate import locate

    f = frame.with_pixels(u, v)
    if dem is not None:
        return locate(sensor, f, dem=dem, refraction=refraction)
    return locate(sensor, f, height=np.full(u.size, float(height)), refraction=refraction)


def pixel_gsd(sensor, frame, u, v, dem=None, height=None, refraction=REFRACTION) -> float:
    """Ground sample distance at image pixel (u, v), m: the square root of the ground area the pixel covers
    (from its four located corners); NaN where a corner does not reach the surface."""
    refraction = atmosphere(refraction)
    du = np.array([-0.5, 0.5, 0.5, -0.5])
    dv = np.array([-0.5, -0.5, 0.5, 0.5])
    loc = surface_points(sensor, frame, u + du, v + dv, dem, height, refraction)
    if not np.all(loc.status == st.OK):
        return math.nan
    from boresight.geodesy import geodetic2ecef

    p = geodetic2ecef(loc.lat, loc.lon, loc.h)
    return float(math.sqrt(0.5 * np.linalg.norm(np.cross(p[2] - p[0], p[3] - p[1]))))


def footprint(sensor, frame, dem=None, height=None, refraction=REFRACTION, max_range_m=None, n=65):
    """An n × n lattice of image pixels located on the surface: (u, v, lat, lon) of those with status ok
    and within *max_range_m* (rad)."""
    refraction = atmosphere(refraction)
    cam = sensor.camera
    uu, vv = np.meshgrid(
        np.linspace(-0.5, cam.width_px - 0.5, n), np.linspace(-0.5, cam.height_px - 0.5, n)
    )
    u, v = uu.ravel(), vv.ravel()
    loc = surface_points(sensor, frame, u, v, dem, height, refraction)
    ok = loc.status == st.OK
    if max_range_m is not None:
        from boresight.geodesy import geodetic2ecef

        centre = projection_centre_ecef(sensor, frame)[0]
        rng = np.linalg.norm(geodetic2ecef(loc.lat, loc.lon, loc.h) - centre, axis=-1)
        ok &= rng <= max_range_m
    return u[ok], v[ok], loc.lat[ok], loc.lon[ok]


def default_resolution(sensor, frame, u, v, dem, height, refraction) -> float:
    """The ground sample distance at the image centre, or, where the centre does not reach the ground, at the
    footprint pixel nearest to it (3 significant digits)."""
    cu, cv = sensor.camera.centre_px
    order = np.argsort(np.hypot(u - cu, v - cv))
    for uc, vc in [(cu, cv)] + [(u[k], v[k]) for k in order[:8]]:
        g = pixel_gsd(sensor, frame, uc, vc, dem, height, refraction)
        if math.isfinite(g) and g > 0:
            return float(f"{g:.3g}")
    raise InputError("ortho: cannot measure the ground sample distance; give --resolution-m")


def dem_and_footprint(sensor, frame, dem, refraction=None) -> str:
    """': the DEM covers …; the frame looks at …' — where a DEM and a frame's footprint (its 65 × 65 lattice
    on the DEM's mean height) lie, for a message when they do not meet."""
    d = math.degrees
    la0, la1, lo0, lo1 = dem.bounds
    text = f": the DEM covers {d(la0):.4f}…{d(la1):.4f}° N, {d(lo0):.4f}…{d(lo1):.4f}° E"
    _, _, lat, lon = footprint(sensor, frame, height=float(dem.h_mean), refraction=refraction)
    if lat.size:
        from boresight.io.antimeridian import near

        lon_d = near(np.degrees(lon), float(np.degrees(lon[0])))  # continuous across ±180°
        return text + (
            f"; the frame looks at {d(lat.min()):.4f}…{d(lat.max()):.4f}° N, "
            f"{lon_d.min():.4f}…{lon_d.max():.4f}° E (on the DEM's mean height, {dem.h_mean:.0f} m)"
        )
    return text + "; the frame's line of sight does not reach the ground at the DEM's mean height"


def default_grid(
    sensor: SensorModel,
    frame: Frames,
    dem=None,
    height: float | None = None,
    resolution_m: float | None = None,
    crs: str = "utm",
    max_range_m: float | None = None,
    refraction=REFRACTION,
) -> OrthoGrid:
    """The grid of a frame's footprint: its bounding box in *crs* (``utm``: the zone of the footprint's
    centre), clipped at *max_range_m* and at the DEM's edge, with *resolution_m* (default: the ground sample
    distance at the image centre, 3 significant digits).

    The footprint is a 65 × 65 lattice of image pixels located on the surface; pixels whose line of sight
    misses it (above the horizon, off the DEM) or lies beyond *max_range_m* do not count.
    """
    refraction = atmosphere(refraction)
    check_surface(dem, height)
    frame = single_frame(frame)
    u, v, lat, lon = footprint(sensor, frame, dem, height, refraction, max_range_m)
    if lat.size == 0:
        raise InputError(
            "ortho: no part of the image reaches the ground"
            + (" within --max-range-m" if max_range_m is not None else "")
            + (dem_and_footprint(sensor, frame, dem, refraction) if dem is not None else "")
        )
    lat_d, lon_d = np.degrees(lat), np.degrees(lon)
    ref = lon_d[0]
    lon_d = ref + np.mod(lon_d - ref + 180.0, 360.0) - 180.0
    if crs in (None, "utm"):
        crs = utm_crs(float(np.median(lat_d)), float(np.median(lon_d)))
    if resolution_m is None:
        resolution_m = default_resolution(sensor, frame, u, v, dem, height, refraction)
    return grid_for(lat_d, lon_d, crs, resolution_m, dem)


def crs_unit(crs) -> str:
    """The name of a CRS's first axis unit (``metre``, ``US survey foot``, ``degree`` …)."""
    import pyproj

    return pyproj.CRS.from_user_input(crs).axis_info[0].unit_name


def metres_per_unit(crs, x, y, step=(1.0, 1.0)) -> tuple[float, float]:
    """Metres on the ground per CRS unit along x and y at (x, y) in *crs*: geodesic lengths on WGS 84 of a
    *step* (CRS units) centred there — the unit (feet, degrees) and the projection's scale (Mercator's 1/cos φ)
    together."""
    import pyproj

    inv = pyproj.Transformer.from_crs(pyproj.CRS.from_user_input(crs), "EPSG:4326", always_xy=True)
    geod = pyproj.Geod(ellps="WGS84")
    sx, sy = step
    lon, lat = inv.transform(
        np.array([x - sx / 2, x + sx / 2, x, x]), np.array([y, y, y - sy / 2, y + sy / 2])
    )
    _, _, dx = geod.inv(lon[0], lat[0], lon[1], lat[1])
    _, _, dy = geod.inv(lon[2], lat[2], lon[3], lat[3])
    if not (np.isfinite(dx) and np.isfinite(dy) and dx > 0 and dy > 0):
        raise InputError(f"--crs {crs}: no scale at the grid's centre ({x:g}, {y:g})")
    return float(dx / sx), float(dy / sy)


#: a projected CRS whose scale at the grid's centre is within this of 1 (UTM, national grids) keeps pixels of
#: whole CRS metres (15 m → 15 CRS metres, as GIS grids are laid); beyond it (Web Mercator, …) the scale counts
SCALE_KEPT = 0.01


def pixel_size_for(crs, x, y, resolution_m) -> tuple[float, float]:
    """Pixel size (x, y) in *crs* units for pixels of *resolution_m* on the ground at (x, y)."""
    import pyproj

    c = pyproj.CRS.from_user_input(crs)
    mx, my = metres_per_unit(c, x, y, (1.0, 1.0) if c.is_projected else (1e-5, 1e-5))
    if c.is_projected:
        unit = c.axis_info[0].unit_conversion_factor
        if abs(mx / unit - 1) <= SCALE_KEPT and abs(my / unit - 1) <= SCALE_KEPT:
            mx = my = unit
    return resolution_m / mx, resolution_m / my


def grid_for(lat_deg, lon_deg, crs, resolution_m, dem=None) -> OrthoGrid:
    """The grid covering points (degrees) in *crs*, clipped to the DEM's bounds, of pixels *resolution_m*
    on the ground at its centre whatever the CRS's units and scale (degrees, feet, Mercator); a projected CRS
    whose scale there is within :data:`SCALE_KEPT` of 1 (UTM) keeps pixels of *resolution_m* CRS metres."""
    from affine import Affine
    import pyproj

    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise InputError(f"--resolution-m {resolution_m!r}: expected a positive number of metres")
    try:
        fwd = pyproj.Transformer.from_crs(
            "EPSG:4326", pyproj.CRS.from_user_input(crs), always_xy=True
        )
    except pyproj.exceptions.CRSError as exc:
        raise InputError(f"--crs {crs!r}: {exc}") from None
    x, y = fwd.transform(np.asarray(lon_deg), np.asarray(lat_deg))
    x, y = np.asarray(x), np.asarray(y)
    ok = np.isfinite(x) & np.isfinite(y)
    if not np.any(ok):
        raise InputError(f"--crs {crs}: the footprint cannot be expressed in it")
    x0, x1, y0, y1 = x[ok].min(), x[ok].max(), y[ok].min(), y[ok].max()
    if dem is not None:
        la0, la1, lo0, lo1 = (math.degrees(b) for b in dem.bounds)
        bl = np.linspace(0, 1, 33)
        edge_lat = np.concatenate(
            [la0 + (la1 - la0) * bl, np.full(33, la1), la1 - (la1 - la0) * bl, np.full(33, la0)]
        )
        edge_lon = np.concatenate(
            [np.full(33, lo0), lo0 + (lo1 - lo0) * bl, np.full(33, lo1), lo1 - (lo1 - lo0) * bl]
        )
        ex, ey = fwd.transform(edge_lon, edge_lat)
        x0, x1 = max(x0, np.nanmin(ex)), min(x1, np.nanmax(ex))
        y0, y1 = max(y0, np.nanmin(ey)), min(y1, np.nanmax(ey))
        if not (x1 > x0 and y1 > y0):
            raise InputError("ortho: the footprint does not overlap the DEM")
    rx, ry = pixel_size_for(crs, 0.5 * (x0 + x1), 0.5 * (y0 + y1), float(resolution_m))
    x0 = math.floor(x0 / rx) * rx
    y1 = math.ceil(y1 / ry) * ry
    width = max(1, math.ceil((x1 - x0) / rx))
    height = max(1, math.ceil((y1 - y0) / ry))
    if width * height > 1 << 34:
        raise InputError(
            f"ortho grid {width} × {height} at {resolution_m} m: too large; give a coarser --resolution-m or "
            "--max-range-m"
        )
    return OrthoGrid(str(crs), Affine(rx, 0.0, x0, 0.0, -ry, y1), width, height)
