"""Helpers shared by the subcommands: file-level errors, row-error reporting, output streams."""

from __future__ import annotations

from collections.abc import Iterable
import contextlib
import os
import sys

import click

from boresight.errors import BoresightError

__all__ = [
    "sensor_option",
    "output_option",
    "dem_options",
    "chunk_rows_option",
    "EXIT_ROW_ERRORS",
    "EXIT_FAILURE",
    "fail_on_input_errors",
    "report_row_errors",
    "output_stream",
    "input_source",
    "refraction_options",
    "atmosphere_from",
]

EXIT_ROW_ERRORS = 1
EXIT_FAILURE = 2


@contextlib.contextmanager
def fail_on_input_errors():
    """Turn boundary exceptions into one ``ERROR: …`` line and exit code 2."""
    try:
        yield
    except BrokenPipeError:
        # the reader of our stdout went away (`| head`): stop quietly, as Unix filters do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        sys.exit(0)
    except (BoresightError, OSError) as exc:
        click.echo(f"ERROR: {exc}", err=True)
        sys.exit(EXIT_FAILURE)


def report_row_errors(errors: Iterable) -> int:
    """Print each row error as ``ERROR: row N: field=value: expected``; return how many."""
    count = 0
    for e in errors:
        click.echo(f"ERROR: {e}", err=True)
        count += 1
    return count


def input_source(path: str | None):
    """A path, or stdin for ``-`` / None."""
    return sys.stdin if path in (None, "-") else path


@contextlib.contextmanager
def output_stream(path: str | None):
    """An open text stream for *path*, stdout for ``-`` / None."""
    if path in (None, "-"):
        yield sys.stdout
        sys.stdout.flush()
    else:
        from boresight.io.atomic import atomic_open

        with atomic_open(
            path, "w", encoding="utf-8", newline=""
        ) as f:  # never a half file under its name
            yield f


# --- the options several commands share (rasterio's `rio/options.py` pattern): one definition each -----------

DEM_DATUM_HELP = (
    "Vertical datum of the DEM heights: ellipsoid, egm96, egm2008 or a geoid grid file. "
    "Required unless the format defines it (DTED/SRTM: egm96)."
)


def sensor_option(help="Sensor TOML file.", required=True):
    """``--sensor PATH`` → ``sensor_path``."""
    return click.option(
        "--sensor",
        "sensor_path",
        required=required,
        default=None,
        type=click.Path(dir_okay=False),
        help=help,
    )


def output_option(help="Output file; '-' writes stdout.", required=False):
    """``-o/--output PATH`` → ``output_path`` (stdout by default unless *required*); written atomically."""
    if required:
        return click.option(
            "-o",
            "--output",
            "output_path",
            required=True,
            type=click.Path(dir_okay=False),
            help=help,
        )
    return click.option("-o", "--output", "output_path", default="-", show_default=True, help=help)


def dem_options(help="A DEM file (GeoTIFF, DTED, SRTM .hgt); repeat for a mosaic."):
    """``--dem PATH`` (repeatable) → ``dem_paths`` and ``--dem-datum`` → ``dem_datum``."""

    def decorate(f):
        f = click.option("--dem-datum", default=None, help=DEM_DATUM_HELP)(f)
        return click.option(
            "--dem", "dem_paths", multiple=True, type=click.Path(dir_okay=False), help=help
        )(f)

    return decorate


def chunk_rows_option(f):
    """``--chunk-rows N`` → ``chunk_rows`` (bounds memory)."""
    from boresight.io.frames_csv import DEFAULT_CHUNK_ROWS

    return click.option(
        "--chunk-rows",
        type=click.IntRange(min=1),
        default=DEFAULT_CHUNK_ROWS,
        show_default=True,
        help="Rows processed at a time (bounds memory).",
    )(f)


def refraction_options(f):
    """--refraction / --surface-pressure-hpa / --surface-temperature-k, shared by locate and project."""
    f = click.option(
        "--surface-temperature-k",
        type=float,
        default=288.15,
        show_default=True,
        help="Mean-sea-level (H = 0) temperature of the atmosphere, K.",
    )(f)
    f = click.option(
        "--surface-pressure-hpa",
        type=float,
        default=1013.25,
        show_default=True,
        help="Mean-sea-level (H = 0) pressure of the atmosphere, hPa.",
    )(f)
    f = click.option(
        "--refraction",
        type=click.Choice(["standard", "none"]),
        default="standard",
        show_default=True,
        help="standard: the line of sight is the apparent direction through a US-76 atmosphere "
        "(MODEL §6.3); none: straight rays.",
    )(f)
    return f


def atmosphere_from(refraction: str, pressure_hpa: float, temperature_k: float):
    """The Atmosphere the options describe, or None for --refraction none."""
    if refraction == "none":
        return None
    from boresight.refraction import Atmosphere

    return Atmosphere(pressure_hpa, temperature_k)


def read_inputs_with_observations(sensor_path, obs_path, refraction, pressure_hpa, temperature_k):
    """Sensor, atmosphere, observations and the number of rows reported bad (calibrate, evaluate)."""
    from boresight.io import read_sensor
    from boresight.io.observations_csv import read_observations_csv

    sensor = read_sensor(sensor_path)
    atm = atmosphere_from(refraction, pressure_hpa, temperature_k)
    label = "stdin" if obs_path in (None, "-") else obs_path
    obs, errors, _ = read_observations_csv(input_source(obs_path), sensor, name=label)
    report_row_errors(errors)
    return sensor, atm, obs, errors
