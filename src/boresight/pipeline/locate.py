"""Locate a frames table: pixels → ground points with statuses, optional uncertainty and MGRS columns, row
errors returned — the job behind ``boresight locate`` and what a live stream or the workbench locates with.

A :class:`LocateJob` holds what every chunk needs (it is sent to Dask workers once per job);
:func:`locate_chunk` is a pure function of a job and one chunk of rows, so the same numbers come out whichever
front-end, chunking or scheduler runs it.

>>> import pandas as pd
>>> from boresight.simulate.oblique import demo_camera
>>> from boresight.sensor import SensorModel
>>> sensor = SensorModel(camera=demo_camera())
>>> row = dict(lat_deg=35.0, lon_deg=-106.0, h_m=8000.0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0,
...            alpha_deg=0.0, beta_deg=-60.0, u_px=sensor.camera.width_px / 2, v_px=sensor.camera.height_px / 2)
>>> job = LocateJob(sensor, surface_from(height_m=1500.0), refraction="none")
>>> out = locate_chunk(job, pd.DataFrame([row]))
>>> out.table[["status", "target_lat_deg", "target_h_m", "slant_range_m"]].to_dict("records"), out.errors
([{'status': 'ok', 'target_lat_deg': 34.8983871261, 'target_h_m': 1500.0, 'slant_range_m': 13019.9123}], [])
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from boresight import status as st
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import OptionError
from boresight.io.frames_csv import check_header, frames_from_table, klv_rows, pose_header
from boresight.io.targets_csv import computed_columns, with_columns
from boresight.pipeline.surface import Surface, surface_from

# pandas is imported where a frame is read or built: a job is made without it (plain_csv)
if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "LocateJob",
    "LocatedChunk",
    "PartWritten",
    "locate_chunk",
    "locate_columns",
    "locate_plain",
    "LocatedColumns",
    "locate_range",
    "locate_part",
    "located_chunks",
    "part_tasks",
    "is_parts_dir",
    "uncertainty_columns",
    "columns_read",
    "OUTPUT_COLUMNS",
    "DemCoverage",
    "report_dem",
    "EXACT_HEIGHT_WARNING",
    "replaced_warning",
    "surface_from",
]

UNCERTAINTY_COLUMNS = (
    "cep_m",
    "ce90_m",
    "le90_m",
    "ellipse_major_m",
    "ellipse_minor_m",
    "ellipse_azimuth_deg",
)

#: every column :func:`locate_chunk` may add (an input column of one of these names is replaced where it stands)
OUTPUT_COLUMNS = (
    "target_lat_deg",
    "target_lon_deg",
    "target_h_m",
    "target_h_msl_m",
    "slant_range_m",
    *UNCERTAINTY_COLUMNS,
    "klv_consistency_m",
    "klv_consistency_pct",
    "status",
    "refraction",
    "mgrs",
)

#: said once per run when --uncertainty meets a height taken as exact
EXACT_HEIGHT = (
    "the intersection height is taken as exact (σ_h = 0) for some rows: LE90 holds no height error and "
    "CE90 lacks the height term; give --height-sigma-m or a target_h_sigma_m column"
)
EXACT_HEIGHT_WARNING = "--uncertainty: " + EXACT_HEIGHT
#: said wherever CE90/LE90 come from a sensor whose [noise] is boresight's defaults (a KLV-derived sensor)
DEFAULT_NOISE = (
    "the sensor's [noise] figures are boresight's defaults (attitude 0.008°/0.005°/0.005°, gimbal 0.002°, pixel "
    "0.5 px, position 0.1–0.2 m), not measured for this camera: CE90/LE90 rest on them — put your system's 1σ "
    "figures in the sensor file's [noise]"
)
#: what live and the workbench say of the same (CoT's ce/le then "unknown", 9999999)
EXACT_HEIGHT_COT = EXACT_HEIGHT + " (CoT events carry ce/le 9999999, unknown)"


def replaced_warning(replaced) -> str:
    """What is said when input columns carry the names of located ones."""
    return f"input column(s) {', '.join(replaced)} replaced by the located values"


@dataclass(frozen=True)
class LocateJob:
    """What every chunk of a locate run needs.

    *refraction*: ``"standard"`` (the default), ``"none"``/None, or an
    :class:`~boresight.refraction.Atmosphere`; *label* names the source in messages.
    """

    sensor: object
    surface: Surface
    refraction: object = REFRACTION
    with_uncertainty: bool = False
    with_mgrs: bool = False
    label: str = "frames"
    atmosphere: object = field(init=False, default=None, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "atmosphere", atmosphere(self.refraction))

    def header_check(self, poses=None) -> Callable:
        """A callback checking a source's column names before any row is read (and a trajectory's)."""
        required, heights = pose_header(self.sensor, True, poses)

        def on_header(names):
            check_header(names, required, self.label, heights)
            if poses is not None:
                poses.check_header(names, self.label)

        return on_header


class LocatedChunk(NamedTuple):
    """One located chunk: the table (input columns + located ones), its row errors, whether some height was
    taken as exact with uncertainty asked, and the input columns the located ones replaced."""

    table: pd.DataFrame
    errors: list
    exact_zero: bool
    replaced: list


class PartWritten(NamedTuple):
    """What writing one part file reports (the rows themselves are in the file)."""

    errors: list
    exact_zero: bool
    replaced: list
    rows: int


def columns_read(job: LocateJob) -> frozenset:
    """The input columns :func:`locate_chunk` reads for *job*: the pose, pixel and optional camera fields of
    its sensor, the heights (``h_m``, ``h_msl_m``, the ``--height-from`` column, ``target_h_sigma_m``) and the
    KLV status; every other column passes through untouched (a table of only these columns gives the same
    located values: tested) — what a live stream locates from, its other columns joined later."""
    from boresight.io.frames_csv import H_MSL, H, frame_fields
    from boresight.pipeline.surface import SIGMA_H

    required, optional = frame_fields(job.sensor, True)
    names = {f.name for f in (*required, *optional, H, H_MSL, SIGMA_H)}
    names |= {"klv_status", "klv_problem"}
    # the consistency with the encoder's frame centre (consistency_columns)
    names |= {"klv_frame_center_lat_deg", "klv_frame_center_lon_deg", "point"}
    if job.surface.height_column is not None:
        names.add(job.surface.height_column)
    return frozenset(names)


class LocatedColumns(NamedTuple):
    """One chunk located, before its frame is built: the columns :func:`locate_chunk` adds (arrays in their
    order, ``status`` as names, ``refraction`` one label), its row errors, whether some height was taken as
    exact with uncertainty asked, and the input columns the located ones replace."""

    columns: dict
    errors: list
    exact_zero: bool
    replaced: list


def locate_columns(job: LocateJob, table: pd.DataFrame, first: int = 0, pre=()) -> LocatedColumns:
    """:func:`locate_chunk`'s located columns as arrays, no frame built (what a live packet needs: its
    events read the arrays; its full rows are built later, many packets at once); ``mgrs`` is
    :func:`locate_chunk`'s alone."""
    sensor, atm, dem = job.sensor, job.atmosphere, job.surface.dem
    frames, errors = frames_from_table(table, sensor, first, True, None, list(pre))
    located = job.surface.locate(sensor, frames, table, first, errors, atm, job.label)
    gap = klv_rows(table, first)[0]
    if gap.any():  # video frames without a KLV pose: said, not invented
        located = replace(located, status=np.where(gap, st.KLV_GAP, located.status).astype(np.int8))
        errors[:] = [e for e in errors if not gap[e.row - first]]
    exact_zero = False
    if job.with_uncertainty:
        sigma_h = job.surface.height_sigma(table, first, errors)
        exact_zero = bool(np.any(sigma_h[located.ok] == 0))
    columns = {
        "target_lat_deg": located.lat_deg,
        "target_lon_deg": located.lon_deg,
        "target_h_m": located.h,
    }
    if job.surface.msl_geoid is not None:
        columns["target_h_msl_m"] = job.surface.msl_geoid.orthometric(
            located.lat, located.lon, located.h
        )
    columns["slant_range_m"] = located.slant_range
    if job.with_uncertainty:
        columns.update(uncertainty_columns(sensor, frames, located, dem, sigma_h))
    columns.update(consistency_columns(table, located))
    refraction = {"refraction": atm.label if atm is not None else "none"}
    replaced = [name for name in columns if name in table.columns]
    new = computed_columns(columns, located.status, after=refraction)
    return LocatedColumns(new, errors, exact_zero, replaced)


