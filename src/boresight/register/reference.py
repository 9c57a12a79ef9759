"""A reference orthoimage: any raster rasterio reads, in any CRS, sampled at geodetic points."""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from boresight.errors import InputError

__all__ = ["Reference", "read_reference", "reference_from_array"]


@dataclass(frozen=True)
class Reference:
    """An orthoimage to drape over a DEM (docs/register.md).

    Attributes
    ----------
    data : ndarray, shape (bands, rows, cols), float32
        Pixel values; NaN where the raster has no data.
    transform : affine.Affine
        Pixel (col, row) → map (x, y) of the pixel's upper-left corner (rasterio's convention).
    crs : rasterio.crs.CRS or str
        The raster's CRS (any that PROJ knows).
    band_names : list of str
    ce90_m : float
        The reference's stated horizontal accuracy (CE90, m): where its pixels are on the ground, 90 % within
        this. It goes into each pseudo-GCP's ground σ (``gcp_sigma_horizontal_m``).
    name : str
    """

    data: np.ndarray
    transform: object
    crs: object
    band_names: list
    ce90_m: float = 0.0
    name: str = "array"
    _to_map: object = field(default=None, repr=False, compare=False)
    _geographic: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self):
        data = np.asarray(self.data, dtype=np.float32)
        if data.ndim == 2:
            data = data[None]
        if data.ndim != 3 or min(data.shape[1:]) < 2:
            raise InputError(
                f"reference {self.name}: expected (bands, rows ≥ 2, cols ≥ 2), got {data.shape}"
            )
        if not (math.isfinite(self.ce90_m) and self.ce90_m >= 0):
            raise InputError(f"reference CE90 {self.ce90_m!r}: expected a finite number ≥ 0 (m)")
        object.__setattr__(self, "data", data)
        from pyproj import CRS, Transformer

        crs = CRS.from_user_input(self.crs)
        # geodetic (lon, lat) on WGS-84 → the raster's map coordinates
        t = Transformer.from_crs(CRS.from_epsg(4326), crs, always_xy=True)
        object.__setattr__(self, "_to_map", t)
        object.__setattr__(self, "_geographic", bool(crs.is_geographic))

    @property
    def bands(self) -> int:
        return self.data.shape[0]

    def band_index(self, band) -> int:
        """A band given by 1-based number or by name → its 0-based index."""
        if isinstance(band, str) and not band.isdigit():
            if band not in self.band_names:
                raise InputError(
                    f"reference {self.name}: no band {band!r} (bands: {', '.join(self.band_names)})"
                )
            return self.band_names.index(band)
        k = int(band)
        if not 1 <= k <= self.bands:
            raise InputError(f"reference {self.name}: band {k} not in 1…{self.bands}")
        return k - 1

    def pixel_of(self, lat, lon):
        """(col, row) of geodetic points (rad) in pixel-centre coordinates (0, 0 = the first pixel's centre)."""
        x, y = self._to_map.transform(np.degrees(lon), np.degrees(lat))
        if (
            self._geographic
        ):  # longitudes by whole turns into the raster's own span (0…360°, across ±180°)
            west = self.transform.c + min(0.0, self.transform.a * self.data.shape[2])
            x = west + np.mod(np.asarray(x) - west, 360.0)
        inv = ~self.transform
        col, row = inv @ (np.asarray(x), np.asarray(y))
        return np.asarray(col) - 0.5, np.asarray(row) - 0.5

    def sample(self, lat, lon, band: int = 0) -> np.ndarray:
        """Bilinear value of band *band* (0-based) at geodetic points (rad); NaN outside the raster or where a
        neighbouring pixel has no data."""
        from scipy.ndimage import map_coordinates

        lat = np.asarray(lat, dtype=float)
        shape = lat.shape
        ok = np.isfinite(lat) & np.isfinite(np.asarray(lon, dtype=float))
        out = np.full(lat.size, np.nan, dtype=np.float32)
        if np.any(ok):
            col, row = self.pixel_of(
                lat.ravel()[ok.ravel()], np.asarray(lon, dtype=float).ravel()[ok.ravel()]
            )
            r, c = self.data.shape[1:]
            eps = 1e-6  # a pixel centre of the outer row, through PROJ and back, may land a hair outside
            inside = (row >= -eps) & (row <= r - 1 + eps) & (col >= -eps) & (col <= c - 1 + eps)
            vals = np.full(row.shape, np.nan, dtype=np.float32)
            rc = [np.clip(row[inside], 0, r - 1), np.clip(col[inside], 0, c - 1)]
            vals[inside] = map_coordinates(
                self.data[band], rc, order=1, mode="nearest", prefilter=False
            )
            out[ok.ravel()] = vals
        return out.reshape(shape)

    def ground_sampling_m(self) -> float:
        """The raster's pixel size on the ground, m (the larger axis; degrees → metres at the centre)."""
        from pyproj import CRS

        crs = CRS.from_user_input(self.crs)
        a, b, d, e = self.transform.a, self.transform.b, self.transform.d, self.transform.e
        size = max(math.hypot(a, d), math.hypot(b, e))
        if crs.is_geographic:
            return size * 111_320.0
        return size * float(crs.axis_info[0].unit_conversion_factor)


def reference_from_array(
    data, transform, crs, band_names=None, ce90_m=0.0, name="array"
) -> Reference:
    """A :class:`Reference` from an array in memory (bands, rows, cols) or (rows, cols)."""
    data = np.asarray(data, dtype=np.float32)
    if data.ndim == 2:
        data = data[None]
    names = band_names or [f"band_{k + 1}" for k in range(data.shape[0])]
    return Reference(data, transform, crs, list(names), float(ce90_m), name)


def read_reference(path, bands=None, ce90_m: float = 0.0) -> Reference:
    """A reference orthoimage from a raster file (any format and CRS rasterio reads; nodata → NaN).

    *bands*: 1-based band numbers to keep (all by default).
    """
    import rasterio
    from rasterio.errors import RasterioIOError

    from boresight.io.remote import raster_name

    try:
        with rasterio.open(raster_name(path)) as src:
            if src.crs is None:
                raise InputError(
                    f"--reference {path}: the raster has no CRS (a reference must be georeferenced)"
                )
            if src.transform.is_identity:
                raise InputError(f"--reference {path}: the raster has no geotransform")
            keep = list(bands) if bands else list(range(1, src.count + 1))
            for k in keep:
                if not 1 <= int(k) <= src.count:
                    raise InputError(f"--reference {path}: band {k} not in 1…{src.count}")
            data = src.read(keep, masked=True).astype(np.float32).filled(np.nan)
            names = [src.descriptions[k - 1] or f"band_{k}" for k in keep]
            return Reference(data, src.transform, src.crs, names, float(ce90_m), str(path))
    except RasterioIOError as exc:
        raise InputError(f"--reference {path}: not a raster rasterio can read ({exc})") from None
