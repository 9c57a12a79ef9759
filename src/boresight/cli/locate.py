"""``boresight locate``: pixels of frames → ground points (a filter: CSV in, CSV out)."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace
import io
import sys

import click
import numpy as np
import pandas as pd

from boresight import status as st
from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    atmosphere_from,
    chunk_rows_option,
    dem_memory_option,
    dem_options,
    existing_input,
    fail_on_input_errors,
    output_option,
    output_stream,
    refraction_options,
    report_row_errors,
    sensor_option,
    trajectory_options,
    trajectory_poses,
)
from boresight.cli._parallel import open_client, ordered_map, progress, scheduler_options
from boresight.errors import InputError
from boresight.geodesy.geoid import egm96, geoid_for_datum
from boresight.geolocate import locate, locate_dem, locate_msl
from boresight.io import read_sensor
from boresight.io.frames_csv import (
    Field,
    check_header,
    frames_from_table,
    klv_rows,
    numeric_column,
    pose_header,
)
from boresight.io.products import add_mgrs, to_cot, to_geojson, to_kml
from boresight.io.tables import (
    count_rows,
    is_parquet,
    open_sink,
    parquet_ranges,
    read_chunks,
    sink_format,
)
from boresight.io.targets_csv import append_columns
from boresight.terrain import open_dem
from boresight.terrain.dem import posts_around


def _uncertainty_columns(sensor, frames, located, dem, sigma_h):
    """cep_m … ellipse_azimuth_deg for the located rows (NaN elsewhere: written as empty cells); *sigma_h* the
    1σ height error of the surface per row (m)."""
    from boresight.terrain.dem import dem_slope
    from boresight.uncertainty import calibration_covariance, predict_uncertainty

    n = located.status.shape[0]
    sigma_h = np.broadcast_to(sigma_h, (n,))
    names = (
        "cep_m",
        "ce90_m",
        "le90_m",
        "ellipse_major_m",
        "ellipse_minor_m",
        "ellipse_azimuth_deg",
    )
    cols = {k: np.full(n, np.nan) for k in names}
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
    for k, values in zip(names, (u.cep, u.ce90, u.le90, u.major, u.minor, u.azimuth_deg)):
        cols[k][ok] = values
    return cols


SIGMA_H = Field("target_h_sigma_m", 0.0, 100_000.0)


@dataclass(frozen=True)
class _Job:
    """What every chunk of a locate run needs (sent to Dask workers once per job)."""

    sensor: object
    atm: object
    dem: object
    msl_geoid: object
    dem_method: str
    method: str
    height_m: float | None
    height_column: str | None
    with_uncertainty: bool
    height_sigma_m: float | None
    label: str
    with_mgrs: bool


def _parts_dir(output_path) -> bool:
    """-o names a directory (existing, or ending with a separator): write one part per partition."""
    import os
    from pathlib import Path

    return output_path not in (None, "-") and (
        Path(output_path).is_dir() or str(output_path).endswith(("/", os.sep))
    )


def _locate_part(job: _Job, source, first, part_path, part_fmt, poses):
    """One partition → its own part file (written atomically); returns what the command reports."""
    if source[0] == "parquet":
        from boresight.io.tables import read_part

        table = read_part(source[1], source[2], source[3])
    else:
        table = source[1]
    pre = []
    if poses is not None and source[0] == "parquet":
        table, pre, _ = poses.fill(table, first, job.sensor, job.label)
    elif source[0] == "table":
        pre = source[2]
    result, errors, exact_zero, replaced = _locate_chunk(job, table, first, pre)
    with open_sink(part_path, part_fmt) as out:
        out.write(result)
    return errors, exact_zero, replaced, len(result)


def _locate_parts(
    job,
    frames_path,
    output_path,
    fmt,
    chunks,
    poses,
    resume,
    scheduler,
    scheduler_file,
    workers,
    quiet,
    on_header,
) -> int:
    """``-o DIR/``: part-NNNNN.parquet per row group of a Parquet input (each worker reads and writes its own),
    or per chunk of a CSV input; deterministic names, so that ``--resume`` can skip finished parts."""
    from pathlib import Path

    from boresight.io.tables import is_parquet, parquet_columns, parquet_parts

    out_dir = Path(output_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    part_fmt = "geoparquet" if fmt == "geoparquet" else "parquet"
    if fmt not in ("csv", "parquet", "geoparquet"):
        raise click.UsageError(f"--format {fmt} does not write parts: give -o FILE")
    ext = ".geoparquet" if part_fmt == "geoparquet" else ".parquet"

    def items():
        if is_parquet(frames_path):
            names = parquet_columns(frames_path)
            on_header(names)
            for k, (f, rg, first) in enumerate(parquet_parts(frames_path)):
                yield ("parquet", f, rg, names), first, k
        else:
            for k, (table, first, pre) in enumerate(chunks()):
                yield ("table", table, pre), first, k

    def tasks():
        for source, first, k in items():
            part = out_dir / f"part-{k:05d}{ext}"
            if resume and part.exists():
                skipped.append(k)
                continue
            yield source, first, str(part), part_fmt, poses

    skipped: list[int] = []
    n_errors = 0
    with (
        open_client(scheduler, scheduler_file, workers) as client,
        progress(quiet, count_rows(frames_path)) as tick,
    ):
        said = set()
        for errors, exact_zero, replaced, n in ordered_map(client, _locate_part, job, tasks()):
            n_errors += report_row_errors(errors)
            for key, flag, text in (
                (
                    "exact",
                    exact_zero,
                    "warning: --uncertainty: the intersection height is taken as exact "
                    "(σ_h = 0) for some rows: give --height-sigma-m or a target_h_sigma_m column",
                ),
                (
                    "replaced",
                    bool(replaced),
                    "warning: input column(s) "
                    f"{', '.join(replaced)} replaced by the located values",
                ),
            ):
                if flag and key not in said:
                    said.add(key)
                    click.echo(text, err=True)
            tick(n)
    if skipped:
        click.echo(f"--resume: {len(skipped)} part(s) already complete, skipped", err=True)
    return n_errors


def _locate_range(job: _Job, rng, first, poses):
    """:func:`_locate_chunk` of a :class:`~boresight.io.tables.ParquetRange`, read here (on a worker)."""
    table, pre = rng.read(), []
    if poses is not None:
        table, pre, _ = poses.fill(table, first, job.sensor, job.label)
    return _locate_chunk(job, table, first, pre)


def _locate_chunk(job: _Job, table, first, pre):
    """One chunk: (result table, row errors, whether some σ_h is 0 with --uncertainty, replaced columns).
    A pure function of its inputs, so that it may run anywhere, any number of times."""
    sensor, atm, dem = job.sensor, job.atm, job.dem
    frames, errors = frames_from_table(table, sensor, first, True, None, pre)
    if dem is not None:
        located = locate_dem(sensor, frames, dem, method=job.dem_method, refraction=atm)
    elif job.height_column is not None:
        if job.height_column not in table.columns:
            raise InputError(
                f"{job.label}: --height-from column {job.height_column!r} not found; columns: "
                f"{', '.join(map(str, table.columns))}"
            )
        height = numeric_column(table, Field(job.height_column, -12_000, 10_000_000), first, errors)
        errors.sort(key=lambda e: e.row)
        if job.height_column.endswith("_msl_m"):
            # H + N at the target, not under the aircraft (MODEL §6.2; docs/model-notes.md)
            located = locate_msl(sensor, frames, height, method=job.method, refraction=atm)
        else:
            located = locate(sensor, frames, height, method=job.method, refraction=atm)
    else:
        located = locate(sensor, frames, job.height_m, method=job.method, refraction=atm)
    gap = klv_rows(table, first)[0]
    if gap.any():  # video frames without a KLV pose: said, not invented
        located = replace(located, status=np.where(gap, st.KLV_GAP, located.status).astype(np.int8))
        errors[:] = [e for e in errors if not gap[e.row - first]]
    exact_zero = False
    if job.with_uncertainty:
        sigma_h = _height_sigma(table, first, errors, dem, job.height_sigma_m)
        exact_zero = bool(np.any(sigma_h[located.ok] == 0))
    columns = {
        "target_lat_deg": located.lat_deg,
        "target_lon_deg": located.lon_deg,
        "target_h_m": located.h,
    }
    if job.msl_geoid is not None:
        columns["target_h_msl_m"] = job.msl_geoid.orthometric(located.lat, located.lon, located.h)
    columns["slant_range_m"] = located.slant_range
    if job.with_uncertainty:
        columns.update(_uncertainty_columns(sensor, frames, located, dem, sigma_h))
    result, replaced = append_columns(table, columns, located.status)
    result["refraction"] = atm.label if atm is not None else "none"
    if job.with_mgrs:
        result = add_mgrs(result)
    return result, errors, exact_zero, replaced


def _report_dem(dem, table):
    """The DEM for the report's hillshade: the posts around the located points (:func:`posts_around`)."""
    if "target_lat_deg" not in table or "target_lon_deg" not in table:
        return None
    lat, lon = (
        np.radians(pd.to_numeric(table[c], errors="coerce").to_numpy(float))
        for c in ("target_lat_deg", "target_lon_deg")
    )
    return posts_around(dem, lat, lon)


