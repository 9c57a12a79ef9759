"""Occlusion-aware true orthorectification of (long-range, oblique) frames (docs/ortho.md).

For every pixel of the output grid: its ground point (the pixel centre in the grid's CRS, at the DEM's
height or a constant ellipsoidal height) → the exact ground → pixel inverse of :func:`boresight.project`
(refraction included) → the image resampled there.  Ground the image does not cover and ground the
terrain hides from the camera (first-hit march of the chord, :func:`boresight.terrain.intersect_dem`)
get no value; a status band says which.

- :func:`ortho`: one frame → arrays (data, status, ground sample distance) on a grid.
- :func:`default_grid`: the footprint's grid (UTM zone, ground sample distance at the image centre).
- :func:`ortho_blocks`: the same, block by block (memory bounded by the block, not by the output).
- :func:`write_cog`: blocks → a Cloud-Optimized GeoTIFF, written atomically.
- :func:`mosaic_blocks`: many frames onto one grid, per pixel the frame seeing the ground best.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
import contextlib
from dataclasses import dataclass, field
from functools import cached_property
import math
import os
import tempfile
from typing import NamedTuple
import warnings

import numpy as np

from boresight import status as st
from boresight._ortho_kernel import (
    ORTHO_BEYOND_RANGE,
    ORTHO_NO_TERRAIN,
    ORTHO_NONE,
    ORTHO_OCCLUDED,
    ORTHO_OUTSIDE_IMAGE,
    ORTHO_VISIBLE,
    TABLE_MISS,
    fill_from_samples_kernel,
    lattice_kernel,
    project_kernel,
    resample_kernel,
)
from boresight.chain import ecef_from_det, intrinsics, projection_centre_ecef
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.sensor import Frames, SensorModel

__all__ = [
    "OrthoGrid",
    "Ortho",
    "OrthoBlock",
    "ortho",
    "ortho_blocks",
    "default_grid",
    "mosaic_blocks",
    "write_cog",
    "STATUS_NAMES",
    "RESAMPLING",
    "declared_nodata",
]

#: the status band's codes
STATUS_NAMES = {
    ORTHO_NONE: "none",
    ORTHO_VISIBLE: "visible",
    ORTHO_OCCLUDED: "occluded",
    ORTHO_OUTSIDE_IMAGE: "outside_image",
    ORTHO_BEYOND_RANGE: "beyond_range",
    ORTHO_NO_TERRAIN: "no_terrain",
}
RESAMPLING = {"nearest": 0, "bilinear": 1, "cubic": 2}
#: lattice of the exact PROJ transform: nodes every LATTICE_STEP output pixels, or closer so that they are at
#: most LATTICE_M apart on the ground (bilinear between them: ≤ 0.1 mm from PROJ, tests/test_ortho.py)
LATTICE_STEP = 16
LATTICE_M = 50.0


def lattice_step(resolution_m: float) -> int:
    """Output pixels between lattice nodes for a grid of this resolution."""
    return int(min(LATTICE_STEP, max(1, math.floor(LATTICE_M / resolution_m))))


#: default processing block, output pixels a side
BLOCK = 1024
# refraction table: nodes in nadir angle, in height (at most this spacing, m), in azimuth
_TABLE_NADIR_NODES = 257
_TABLE_H_STEP_M = 100.0
_TABLE_AZ_NODES = 5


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


@dataclass
class OrthoBlock:
    """One block of an ortho: ``data`` (bands, rows, cols), ``status`` (rows, cols, uint8),
    ``gsd_m`` (rows, cols: ground sample distance of the image there, m; inf where not visible), and the
    image position ``u, v`` of each ground point (NaN where behind the camera or without terrain)."""

    row0: int
    col0: int
    data: np.ndarray
    status: np.ndarray
    gsd_m: np.ndarray
    u: np.ndarray
    v: np.ndarray


@dataclass
class Ortho:
    """An orthorectified frame (:func:`ortho`).

    Attributes
    ----------
    data : ndarray, shape (bands, rows, cols)
        The image resampled on the grid, the input's dtype; ``nodata`` where not visible.
    status : ndarray of uint8, shape (rows, cols)
        :data:`STATUS_NAMES` codes: 1 visible, 2 occluded by terrain, 3 outside the image, 4 beyond
        ``max_range_m`` or the horizon, 5 no terrain (DEM void or outside the DEM at the point, or a void on
        its line of sight: visibility unknown).
    gsd_m : ndarray of float32
        Ground sample distance of the image at each visible output pixel, m.
    u, v : ndarray
        Image position of every output pixel's ground point.
    grid : OrthoGrid
    nodata : float
    """

    data: np.ndarray
    status: np.ndarray
    gsd_m: np.ndarray
    u: np.ndarray
    v: np.ndarray
    grid: OrthoGrid
    nodata: float

    @property
    def transform(self):
        return self.grid.transform

    @property
    def crs(self) -> str:
        return self.grid.crs

    @property
    def mask(self) -> np.ndarray:
        """True where the output holds image data (status visible)."""
        return self.status == ORTHO_VISIBLE


@dataclass
class _Geometry:
    """Everything the kernels need of one frame, computed once."""

    centre: np.ndarray
    rt: np.ndarray
    axes: np.ndarray
    intr: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    lat: float
    h_cam: float
    n_geoid: float
    atm: object
    table_cache: dict = field(default_factory=dict)


def _single_frame(frame: Frames) -> Frames:
    if len(frame) != 1:
        raise InputError(f"ortho: one frame (pose) at a time, got {len(frame)} rows")
    return frame


def _geometry(sensor: SensorModel, frame: Frames, refraction) -> _Geometry:
    from boresight.chain import row_status
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.geoid import egm96

    frame = _single_frame(frame)
    if row_status(frame, check_pixels=False)[0] != st.OK:
        raise InputError(
            "ortho: the frame's pose or gimbal angles are invalid (NaN or out of range)"
        )
    centre = projection_centre_ecef(sensor, frame)[0]
    rt = np.ascontiguousarray(ecef_from_det(sensor, frame)[0].T)
    lat, lon, h_cam = (float(a[0]) for a in ecef2geodetic(centre[None]))
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    axes = np.array([[-cl * co, -cl * so, -sl], [-sl * co, -sl * so, cl], [-so, co, 0.0]])
    f_u, f_v, c_u, c_v = intrinsics(sensor, frame)
    intr = np.array([float(np.ravel(f_u)[0]), float(np.ravel(f_v)[0]), c_u, c_v, h_cam])
    n_geoid = float(np.nan_to_num(egm96().undulation(np.array([lat]), np.array([lon]))[0]))
    cam = sensor.camera
    return _Geometry(
        centre=centre,
        rt=rt,
        axes=axes,
        intr=intr,
        dist=np.asarray(cam.distortion, dtype=float),
        width=cam.width_px,
        height=cam.height_px,
        lat=lat,
        h_cam=h_cam,
        n_geoid=n_geoid,
        atm=refraction,
    )


def _refraction_table(g: _Geometry, c2_rng, h_rng, cn_rng):
    """Deviation (apparent − true nadir angle) on a regular grid of (cos 2·azimuth, height, cos nadir angle)
    spanning the ranges, for :func:`boresight._ortho_kernel.project_kernel`."""
    from boresight.refraction import msl_sphere, true_to_apparent

    def nodes(lo, hi, n):
        if hi - lo < 1e-12:
            return np.array([lo]), lo, 1.0
        return np.linspace(lo, hi, n), lo, (hi - lo) / (n - 1)

    c2, c0, dc = nodes(max(c2_rng[0], -1.0), min(c2_rng[1], 1.0), _TABLE_AZ_NODES)
    n_h = int(min(64, max(2, math.ceil((h_rng[1] - h_rng[0]) / _TABLE_H_STEP_M) + 1)))
    hh, h0, dh = nodes(*h_rng, n_h)
    lo, hi = max(cn_rng[0], 0.0), min(cn_rng[1], 1.0)
    if hi - lo < 1e-12:
        lo, hi = lo - 1e-9, hi + 1e-9
    cn, k0, dk = nodes(lo, hi, _TABLE_NADIR_NODES)
    C2, H_, K_ = np.meshgrid(c2, hh, cn, indexing="ij")
    azimuth = 0.5 * np.arccos(np.clip(C2, -1.0, 1.0))
    nadir = np.arccos(np.clip(K_, -1.0, 1.0))
    radius, h0_msl, ht_msl = msl_sphere(
        np.full(C2.shape, g.lat), azimuth, np.full(C2.shape, g.h_cam), H_, g.n_geoid
    )
    app = true_to_apparent(g.atm, radius, h0_msl, nadir, ht_msl)
    return np.ascontiguousarray(app - nadir), np.array([c0, dc, h0, dh, k0, dk])


def _lattice(grid: OrthoGrid, transformer, row0, col0, rows, cols, step):
    """lat/lon (rad) of the lattice nodes every *step* pixels covering the block (PROJ, exact)."""
    nr = -(-(rows - 1) // step) + 1 if rows > 1 else 2
    nc = -(-(cols - 1) // step) + 1 if cols > 1 else 2
    rr = row0 + 0.5 + step * np.arange(nr, dtype=float)
    cc = col0 + 0.5 + step * np.arange(nc, dtype=float)
    C, R = np.meshgrid(cc, rr)
    t = grid.transform
    x = t.c + t.a * C + t.b * R
    y = t.f + t.d * C + t.e * R
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lon, lat = transformer.transform(x, y)
    lon = np.asarray(lon, dtype=float)
    lat = np.asarray(lat, dtype=float)
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))):
        raise InputError(f"ortho grid: CRS {grid.crs} cannot express some of the block's pixels")
    ref = lon[0, 0]
    lon = ref + np.mod(lon - ref + 180.0, 360.0) - 180.0
    return np.radians(lat), np.radians(lon)


def _transformer(crs):
    import pyproj

    try:
        return pyproj.Transformer.from_crs(
            pyproj.CRS.from_user_input(crs), "EPSG:4326", always_xy=True
        )
    except pyproj.exceptions.CRSError as exc:
        raise InputError(f"--crs {crs!r}: {exc}") from None


def _ground(grid, transformer, dem, height, row0, col0, rows, cols):
    """(lat, lon, h, ok) of the block's pixel centres, flat arrays, and the lattice (lat, lon nodes)."""
    step = lattice_step(max(grid.ground_resolution))
    lat_n, lon_n = _lattice(grid, transformer, row0, col0, rows, cols, step)
    n = rows * cols
    lat = np.empty(n)
    lon = np.empty(n)
    lattice_kernel(lat_n, lon_n, float(step), 0, 0, rows, cols, lat, lon)
    if dem is not None:
        h, s = dem.height(lat, lon)
        ok = s == st.OK
    else:
        h = np.full(n, float(height))
        ok = np.ones(n, dtype=bool)
    return lat, lon, h, ok, (lat_n, lon_n)