#: the consistency of our frame centre with the encoder's, % of the slant range, above which it is said
CONSISTENCY_WARN_PCT = 2.0


@functools.lru_cache(maxsize=1)
def _geod():
    """WGS-84 geodesics (made once: a live packet calls for one)."""
    from pyproj import Geod

    return Geod(ellps="WGS84")


def consistency_columns(table, located) -> dict:
    """``klv_consistency_m``/``klv_consistency_pct`` on the rows of KLV frames' image centre (``point`` =
    ``centre``): the geodesic from our located centre to the encoder's (tags 23/24), and that over the slant
    range — what ``live`` monitors, in every batch front-end too (a frame centre 11 566 km from the encoder's is
    no longer `ok` without a word).  Empty elsewhere; no columns for tables without the KLV frame centre."""
    names = ("klv_frame_center_lat_deg", "klv_frame_center_lon_deg", "point")
    if not all(c in table.columns for c in names):
        return {}
    n = len(table)
    d = np.full(n, np.nan)
    centre = (table["point"].astype(str) == "centre").to_numpy() & (located.status == st.OK)
    if centre.any():
        import pandas as pd

        k_lat = pd.to_numeric(table["klv_frame_center_lat_deg"], errors="coerce").to_numpy(float)
        k_lon = pd.to_numeric(table["klv_frame_center_lon_deg"], errors="coerce").to_numpy(float)
        use = centre & np.isfinite(k_lat) & np.isfinite(k_lon)
        if use.any():
            _, _, dist = _geod().inv(
                located.lon_deg[use], located.lat_deg[use], k_lon[use], k_lat[use]
            )
            d[use] = dist
    with np.errstate(invalid="ignore", divide="ignore"):
        pct = 100.0 * d / located.slant_range
    # to the millimetre (and 1e-6 %): a comparison with an encoder's centre means nothing finer, and the last bits
    # of a distance of millimetres would otherwise differ between runs that agree on every located digit
    return {"klv_consistency_m": np.round(d, 3), "klv_consistency_pct": np.round(pct, 6)}


