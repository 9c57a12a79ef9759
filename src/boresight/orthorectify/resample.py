"""One frame onto the grid, block by block: the image resampled at the projected positions, the status band, the GSD; no-data rules."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

from boresight._ortho_kernel import (
    ORTHO_BEYOND_RANGE,
    ORTHO_NO_TERRAIN,
    ORTHO_NONE,
    ORTHO_OCCLUDED,
    ORTHO_OUTSIDE_IMAGE,
    ORTHO_VISIBLE,
    resample_kernel,
)
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.orthorectify.geometry import block_ground, frame_geometry, project_block, to_wgs84
from boresight.orthorectify.grid import BLOCK, OrthoGrid, check_surface, default_grid
from boresight.orthorectify.occlusion import OCCLUSION
from boresight.sensor import Frames, SensorModel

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


def gsd_from_positions(u, v, status, res_x, res_y):
    """Ground sample distance (m) per output pixel from the image-position gradient over the grid."""
    with np.errstate(invalid="ignore", divide="ignore"):
        du_dr, du_dc = np.gradient(u) if min(u.shape) > 1 else (np.full_like(u, np.nan),) * 2
        dv_dr, dv_dc = np.gradient(v) if min(v.shape) > 1 else (np.full_like(v, np.nan),) * 2
        det = np.abs(du_dc * dv_dr - du_dr * dv_dc) / (res_x * res_y)
        gsd = 1.0 / np.sqrt(det)
    gsd = np.where(np.isfinite(gsd), gsd, 1e30)
    return np.where(status == ORTHO_VISIBLE, gsd, np.inf).astype(np.float32)


def dtype_range(dtype):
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


class BlockGround(NamedTuple):
    """One output block's ground: pixel centres' (lat, lon, h, terrain ok) and the PROJ lattice, its shape."""

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    ok: np.ndarray
    lattice: tuple
    rows: int
    cols: int


class ResampleSpec(NamedTuple):
    """How a frame is resampled onto a block."""

    method: int
    lo: float
    hi: float
    nodata: float
    max_range_m: float | None
    occlusion: str


def frame_block(g, image, b: BlockGround, dem, spec: ResampleSpec):
    """One frame on one block: (data (bands, rows, cols), status, u, v)."""
    rows, cols = b.rows, b.cols
    u, v, status = project_block(
        g, b.lat, b.lon, b.h, b.ok, spec.max_range_m, dem, b.lattice, (rows, cols), spec.occlusion
    )
    out = np.empty((image.shape[0], rows * cols), dtype=np.float64)
    out[:] = spec.nodata
    resample_kernel(image, u, v, status == ORTHO_VISIBLE, spec.method, spec.lo, spec.hi, out)
    if np.issubdtype(image.dtype, np.integer):
        out = np.rint(out)
    data = out.astype(image.dtype).reshape(image.shape[0], rows, cols)
    return data, status.reshape(rows, cols), u.reshape(rows, cols), v.reshape(rows, cols)


def check_options(dem, height, resampling, max_range_m, occlusion="sampled"):
    check_surface(dem, height)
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
    check_options(dem, height, resampling, max_range_m, occlusion)
    g = frame_geometry(sensor, frame, refraction)
    transformer = to_wgs84(grid.crs)
    nodata = default_nodata(image.dtype) if nodata is None else float(nodata)
    lo, hi = dtype_range(image.dtype)
    spec = ResampleSpec(RESAMPLING[resampling], lo, hi, nodata, max_range_m, occlusion)
    res_x, res_y = grid.ground_resolution
    for row0, col0, rows, cols in grid.windows(block):
        lat, lon, h, ok, lattice = block_ground(
            grid, transformer, dem, height, row0, col0, rows, cols
        )
        block_ = BlockGround(lat, lon, h, ok, lattice, rows, cols)
        data, status, u, v = frame_block(g, image, block_, dem, spec)
        gsd = (
            gsd_from_positions(u, v, status, res_x, res_y)
            if with_gsd
            else np.full(status.shape, np.inf, np.float32)
        )
        yield OrthoBlock(row0, col0, data, status, gsd, u, v)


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
