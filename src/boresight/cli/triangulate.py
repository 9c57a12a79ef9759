"""``boresight triangulate``: looks at the same target from several frames → one position per target."""

from __future__ import annotations

import math
import sys

import click
import numpy as np
import pandas as pd

from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    atmosphere_from,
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
from boresight.errors import InputError


@click.command("triangulate")
@sensor_option()
@click.option(
    "--frames",
    "frames_path",
    callback=existing_input,
    default="-",
    show_default=True,
    help="Frames CSV, one row per look: pose, gimbal, the target's pixel u_px/v_px and target_id; "
    "'-' reads stdin.",
)
@click.option(
    "--target-column",
    default="target_id",
    show_default=True,
    help="The column naming the target each look sees.",
)
@dem_options(
    help="A height prior: the target lies on this terrain within the DEM's σ (--height-prior-sigma-m)."
)
@dem_memory_option
@click.option(
    "--height-prior",
    type=float,
    default=None,
    help="Or a constant ellipsoidal height prior, m (with --height-prior-sigma-m).",
)
@click.option(
    "--height-prior-sigma-m",
    type=float,
    default=None,
    help="1σ of the height prior, m (default for a DEM: 8 m for DTED/SRTM, else required).",
)
@refraction_options
@click.option(
    "--loss",
    type=click.Choice(["linear", "huber", "soft_l1"]),
    default="huber",
    show_default=True,
    help="Robust losses down-weight a wrong look (flagged in n_flagged).",
)
@click.option(
    "--f-scale", type=float, default=2.0, show_default=True, help="Where the robust loss starts, σ."
)
@click.option(
    "--min-angle-deg",
    type=float,
    default=1.0,
    show_default=True,
    help="Without a prior, looks meeting at a smaller angle give status weak_geometry.",
)
@click.option(
    "--uncertainty",
    "with_uncertainty",
    is_flag=True,
    help="Add cep_m, ce90_m, le90_m and the error ellipse (from the [noise] table and the prior).",
)
@trajectory_options
@output_option(help="Targets CSV ('-' writes stdout), .parquet or .geoparquet.")
@table_format_option("the triangulated target")
def command(
    sensor_path,
    frames_path,
    target_column,
    dem_paths,
    dem_datum,
    dem_memory_mb,
    height_prior,
    height_prior_sigma_m,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    loss,
    f_scale,
    min_angle_deg,
    with_uncertainty,
    trajectory_path,
    max_gap_s,
    output_path,
    fmt,
):
    """Intersect the looks of each target in space: no DEM needed.

    Rows sharing a target_id are looks at one target (from along the flight path).  Writes one row per
    target: target_id, target_lat_deg, target_lon_deg, target_h_m, target_h_msl_m, n_looks, n_flagged,
    intersection_angle_deg, residual_rms_px, status (ok, few_looks, weak_geometry, not_converged) and, with
    --uncertainty, cep_m, ce90_m, le90_m and the error ellipse.  Bad rows are reported and left out of
    their target.
    """
    from boresight.io import read_sensor
    from boresight.io.frames_csv import read_frames_csv
    from boresight.io.tables import open_sink, sink_format
    from boresight.sensor import concat_frames
    from boresight.terrain import open_dem
    from boresight.triangulate import triangulate

    if dem_paths and height_prior is not None:
        raise click.UsageError("give --dem or --height-prior, not both")
    for name, value in (("--height-prior-sigma-m", height_prior_sigma_m), ("--f-scale", f_scale)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise click.BadParameter(f"{value!r}: expected a positive number", param_hint=name)
    if height_prior is not None and height_prior_sigma_m is None:
        raise click.UsageError("--height-prior needs --height-prior-sigma-m")
    if not (math.isfinite(min_angle_deg) and 0 <= min_angle_deg < 90):
        raise click.BadParameter(
            f"{min_angle_deg!r}: expected degrees in [0, 90)", param_hint="--min-angle-deg"
        )
    with fail_on_input_errors():
        sensor = read_sensor(sensor_path)
        atm = atmosphere_from(refraction, surface_pressure_hpa, surface_temperature_k)
        poses, n_errors = trajectory_poses(sensor, trajectory_path, max_gap_s)
        dem = (
            open_dem(
                list(dem_paths),
                datum=dem_datum,
                sigma_h=height_prior_sigma_m,
                memory_mb=dem_memory_mb,
            )
            if dem_paths
            else None
        )
        label = "stdin" if frames_path in (None, "-") else frames_path
        tables, frames_list = [], []
        for table, frames, errors, first in read_frames_csv(
            input_source(frames_path), sensor, name=label, poses=poses
        ):
            if target_column not in table.columns:
                raise InputError(
                    f"{label}: no '{target_column}' column (give --target-column NAME); columns found: "
                    f"{', '.join(map(str, table.columns))}"
                )
            ids = table[target_column].astype(str).str.strip()
            for k in np.flatnonzero((ids == "").to_numpy()):
                from boresight.io.frames_csv import RowError

                errors.append(RowError(first + int(k), target_column, "", "a target identifier"))
            errors.sort(key=lambda e: e.row)
            n_errors += report_row_errors(errors)
            bad = np.zeros(len(table), dtype=bool)
            for e in errors:
                bad[e.row - first] = True
            keep = np.flatnonzero(~bad)
            tables.append(ids.to_numpy(dtype=object)[keep])
            frames_list.append(frames.take(keep))
        target = np.concatenate(tables) if tables else np.array([], dtype=object)
        if target.size == 0:
            raise InputError(f"{label}: no usable looks")
        frames = concat_frames(frames_list)
        ids, tri = triangulate(
            sensor,
            frames,
            target,
            refraction=atm,
            dem=dem,
            height=height_prior,
            height_sigma_m=height_prior_sigma_m,
            loss=loss,
            f_scale=f_scale,
            min_angle_deg=min_angle_deg,
        )
        out = _table(ids, tri, with_uncertainty, target_column)
        out["refraction"] = atm.label if atm is not None else "none"
        out_fmt = sink_format(output_path, fmt)
        if out_fmt != "csv" and output_path in (None, "-"):
            raise InputError(f"--format {out_fmt} writes a file: give -o FILE.parquet")
        with open_sink(output_path, out_fmt) as sink:
            sink.write(out)
        counts = pd.Series(out["status"]).value_counts()
        click.echo(
            f"{len(ids)} targets from {target.size} looks: "
            + ", ".join(f"{k} {v}" for k, v in counts.items()),
            err=True,
        )
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)


