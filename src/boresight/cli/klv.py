"""``boresight klv``: MISB ST 0601 KLV — a raw stream or straight from a video — → frames CSV for ``locate``.

The work is :mod:`boresight.pipeline.klv`'s; this module parses the options, reports and sets the exit code.
"""

from __future__ import annotations

import os
import sys

import click

from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    InputPath,
    fail_on_input_errors,
    output_option,
    output_stream,
)
from boresight.cli._parallel import scheduler_options


@click.command("klv")
@click.argument("klv_path", type=click.Path(exists=False))
@output_option(help="Frames CSV; '-' writes stdout.")
@click.option(
    "--list",
    "list_streams_",
    is_flag=True,
    help="Print the file's streams (KLV ones marked) and exit.",
)
@click.option(
    "--stream",
    "stream_index",
    type=int,
    default=None,
    help="The KLV stream to read (default: the first that holds ST 0601).",
)
@click.option(
    "--at",
    "at",
    type=click.Choice(["packets", "frames"]),
    default="packets",
    show_default=True,
    help="packets: a row per KLV packet; frames: a row per video frame, the pose interpolated to it.",
)
@click.option(
    "--max-gap-s",
    type=click.FloatRange(min=0.0, min_open=True),
    default=1.0,
    show_default=True,
    help="With --at frames (and --targets): a frame farther than this from a packet on either side "
    "gets klv_status klv_gap and no pose.",
)
@click.option(
    "--klv-latency-ms",
    type=float,
    default=0.0,
    show_default=True,
    help="The metadata lags the video by this much: a packet with PTS p describes the frame at p − L.",
)
@click.option(
    "--sensor-out",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write a sensor TOML for these frames (az-el gimbal, this image size, no installation errors).",
)
@click.option(
    "--width-px",
    type=click.IntRange(min=1),
    default=None,
    help="Image width (not in ST 0601); default: the video's, else 1920.",
)
@click.option(
    "--height-px",
    type=click.IntRange(min=1),
    default=None,
    help="Image height; default: the video's, else 1080.",
)
@click.option(
    "--points",
    type=click.Choice(["centre", "all", "vmti"]),
    default="centre",
    show_default=True,
    help="centre: the image centre; all: also the four image corners; vmti: one row per ST 0903 "
    "detection (tag 74) at its centroid.",
)
@click.option(
    "--hfov-deg",
    type=click.FloatRange(0.0, 180.0, min_open=True, max_open=True),
    default=None,
    help="Horizontal field of view for packets without tag 16 (otherwise such rows are flagged).",
)
@click.option(
    "--targets",
    "targets_path",
    type=InputPath(),
    default=None,
    help="A target track CSV (frame_index or pts_s or time, u_px, v_px, optional track_id): one row per "
    "target, with the pose at its time, ready for locate.",
)
@click.option(
    "--target-columns",
    default=None,
    help="Map the track's columns, e.g. 'frame_index=Frame,u_px=X pixels,v_px=Y pixels'.",
)
@click.option(
    "--frame-index-base",
    type=click.IntRange(0, 1),
    default=0,
    show_default=True,
    help="The track's frame numbers count from 0 or from 1.",
)
@click.option(
    "--accept-bad-checksum",
    is_flag=True,
    help="Keep packets whose BCC-16 checksum does not verify.",
)
@click.option(
    "--klv-time",
    "klv_time",
    type=click.Choice(["misp", "posix"]),
    default=None,
    help="What tag 2 holds: misp (ST 0603, the standard: UTC = tag 2 + tag 137 + tag 136, else − TAI−UTC "
    "from the leap-second table) or posix (an encoder that writes UTC microseconds).  Default misp, with a "
    "warning when no packet carries tag 136 (docs/klv.md, Time).",
)
@scheduler_options
def command(**o):
    """Decode MISB ST 0601 KLV into frames: a raw KLV stream, or the KLV data stream of a video.

    KLV_PATH may also be a directory or a glob ('flights/*.ts'): each file is converted into
    -o DIRECTORY/<file stem>.csv (and --sensor-out DIRECTORY/<file stem>.toml), on the --scheduler's workers;
    each file's messages are printed prefixed with its name, the exit code is the worst.

    KLV_PATH is a raw KLV byte stream or any container FFmpeg demuxes (MPEG-TS .ts/.mpg/.m2ts, .mp4,
    .mkv), told apart by content.  Only demuxing is done to read metadata.  Each problem packet
    (truncated, malformed, checksum) is reported on stderr (exit code 1) and skipped; the rest of the
    stream is still converted.  Rows carry time (the ST 0601 precision time stamp, UTC), pts_s (the
    packet's presentation time in the video) and pts_source (pts, or time where the container's PTS was
    missing, repeated or out of order), and klv_status (ok, klv_gap, invalid_input with klv_problem naming
    the tag).  See docs/video.md.
    """
    from boresight.io import write_sensor
    from boresight.pipeline.klv import (
        EncoderConsistency,
        KlvConversion,
        KlvOptions,
        many_files,
        parse_mapping,
        write_rows,
    )

    path = o["klv_path"]
    with fail_on_input_errors():
        files = many_files(path)
    if files is not None:
        sys.exit(_many(files, o))
    from boresight.io.remote import is_url

    if not is_url(path) and not os.path.isfile(path):  # (a URL's absence is said when it is opened)
        raise click.BadParameter(f"{path!r}: no such file", param_hint="KLV_PATH")
    if o["scheduler"] != "serial" or o["scheduler_file"] is not None:
        raise click.UsageError(
            "--scheduler converts many files: give a directory or a glob as KLV_PATH"
        )
    with fail_on_input_errors():
        if o["list_streams_"]:
            return _list(path)
        options = {k: o[k] for k in KlvOptions.__dataclass_fields__ if k != "target_columns"}
        conv = KlvConversion(
            path, KlvOptions(target_columns=parse_mapping(o["target_columns"]), **options)
        )
        for p in conv.problems:
            click.echo(f"ERROR: {path}: {p}", err=True)
        said = len(conv.problems)
        check = EncoderConsistency(conv)
        with output_stream(o["output_path"]) as out:
            for k, table in enumerate(conv.tables()):
                write_rows(table, out, k == 0)
                check.add(table)
        if text := check.warning(path):
            click.echo(f"warning: {text}", err=True)
        for p in conv.problems[
            said:
        ]:  # found while the rows were built (a damaged nested VMTI set)
            click.echo(f"ERROR: {path}: {p}", err=True)
        if o["sensor_out"]:
            write_sensor(conv.sensor(), o["sensor_out"])
        click.echo(
            f"{conv.n_packets} packets → {conv.n_rows} rows ({len(conv.problems)} problems, "
            f"{conv.n_flagged} rows flagged)",
            err=True,
        )
    if conv.problems:
        sys.exit(EXIT_ROW_ERRORS)


