"""``boresight calibrate``: estimate installation errors from GCP observations, write a calibrated sensor file."""

from __future__ import annotations

from dataclasses import replace
import datetime as dt
import json
import sys

import click
import numpy as np

from boresight.calibrate import LOSSES, estimate_linear, estimate_nonlinear
from boresight.calibrate.nonlinear import DEFAULT_F_SCALE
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
from boresight.io import write_sensor
from boresight.parameters import BY_NAME, PARAMETERS

_PAPER_SET = "attitude_bias,gimbal_misalignment"


def format_report(cal, excluded: int) -> str:
    """The human-readable table of a calibration."""
    est, sig, _ = cal.file_units()
    start = cal.start * np.array([1.0 / BY_NAME[n].to_internal for n, _ in cal.names])
    lines = [
        f"boresight calibrate — {cal.method}, loss {cal.loss}, {cal.n_obs} observations"
        + (f" ({excluded} rows excluded, see ERROR lines)" if excluded else ""),
        "",
        f"{'parameter':30s} {'start':>12s} {'estimate':>12s} {'1σ':>11s}  unit",
    ]
    for label, name_i, s0, e, s in zip(cal.labels(), cal.names, start, est, sig):
        lines.append(f"{label:30s} {s0:12.6f} {e:12.6f} {s:11.6f}  {BY_NAME[name_i[0]].file_unit}")
    f = cal.fit
    lines += [
        "",
        f"reduced χ² {f.chi2_reduced:.3f}   condition number {f.condition_number:.3g}   "
        f"residual RMS {f.rms_px:.3f} px   outliers {int(f.outlier.sum())}",
    ]
    strong = [
        (cal.labels()[a], cal.labels()[b], f.correlation[a, b])
        for a in range(len(cal.names))
        for b in range(a + 1, len(cal.names))
        if abs(f.correlation[a, b]) > 0.5
    ]
    if strong:
        lines.append(
            "correlations above 0.5: " + "; ".join(f"{a} ~ {b} {c:+.2f}" for a, b, c in strong)
        )
    for w in cal.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def calibration_json(cal, excluded: int) -> dict:
    rec = cal.record(dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    rec["rows_excluded"] = excluded
    rec["residuals"] = [
        {
            "row": int(r),
            "du_px": round(float(d[0]), 6),
            "dv_px": round(float(d[1]), 6),
            "norm_sigma": round(float(n), 4),
            "outlier": bool(o),
        }
        for r, d, n, o in zip(cal.rows, cal.fit.residual_px, cal.fit.residual_norm, cal.fit.outlier)
    ]
    return rec


def _positive_finite(ctx, param, value):
    if value is not None and not (np.isfinite(value) and value > 0):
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
    default=_PAPER_SET,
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
    default=DEFAULT_F_SCALE,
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
def command(
    ctx,
    sensor_path,
    gcps_path,
    free,
    method,
    loss,
    f_scale,
    iterations,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    as_json,
    html_path,
    trajectory_path,
    max_gap_s,
    output_path,
):
    """Estimate installation errors from images of ground control points.

    Each row is one observation: a frame's measurements and the pixel where a
    GCP of known coordinates appears.  Rows with bad values are reported
    (ERROR lines, exit code 1) and left out.  Prints estimate, 1σ,
    correlations, reduced χ², outliers and warnings about parameters the
    geometry cannot separate; writes the calibrated sensor file.
    """
    given = {
        name
        for name in ("loss", "f_scale", "iterations")
        if ctx.get_parameter_source(name) != click.core.ParameterSource.DEFAULT
    }
    if method == "linear" and given & {"loss", "f_scale"}:
        raise click.UsageError(
            "--loss and --f-scale belong to --method nonlinear; the linear estimator is "
            "unweighted least squares"
        )
    if method == "nonlinear" and "iterations" in given:
        raise click.UsageError(
            "--iterations belongs to --method linear (the nonlinear estimator iterates to "
            "convergence)"
        )
    with fail_on_input_errors():
        sensor, atm, obs, errors, n_traj = read_inputs_with_observations(
            sensor_path,
            gcps_path,
            refraction,
            surface_pressure_hpa,
            surface_temperature_k,
            trajectory_path,
            max_gap_s,
        )
        n_errors = len(errors) + n_traj
        excluded = len({e.row for e in errors})
        if method == "linear":
            if free != _PAPER_SET:
                raise click.UsageError(
                    "--method linear estimates the paper's set only "
                    f"(--free {_PAPER_SET}); use --method nonlinear for others"
                )
            cal = estimate_linear(sensor, obs, iterations=iterations, refraction=atm)
        else:
            cal = estimate_nonlinear(
                sensor, obs, free=free, loss=loss, f_scale=f_scale, refraction=atm
            )
        record = cal.record(dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
        record["rows_excluded"] = excluded
        record["refraction"] = atm.label if atm is not None else "none"
        write_sensor(replace(cal.sensor, calibration=record), output_path)
        if html_path:
            from boresight.geolocate import locate
            from boresight.report.maps import checkpoints_report

            located = {
                "before calibration": locate(sensor, obs.frames, obs.gcp_h, refraction=atm),
                "after calibration": locate(cal.sensor, obs.frames, obs.gcp_h, refraction=atm),
            }
            checkpoints_report(
                html_path,
                f"boresight calibrate: {gcps_path}",
                obs,
                located,
                notes=[format_report(cal, excluded)],
            )
        if as_json:
            click.echo(json.dumps(calibration_json(cal, excluded), indent=1))
        else:
            click.echo(format_report(cal, excluded))
            click.echo(f"\nwrote {output_path}")
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)