def _view_angles(g: _Geometry, chord):
    """(cos nadir angle, cos 2·azimuth) of unit chords at the projection centre."""
    cn = chord @ g.axes[0]
    north, east = chord @ g.axes[1], chord @ g.axes[2]
    hz = north * north + east * east
    with np.errstate(invalid="ignore", divide="ignore"):
        c2 = np.where(hz > 0, (north * north - east * east) / hz, 1.0)
    return cn, c2


def _chords(g: _Geometry, lat, lon, h):
    from boresight.geodesy import geodetic2ecef

    rel = geodetic2ecef(lat, lon, h) - g.centre
    return rel / np.linalg.norm(rel, axis=-1, keepdims=True)


def _pad(lo, hi, frac=1e-3, eps=1e-7):
    span = hi - lo
    return lo - frac * span - eps, hi + frac * span + eps


def _block_table(g: _Geometry, lat_n, lon_n, h_rng):
    """The refraction table of a block: its (cos 2·azimuth, cos nadir) span from the lattice nodes at the
    block's lowest and highest ground, padded; points that still fall outside make :func:`_project_block`
    widen it."""
    lat = np.concatenate([lat_n.ravel()] * 2)
    lon = np.concatenate([lon_n.ravel()] * 2)
    h = np.repeat(np.asarray(h_rng, dtype=float), lat_n.size)
    cn, c2 = _view_angles(g, _chords(g, lat, lon, h))
    return (float(c2.min()), float(c2.max())), (float(cn.min()), float(cn.max()))


