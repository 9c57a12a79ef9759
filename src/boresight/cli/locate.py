"""``boresight locate``: pixels of frames → ground points (a filter: CSV in, CSV out).

The work is :mod:`boresight.pipeline.locate`'s; this module parses the options, reports and sets the exit code.
"""

from __future__ import annotations

import sys

import click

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
    surface_options,
    trajectory_options,
    trajectory_poses,
)
from boresight.cli._parallel import open_client, ordered_map, progress, scheduler_options

STREAMED = ("csv", "parquet", "geoparquet")
#: set to 0: every file read the full way (pandas), never the plain way (the tests compare the two)
PLAIN_ENV = "BORESIGHT_PLAIN_CSV"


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
def command(**o):
    """Locate each row's pixel on the ground.

    Reads frames (POS position and attitude, gimbal angles, pixel u_px/v_px;
    docs/formats.md), writes the input columns followed by target_lat_deg,
    target_lon_deg, target_h_m (ellipsoidal), slant_range_m and status (ok,
    no_intersection, behind_camera, invalid_input, not_converged; with a DEM
    also outside_dem, nodata, and a target_h_msl_m column), and a refraction
    column naming the atmosphere used.  Exactly one of --height, --height-from
    or --dem is required.
    """
    from boresight.errors import InputError
    from boresight.io import read_sensor
    from boresight.io.tables import sink_format
    from boresight.pipeline.locate import LocateJob, is_parts_dir

    out_path, fmt = o["output_path"], o["fmt"]
    with fail_on_input_errors():
        surface = surface_options(o)
        sensor = read_sensor(o["sensor_path"])
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        poses, n_errors = trajectory_poses(sensor, o["trajectory_path"], o["max_gap_s"])
        label = "stdin" if o["frames_path"] in (None, "-") else o["frames_path"]
        job = LocateJob(sensor, surface, atm, o["with_uncertainty"], o["with_mgrs"], label)
        if o["with_uncertainty"] and sensor.noise.source == "defaults":
            from boresight.pipeline.locate import DEFAULT_NOISE

            click.echo(f"warning: --uncertainty: {DEFAULT_NOISE}", err=True)
        if fmt == "html" and out_path in (None, "-"):
            raise InputError("--format html writes a file: give -o REPORT.html")
        out_fmt = sink_format(out_path, fmt) if fmt in STREAMED else fmt
        if out_fmt in ("parquet", "geoparquet") and out_path in (None, "-"):
            raise InputError(f"--format {out_fmt} writes a file: give -o FILE.parquet")
        if not is_parts_dir(out_path) and o["resume"]:
            raise click.UsageError("--resume works with a directory of parts (-o DIR/)")
        if _plain_done(job, o, poses, out_fmt):
            return
        run = _parts if is_parts_dir(out_path) else _table
        n_errors += run(job, o, poses, out_fmt)
    if n_errors:
        sys.exit(EXIT_ROW_ERRORS)


def _plain_done(job, o, poses, fmt) -> bool:
    """A small plain CSV file located and written without pandas (boresight.io.plain_csv, issue 45 goal 4: a
    one-row `locate` in ≤ 0.6 s), the same bytes as the full way; False when the full way must run (it then reads
    the input from the start: stdin's bytes read here are handed on in ``o["frames_path"]``)."""
    import os

    from boresight.io.plain_csv import PLAIN_MAX_BYTES, read_head, read_plain
    from boresight.io.remote import is_url
    from boresight.pipeline.locate import is_parts_dir, locate_plain

    path, out_path = o["frames_path"], o["output_path"]
    if (
        os.environ.get(PLAIN_ENV) == "0"
        or is_parts_dir(out_path)
        or fmt != "csv"
        or poses is not None
        or o["scheduler"] != "serial"
        or o["scheduler_file"] is not None
        or o["workers"] is not None
        or (out_path not in (None, "-") and is_url(out_path))
    ):
        return False
    if path in (None, "-"):
        if sys.stdin is None or sys.stdin.isatty() or not hasattr(sys.stdin, "buffer"):
            return False
        data, o["frames_path"] = read_head(sys.stdin.buffer)
    elif not is_url(path) and os.path.isfile(path) and os.path.getsize(path) <= PLAIN_MAX_BYTES:
        if path.lower().endswith((".parquet", ".pq", ".geoparquet")):
            return False
        with open(path, "rb") as f:
            data = f.read()
    else:
        return False
    plain = read_plain(data) if data is not None else None
    if (
        plain is None or len(plain) > o["chunk_rows"]
    ):  # more rows than a chunk: the full way's chunks
        return False
    got = locate_plain(job, plain)
    if got is None:
        return False
    text, replaced = got
    if replaced:
        from boresight.pipeline.locate import replaced_warning

        click.echo(f"warning: {replaced_warning(replaced)}", err=True)
    with output_stream(out_path) as out:
        out.write(text)
    return True