def consistency_warning(table, label: str) -> str | None:
    """The figures said when frame centres are farther from the encoder's than CONSISTENCY_WARN_PCT (None
    otherwise)."""
    if "klv_consistency_pct" not in table.columns:
        return None
    import pandas as pd

    pct = pd.to_numeric(table["klv_consistency_pct"], errors="coerce").to_numpy(float)
    m = pd.to_numeric(table["klv_consistency_m"], errors="coerce").to_numpy(float)
    ok = np.isfinite(pct)
    far = ok & (pct > CONSISTENCY_WARN_PCT)
    if not far.any():
        return None
    return (
        f"consistency: {int(far.sum())} of {int(ok.sum())} frame centres in {label} are more than "
        f"{CONSISTENCY_WARN_PCT:g} % of the slant range from the encoder's own (tags 23/24): median "
        f"{np.median(m[ok]):.0f} m ({np.median(pct[ok]):.1f} %), at most {np.max(m[ok]):.0f} m "
        f"({np.max(pct[ok]):.1f} %) — a sensor file that does not match this camera, a calibration gone stale, "
        "or another surface than the encoder's (columns klv_consistency_m, klv_consistency_pct)"
    )


def locate_chunk(job: LocateJob, table: pd.DataFrame, first: int = 0, pre=()) -> LocatedChunk:
    """One chunk of rows (rows *first*… of the source; *pre*: row errors found before, e.g. by a trajectory)
    → :class:`LocatedChunk`.  A pure function of its inputs, so that it may run anywhere, any number of times."""
    got = locate_columns(job, table, first, pre)
    result = with_columns(table, got.columns)
    if job.with_mgrs:
        from boresight.io.products import add_mgrs

        result = add_mgrs(result)
    return LocatedChunk(result, got.errors, got.exact_zero, got.replaced)


