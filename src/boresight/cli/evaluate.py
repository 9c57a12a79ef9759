"""``boresight evaluate``: accuracy of a sensor file on check points with known coordinates."""

from __future__ import annotations

import json
import sys

import click
import numpy as np

from boresight.accuracy import along_across, order_statistic, position_errors, summarize
from boresight.chain import projection_centre_ecef
from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    dem_memory_option,
    dem_options,
    fail_on_input_errors,
    read_inputs_with_observations,
    refraction_options,
    sensor_option,
    trajectory_options,
)
from boresight.geolocate import locate, locate_dem
from boresight.terrain import open_dem
from boresight.terrain.dem import posts_around

#: ASPRS Positional Accuracy Standards (2023): at least 30 check points for a statistically meaningful figure.
MIN_CHECKPOINTS = 30


@click.command("evaluate")
@sensor_option()
@click.option(
    "--checkpoints",
    "checks_path",
    required=True,
    help="Observations CSV (frame columns, u_px/v_px, and the truth in gcp_lat_deg, gcp_lon_deg, gcp_h_m).",
)
@dem_options(help="Locate on this terrain (first hit); without it, on each point's known height.")
@dem_memory_option
@refraction_options
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write a PNG scatter of the horizontal errors with the CEP and CE90 circles.",
)
@click.option(
    "--html",
    "html_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write a self-contained HTML map: check points coloured by error, error vectors, the table.",
)
@click.option("--json", "as_json", is_flag=True)
@trajectory_options
def command(
    sensor_path,
    checks_path,
    dem_paths,
    dem_datum,
    dem_memory_mb,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    plot_path,
    html_path,
    as_json,
    trajectory_path,
    max_gap_s,
):
    """Locate every check point's pixel and compare with its known coordinates.

    Prints n, mean, RMS, min, max, CEP (median), CE90 (order statistic), vertical mean and LE90, and the
    along-/across-range split; warns below 30 check points (ASPRS 2023).
    """
    with fail_on_input_errors():
        sensor, atm, obs, errors, n_traj = read_inputs_with_observations(
            sensor_path,
            checks_path,
            refraction,
            surface_pressure_hpa,
            surface_temperature_k,
            trajectory_path,
            max_gap_s,
        )
        n_errors = len(errors) + n_traj
        if dem_paths:
            dem = open_dem(list(dem_paths), datum=dem_datum, memory_mb=dem_memory_mb)
            loc = locate_dem(sensor, obs.frames, dem, refraction=atm)
        else:
            loc = locate(sensor, obs.frames, obs.gcp_h, refraction=atm)
        horiz, vert = position_errors(obs.gcp_lat, obs.gcp_lon, obs.gcp_h, loc.lat, loc.lon, loc.h)
        ok = loc.ok
        s = summarize(np.where(ok, horiz, np.nan))
        centre = np.broadcast_to(projection_centre_ecef(sensor, obs.frames), (obs.n, 3))
        along, across = along_across(
            obs.gcp_lat, obs.gcp_lon, obs.gcp_h, loc.lat, loc.lon, loc.h, centre
        )
        v = vert[ok]
        report = {
            **s.as_dict(),
            "not_located": int((~ok).sum()),
            "vertical_mean_m": float(v.mean()) if v.size else float("nan"),
            "le90_m": order_statistic(np.abs(v), 0.9) if v.size else float("nan"),
            "along_range_mean_m": float(along[ok].mean()) if ok.any() else float("nan"),
            "along_range_rms_m": float(np.sqrt(np.mean(along[ok] ** 2)))
            if ok.any()
            else float("nan"),
            "across_range_mean_m": float(across[ok].mean()) if ok.any() else float("nan"),
            "across_range_rms_m": float(np.sqrt(np.mean(across[ok] ** 2)))
            if ok.any()
            else float("nan"),
            "refraction": atm.label if atm is not None else "none",
            "surface": "dem" if dem_paths else "known height",
        }
        warnings = []
        if s.n < MIN_CHECKPOINTS:
            warnings.append(
                f"only {s.n} check points located: ASPRS (2023) asks for at least {MIN_CHECKPOINTS} "
                "for a meaningful accuracy figure"
            )
        report["warnings"] = warnings
        if as_json:
            click.echo(json.dumps(report, indent=1, allow_nan=True))
        else:
            click.echo(f"check points: {s.n} located, {report['not_located']} not located")
            click.echo(
                f"horizontal (m): mean {s.mean:.2f}  RMS {s.rms:.2f}  min {s.min:.2f}  max {s.max:.2f}  "
                f"CEP {s.cep:.2f}  CE90 {s.ce90:.2f}"
            )
            click.echo(
                f"vertical (m): mean {report['vertical_mean_m']:.2f}  LE90 {report['le90_m']:.2f}"
            )
            click.echo(
                f"along range (m): mean {report['along_range_mean_m']:.2f}  RMS {report['along_range_rms_m']:.2f};  "
                f"across range: mean {report['across_range_mean_m']:.2f}  RMS {report['across_range_rms_m']:.2f}"
            )
            for w in warnings:
                click.echo(f"warning: {w}")
        if html_path:
            import pandas as pd

            from boresight.report.maps import checkpoints_report

            rows = [{"quantity": k, "value": v} for k, v in report.items() if k != "warnings"]
            checkpoints_report(
                html_path,
                f"boresight evaluate: {checks_path}",
                obs,
                {"located": loc},
                tables=[("Accuracy", pd.DataFrame(rows))],
                notes=warnings,
                dem=posts_around(dem, loc.lat[loc.ok], loc.lon[loc.ok]) if dem_paths else None,
            )
        if plot_path:
            from boresight.geodesy import ecef_from_enu, geodetic2ecef
            from boresight.report import scatter_panels

            d = geodetic2ecef(loc.lat, loc.lon, loc.h) - geodetic2ecef(
                obs.gcp_lat, obs.gcp_lon, obs.gcp_h
            )
            en = (np.swapaxes(ecef_from_enu(obs.gcp_lat, obs.gcp_lon), -1, -2) @ d[..., None])[
                ..., 0
            ][:, :2]
            en[~ok] = np.nan
            scatter_panels(
                [(f"{sensor_path}", en, s)], plot_path, title=f"Check points of {checks_path}"
            )
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)
