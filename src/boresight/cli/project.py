"""``boresight project``: ground points → pixels of frames."""

from __future__ import annotations

from dataclasses import dataclass
import sys

import click
import numpy as np
import pandas as pd

from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    atmosphere_from,
    chunk_rows_option,
    dem_memory_option,
    dem_options,
    existing_input,
    fail_on_input_errors,
    input_source,
    output_option,
    refraction_options,
    report_row_errors,
    sensor_option,
    table_format_option,
    trajectory_options,
    trajectory_poses,
)
from boresight.cli._parallel import open_client, ordered_map, progress, scheduler_options
from boresight.errors import InputError
from boresight.geolocate import project
from boresight.io import read_sensor
from boresight.io.frames_csv import (
    Field,
    RowError,
    check_header,
    height_column,
    numeric_column,
    read_frames_csv,
    text_errors,
)
from boresight.io.tables import (
    as_table,
    count_rows,
    is_parquet,
    open_sink,
    parquet_ranges,
    read_chunks,
    sink_format,
)
from boresight.io.targets_csv import append_columns, pair_points_with_frames
from boresight.sensor import concat_frames
from boresight.terrain import open_dem

POINT_FIELDS = [Field("target_lat_deg", -90, 90), Field("target_lon_deg", -180, 360)]
POINT_H = (Field("target_h_m", -12_000, 10_000_000), Field("target_h_msl_m", -12_000, 10_000_000))


@dataclass(frozen=True)
class _Job:
    """What every chunk of points needs (sent to Dask workers once per job)."""

    sensor: object
    atm: object
    dem: object
    ids: np.ndarray
    id_column: str
    frames: object
    frames_label: str
    label: str


def _project_chunk(job: _Job, table, first):
    """One chunk of points (a table, or a :class:`~boresight.io.tables.ParquetRange` read here) → (result
    table, row errors); a pure function of its inputs."""
    table = as_table(table)
    errors: list[RowError] = text_errors(table, first)
    lat, lon = (numeric_column(table, f, first, errors) for f in POINT_FIELDS)
    h = height_column(table, POINT_H[0], POINT_H[1], lat, lon, first, errors)
    n = len(table)
    try:
        rows, which, out_table = pair_points_with_frames(
            table, job.ids, job.id_column, first, job.frames_label, errors
        )
    except InputError as exc:
        raise InputError(f"{job.label}: {exc}") from None
    bad_point = np.zeros(n, dtype=bool)
    for e in errors:
        bad_point[e.row - first] = True
    errors.sort(key=lambda e: e.row)
    valid = ~bad_point[rows] & (which >= 0)
    r = np.radians
    lat_r = np.where(valid, r(lat[rows]), np.nan)
    frames = job.frames
    sub = frames.take(np.where(which >= 0, which, 0)) if len(frames) > 1 else frames
    projected = project(
        job.sensor, sub, lat_r, r(lon[rows]), h[rows], refraction=job.atm, dem=job.dem
    )
    result, _ = append_columns(
        out_table,
        {"u_px": projected.u, "v_px": projected.v, "slant_range_m": projected.slant_range},
        projected.status,
        keep_when_not_ok=("u_px", "v_px", "slant_range_m"),
    )
    result["refraction"] = job.atm.label if job.atm is not None else "none"
    return result, errors


def _read_frames(path, sensor, label, poses=None):
    """All frames (one per frame_id, or one per row) → (ids, id column name, Frames, row errors)."""
    tables, frames_list, errors = [], [], []
    for table, frames, errs, first in read_frames_csv(
        input_source(path), sensor, need_pixel=False, name=label, poses=poses
    ):
        tables.append(table)
        frames_list.append(frames)
        errors.extend(errs)
    if not tables:
        raise InputError(f"{label}: no frames")
    table = pd.concat(tables, ignore_index=True)
    frames = concat_frames(frames_list)
    if "frame_id" in table.columns:
        ids = table["frame_id"].to_numpy(dtype=object)
        _, first_index = np.unique(ids, return_index=True)
        keep = np.sort(first_index)
        return ids[keep], "frame_id", frames.take(keep), errors
    return np.arange(1, len(table) + 1).astype(str).astype(object), "frame_row", frames, errors


@click.command("project")
@sensor_option()
@click.option(
    "--frames",
    "frames_path",
    callback=existing_input,
    required=True,
    help="Frames CSV (poses; u_px/v_px not needed). Rows sharing a frame_id are one frame.",
)
@click.option(
    "--points",
    "points_path",
    callback=existing_input,
    default="-",
    show_default=True,
    help="Ground points CSV or Parquet: target_lat_deg, target_lon_deg, target_h_m [, frame_id]; '-' "
    "reads stdin.",
)
@dem_options(
    help="Also test each line of sight against this terrain (status occluded); repeat for a mosaic."
)
@dem_memory_option
@refraction_options
@output_option(help="Output CSV ('-' writes stdout), .parquet or .geoparquet.")
@table_format_option("the ground point")
@chunk_rows_option
@trajectory_options
@scheduler_options
def command(
    sensor_path,
    frames_path,
    points_path,
    dem_paths,
    dem_datum,
    dem_memory_mb,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    output_path,
    chunk_rows,
    trajectory_path,
    max_gap_s,
    fmt,
    scheduler,
    scheduler_file,
    workers,
    quiet,
):
    """Project ground points into the frames' images.

    A point row that carries a frame_id is projected into that frame only; a
    point without one, into every frame (one output row per point and
    frame, with the frame's frame_id, or frame_row when the frames file has
    no frame_id).  Writes the point columns, then u_px, v_px, slant_range_m
    and status (ok, outside_image, behind_camera, beyond_horizon, occluded
    (with --dem), invalid_input).  Pixels of points outside the image are still given.
    """
    n_errors = 0
    with fail_on_input_errors():
        sensor = read_sensor(sensor_path)
        atm = atmosphere_from(refraction, surface_pressure_hpa, surface_temperature_k)
        dem = (
            open_dem(list(dem_paths), datum=dem_datum, memory_mb=dem_memory_mb)
            if dem_paths
            else None
        )
        frames_label = frames_path
        poses, n_errors = trajectory_poses(sensor, trajectory_path, max_gap_s)
        ids, id_column, frames, frame_errors = _read_frames(
            frames_path, sensor, frames_label, poses
        )
        for e in frame_errors:
            click.echo(f"ERROR: {frames_label}: {e}", err=True)
        n_errors += len(frame_errors)
        label = "stdin" if points_path in (None, "-") else points_path
        job = _Job(sensor, atm, dem, ids, id_column, frames, frames_label, label)

        def on_header(names):
            check_header(names, POINT_FIELDS, label, POINT_H)

        with (
            open_client(scheduler, scheduler_file, workers) as client,
            progress(quiet, count_rows(points_path)) as tick,
            open_sink(output_path, sink_format(output_path, fmt), background=True) as out,
        ):
            # on a cluster the workers read their own chunks of a Parquet source: only results travel
            chunks = (
                parquet_ranges(points_path, chunk_rows, on_header)
                if client is not None and is_parquet(points_path)
                else read_chunks(points_path, chunk_rows, label, on_header=on_header)
            )
            for result, errors in ordered_map(client, _project_chunk, job, chunks):
                n_errors += report_row_errors(errors)
                out.write(result)
                tick(len(result))
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)