#: input columns that send a plain file to the full reader: KLV frames' statuses and frame centres (read as text)
_NOT_PLAIN = frozenset(
    {"klv_status", "klv_problem", "point", "klv_frame_center_lat_deg", "klv_frame_center_lon_deg"}
)


def locate_plain(job: LocateJob, plain) -> tuple[str, list] | None:
    """(the CSV text — header and rows — that :func:`locate_chunk` and the CSV writer give for a small plain file,
    byte for byte; the input columns the located ones replaced) without pandas or Arrow (issue 45 goal 4), for a
    :class:`~boresight.io.plain_csv.PlainTable` read as one chunk — or None, and the caller reads the file the full
    way: a job on a DEM, with uncertainty or MGRS; KLV columns; a cell not of the strict number form; any row
    error (its message is the full reader's, naming the cell's text).  Raises what the full reader raises for a
    header without a required column."""
    import warnings

    from boresight.io.columns import ColumnTable
    from boresight.io.plain_csv import csv_field, number_text

    names = plain.names
    if (
        job.surface.dem is not None
        or job.with_uncertainty
        or job.with_mgrs
        or not len(plain)
        or _NOT_PLAIN.intersection(names)
        or (job.surface.height_column is not None and job.surface.height_column not in names)
    ):  # (a --height-from column that is not there: the full way's message, naming every column)
        return None
    job.header_check()(names)
    numbers = plain.numbers(sorted(columns_read(job)))
    if numbers is None:
        return None
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        got = locate_columns(job, ColumnTable(numbers, len(plain)), 1)
    if got.errors:
        return None
    for w in said:  # said once: a file read again the full way would say it again
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    n, texts = len(plain), {}
    for name, values in got.columns.items():
        if isinstance(values, str):
            texts[name] = [csv_field(values)] * n
        elif values.dtype.kind == "f":
            texts[name] = [number_text(x) for x in values.tolist()]
        else:
            texts[name] = [csv_field(str(x)) for x in values.tolist()]
    at = {name: k for k, name in enumerate(names)}
    replaced = [name for name in got.columns if name in at]  # where they stand, as the full way's
    added = [name for name in got.columns if name not in at]
    lines = plain.lines
    if replaced:
        lines = []
        for i, line in enumerate(plain.lines):
            cells = line.split(",")
            for name in replaced:
                cells[at[name]] = texts[name][i]
            lines.append(",".join(cells))
    rows = (",".join(row) for row in zip(lines, *(texts[name] for name in added)))
    return ",".join([*names, *added]) + "\n" + "\n".join(rows) + "\n", replaced


def uncertainty_columns(sensor, frames, located, dem, sigma_h) -> dict:
    """cep_m … ellipse_azimuth_deg for the located rows (NaN elsewhere: written as empty cells); *sigma_h* the
    1σ height error of the surface per row (m)."""
    from boresight.terrain.dem import dem_slope
    from boresight.uncertainty import calibration_covariance, predict_uncertainty

    n = located.status.shape[0]
    sigma_h = np.broadcast_to(sigma_h, (n,))
    cols = {k: np.full(n, np.nan) for k in UNCERTAINTY_COLUMNS}
    ok = np.flatnonzero(located.ok & np.isfinite(sigma_h))
    if ok.size == 0:
        return cols
    cov, free = calibration_covariance(sensor)
    slope = dem_slope(dem, located.lat[ok], located.lon[ok]) if dem is not None else None
    sub = frames.take(ok) if len(frames) > 1 else frames
    u = predict_uncertainty(
        sensor,
        sub,
        located.lat[ok],
        located.lon[ok],
        located.h[ok],
        slope=slope,
        sigma_h=sigma_h[ok],
        param_cov=cov,
        param_free=free,
    )
    for k, values in zip(
        UNCERTAINTY_COLUMNS, (u.cep, u.ce90, u.le90, u.major, u.minor, u.azimuth_deg)
    ):
        cols[k][ok] = values
    return cols


