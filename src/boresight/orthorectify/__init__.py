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

The package's modules: :mod:`.grid` (CRS, ground pixel size, extent, the default grid), :mod:`.geometry` (a
frame's inverse-model geometry, the PROJ lattice, a block's ground and its projection), :mod:`.occlusion`
(the first-hit march of the lines of sight), :mod:`.resample` (one frame onto the grid, no-data rules),
:mod:`.mosaic` (many frames), :mod:`.cog` (the COG writer).
"""

from __future__ import annotations

from boresight.orthorectify.cog import write_cog
from boresight.orthorectify.geometry import LATTICE_M, LATTICE_STEP, lattice_step
from boresight.orthorectify.grid import (
    BLOCK,
    SCALE_KEPT,
    OrthoGrid,
    crs_unit,
    default_grid,
    default_resolution,
    dem_and_footprint,
    footprint,
    grid_for,
    metres_per_unit,
    pixel_gsd,
    pixel_size_for,
    utm_crs,
)
from boresight.orthorectify.mosaic import MosaicBlock, mosaic_blocks
from boresight.orthorectify.occlusion import OCCLUSION
from boresight.orthorectify.resample import (
    RESAMPLING,
    STATUS_NAMES,
    Ortho,
    OrthoBlock,
    check_image,
    declared_nodata,
    default_nodata,
    ortho,
    ortho_blocks,
)

__all__ = [
    "write_cog",
    "LATTICE_M",
    "LATTICE_STEP",
    "lattice_step",
    "BLOCK",
    "SCALE_KEPT",
    "OrthoGrid",
    "crs_unit",
    "default_grid",
    "default_resolution",
    "dem_and_footprint",
    "footprint",
    "grid_for",
    "metres_per_unit",
    "pixel_gsd",
    "pixel_size_for",
    "utm_crs",
    "MosaicBlock",
    "mosaic_blocks",
    "OCCLUSION",
    "RESAMPLING",
    "STATUS_NAMES",
    "Ortho",
    "OrthoBlock",
    "check_image",
    "declared_nodata",
    "default_nodata",
    "ortho",
    "ortho_blocks",
]
