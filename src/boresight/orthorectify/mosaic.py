"""Many frames onto one grid: per pixel the frame that sees the ground best (smallest GSD)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from boresight._ortho_kernel import (
    ORTHO_BEYOND_RANGE,
    ORTHO_NO_TERRAIN,
    ORTHO_OCCLUDED,
    ORTHO_OUTSIDE_IMAGE,
    ORTHO_VISIBLE,
)
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.orthorectify.geometry import block_ground, frame_geometry, to_wgs84
from boresight.orthorectify.grid import BLOCK, OrthoGrid, footprint
from boresight.orthorectify.resample import (
    RESAMPLING,
    BlockGround,
    ResampleSpec,
    check_image,
    check_options,
    default_nodata,
    dtype_range,
    frame_block,
    gsd_from_positions,
)
from boresight.sensor import Frames, SensorModel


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


def grid_bbox(grid: OrthoGrid, lat, lon, pad: float = 0.1):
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
    check_options(dem, height, resampling, max_range_m, occlusion)
    items = list(frames)
    if not items:
        raise InputError("mosaic: no frames")
    geoms, boxes = [], []
    for frame, _ in items:
        geoms.append(frame_geometry(sensor, frame, refraction))
        u, v, lat, lon = footprint(sensor, frame, dem, height, refraction, max_range_m)
        complete = lat.size == 65 * 65 or max_range_m is not None
        boxes.append(grid_bbox(grid, lat, lon) if complete and lat.size else None)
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
    lo, hi = dtype_range(dtype)
    spec = ResampleSpec(RESAMPLING[resampling], lo, hi, nodata, max_range_m, occlusion)
    transformer = to_wgs84(grid.crs)
    res_x, res_y = grid.ground_resolution
    for row0, col0, rows, cols in grid.windows(block):
        lat, lon, h, ok, lattice = block_ground(
            grid, transformer, dem, height, row0, col0, rows, cols
        )
        block_ = BlockGround(lat, lon, h, ok, lattice, rows, cols)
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
            d, s_, u, v = frame_block(g, img, block_, dem, spec)
            gsd = gsd_from_positions(u, v, s_, res_x, res_y)
            win = (s_ == ORTHO_VISIBLE) & (gsd < best)
            data[:, win] = d[:, win]
            best[win] = gsd[win]
            source[win] = k + 1
            keep = (status != ORTHO_VISIBLE) & (status_rank(s_) > status_rank(status))
            status[keep] = s_[keep]
            status[win] = ORTHO_VISIBLE
        yield MosaicBlock(row0, col0, data, status, source, best)


def status_rank(status):
    table = np.zeros(256, dtype=np.int8)
    for code, r in _REASON_RANK.items():
        table[code] = r
    table[ORTHO_VISIBLE] = 9
    return table[status]
