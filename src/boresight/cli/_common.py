"""Helpers shared by the subcommands: file-level errors, row-error reporting, output streams."""

from __future__ import annotations

from collections.abc import Iterable
import contextlib
import os
import sys

import click

from boresight.errors import BoresightError, OptionError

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
    except OptionError as exc:  # an option the job refused: a usage error naming it, as click's own
        from boresight.io.remote import redact_text

        if exc.option is None:
            raise click.UsageError(redact_text(exc)) from None
        raise click.BadParameter(redact_text(exc), param_hint=exc.option) from None
    except BrokenPipeError:
        # the reader of our stdout went away (`| head`): stop quietly, as Unix filters do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        sys.exit(0)
    except (BoresightError, OSError) as exc:
        from boresight.io.remote import redact_text

        # a presigned URL's signature, a password in a URL: never on the terminal or in a log
        click.echo(f"ERROR: {redact_text(exc)}", err=True)
        sys.exit(EXIT_FAILURE)


def report_row_errors(errors: Iterable) -> int:
    """Print each row error as ``ERROR: row N: field=value: expected``; return how many."""
    count = 0
    for e in errors:
        click.echo(f"ERROR: {e}", err=True)
        count += 1
    return count


def existing_input(ctx, param, value):
    """A click callback for an input path option: ``-`` (stdin), a glob, a URL or a directory of parts pass;
    a plain path that does not exist is a usage error naming the option (``--frames f.csv: no such file``)."""
    if value is None or value == "-" or any(c in str(value) for c in "*?[") or "://" in str(value):
        return value
    import os

    if not os.path.exists(value):
        raise click.BadParameter(f"{value}: no such file or directory", ctx=ctx, param=param)
    return value


def input_source(path: str | None):
    """A path, or stdin for ``-`` / None.  Stdin on a terminal (nothing piped in, no file given) is said
    once on stderr, so that a newcomer does not wait on a silent prompt."""
    if path in (None, "-"):
        if sys.stdin is not None and sys.stdin.isatty():
            click.echo(
                "reading the table from standard input (the terminal): paste CSV and end with Ctrl-D, or "
                "give a file (e.g. --frames frames.csv); Ctrl-C stops",
                err=True,
            )
        return sys.stdin
    return path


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


class InputPath(click.ParamType):
    """A file that must exist — or a URL (``s3://…``, :mod:`boresight.io.remote`), whose absence is said when it
    is opened."""

    name = "path"

    def convert(self, value, param, ctx):
        from boresight.io.remote import is_url

        if is_url(value):
            return value
        return click.Path(exists=True, dir_okay=False).convert(value, param, ctx)