def _project_block(g: _Geometry, lat, lon, h, ok, max_range_m, dem, lattice, shape, occlusion):
    """(u, v, status) of the block's ground points (*shape*: rows, cols); occlusion tested against *dem*."""
    n = lat.shape[0]
    u = np.empty(n)
    v = np.empty(n)
    chord = np.empty((n, 3))
    rng = np.empty(n)
    status = np.empty(n, dtype=np.uint8)
    max_r = np.inf if max_range_m is None else float(max_range_m)
    args = (lat, lon, h, ok, g.centre, g.rt, g.axes, g.intr, g.dist, g.width, g.height, max_r)
    outs = (u, v, chord, rng, status)
    if g.atm is None:
        table = (np.zeros((1, 1, 2)), np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0]))
        project_kernel(*args, *table, False, *outs)
    else:
        hv = h[ok]
        h_rng = (float(hv.min()), float(hv.max())) if hv.size else (0.0, 0.0)
        c2_rng, cn_rng = _block_table(g, *lattice, h_rng)
        for _ in range(3):
            table = _refraction_table(g, _pad(*c2_rng), _pad(*h_rng, eps=1e-3), _pad(*cn_rng))
            project_kernel(*args, *table, True, *outs)
            miss = status == TABLE_MISS
            if not np.any(miss):
                break
            cn, c2 = _view_angles(g, chord[miss])
            c2_rng = (min(c2_rng[0], float(c2.min())), max(c2_rng[1], float(c2.max())))
            cn_rng = (min(cn_rng[0], float(cn.min())), max(cn_rng[1], float(cn.max())))
        else:
            raise RuntimeError("ortho: the refraction table does not cover the block")
    if dem is not None:
        _occlusion(g, chord, rng, dem, status, shape, occlusion)
    return u, v, status