def _with_poses(job: LocateJob, table, first, poses):
    """(table, row errors) with the trajectory's poses filled in (none without a trajectory)."""
    if poses is None:
        return table, []
    attrs = dict(table.attrs)
    table, pre, _ = poses.fill(table, first, job.sensor, job.label)
    table.attrs.update(attrs)
    return table, pre


def locate_range(job: LocateJob, rng, first: int, poses=None) -> LocatedChunk:
    """:func:`locate_chunk` of a :class:`~boresight.io.tables.ParquetRange`, read here (on a worker)."""
    table, pre = _with_poses(job, rng.read(), first, poses)
    return locate_chunk(job, table, first, pre)


def locate_part(job: LocateJob, source, first, part_path, part_fmt, poses=None) -> PartWritten:
    """One partition → its own part file (written atomically).  *source*: ``("parquet", file, row group,
    columns)`` (read here) or ``("table", table, row errors)``."""
    if source[0] == "parquet":
        from boresight.io.tables import read_part

        table, pre = _with_poses(job, read_part(source[1], source[2], source[3]), first, poses)
    else:
        table, pre = source[1], source[2]
    from boresight.io.tables import open_sink

    result, errors, exact_zero, replaced = locate_chunk(job, table, first, pre)
    with open_sink(part_path, part_fmt) as out:
        out.write(result)
    return PartWritten(errors, exact_zero, replaced, len(result))


def table_chunks(job: LocateJob, source, chunk_rows: int, poses=None) -> Iterator:
    """(table, first row, row errors) of a frames source (CSV/Parquet path, stream), poses filled in."""
    from boresight.io.tables import read_chunks

    on_header = job.header_check(poses)
    for table, first in read_chunks(source, chunk_rows, job.label, on_header):
        table, pre = _with_poses(job, table, first, poses)
        yield table, first, pre


def located_chunks(
    job: LocateJob, source, chunk_rows: int = 100_000, poses=None, client=None, run=None
) -> Iterator[LocatedChunk]:
    """Every chunk of *source* located, in order.  *client*: a ``distributed.Client`` or None (serial);
    *run*: the ordered map to use (default :func:`~boresight.pipeline.execution.ordered_map`).  On a client a
    Parquet source is read by the workers themselves (only results travel)."""
    from boresight.io.tables import is_parquet, parquet_ranges
    from boresight.pipeline.execution import ordered_map

    run = run or ordered_map
    if client is not None and is_parquet(source):
        on_header = job.header_check(poses)
        tasks = (
            (rng, first, poses) for rng, first in parquet_ranges(source, chunk_rows, on_header)
        )
        yield from run(client, locate_range, job, tasks)
    else:
        yield from run(client, locate_chunk, job, table_chunks(job, source, chunk_rows, poses))


def is_parts_dir(output_path) -> bool:
    """An output naming a directory (existing, or ending with a separator): one part per partition."""
    return output_path not in (None, "-") and (
        Path(output_path).is_dir() or str(output_path).endswith(("/", os.sep))
    )


