"""``boresight locate``: pixels of frames → ground points (a filter: CSV in, CSV out)."""

from __future__ import annotations

import sys

import click
import numpy as np

from boresight.cli._common import (EXIT_ROW_ERRORS, fail_on_input_errors, input_source, output_stream,
                                   report_row_errors)
from boresight.errors import InputError
from boresight.geolocate import locate
from boresight.io import read_sensor
from boresight.io.frames_csv import DEFAULT_CHUNK_ROWS, Field, numeric_column, read_frames_csv
from boresight.io.targets_csv import append_columns, write_table


@click.command("locate")
@click.option("--sensor", "sensor_path", required=True, type=click.Path(dir_okay=False), help="Sensor TOML file.")
@click.option("--frames", "frames_path", default="-", show_default=True,
              help="Frames CSV (one row per pixel to locate); '-' reads stdin.")
@click.option("--height", "height_m", type=float, default=None,
              help="Intersect every ray with this ellipsoidal height, m.")
@click.option("--height-from", "height_column", default=None,
              help="Take each row's intersection height (ellipsoidal, m) from this column, e.g. target_h_m.")
@click.option("--method", type=click.Choice(["exact", "paper"]), default="exact", show_default=True,
              help="exact: the surface of constant geodetic height (0.1 mm); paper: eq. 2 as printed (comparison only).")
@click.option("-o", "--output", "output_path", default="-", show_default=True, help="Output CSV; '-' writes stdout.")
@click.option("--chunk-rows", type=click.IntRange(min=1), default=DEFAULT_CHUNK_ROWS, show_default=True,
              help="Rows processed at a time (bounds memory).")
def command(sensor_path, frames_path, height_m, height_column, method, output_path, chunk_rows):
    """Locate each row's pixel on the ground.

    Reads frames (POS position and attitude, gimbal angles, pixel u_px/v_px;
    docs/formats.md), writes the input columns followed by target_lat_deg,
    target_lon_deg, target_h_m, slant_range_m and status (ok,
    no_intersection, behind_camera, invalid_input, not_converged).  Exactly
    one of --height or --height-from is required.
    """
    if (height_m is None) == (height_column is None):
        raise click.UsageError("give exactly one of --height H_M or --height-from COLUMN")
    if height_m is not None and not (np.isfinite(height_m) and -12_000 <= height_m <= 10_000_000):
        raise click.BadParameter(f"{height_m!r}: expected an ellipsoidal height in [-12000, 1e7] m", param_hint="--height")
    n_errors = 0
    with fail_on_input_errors():
        sensor = read_sensor(sensor_path)
        label = "stdin" if frames_path in (None, "-") else frames_path
        with output_stream(output_path) as out:
            header = True
            for table, frames, errors, first in read_frames_csv(input_source(frames_path), sensor, chunk_rows, name=label):
                if height_column is not None:
                    if height_column not in table.columns:
                        raise InputError(f"{label}: --height-from column {height_column!r} not found; columns: {', '.join(table.columns)}")
                    height = numeric_column(table, Field(height_column, -12_000, 10_000_000), first, errors)
                    errors.sort(key=lambda e: e.row)
                else:
                    height = height_m
                located = locate(sensor, frames, height, method=method)
                n_errors += report_row_errors(errors)
                result, replaced = append_columns(table, {
                    "target_lat_deg": located.lat_deg,
                    "target_lon_deg": located.lon_deg,
                    "target_h_m": located.h,
                    "slant_range_m": located.slant_range,
                }, located.status)
                if header and replaced:
                    click.echo(f"warning: input column(s) {', '.join(replaced)} replaced by the located values", err=True)
                write_table(result, out, header)
                header = False
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)