def _march(g: _Geometry, chord, rng, dem, idx, status):
    """First-hit march of the chords *idx*: occluded where the terrain is met more than 1 m (or 1e-5 of the
    range) before the point; no_terrain where a void lies on the line of sight (visibility unknown)."""
    from boresight.terrain import intersect_dem

    if idx.size == 0:
        return
    centre = np.ascontiguousarray(np.broadcast_to(g.centre, (idx.size, 3)))
    hit = intersect_dem(centre, chord[idx], dem)
    d = rng[idx]
    before = hit.t < d - np.maximum(1.0, 1e-5 * d)
    status[idx[(hit.status == st.OK) & before]] = ORTHO_OCCLUDED
    status[idx[hit.status == st.NODATA]] = ORTHO_NO_TERRAIN


#: occlusion tests: every visible pixel marched, or the 2-pixel lattice marched and the rest filled where
#: their cell's samples agree (docs/ortho.md)
OCCLUSION = ("sampled", "exact")


def _occlusion(g: _Geometry, chord, rng, dem, status, shape, mode: str):
    """Occlusion of the block's visible pixels (*status* updated in place).

    ``exact``: every pixel's chord is marched.  ``sampled``: the pixels of every other row and column (and the
    last ones) are marched; a pixel between them takes their class where the (up to four) samples of its cell
    all agree and are visible or occluded, and is marched otherwise.  A pixel given the wrong class is then
    always next to a pixel of the other class (the sample it was given the class of): it is within one output
    pixel of a visibility boundary, the tolerance tests/test_ortho.py checks against a brute-force march.
    """
    vis = status == ORTHO_VISIBLE
    rows, cols = shape
    if mode == "exact" or rows < 3 or cols < 3:
        _march(g, chord, rng, dem, np.flatnonzero(vis), status)
        return
    r_s = np.zeros(rows, dtype=bool)
    r_s[::2] = True
    r_s[-1] = True
    c_s = np.zeros(cols, dtype=bool)
    c_s[::2] = True
    c_s[-1] = True
    sample = vis.reshape(rows, cols) & r_s[:, None] & c_s[None, :]
    _march(g, chord, rng, dem, np.flatnonzero(sample), status)
    # in place on the samples' results (the kernel reads only sample pixels, which it does not change)
    march = np.empty(status.shape[0], dtype=bool)
    fill_from_samples_kernel(status, rows, cols, ORTHO_VISIBLE, ORTHO_OCCLUDED, march)
    _march(g, chord, rng, dem, np.flatnonzero(march), status)


def _gsd(u, v, status, res_x, res_y):
    """Ground sample distance (m) per output pixel from the image-position gradient over the grid."""
    with np.errstate(invalid="ignore", divide="ignore"):
        du_dr, du_dc = np.gradient(u) if min(u.shape) > 1 else (np.full_like(u, np.nan),) * 2
        dv_dr, dv_dc = np.gradient(v) if min(v.shape) > 1 else (np.full_like(v, np.nan),) * 2
        det = np.abs(du_dc * dv_dr - du_dr * dv_dc) / (res_x * res_y)
        gsd = 1.0 / np.sqrt(det)
    gsd = np.where(np.isfinite(gsd), gsd, 1e30)
    return np.where(status == ORTHO_VISIBLE, gsd, np.inf).astype(np.float32)


def _dtype_range(dtype):
    dtype = np.dtype(dtype)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return float(info.min), float(info.max)
    return -np.inf, np.inf


def default_nodata(dtype) -> float:
    """The fill of pixels without data: NaN for floating-point images, 0 for integer ones."""
    return math.nan if np.issubdtype(np.dtype(dtype), np.floating) else 0.0


def declared_nodata(dtype, nodata: float | None = None) -> float | None:
    """The no-data value a COG declares: *nodata* where the user gave one, NaN for floating-point images and
    None for integer ones — black is data, so their empty pixels are told by the dataset's mask (the status
    band's ``visible``), not by a value."""
    if nodata is not None:
        return float(nodata)
    return math.nan if np.issubdtype(np.dtype(dtype), np.floating) else None


class _Block(NamedTuple):
    """One output block's ground: pixel centres' (lat, lon, h, terrain ok) and the PROJ lattice, its shape."""

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    ok: np.ndarray
    lattice: tuple
    rows: int
    cols: int


class _Spec(NamedTuple):
    """How a frame is resampled onto a block."""

    method: int
    lo: float
    hi: float
    nodata: float
    max_range_m: float | None
    occlusion: str


