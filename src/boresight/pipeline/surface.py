"""What a ray meets: a DEM, one ellipsoidal height, or each row's own height — built once from the options every
front-end offers (``--dem``/``--height``/``--height-from``), and the per-row locating that goes with it.

>>> s = surface_from(height_m=1200.0)
>>> s.kind, s.height_m, s.msl_geoid is None
('height', 1200.0, True)
>>> surface_from(height_m=1.0, height_column="target_h_m")
Traceback (most recent call last):
...
boresight.errors.OptionError: give exactly one of --height H_M, --height-from COLUMN or --dem DEM
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from boresight.errors import InputError, OptionError
from boresight.io.frames_csv import Field, numeric_column

__all__ = ["Surface", "surface_from", "SIGMA_H"]

#: the optional per-row 1σ of the intersection height
SIGMA_H = Field("target_h_sigma_m", 0.0, 100_000.0)


@dataclass(frozen=True)
class Surface:
    """The intersection surface of a job (picklable: sent to Dask workers with the job).

    Exactly one of *dem* (a :class:`~boresight.terrain.dem.DEM` or
    :class:`~boresight.terrain.dem_file.DEMFile`), *height_m* (ellipsoidal, m) or *height_column* (a column of
    the table: ellipsoidal ``…_h_m`` or orthometric ``…_h_msl_m``, converted with EGM96 at the target).
    *height_sigma_m* is the 1σ height error for uncertainty (default: the DEM's own, else 0).
    """

    dem: object = None
    height_m: float | None = None
    height_column: str | None = None
    method: str = "exact"
    dem_method: str = "first-hit"
    height_sigma_m: float | None = None
    msl_geoid: object = field(init=False, default=None, compare=False)

    def __post_init__(self):
        if self.dem is not None:
            from boresight.geodesy.geoid import egm96, geoid_for_datum

            geoid = geoid_for_datum(self.dem.datum) if self.dem.datum != "ellipsoid" else egm96()
            object.__setattr__(self, "msl_geoid", geoid)

    @property
    def kind(self) -> str:
        """``dem``, ``height`` or ``column``."""
        if self.dem is not None:
            return "dem"
        return "column" if self.height_column is not None else "height"

    @property
    def height_sigma_known(self) -> bool:
        """Whether the surface's height error is known: ``--height-sigma-m`` given, or a DEM that states one
        (DTED/SRTM: 8 m). Otherwise σ_h is taken as 0 — LE90 then holds no height error and CE90 lacks the
        height term — and every front-end says so; CoT gives ``ce``/``le`` as unknown (docs/model-notes.md,
        issue 42). A ``target_h_sigma_m`` column states it row by row."""
        if self.height_sigma_m is not None:
            return True
        return self.dem is not None and float(getattr(self.dem, "sigma_h", 0.0) or 0.0) > 0.0

    def locate(self, sensor, frames, table, first: int, errors: list, refraction, label: str):
        """The :class:`~boresight.geolocate.Located` rays of *frames* (rows *first*… of *table*) on this
        surface; bad height cells are appended to *errors* (kept sorted by row)."""
        from boresight.geolocate import locate, locate_dem, locate_msl

        if self.dem is not None:
            return locate_dem(
                sensor, frames, self.dem, method=self.dem_method, refraction=refraction
            )
        if self.height_column is None:
            return locate(sensor, frames, self.height_m, method=self.method, refraction=refraction)
        if self.height_column not in table.columns:
            raise InputError(
                f"{label}: --height-from column {self.height_column!r} not found; columns: "
                f"{', '.join(map(str, table.columns))}"
            )
        height = numeric_column(
            table, Field(self.height_column, -12_000, 10_000_000), first, errors
        )
        errors.sort(key=lambda e: e.row)
        if self.height_column.endswith("_msl_m"):
            # H + N at the target, not under the aircraft (MODEL §6.2; docs/model-notes.md)
            return locate_msl(sensor, frames, height, method=self.method, refraction=refraction)
        return locate(sensor, frames, height, method=self.method, refraction=refraction)

    def height_sigma(self, table, first: int, errors: list) -> np.ndarray:
        """Per-row 1σ of the surface height: the target_h_sigma_m column where given, else *height_sigma_m*,
        else the DEM's own (DTED/SRTM 8 m), else 0; NaN for a row whose cell is bad (no uncertainty there)."""
        dem = self.dem
        default = (
            self.height_sigma_m
            if self.height_sigma_m is not None
            else (dem.sigma_h if dem is not None else 0.0)
        )
        before = len(errors)
        per_row = numeric_column(table, SIGMA_H, first, errors, required=False)
        sigma = np.where(np.isfinite(per_row), per_row, default)
        sigma[[e.row - first for e in errors[before:]]] = np.nan
        errors.sort(key=lambda e: e.row)
        return sigma


def surface_from(
    dem: Sequence | str | None = (),
    *,
    height_m: float | None = None,
    height_column: str | None = None,
    dem_datum: str | None = None,
    dem_memory_mb: float | None = None,
    height_sigma_m: float | None = None,
    method: str = "exact",
    dem_method: str = "first-hit",
) -> Surface:
    """The :class:`Surface` the options describe, checked: exactly one of *dem* (paths, opened with
    :func:`~boresight.terrain.open_dem`, in windows when *dem_memory_mb* is given), *height_m* or
    *height_column*.  Raises :class:`~boresight.errors.OptionError` naming the option."""
    dem_paths = [dem] if isinstance(dem, str) else list(dem or ())
    if sum(x is not None and x != [] for x in (height_m, height_column, dem_paths)) != 1:
        raise OptionError("give exactly one of --height H_M, --height-from COLUMN or --dem DEM")
    if height_m is not None and not (np.isfinite(height_m) and -12_000 <= height_m <= 10_000_000):
        raise OptionError(
            f"{height_m!r}: expected an ellipsoidal height in [-12000, 1e7] m", "--height"
        )
    if height_sigma_m is not None and not (np.isfinite(height_sigma_m) and height_sigma_m >= 0):
        raise OptionError(
            f"{height_sigma_m!r}: expected a non-negative number of metres", "--height-sigma-m"
        )
    if dem_paths and method != "exact":
        raise OptionError(
            "--method paper is the eq.-2 surface of constant height; it does not apply with --dem"
        )
    opened = None
    if dem_paths:
        from boresight.terrain import open_dem

        opened = open_dem(
            dem_paths, datum=dem_datum, sigma_h=height_sigma_m, memory_mb=dem_memory_mb
        )
    return Surface(opened, height_m, height_column, method, dem_method, height_sigma_m)
