"""``boresight calibrate``: estimate installation errors from GCP observations, write a calibrated sensor file."""

from __future__ import annotations

import json
import math
import sys

import click

from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    existing_input,
    fail_on_input_errors,
    output_option,
    read_inputs_with_observations,
    refraction_options,
    sensor_option,
    trajectory_options,
)
from boresight.defaults import F_SCALE, LOSSES
from boresight.parameters import PARAMETERS

#: the paper's free set (boresight.pipeline.calibration.PAPER_SET; tests/test_cli.py keeps them equal)
PAPER_SET = "attitude_bias,gimbal_misalignment"


def _positive_finite(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"{value!r}: expected a positive number (σ)")
    return value


@click.command("calibrate")
@sensor_option(
    help="Sensor TOML file: start values, fixed parameters and the [noise] used for weighting."
)
@click.option(
    "--gcps",
    "gcps_path",
    callback=existing_input,
    required=True,
    help="Observations CSV: frame columns, u_px/v_px of the GCP, gcp_lat_deg, gcp_lon_deg, gcp_h_m; '-' is stdin.",
)
@click.option(
    "--free",
    default=PAPER_SET,
    show_default=True,
    help="Comma-separated parameters to estimate: " + ", ".join(p.name for p in PARAMETERS) + ".",
)
@click.option(
    "--method",
    type=click.Choice(["nonlinear", "linear"]),
    default="nonlinear",
    show_default=True,
    help="nonlinear: any --free set, weighted, robust; linear: the paper's estimator of the paper's set.",
)
@click.option(
    "--loss",
    type=click.Choice(list(LOSSES)),
    default="linear",
    show_default=True,
    help="Robust loss for the nonlinear method (huber or soft_l1 resist mis-identified GCPs).",
)
@click.option(
    "--f-scale",
    type=float,
    default=F_SCALE,
    show_default=True,
    callback=_positive_finite,
    help="Residual (in σ) where a robust loss starts to down-weight.",
)
@click.option(
    "--iterations",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Re-linearisations of the linear method (the paper: 1).",
)
@refraction_options
@click.option(
    "--json", "as_json", is_flag=True, help="Print the full result as JSON instead of the table."
)
@click.option(
    "--html",
    "html_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write a self-contained HTML map: the GCPs and where their images put them before and "
    "after calibration (on each GCP's height), with the calibration summary.",
)
@trajectory_options
@output_option(help="Calibrated sensor TOML to write (with a [calibration] table).", required=True)
@click.pass_context
def command(ctx, **o):
    """Estimate installation errors from images of ground control points.

    Each row is one observation: a frame's measurements and the pixel where a
    GCP of known coordinates appears.  Rows with bad values are reported
    (ERROR lines, exit code 1) and left out.  Prints estimate, 1σ,
    correlations, reduced χ², outliers and warnings about parameters the
    geometry cannot separate; writes the calibrated sensor file.
    """
    from boresight.errors import InputError
    from boresight.io import write_sensor
    from boresight.pipeline.calibration import calibrate_observations, calibration_json

    given = {
        name
        for name in ("loss", "f_scale", "iterations")
        if ctx.get_parameter_source(name) != click.core.ParameterSource.DEFAULT
    }
    if o["method"] == "linear" and given & {"loss", "f_scale"}:
        raise click.UsageError(
            "--loss and --f-scale belong to --method nonlinear; the linear estimator is "
            "unweighted least squares"
        )
    if o["method"] == "nonlinear" and "iterations" in given:
        raise click.UsageError(
            "--iterations belongs to --method linear (the nonlinear estimator iterates to "
            "convergence)"
        )
    with fail_on_input_errors():
        sensor, atm, obs, errors, n_traj = read_inputs_with_observations(
            o["sensor_path"],
            o["gcps_path"],
            o["refraction"],
            o["surface_pressure_hpa"],
            o["surface_temperature_k"],
            o["trajectory_path"],
            o["max_gap_s"],
        )
        n_errors = len(errors) + n_traj
        excluded = len({e.row for e in errors})
        done = calibrate_observations(
            sensor,
            obs,
            **{k: o[k] for k in ("free", "method", "loss", "f_scale", "iterations")},
            refraction=atm,
            excluded=excluded,
        )
        undetermined = done.result.undetermined()
        if undetermined:
            # a confident wrong calibration is the one outcome not allowed: the table and its warnings said,
            # nothing written
            click.echo(done.report())
            raise InputError(
                f"{', '.join(undetermined)}: not determined by these observations (their 1σ is infinite: "
                "see the warnings); free fewer parameters, or add views at other headings and tilts — "
                f"{o['output_path']} not written"
            )
        write_sensor(done.sensor, o["output_path"])
        if o["html_path"]:
            _html(o, sensor, done, obs, atm)
        if o["as_json"]:
            click.echo(json.dumps(calibration_json(done.result, excluded), indent=1))
        else:
            click.echo(done.report())
            click.echo(f"\nwrote {o['output_path']}")
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)


def _html(o, sensor, done, obs, atm) -> None:
    """--html: the GCPs and where their images put them before and after calibration."""
    from boresight.geolocate import locate
    from boresight.report.maps import checkpoints_report

    located = {
        "before calibration": locate(sensor, obs.frames, obs.gcp_h, refraction=atm),
        "after calibration": locate(done.sensor, obs.frames, obs.gcp_h, refraction=atm),
    }
    title = f"boresight calibrate: {o['gcps_path']}"
    checkpoints_report(o["html_path"], title, obs, located, notes=[done.report()])