def _frame_block(g, image, b: _Block, dem, spec: _Spec):
    """One frame on one block: (data (bands, rows, cols), status, u, v)."""
    rows, cols = b.rows, b.cols
    u, v, status = _project_block(
        g, b.lat, b.lon, b.h, b.ok, spec.max_range_m, dem, b.lattice, (rows, cols), spec.occlusion
    )
    out = np.empty((image.shape[0], rows * cols), dtype=np.float64)
    out[:] = spec.nodata
    resample_kernel(image, u, v, status == ORTHO_VISIBLE, spec.method, spec.lo, spec.hi, out)
    if np.issubdtype(image.dtype, np.integer):
        out = np.rint(out)
    data = out.astype(image.dtype).reshape(image.shape[0], rows, cols)
    return data, status.reshape(rows, cols), u.reshape(rows, cols), v.reshape(rows, cols)


def _check_options(dem, height, resampling, max_range_m, occlusion="sampled"):
    _check_surface(dem, height)
    if occlusion not in OCCLUSION:
        raise InputError(f"occlusion {occlusion!r}: expected one of {', '.join(OCCLUSION)}")
    if resampling not in RESAMPLING:
        raise InputError(f"resampling {resampling!r}: expected one of {', '.join(RESAMPLING)}")
    if max_range_m is not None and not (math.isfinite(max_range_m) and max_range_m > 0):
        raise InputError(f"max_range_m={max_range_m!r}: expected a positive number of metres")


def ortho_blocks(
    sensor: SensorModel,
    frame: Frames,
    image: np.ndarray,
    grid: OrthoGrid,
    dem=None,
    height: float | None = None,
    resampling: str = "bilinear",
    refraction=REFRACTION,
    max_range_m: float | None = None,
    nodata: float | None = None,
    block: int = BLOCK,
    with_gsd: bool = True,
    occlusion: str = "sampled",
) -> Iterator[OrthoBlock]:
    """:func:`ortho` block by block (see there); yields :class:`OrthoBlock` in row-major order.
    ``with_gsd=False`` skips the ground sample distance (``gsd_m`` is then all inf)."""
    refraction = atmosphere(refraction)
    image = check_image(sensor, image)
    _check_options(dem, height, resampling, max_range_m, occlusion)
    g = _geometry(sensor, frame, refraction)
    transformer = _transformer(grid.crs)
    nodata = default_nodata(image.dtype) if nodata is None else float(nodata)
    lo, hi = _dtype_range(image.dtype)
    spec = _Spec(RESAMPLING[resampling], lo, hi, nodata, max_range_m, occlusion)
    res_x, res_y = grid.ground_resolution
    for row0, col0, rows, cols in grid.windows(block):
        lat, lon, h, ok, lattice = _ground(grid, transformer, dem, height, row0, col0, rows, cols)
        block_ = _Block(lat, lon, h, ok, lattice, rows, cols)
        data, status, u, v = _frame_block(g, image, block_, dem, spec)
        gsd = (
            _gsd(u, v, status, res_x, res_y)
            if with_gsd
            else np.full(status.shape, np.inf, np.float32)
        )
        yield OrthoBlock(row0, col0, data, status, gsd, u, v)


@dataclass
class MosaicBlock:
    """One block of a mosaic: ``data`` (bands, rows, cols), ``status`` (the best any frame gives: visible,
    else occluded, no_terrain, beyond_range, outside_image), ``source`` (1-based index of the frame whose
    pixel was taken, 0 where none), ``gsd_m``."""

    row0: int
    col0: int
    data: np.ndarray
    status: np.ndarray
    source: np.ndarray
    gsd_m: np.ndarray


# preference among the reasons for no data: a pixel any frame saw occluded is occluded
_REASON_RANK = {
    ORTHO_OCCLUDED: 4,
    ORTHO_NO_TERRAIN: 3,
    ORTHO_BEYOND_RANGE: 2,
    ORTHO_OUTSIDE_IMAGE: 1,
}


def _grid_bbox(grid: OrthoGrid, lat, lon, pad: float = 0.1):
    """(row0, row1, col0, col1) of points (rad) in grid pixels, padded by *pad* of the box."""
    import pyproj

    fwd = pyproj.Transformer.from_crs(
        "EPSG:4326", pyproj.CRS.from_user_input(grid.crs), always_xy=True
    )
    x, y = fwd.transform(np.degrees(lon), np.degrees(lat))
    t = grid.transform
    det = t.a * t.e - t.b * t.d
    dx, dy = np.asarray(x) - t.c, np.asarray(y) - t.f
    c = (t.e * dx - t.b * dy) / det
    r = (-t.d * dx + t.a * dy) / det
    r0, r1, c0, c1 = np.nanmin(r), np.nanmax(r), np.nanmin(c), np.nanmax(c)
    dr, dc = pad * (r1 - r0) + 2, pad * (c1 - c0) + 2
    return r0 - dr, r1 + dr, c0 - dc, c1 + dc