def _list(path) -> None:
    """--list: the file's streams (KLV ones marked)."""
    from boresight.io.video import detect, list_streams

    if detect(path) == "klv":
        click.echo(f"{path}: a raw KLV byte stream (no container)")
        return
    for s in list_streams(path):
        click.echo(str(s))


def _klv_file(params, path, output_path, sensor_out):
    """One file through this command, its messages captured: (path, exit code, stderr text)."""
    import contextlib
    import io
    import warnings

    import numpy as np

    from boresight.errors import BoresightWarning

    buf = io.StringIO()
    code = 0
    with contextlib.redirect_stderr(buf), warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.filterwarnings("ignore", category=RuntimeWarning)
        warnings.filterwarnings("always", category=BoresightWarning)
        warnings.showwarning = lambda m, *a, **k: click.echo(f"warning: {m}", err=True)
        try:
            command.callback(
                klv_path=path, output_path=output_path, sensor_out=sensor_out, **params
            )
        except SystemExit as exc:
            code = int(exc.code or 0)
        except click.ClickException as exc:
            exc.show(file=buf)
            code = exc.exit_code
    return path, code, buf.getvalue()


def _many(files, o) -> int:
    """Each file through this command into -o DIRECTORY/<stem>.csv, on the scheduler's workers; the worst exit."""
    from pathlib import Path

    from boresight.cli._parallel import open_client, ordered_map, progress

    output_path, sensor_out = o["output_path"], o["sensor_out"]
    if output_path in (None, "-"):
        raise click.UsageError("many KLV files: give -o DIRECTORY (one CSV per file)")
    if o["list_streams_"]:
        raise click.UsageError("--list reads one file")
    params = {k: v for k, v in o.items() if k not in ("klv_path", "output_path", "sensor_out")}
    params.update(scheduler="serial", scheduler_file=None, workers=None, quiet=True)
    out_dir = Path(output_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    sensor_dir = None if sensor_out is None else Path(sensor_out)
    if sensor_dir is not None:
        sensor_dir.mkdir(parents=True, exist_ok=True)
    stems = [Path(f).stem for f in files]
    dup = {s for s in stems if stems.count(s) > 1}
    items = []
    for k, f in enumerate(files):
        stem = stems[k] if stems[k] not in dup else f"{stems[k]}_{k + 1}"
        toml = None if sensor_dir is None else str(sensor_dir / f"{stem}.toml")
        items.append((f, str(out_dir / f"{stem}.csv"), toml))
    worst = 0
    with (
        open_client(o["scheduler"], o["scheduler_file"], o["workers"]) as client,
        progress(o["quiet"], len(items), unit="files") as tick,
    ):
        for path, code, text in ordered_map(client, _klv_file, params, items):
            for line in text.splitlines():
                click.echo(f"{path}: {line}", err=True)
            worst = max(worst, code)
            tick(1)
    return worst
