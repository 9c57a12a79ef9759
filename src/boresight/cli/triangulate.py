"""``boresight triangulate``: looks at the same target from several frames → one position per target."""

from __future__ import annotations

import sys

import click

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
def command(**o):
    """Intersect the looks of each target in space: no DEM needed.

    Rows sharing a target_id are looks at one target (from along the flight path).  Writes one row per
    target: target_id, target_lat_deg, target_lon_deg, target_h_m, target_h_msl_m, n_looks, n_flagged,
    intersection_angle_deg, residual_rms_px, miss_m (the solution's RMS distance from the looks' rays), chi2 and
    chi2_dof (the looks' whitened residuals), status (ok, few_looks, weak_geometry, not_converged,
    looks_disagree: they fit no one point) and, with
    --uncertainty, cep_m, ce90_m, le90_m and the error ellipse.  Bad rows are reported and left out of
    their target.
    """
    from boresight.io import read_sensor
    from boresight.pipeline.calibration import check_triangulation, read_looks, triangulation_table
    from boresight.terrain import open_dem
    from boresight.triangulate import triangulate

    dem_paths, prior, prior_sigma = (
        list(o["dem_paths"]),
        o["height_prior"],
        o["height_prior_sigma_m"],
    )
    with fail_on_input_errors():
        check_triangulation(dem_paths, prior, prior_sigma, o["f_scale"], o["min_angle_deg"])
        sensor = read_sensor(o["sensor_path"])
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        poses, n_errors = trajectory_poses(sensor, o["trajectory_path"], o["max_gap_s"])
        dem = (
            open_dem(
                dem_paths, datum=o["dem_datum"], sigma_h=prior_sigma, memory_mb=o["dem_memory_mb"]
            )
            if dem_paths
            else None
        )
        label = "stdin" if o["frames_path"] in (None, "-") else o["frames_path"]
        target, frames, errors = read_looks(
            input_source(o["frames_path"]), sensor, label, o["target_column"], poses
        )
        n_errors += report_row_errors(errors)
        ids, tri = triangulate(
            sensor,
            frames,
            target,
            refraction=atm,
            dem=dem,
            height=prior,
            height_sigma_m=prior_sigma,
            loss=o["loss"],
            f_scale=o["f_scale"],
            min_angle_deg=o["min_angle_deg"],
        )
        out = triangulation_table(ids, tri, o["with_uncertainty"], o["target_column"], atm)
        _write(o, out, len(ids), target.size)
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)


def _write(o, out, n_targets: int, n_looks: int) -> None:
    """The targets table to -o (CSV, Parquet, GeoParquet) and the one-line summary."""
    import pandas as pd

    from boresight.io.tables import open_sink, sink_format

    out_fmt = sink_format(o["output_path"], o["fmt"])
    if out_fmt != "csv" and o["output_path"] in (None, "-"):
        raise InputError(f"--format {out_fmt} writes a file: give -o FILE.parquet")
    with open_sink(o["output_path"], out_fmt) as sink:
        sink.write(out)
    counts = pd.Series(out["status"]).value_counts()
    summary = ", ".join(f"{k} {v}" for k, v in counts.items())
    click.echo(f"{n_targets} targets from {n_looks} looks: {summary}", err=True)