def mosaic_blocks(
    sensor: SensorModel,
    frames: Iterable[tuple[Frames, object]],
    grid: OrthoGrid,
    dem=None,
    height: float | None = None,
    resampling: str = "bilinear",
    refraction=REFRACTION,
    max_range_m: float | None = None,
    nodata: float | None = None,
    block: int = BLOCK,
    occlusion: str = "sampled",
) -> Iterator[MosaicBlock]:
    """Many frames onto one grid: per output pixel, of the frames that see the ground there (status
    visible), the one with the smallest ground sample distance wins.

    *frames*: (frame, image) pairs; an image may be a callable returning the array (it is then loaded when a
    block first needs it, and kept).  All images must have the same number of bands and dtype.
    """
    refraction = atmosphere(refraction)
    _check_options(dem, height, resampling, max_range_m, occlusion)
    items = list(frames)
    if not items:
        raise InputError("mosaic: no frames")
    geoms, boxes = [], []
    for frame, _ in items:
        geoms.append(_geometry(sensor, frame, refraction))
        u, v, lat, lon = footprint(sensor, frame, dem, height, refraction, max_range_m)
        complete = lat.size == 65 * 65 or max_range_m is not None
        boxes.append(_grid_bbox(grid, lat, lon) if complete and lat.size else None)
    images: dict[int, np.ndarray] = {}

    def image_of(k):
        if k not in images:
            img = items[k][1]
            img = img() if callable(img) else img
            images[k] = check_image(sensor, img)
        return images[k]

    first = image_of(0)
    bands, dtype = first.shape[0], first.dtype
    nodata = default_nodata(dtype) if nodata is None else float(nodata)
    lo, hi = _dtype_range(dtype)
    spec = _Spec(RESAMPLING[resampling], lo, hi, nodata, max_range_m, occlusion)
    transformer = _transformer(grid.crs)
    res_x, res_y = grid.ground_resolution
    for row0, col0, rows, cols in grid.windows(block):
        lat, lon, h, ok, lattice = _ground(grid, transformer, dem, height, row0, col0, rows, cols)
        block_ = _Block(lat, lon, h, ok, lattice, rows, cols)
        data = np.full((bands, rows, cols), nodata, dtype=dtype)
        status = np.full((rows, cols), ORTHO_OUTSIDE_IMAGE, dtype=np.uint8)
        source = np.zeros((rows, cols), dtype=np.int64)
        best = np.full((rows, cols), np.inf, dtype=np.float32)
        for k, g in enumerate(geoms):
            box = boxes[k]
            if box is not None and (
                box[1] < row0 or box[0] > row0 + rows or box[3] < col0 or box[2] > col0 + cols
            ):
                continue
            img = image_of(k)
            if img.shape[0] != bands or img.dtype != dtype:
                raise InputError(
                    f"mosaic: frame {k + 1}'s image has {img.shape[0]} band(s) of {img.dtype}, the first "
                    f"{bands} of {dtype}: a mosaic needs them alike"
                )
            d, s_, u, v = _frame_block(g, img, block_, dem, spec)
            gsd = _gsd(u, v, s_, res_x, res_y)
            win = (s_ == ORTHO_VISIBLE) & (gsd < best)
            data[:, win] = d[:, win]
            best[win] = gsd[win]
            source[win] = k + 1
            keep = (status != ORTHO_VISIBLE) & (_rank(s_) > _rank(status))
            status[keep] = s_[keep]
            status[win] = ORTHO_VISIBLE
        yield MosaicBlock(row0, col0, data, status, source, best)


def _rank(status):
    table = np.zeros(256, dtype=np.int8)
    for code, r in _REASON_RANK.items():
        table[code] = r
    table[ORTHO_VISIBLE] = 9
    return table[status]