def _chunks_reported(results, said: set, tick):
    """Each chunk's row errors printed and its warnings said once per run; yields the chunks."""
    from boresight.pipeline.locate import (
        EXACT_HEIGHT_WARNING,
        consistency_warning,
        replaced_warning,
    )

    for chunk in results:
        report_row_errors(chunk.errors)
        if chunk.exact_zero and "exact" not in said:  # once per run
            click.echo(f"warning: {EXACT_HEIGHT_WARNING}", err=True)
            said.add("exact")
        table = getattr(chunk, "table", None)  # a part written to a directory holds no table here
        if (
            table is not None
            and "consistency" not in said
            and (text := consistency_warning(table, "these rows"))
        ):
            click.echo(f"warning: {text}", err=True)  # once per run, with the first chunk's figures
            said.add("consistency")
        if (
            chunk.replaced and "chunk" not in said
        ):  # the same columns in every chunk: said for the first
            click.echo(f"warning: {replaced_warning(chunk.replaced)}", err=True)
        said.add("chunk")
        tick(chunk.rows if hasattr(chunk, "rows") else len(chunk.table))
        yield chunk


def _parts(job, o, poses, fmt) -> int:
    """-o DIR/: one part file per partition; returns the number of row errors."""
    from boresight.io.tables import count_rows
    from boresight.pipeline.locate import locate_part, part_tasks

    tasks, skipped = part_tasks(
        job, o["frames_path"], o["output_path"], o["fmt"], o["chunk_rows"], poses, o["resume"]
    )
    with (
        open_client(o["scheduler"], o["scheduler_file"], o["workers"]) as client,
        progress(o["quiet"], count_rows(o["frames_path"])) as tick,
    ):
        results = ordered_map(client, locate_part, job, tasks)
        n = sum(len(c.errors) for c in _chunks_reported(results, set(), tick))
    if skipped:
        click.echo(f"--resume: {len(skipped)} part(s) already complete, skipped", err=True)
    return n


def _table(job, o, poses, fmt) -> int:
    """One output: streamed (CSV/Parquet), else collected (GeoJSON, KML, CoT, HTML); returns the row errors."""
    import contextlib

    import pandas as pd

    from boresight.io.tables import count_rows, open_sink
    from boresight.pipeline.locate import DemCoverage, located_chunks

    out_path, streaming, seen, collected = o["output_path"], fmt in STREAMED, DemCoverage(), []
    sink = open_sink(out_path, fmt, background=True) if streaming else contextlib.nullcontext()
    n = 0
    with (
        open_client(o["scheduler"], o["scheduler_file"], o["workers"]) as client,
        progress(o["quiet"], count_rows(o["frames_path"])) as tick,
        sink as out,
    ):
        results = located_chunks(job, o["frames_path"], o["chunk_rows"], poses, client, ordered_map)
        for chunk in _chunks_reported(results, set(), tick):
            n += len(chunk.errors)
            seen.add(chunk.table)
            if streaming:
                out.write(chunk.table)
            else:
                collected.append(chunk.table)
    if job.surface.dem is not None and (missed := seen.missed(job.surface.dem)):
        click.echo(f"warning: {missed}", err=True)
    if not streaming:
        table = pd.concat(collected, ignore_index=True) if collected else pd.DataFrame()
        n += _write_collected(job, table, out_path, fmt)
    return n


def _write_collected(job, table, out_path, fmt) -> int:
    """GeoJSON, KML, CoT or the HTML report of every located row; returns the rows refused (CoT times)."""
    from boresight.io.products import to_cot, to_geojson, to_kml
    from boresight.pipeline.locate import report_dem

    if fmt == "html":
        from boresight.report.maps import located_report

        title, dem = f"boresight locate: {job.label}", report_dem(job.surface.dem, table)
        info = located_report(table, out_path, title=title, dem=dem)
        n_targets = info["features"].get("located targets", 0)
        click.echo(
            f"wrote {out_path} ({info['bytes'] / 1e6:.2f} MB, {n_targets} located targets)",
            err=True,
        )
        return 0
    errors: list[str] = []
    with output_stream(out_path) as out:
        writer = {"geojson": to_geojson, "kml": to_kml}.get(fmt)
        if fmt == "cot":
            unknown = not job.surface.height_sigma_known and "target_h_sigma_m" not in table
            out.write(to_cot(table, errors=errors, height_error_unknown=unknown))
        else:
            out.write(writer(table))
    return report_row_errors(errors)