def sensor_option(help="Sensor TOML file.", required=True):
    """``--sensor PATH`` → ``sensor_path``."""
    return click.option(
        "--sensor",
        "sensor_path",
        required=required,
        default=None,
        type=InputPath(),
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


def table_format_option(what: str):
    """``--format csv|parquet|geoparquet`` → ``fmt`` (also picked by the -o name, :func:`~boresight.io.tables.sink_format`)."""
    return click.option(
        "--format",
        "fmt",
        type=click.Choice(["csv", "parquet", "geoparquet"]),
        default="csv",
        show_default=True,
        help=f"Also picked by the -o name (.parquet, .geoparquet); geometry: {what}.",
    )


def dem_memory_option(f):
    """``--dem-memory-mb MB`` → ``dem_memory_mb``: the largest DEM held whole (:func:`boresight.terrain.open_dem`)."""
    from boresight.defaults import DEM_MEMORY_MB

    return click.option(
        "--dem-memory-mb",
        type=click.FloatRange(min=0.0),
        default=DEM_MEMORY_MB,
        show_default=True,
        help="The largest DEM held whole (48 bytes a post at its peak); a larger one (one raster or VRT, "
        "WGS-84 geographic) is read by each chunk in the windows its rays can reach, with the same results "
        "(docs/scaling.md).",
    )(f)


def chunk_rows_option(f):
    """``--chunk-rows N`` → ``chunk_rows`` (bounds memory)."""
    from boresight.defaults import CHUNK_ROWS

    return click.option(
        "--chunk-rows",
        type=click.IntRange(min=1),
        default=CHUNK_ROWS,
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


def surface_cli_options(what: str = "row"):
    """``--dem``/``--dem-datum``, ``--dem-memory-mb``, ``--height``, ``--height-from`` (each *what*'s column) and
    ``--height-sigma-m``, the options :func:`surface_options` reads (live and view)."""

    def deco(f):
        f = click.option("--height-sigma-m", type=float, default=None,
                         help="1σ of the surface height for CE90/LE90, m.")(f)  # fmt: skip
        f = click.option("--height-from", "height_column", default=None,
                         help=f"Or each {what}'s column, e.g. klv_frame_center_h_msl_m (…_msl_m: EGM96 at the "
                         "target).")(f)  # fmt: skip
        f = click.option("--height", "height_m", type=float, default=None,
                         help="Or a constant ellipsoidal height, m.")(f)  # fmt: skip
        f = dem_memory_option(f)
        return dem_options(help="Intersect with terrain (first hit); repeat for a mosaic.")(f)

    return deco


def surface_options(o: dict):
    """The :class:`~boresight.pipeline.Surface` of a command's --dem/--height/--height-from/--height-sigma-m
    options (and --method/--dem-method where it has them): one reading for every command that locates."""
    from boresight.pipeline.surface import surface_from

    extra = {k: o[k] for k in ("method", "dem_method") if k in o}
    return surface_from(
        o["dem_paths"],
        height_m=o["height_m"],
        height_column=o["height_column"],
        dem_datum=o["dem_datum"],
        dem_memory_mb=o["dem_memory_mb"],
        height_sigma_m=o["height_sigma_m"],
        **extra,
    )


def atmosphere_from(refraction: str, pressure_hpa: float, temperature_k: float):
    """The Atmosphere the options describe, or None for --refraction none."""
    if refraction == "none":
        return None
    from boresight.refraction import Atmosphere

    return Atmosphere(pressure_hpa, temperature_k)


def trajectory_options(f):
    """``--trajectory POS.csv`` → ``trajectory_path`` and ``--max-gap-s`` → ``max_gap_s``."""
    f = click.option(
        "--max-gap-s",
        type=float,
        default=1.0,
        show_default=True,
        help="With --trajectory: a row whose time + time_offset_s falls between trajectory samples more "
        "than this far apart (or outside the trajectory) is a row error, never extrapolated.",
    )(f)
    return click.option(
        "--trajectory",
        "trajectory_path",
        callback=existing_input,
        default=None,
        type=click.Path(dir_okay=False),
        help="POS trajectory CSV (time, lat_deg, lon_deg, h_m|h_msl_m, yaw_deg, pitch_deg, roll_deg; any "
        "rate): each row's pose is the trajectory at its 'time' + the sensor's [pos].time_offset_s; "
        "the rows' own pose columns are ignored.",
    )(f)


def trajectory_poses(sensor, trajectory_path, max_gap_s):
    """(TrajectoryPoses or None, number of bad trajectory rows reported): :func:`boresight.pipeline.trajectory_poses`
    with its row errors printed."""
    from boresight.pipeline import trajectory_poses as poses_of

    poses, errors = poses_of(sensor, trajectory_path, max_gap_s)
    for e in errors:
        click.echo(f"ERROR: {trajectory_path}: {e}", err=True)
    return poses, len(errors)


def read_inputs_with_observations(
    sensor_path,
    obs_path,
    refraction,
    pressure_hpa,
    temperature_k,
    trajectory_path=None,
    max_gap_s=1.0,
):
    """Sensor, atmosphere, observations, their row errors, and the number of bad trajectory rows
    (calibrate, evaluate)."""
    from boresight.io import read_sensor
    from boresight.pipeline import read_observations

    sensor = read_sensor(sensor_path)
    atm = atmosphere_from(refraction, pressure_hpa, temperature_k)
    poses, n_traj = trajectory_poses(sensor, trajectory_path, max_gap_s)
    label = "stdin" if obs_path in (None, "-") else obs_path
    obs, errors = read_observations(sensor, input_source(obs_path), label, poses)
    report_row_errors(errors)
    return sensor, atm, obs, errors, n_traj