def write_cog(
    path,
    blocks: Iterable,
    grid: OrthoGrid,
    bands: int,
    dtype,
    nodata: float,
    tags=None,
    band_names=(),
    extra=("status",),
):
    """Write blocks (:class:`OrthoBlock` or :class:`MosaicBlock`) as a Cloud-Optimized GeoTIFF at *path*.

    *nodata* is declared on every band; None (integer images by default, :func:`declared_nodata`) declares
    none and writes a per-dataset mask instead, valid where the status is ``visible``.  The grid's pixel size
    (on the ground and in CRS units, :meth:`OrthoGrid.tags`) goes into the tags.

    Bands: the image's, then one per name in *extra* (``status``; ``source`` for a mosaic), all in *dtype*
    (the caller widens it where the extra bands would not fit).  The blocks go to a tiled GeoTIFF beside *path*, which GDAL's
    COG driver then copies (DEFLATE, 512-pixel tiles, overviews by nearest neighbour so that the status
    codes stay codes); the result replaces *path* atomically.  Memory: one block plus GDAL's cache (256 MB).
    """
    import rasterio
    from rasterio.enums import ColorInterp
    import rasterio.shutil
    from rasterio.windows import Window

    from boresight.io.atomic import atomic_path

    out_dtype = np.dtype(dtype)
    target = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(target))
    fd, stage = tempfile.mkstemp(
        prefix=f".{os.path.basename(target)}.stage-", suffix=".tif", dir=directory
    )
    os.close(fd)
    count = bands + len(extra)
    names = list(band_names)[:bands]
    names += [f"band_{i + 1}" for i in range(len(names), bands)] + list(extra)
    interp = _colorinterp(names[:bands]) + [ColorInterp.undefined] * len(extra)
    rgb = {"PHOTOMETRIC": "RGB", "ALPHA": "UNSPECIFIED"} if ColorInterp.red in interp else {}
    try:
        with rasterio.Env(GDAL_CACHEMAX=256, GDAL_TIFF_INTERNAL_MASK=True):
            profile = dict(
                driver="GTiff",
                width=grid.width,
                height=grid.height,
                count=count,
                dtype=out_dtype.name,
                crs=grid.crs,
                transform=grid.transform,
                tiled=True,
                blockxsize=512,
                blockysize=512,
                BIGTIFF="IF_SAFER",
                **rgb,
            )
            if nodata is not None:
                profile["nodata"] = nodata
            with rasterio.open(stage, "w", **profile) as dst:
                for b in blocks:
                    rows, cols = b.status.shape
                    win = Window(b.col0, b.row0, cols, rows)
                    dst.write(
                        b.data.astype(out_dtype, copy=False),
                        indexes=list(range(1, bands + 1)),
                        window=win,
                    )
                    for k, name in enumerate(extra):
                        dst.write(getattr(b, name).astype(out_dtype), bands + 1 + k, window=win)
                    if nodata is None:
                        dst.write_mask(
                            np.where(b.status == ORTHO_VISIBLE, 255, 0).astype(np.uint8), window=win
                        )
                for k, name in enumerate(names):
                    dst.set_band_description(k + 1, name)
                dst.colorinterp = interp
                dst.update_tags(**{**grid.tags(), **(tags or {})})
                for k, name in enumerate(extra):
                    dst.update_tags(bands + 1 + k, ROLE=name)
            with atomic_path(target) as tmp:
                rasterio.shutil.copy(
                    stage,
                    tmp,
                    driver="COG",
                    COMPRESS="DEFLATE",
                    BLOCKSIZE=512,
                    OVERVIEW_RESAMPLING="NEAREST",
                    BIGTIFF="IF_SAFER",
                    NUM_THREADS="ALL_CPUS",
                )
    finally:
        with contextlib.suppress(OSError):
            os.unlink(stage)


def _colorinterp(names):
    """Colour interpretation of the image bands: RGB(A) where the names say so, else gray / undefined."""
    from rasterio.enums import ColorInterp

    known = {c.name: c for c in ColorInterp}
    if len(set(names)) == len(names) and all(n in known for n in names):
        return [known[n] for n in names]
    return [ColorInterp.gray] + [ColorInterp.undefined] * (len(names) - 1)