def part_tasks(
    job: LocateJob, source, out_dir, fmt: str, chunk_rows: int, poses=None, resume=False
) -> tuple[Iterator, list]:
    """(tasks for :func:`locate_part`, the list the parts skipped by *resume* are appended to as they are
    met).  A Parquet source gives a part per row group (each worker reads and writes its own), a CSV source a
    part per chunk; names part-NNNNN.parquet are deterministic, so that *resume* can skip finished parts."""
    from boresight.io.remote import is_url, listing
    from boresight.io.tables import is_parquet, parquet_columns, parquet_parts

    if fmt not in ("csv", "parquet", "geoparquet"):
        raise OptionError(f"--format {fmt} does not write parts: give -o FILE")
    remote = is_url(out_dir)
    if remote:  # a "directory" in a bucket: the parts already there, listed once (for --resume)
        out_dir = str(out_dir).rstrip("/")
        there = set(listing(out_dir + "/")) if resume else set()
    else:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    part_fmt = "geoparquet" if fmt == "geoparquet" else "parquet"
    ext = ".geoparquet" if part_fmt == "geoparquet" else ".parquet"
    skipped: list[int] = []

    def items():
        if is_parquet(source):
            names = parquet_columns(source)
            job.header_check(poses)(names)
            for k, (f, rg, first) in enumerate(parquet_parts(source)):
                yield ("parquet", f, rg, names), first, k
        else:
            for k, (table, first, pre) in enumerate(table_chunks(job, source, chunk_rows, poses)):
                yield ("table", table, pre), first, k

    def tasks():
        for src, first, k in items():
            name = f"part-{k:05d}{ext}"
            part = f"{out_dir}/{name}" if remote else out_dir / name
            if resume and (part in there if remote else part.exists()):
                skipped.append(k)
                continue
            yield src, first, str(part), part_fmt, poses

    return tasks(), skipped


class DemCoverage:
    """What the located rows' statuses and platform positions add up to: where no ray reached the DEM,
    :meth:`missed` says where the DEM and the frames are."""

    def __init__(self):
        self.ok = self.outside = 0
        self.lat = [np.inf, -np.inf]
        self.lon = [np.inf, -np.inf]
        # longitudes kept within 180° of the first: a range across ±180° stays narrow
        self.lon_ref = None

    def add(self, result: pd.DataFrame) -> None:
        if "status" not in result:
            return
        import pandas as pd

        status = result["status"].astype(str)
        self.ok += int((status == "ok").sum())
        self.outside += int((status == "outside_dem").sum())
        for col, box in (("lat_deg", self.lat), ("lon_deg", self.lon)):
            if col in result:
                v = pd.to_numeric(result[col], errors="coerce").to_numpy(float)
                v = v[np.isfinite(v)]
                if v.size and col == "lon_deg":
                    from boresight.io.antimeridian import near

                    self.lon_ref = float(v[0]) if self.lon_ref is None else self.lon_ref
                    v = near(v, self.lon_ref)
                if v.size:
                    box[0], box[1] = min(box[0], v.min()), max(box[1], v.max())

    def missed(self, dem) -> str | None:
        """The warning when no row reached the DEM and some left it, else None."""
        if self.ok or not self.outside:
            return None
        d = np.degrees
        la0, la1, lo0, lo1 = dem.bounds
        where = (
            f"; the frames' platform positions lie at {self.lat[0]:.4f}…{self.lat[1]:.4f}° N, "
            f"{self.lon[0]:.4f}…{self.lon[1]:.4f}° E"
            if np.isfinite(self.lat[0])
            else ""
        )
        return (
            f"no ray reached the DEM ({self.outside} outside_dem): the DEM covers "
            f"{d(la0):.4f}…{d(la1):.4f}° N, {d(lo0):.4f}…{d(lo1):.4f}° E{where}"
        )


def report_dem(dem, table: pd.DataFrame):
    """The DEM for a report's hillshade: the posts around the located points
    (:func:`~boresight.terrain.dem.posts_around`), or None."""
    from boresight.terrain.dem import posts_around

    if dem is None or "target_lat_deg" not in table or "target_lon_deg" not in table:
        return None
    import pandas as pd

    lat, lon = (
        np.radians(pd.to_numeric(table[c], errors="coerce").to_numpy(float))
        for c in ("target_lat_deg", "target_lon_deg")
    )
    return posts_around(dem, lat, lon)