def _table(ids, tri, with_uncertainty, target_column):
    from boresight import status as st
    from boresight.geodesy.geoid import egm96

    d = np.degrees
    ok = tri.status == st.OK
    n_geoid = np.where(
        ok, egm96().undulation(np.nan_to_num(tri.lat), np.nan_to_num(tri.lon)), np.nan
    )
    cols = {
        target_column: ids,
        "target_lat_deg": np.round(d(tri.lat), 9),
        "target_lon_deg": np.round(d(tri.lon), 9),
        "target_h_m": np.round(tri.h, 3),
        "target_h_msl_m": np.round(tri.h - n_geoid, 3),
        "n_looks": tri.n_looks,
        "n_flagged": tri.n_flagged,
        "intersection_angle_deg": np.round(d(tri.intersection_angle), 4),
        "residual_rms_px": np.round(tri.residual_rms_px, 3),
        "status": st.names(tri.status),
    }
    out = pd.DataFrame(cols)
    if with_uncertainty:
        u = tri.uncertainty()
        for k, v in (
            ("cep_m", u.cep),
            ("ce90_m", u.ce90),
            ("le90_m", u.le90),
            ("ellipse_major_m", u.major),
            ("ellipse_minor_m", u.minor),
            ("ellipse_azimuth_deg", u.azimuth_deg),
        ):
            out[k] = np.where(ok, np.round(v, 3), np.nan)
    return out