def ortho(
    sensor: SensorModel,
    frame: Frames,
    image,
    dem=None,
    height: float | None = None,
    grid: OrthoGrid | None = None,
    resampling: str = "bilinear",
    refraction=REFRACTION,
    max_range_m: float | None = None,
    resolution_m: float | None = None,
    crs: str = "utm",
    nodata: float | None = None,
    occlusion: str = "sampled",
) -> Ortho:
    """Orthorectify one frame.

    Parameters
    ----------
    sensor : SensorModel
    frame : Frames
        One row: the pose and gimbal angles (u, v ignored).
    image : ndarray, shape (bands, rows, cols) or (rows, cols)
        Any dtype; rows × cols must be the sensor's height_px × width_px.
    dem : boresight.terrain.DEM, optional
        The terrain: heights and the occlusion test.  Or *height*: a constant ellipsoidal height, m.
    grid : OrthoGrid, optional
        Default :func:`default_grid` (with *resolution_m*, *crs*, *max_range_m*).
    resampling : {"nearest", "bilinear", "cubic"}
    refraction : boresight.refraction.Atmosphere or None
        The same atmosphere as ``locate``/``project`` (the CLI's default is US-76).
    max_range_m : float, optional
        Ground farther from the camera gets status beyond_range.
    nodata : float, optional
        Value of pixels without data (default NaN for float images, 0 for integers).
    occlusion : {"sampled", "exact"}
        ``exact`` marches every visible pixel's line of sight through the DEM; ``sampled`` (default, 2.4× faster
        on the benchmark frame) marches every other row and column and fills a pixel between them from its
        cell's samples where they agree: a pixel can then be misclassified only next to a visibility boundary
        (within one output pixel, docs/ortho.md).

    Returns
    -------
    Ortho
        The whole grid in memory; for large outputs use :func:`ortho_blocks` / :func:`write_cog`.

    Examples
    --------
    >>> import numpy as np, boresight as bs
    >>> sensor = bs.SensorModel(bs.Camera.from_focal_mm(64, 48, 50.0, 10.0), "roll-pitch")
    >>> frame = bs.Frames.from_degrees(34.0, 108.0, 3000.0, 0.0, 0.0, 0.0, [-60.0, 0.0], 0.0, 0.0)
    >>> img = np.arange(64 * 48, dtype=np.float32).reshape(1, 48, 64)
    >>> o = bs.ortho(sensor, frame, img, height=0.0)
    >>> o.grid.crs, o.data.shape[0], bool(o.mask.any())
    ('EPSG:32649', 1, True)
    """
    refraction = atmosphere(refraction)
    image = check_image(sensor, image)
    if grid is None:
        grid = default_grid(
            sensor,
            frame,
            dem=dem,
            height=height,
            resolution_m=resolution_m,
            crs=crs,
            max_range_m=max_range_m,
            refraction=refraction,
        )
    nodata = default_nodata(image.dtype) if nodata is None else float(nodata)
    data = np.empty((image.shape[0], grid.height, grid.width), dtype=image.dtype)
    status = np.empty((grid.height, grid.width), dtype=np.uint8)
    gsd = np.empty((grid.height, grid.width), dtype=np.float32)
    u = np.empty((grid.height, grid.width))
    v = np.empty((grid.height, grid.width))
    for b in ortho_blocks(
        sensor,
        frame,
        image,
        grid,
        dem,
        height,
        resampling,
        refraction,
        max_range_m,
        nodata,
        occlusion=occlusion,
    ):
        r = slice(b.row0, b.row0 + b.status.shape[0])
        c = slice(b.col0, b.col0 + b.status.shape[1])
        data[:, r, c] = b.data
        status[r, c] = b.status
        gsd[r, c] = b.gsd_m
        u[r, c] = b.u
        v[r, c] = b.v
    return Ortho(data, status, gsd, u, v, grid, nodata)


def check_image(sensor: SensorModel, image) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[None]
    if image.ndim != 3:
        raise InputError(f"image: expected (bands, rows, cols), got shape {image.shape}")
    cam = sensor.camera
    if image.shape[1:] != (cam.height_px, cam.width_px):
        raise InputError(
            f"image: {image.shape[2]} × {image.shape[1]} px, but the sensor's camera is "
            f"{cam.width_px} × {cam.height_px} px (width_px × height_px)"
        )
    if image.dtype.kind not in "uif" or image.dtype.itemsize > 8:
        raise InputError(f"image: data type {image.dtype} is not supported (integers or floats)")
    return np.ascontiguousarray(image)


def _check_surface(dem, height):
    if (dem is None) == (height is None):
        raise InputError("ortho: give exactly one of a DEM or a constant height")
    if height is not None and not (math.isfinite(height) and -12_000 <= height <= 10_000):
        raise InputError(f"height={height!r}: expected an ellipsoidal height in [-12000, 10000] m")


def utm_crs(lat_deg: float, lon_deg: float) -> str:
    """The WGS 84 UTM zone (EPSG:326zz north, 327zz south) of a point (standard 6° zones)."""
    zone = int(math.floor(((lon_deg + 180.0) % 360.0) / 6.0)) + 1
    zone = min(max(zone, 1), 60)
    return f"EPSG:{32600 + zone if lat_deg >= 0 else 32700 + zone}"


def _surface_points(sensor, frame, u, v, dem, height, refraction):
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
    loc = _surface_points(sensor, frame, u + du, v + dv, dem, height, refraction)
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
    loc = _surface_points(sensor, frame, u, v, dem, height, refraction)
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
        return text + (
            f"; the frame looks at {d(lat.min()):.4f}…{d(lat.max()):.4f}° N, "
            f"{d(lon.min()):.4f}…{d(lon.max()):.4f}° E (on the DEM's mean height, {dem.h_mean:.0f} m)"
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
    _check_surface(dem, height)
    frame = _single_frame(frame)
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