def _height_sigma(table, first, errors, dem, height_sigma_m):
    """Per-row 1σ of the surface height: the target_h_sigma_m column where given, else --height-sigma-m, else the
    DEM's own (DTED/SRTM 8 m), else 0."""
    default = (
        height_sigma_m if height_sigma_m is not None else (dem.sigma_h if dem is not None else 0.0)
    )
    before = len(errors)
    per_row = numeric_column(table, SIGMA_H, first, errors, required=False)
    sigma = np.where(np.isfinite(per_row), per_row, default)
    sigma[[e.row - first for e in errors[before:]]] = (
        np.nan
    )  # a bad cell: no uncertainty for that row
    errors.sort(key=lambda e: e.row)
    return sigma


@click.command("locate")
@sensor_option()
@click.option(
    "--frames",
    "frames_path",
    callback=existing_input,
    default="-",
    show_default=True,
    help="Frames CSV (one row per pixel to locate); '-' reads stdin.",
)
@click.option(
    "--height",
    "height_m",
    type=float,
    default=None,
    help="Intersect every ray with this ellipsoidal height, m.",
)
@click.option(
    "--height-from",
    "height_column",
    default=None,
    help="Take each row's intersection height from this column: ellipsoidal (…_h_m, e.g. target_h_m) "
    "or orthometric (…_h_msl_m, converted with EGM96).",
)
@dem_options(
    help="Intersect with terrain: a DEM file (GeoTIFF, DTED, SRTM .hgt); repeat for a mosaic."
)
@dem_memory_option
@click.option(
    "--dem-method",
    type=click.Choice(["first-hit", "iterate"]),
    default="first-hit",
    show_default=True,
    help="first-hit: the first crossing along the ray; iterate: the common fixed-point scheme (comparison only).",
)
@click.option(
    "--method",
    type=click.Choice(["exact", "paper"]),
    default="exact",
    show_default=True,
    help="exact: the surface of constant geodetic height (0.1 mm); paper: eq. 2 as printed (comparison only).",
)
@refraction_options
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["csv", "parquet", "geoparquet", "geojson", "kml", "cot", "html"]),
    default="csv",
    show_default=True,
    help="csv, parquet and geoparquet (GeoParquet 1.1) stream — an -o name ending in .parquet or .geoparquet "
    "picks them too; geojson (RFC 7946), kml, cot (Cursor-on-Target) and html (a self-contained map "
    "report, needs -o FILE) collect every row first. Rows with a `point` column of image corners "
    "(boresight klv --points all) also give footprints.",
)
@click.option("--mgrs", "with_mgrs", is_flag=True, help="Add an MGRS grid reference column (1 m).")
@click.option(
    "--uncertainty",
    "with_uncertainty",
    is_flag=True,
    help="Add predicted cep_m, ce90_m, le90_m and the error ellipse (from [noise], the DEM's height "
    "error and slope, and the [calibration] covariance when the sensor file has one).",
)
@click.option(
    "--height-sigma-m",
    type=float,
    default=None,
    help="1σ error of the intersection height (--height, --height-from) or of the DEM (default: 8 m for "
    "DTED/SRTM), m, for --uncertainty; a target_h_sigma_m column gives it per row.",
)
@output_option(help="Output file; '-' writes stdout.")
@chunk_rows_option
@trajectory_options
@scheduler_options
@click.option(
    "--resume",
    is_flag=True,
    help="With -o DIR/ (a directory of parts): skip the parts already written (each is complete or absent).",
)
def command(
    sensor_path,
    frames_path,
    height_m,
    height_column,
    dem_paths,
    dem_datum,
    dem_memory_mb,
    dem_method,
    method,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    fmt,
    with_mgrs,
    with_uncertainty,
    height_sigma_m,
    output_path,
    chunk_rows,
    trajectory_path,
    max_gap_s,
    scheduler,
    scheduler_file,
    workers,
    quiet,
    resume,
):
    """Locate each row's pixel on the ground.

    Reads frames (POS position and attitude, gimbal angles, pixel u_px/v_px;
    docs/formats.md), writes the input columns followed by target_lat_deg,
    target_lon_deg, target_h_m (ellipsoidal), slant_range_m and status (ok,
    no_intersection, behind_camera, invalid_input, not_converged; with a DEM
    also outside_dem, nodata, and a target_h_msl_m column), and a refraction
    column naming the atmosphere used.  Exactly one of --height, --height-from
    or --dem is required.
    """
    if sum(x is not None and x != () for x in (height_m, height_column, dem_paths)) != 1:
        raise click.UsageError(
            "give exactly one of --height H_M, --height-from COLUMN or --dem DEM"
        )
    if height_m is not None and not (np.isfinite(height_m) and -12_000 <= height_m <= 10_000_000):
        raise click.BadParameter(
            f"{height_m!r}: expected an ellipsoidal height in [-12000, 1e7] m",
            param_hint="--height",
        )
    if height_sigma_m is not None and not (np.isfinite(height_sigma_m) and height_sigma_m >= 0):
        raise click.BadParameter(
            f"{height_sigma_m!r}: expected a non-negative number of metres",
            param_hint="--height-sigma-m",
        )
    if dem_paths and method != "exact":
        raise click.UsageError(
            "--method paper is the eq.-2 surface of constant height; it does not apply with --dem"
        )
    n_errors = 0
    warned_exact = False
    cot_errors: list[str] = []
    with fail_on_input_errors():
        sensor = read_sensor(sensor_path)
        atm = atmosphere_from(refraction, surface_pressure_hpa, surface_temperature_k)
        poses, n_errors = trajectory_poses(sensor, trajectory_path, max_gap_s)
        dem = (
            open_dem(
                list(dem_paths), datum=dem_datum, sigma_h=height_sigma_m, memory_mb=dem_memory_mb
            )
            if dem_paths
            else None
        )
        msl_geoid = (
            (geoid_for_datum(dem.datum) if dem.datum != "ellipsoid" else egm96())
            if dem is not None
            else None
        )
        label = "stdin" if frames_path in (None, "-") else frames_path
        collected = []
        if fmt == "html" and output_path in (None, "-"):
            raise InputError("--format html writes a file: give -o REPORT.html")
        out_fmt = sink_format(output_path, fmt) if fmt in ("csv", "parquet", "geoparquet") else fmt
        if out_fmt in ("parquet", "geoparquet") and output_path in (None, "-"):
            raise InputError(f"--format {out_fmt} writes a file: give -o FILE.parquet")
        job = _Job(
            sensor,
            atm,
            dem,
            msl_geoid,
            dem_method,
            method,
            height_m,
            height_column,
            with_uncertainty,
            height_sigma_m,
            label,
            with_mgrs,
        )
        required, heights = pose_header(sensor, True, poses)

        def on_header(names):
            check_header(names, required, label, heights)
            if poses is not None:
                poses.check_header(names, label)

        def chunks():
            for table, first in read_chunks(frames_path, chunk_rows, label, on_header):
                pre = []
                if poses is not None:
                    attrs = dict(table.attrs)
                    table, pre, _ = poses.fill(table, first, sensor, label)
                    table.attrs.update(attrs)
                yield table, first, pre

        if _parts_dir(output_path):
            n_errors += _locate_parts(
                job,
                frames_path,
                output_path,
                fmt,
                chunks,
                poses,
                resume,
                scheduler,
                scheduler_file,
                workers,
                quiet,
                on_header,
            )
            if n_errors:
                sys.exit(EXIT_ROW_ERRORS)
            return
        if resume:
            raise click.UsageError("--resume works with a directory of parts (-o DIR/)")
        streaming = out_fmt in ("csv", "parquet", "geoparquet")
        sink = (
            open_sink(output_path, out_fmt, background=True)
            if streaming
            else contextlib.nullcontext()
        )
        seen = _Seen()
        with (
            open_client(scheduler, scheduler_file, workers) as client,
            progress(quiet, count_rows(frames_path)) as tick,
            sink as out,
        ):
            first_chunk = True
            if client is not None and is_parquet(frames_path):
                # the workers read their own chunks of a Parquet source: only results travel
                fn, tasks = (
                    _locate_range,
                    (
                        (rng, first, poses)
                        for rng, first in parquet_ranges(frames_path, chunk_rows, on_header)
                    ),
                )
            else:
                fn, tasks = _locate_chunk, chunks()
            for result, errors, exact_zero, replaced in ordered_map(client, fn, job, tasks):
                n_errors += report_row_errors(errors)
                seen.add(result)
                if exact_zero and not warned_exact:  # once per run
                    click.echo(
                        "warning: --uncertainty: the intersection height is taken as exact (σ_h = 0) for "
                        "some rows: LE90 holds no height error and CE90 lacks the height term; give "
                        "--height-sigma-m or a target_h_sigma_m column",
                        err=True,
                    )
                    warned_exact = True
                if first_chunk and replaced:
                    click.echo(
                        f"warning: input column(s) {', '.join(replaced)} replaced by the located values",
                        err=True,
                    )
                first_chunk = False
                if streaming:
                    out.write(result)
                else:
                    collected.append(result)
                tick(len(result))
        if dem is not None:
            seen.tell_dem_missed(dem)
        if not streaming:
            with (
                contextlib.nullcontext(io.StringIO())
                if fmt == "html"
                else output_stream(output_path)
            ) as out:
                table = pd.concat(collected, ignore_index=True) if collected else pd.DataFrame()
                if fmt == "cot":
                    out.write(to_cot(table, errors=cot_errors))
                elif fmt == "html":
                    from boresight.report.maps import located_report

                    info = located_report(
                        table,
                        output_path,
                        title=f"boresight locate: {label}",
                        dem=_report_dem(dem, table),
                    )
                    click.echo(
                        f"wrote {output_path} ({info['bytes'] / 1e6:.2f} MB, "
                        f"{info['features'].get('located targets', 0)} located targets)",
                        err=True,
                    )
                else:
                    out.write({"geojson": to_geojson, "kml": to_kml}[fmt](table))
        n_errors += report_row_errors(cot_errors)
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)


class _Seen:
    """What the located rows' statuses and platform positions add up to (for a closing word)."""

    def __init__(self):
        self.ok = self.outside = 0
        self.lat = [np.inf, -np.inf]
        self.lon = [np.inf, -np.inf]
        self.lon_ref = (
            None  # longitudes kept within 180° of the first: a range across ±180° stays narrow
        )

    def add(self, result):
        if "status" not in result:
            return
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

    def tell_dem_missed(self, dem):
        """No row reached the DEM and some left it: say where the DEM and the frames are."""
        if self.ok or not self.outside:
            return
        d = np.degrees
        la0, la1, lo0, lo1 = dem.bounds
        where = (
            f"; the frames' platform positions lie at {self.lat[0]:.4f}…{self.lat[1]:.4f}° N, "
            f"{self.lon[0]:.4f}…{self.lon[1]:.4f}° E"
            if np.isfinite(self.lat[0])
            else ""
        )
        click.echo(
            f"warning: no ray reached the DEM ({self.outside} outside_dem): the DEM covers "
            f"{d(la0):.4f}…{d(la1):.4f}° N, {d(lo0):.4f}…{d(lo1):.4f}° E{where}",
            err=True,
        )
