"""``boresight klv``: MISB ST 0601 KLV — a raw stream or straight from a video — → frames CSV for ``locate``."""

from __future__ import annotations

from array import array
import os
from pathlib import Path
import struct
import sys
import tempfile

import click
import numpy as np
import pandas as pd

from boresight.cli._common import (
    EXIT_FAILURE,
    EXIT_ROW_ERRORS,
    fail_on_input_errors,
    output_option,
    output_stream,
)
from boresight.cli._parallel import scheduler_options
from boresight.errors import InputError
from boresight.io import write_sensor
from boresight.io.klv import decode_stream
from boresight.io.klv_frames import (
    align_pts,
    expand_points,
    interpolate_poses,
    metadata_gaps,
    packet_poses,
    sensor_for_klv,
    standalone_vmti_rows,
    vmti_rows,
)


def _parse_mapping(text: str | None) -> dict[str, str]:
    """``frame_index=Frame,u_px=X pixels`` → {our column: their column}."""
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise click.BadParameter(
                f"{part!r}: expected OURS=THEIRS, e.g. u_px=X pixels", param_hint="--target-columns"
            )
        ours, theirs = (x.strip() for x in part.split("=", 1))
        if ours not in ("frame_index", "pts_s", "time", "u_px", "v_px", "track_id"):
            raise click.BadParameter(
                f"{ours!r}: expected one of frame_index, pts_s, time, u_px, v_px, track_id",
                param_hint="--target-columns",
            )
        out[ours] = theirs
    return out


def read_targets(path, mapping: dict[str, str], frame_index_base: int) -> pd.DataFrame:
    """A target track CSV → columns frame_index / pts_s / time, u_px, v_px, track_id (renamed by *mapping*)."""
    from boresight.io.csv_blocks import read_csv_chunks

    tables = [t for t, _ in read_csv_chunks(path, name=str(path))]
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame()
    rename = {theirs: ours for ours, theirs in mapping.items()}
    missing = [theirs for theirs in rename if theirs not in table.columns]
    if missing:
        raise InputError(
            f"{path}: --target-columns names {missing} not in the file; columns: {', '.join(table.columns)}"
        )
    table = table.rename(columns=rename)
    for col in ("u_px", "v_px"):
        if col not in table.columns:
            raise InputError(f"{path}: no {col} column (map one with --target-columns {col}=NAME)")
    keys = [k for k in ("frame_index", "pts_s", "time") if k in table.columns]
    if not keys:
        raise InputError(
            f"{path}: a target track needs frame_index, pts_s or time (map one with --target-columns)"
        )
    if "frame_index" in table.columns:
        fi = pd.to_numeric(table["frame_index"], errors="coerce") - frame_index_base
        table["frame_index"] = fi
    return table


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
    type=click.Path(exists=True, dir_okay=False),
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
def command(
    klv_path,
    output_path,
    list_streams_,
    stream_index,
    at,
    max_gap_s,
    klv_latency_ms,
    sensor_out,
    width_px,
    height_px,
    points,
    hfov_deg,
    targets_path,
    target_columns,
    frame_index_base,
    accept_bad_checksum,
    klv_time,
    scheduler,
    scheduler_file,
    workers,
    quiet,
):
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
    files = _many_files(klv_path)
    if files is not None:
        params = dict(
            list_streams_=list_streams_,
            stream_index=stream_index,
            at=at,
            max_gap_s=max_gap_s,
            klv_latency_ms=klv_latency_ms,
            width_px=width_px,
            height_px=height_px,
            points=points,
            hfov_deg=hfov_deg,
            targets_path=targets_path,
            target_columns=target_columns,
            frame_index_base=frame_index_base,
            accept_bad_checksum=accept_bad_checksum,
            klv_time=klv_time,
            scheduler="serial",
            scheduler_file=None,
            workers=None,
            quiet=True,
        )
        sys.exit(
            _many(files, params, output_path, sensor_out, scheduler, scheduler_file, workers, quiet)
        )
    if not os.path.isfile(klv_path):
        raise click.BadParameter(f"{klv_path!r}: no such file", param_hint="KLV_PATH")
    if scheduler != "serial" or scheduler_file is not None:
        raise click.UsageError(
            "--scheduler converts many files: give a directory or a glob as KLV_PATH"
        )
    mapping = _parse_mapping(target_columns)
    problems: list[str] = []
    with fail_on_input_errors():
        from boresight.io.video import detect

        kind = detect(klv_path)
        if list_streams_:
            if kind == "klv":
                click.echo(f"{klv_path}: a raw KLV byte stream (no container)")
            else:
                from boresight.io.video import list_streams

                for s in list_streams(klv_path):
                    click.echo(str(s))
            return
        frame_times = None
        vmti_sets: list = []
        if kind == "klv":
            if at == "frames":
                raise click.UsageError("--at frames needs a video: this is a raw KLV stream")
            data = Path(klv_path).read_bytes()
            packets, raw_problems = decode_stream(data)
            problems += [f"{p}" for p in raw_problems]
            if points == "vmti":
                from boresight.io.vmti import decode_vmti_stream

                found, vmti_problems = decode_vmti_stream(data)
                vmti_sets = [(None, vs) for _, vs, _ in found]
                problems += vmti_problems
            pts = [None] * len(packets)
            width_px, height_px = width_px or 1920, height_px or 1080
        else:
            from boresight.io.video import (
                list_streams,
                select_klv_stream,
                video_frame_times,
            )

            streams = list_streams(klv_path)
            info = select_klv_stream(klv_path, stream_index, streams)
            videos = [s for s in streams if s.kind == "video"]
            # pass 1, streamed: what time alignment needs (checksum, time stamp, PTS) — a few bytes a packet
            ok_flags, times, pts = array("b"), array("d"), array("d")
            has_leap = False
            spool = tempfile.SpooledTemporaryFile(max_size=64 << 20)  # the KLV bytes, for pass 2
            for p, unit_pts in _container_packets(klv_path, info.index, problems, spool):
                ok_flags.append(p.checksum_ok)
                has_leap = has_leap or p.values.get("leap_seconds") is not None
                t_us = p.values.get("precision_time_us")
                times.append(np.nan if t_us is None else float(t_us))
                pts.append(np.nan if unit_pts is None else unit_pts)
            packets = None
            if points == "vmti":  # standalone ST 0903 sets, in any KLV stream
                vmti_sets = _standalone_vmti(klv_path, streams, problems)
            if videos:
                width_px, height_px = (
                    width_px or videos[0].width_px,
                    height_px or videos[0].height_px,
                )
            width_px, height_px = width_px or 1920, height_px or 1080
            if at == "frames" or (targets_path and "frame_index" in mapping):
                frame_times = video_frame_times(klv_path, problems)
        for p in problems:
            click.echo(f"ERROR: {klv_path}: {p}", err=True)
        if kind == "klv":
            has_leap = any(p.values.get("leap_seconds") is not None for p in packets)
            ok_flags = np.array([p.checksum_ok for p in packets], dtype=bool)
            times = np.array(
                [
                    np.nan
                    if p.values.get("precision_time_us") is None
                    else float(p.values["precision_time_us"])
                    for p in packets
                ]
            )
        ok_flags = np.asarray(ok_flags, dtype=bool)
        keep = ok_flags | accept_bad_checksum
        if not keep.any():
            why = (
                "no ST 0601 packet found"
                if not keep.size
                else f"all {keep.size} packets fail their checksum (--accept-bad-checksum keeps them)"
            )
            click.echo(f"ERROR: {klv_path}: no usable ST 0601 packet: {why}", err=True)
            sys.exit(EXIT_FAILURE)
        times_us = np.asarray(times, dtype=float)[keep]
        if kind == "klv":
            # no video clock: the precision time stamps are the clock (s from the first packet)
            t0 = times_us[np.isfinite(times_us)][0] if np.isfinite(times_us).any() else np.nan
            pts_s = (times_us - t0) / 1e6
            source = np.where(np.isfinite(pts_s), "time", "none").astype(object)
        else:
            pts_s, source = align_pts(
                [None if not np.isfinite(x) else x for x in np.asarray(pts)[keep]],
                [None if not np.isfinite(x) else int(x) for x in times_us],
            )
        pts_s = pts_s - klv_latency_ms / 1000.0
        time_scale = _time_scale(klv_path, klv_time, has_leap, times_us)
        gap_note = metadata_gaps(
            np.asarray(times, dtype=float)
        )  # every decoded packet, kept or not
        if gap_note:
            click.echo(f"warning: {klv_path}: {gap_note}", err=True)
        if kind == "klv":
            chunks = iter([[p for p, k in zip(packets, keep) if k]])
        else:
            chunks = _chunks((p for p, _ in _spooled_packets(spool)), keep, CHUNK_PACKETS)
        n_rows = n_flagged = 0
        hfov = hfov_deg
        vmti_parts: list = []
        with output_stream(output_path) as out:
            whole = at == "frames" or targets_path or (points == "vmti" and bool(vmti_sets))
            pose_parts, header, first = [], True, 0
            for chunk in chunks:
                poses = packet_poses(
                    chunk,
                    hfov_deg=hfov_deg,
                    pts_s=pts_s[first : first + len(chunk)],
                    pts_source=source[first : first + len(chunk)],
                    first_index=first,
                    time_scale=time_scale,
                )
                hfov = (
                    hfov
                    if hfov is not None
                    else next(
                        (
                            p.values["sensor_hfov_deg"]
                            for p in chunk
                            if p.values.get("sensor_hfov_deg")
                        ),
                        None,
                    )
                )
                if whole:
                    pose_parts.append(poses)
                    if points == "vmti":
                        vmti_parts.append(vmti_rows(chunk, poses, width_px))
                else:
                    table = (
                        vmti_rows(chunk, poses, width_px)
                        if points == "vmti"
                        else expand_points(poses, width_px, height_px, points)
                    )
                    if len(table):
                        header = _write(table, out, header)
                    empty = table
                    n_rows += len(table)
                    n_flagged += int(
                        (table.get("klv_status", pd.Series([], dtype=object)) != "ok").sum()
                    )
                first += len(chunk)
            if not whole and header:  # nothing to write: the header alone
                _write(empty if first else pd.DataFrame(), out, True)
            if whole:
                poses = pd.concat(pose_parts, ignore_index=True)
                if targets_path:
                    table = _targets_table(
                        targets_path,
                        mapping,
                        frame_index_base,
                        poses,
                        frame_times,
                        max_gap_s,
                        klv_path,
                    )
                elif points == "vmti":
                    parts = [t for t in vmti_parts if len(t)]
                    parts.append(standalone_vmti_rows(vmti_sets, poses, width_px, max_gap_s))
                    table = pd.concat([t for t in parts if len(t)] or parts[-1:], ignore_index=True)
                else:
                    interp = interpolate_poses(poses, frame_times, max_gap_s)
                    interp.insert(0, "frame_id", [f"F{k:06d}" for k in range(len(interp))])
                    interp.insert(1, "frame_index", np.arange(len(interp)))
                    table = expand_points(interp, width_px, height_px, points)
                _write(table, out, True)
                n_rows, n_flagged = len(table), int((table["klv_status"] != "ok").sum())
        if sensor_out:
            write_sensor(sensor_for_klv(width_px, height_px, hfov), sensor_out)
        click.echo(
            f"{int(keep.sum())} packets → {n_rows} rows ({len(problems)} problems, {n_flagged} rows flagged)",
            err=True,
        )
    if problems:
        sys.exit(EXIT_ROW_ERRORS)


#: packets decoded into rows at a time when streaming a video's KLV to CSV (bounds memory)
CHUNK_PACKETS = 5000


def _time_scale(klv_path, klv_time, has_leap, times_us) -> str:
    """--klv-time, or misp with one warning where no packet says (tag 136) how its tag 2 relates to UTC."""
    if klv_time is not None:
        return klv_time
    finite = times_us[np.isfinite(times_us)]
    if finite.size and not has_leap:
        from boresight.io.misp_time import packet_utc_us, tai_minus_utc

        leap = tai_minus_utc(packet_utc_us(int(finite[0])) / 1e6)
        click.echo(
            f"warning: {klv_path}: no packet carries tag 136 (Leap Seconds): tag 2 read as MISP time "
            f"(ST 0603), UTC = tag 2 − {leap} s; if this encoder writes POSIX time give --klv-time posix "
            "(--klv-time misp silences this)",
            err=True,
        )
    return "misp"


def _container_packets(path, index, problems, spool=None):
    """(ST 0601 packet, unit PTS) for every local set in the KLV stream, streamed; problems appended; each
    unit also written to *spool* (a file) for :func:`_spooled_packets`, so that a second pass needs no demux."""
    from boresight.io.video import klv_units

    for unit in klv_units(path, index, problems):
        if spool is not None:
            pts = np.nan if unit.pts_s is None else unit.pts_s
            spool.write(struct.pack("<qdI", unit.pos, pts, len(unit.data)) + unit.data)
        got, bad = decode_stream(unit.data)
        if problems is not None:
            where = f"KLV packet {unit.number} (file byte {unit.pos})"
            problems += [f"{where}: {p.reason}" for p in bad]
            if not got and not bad:
                problems.append(f"{where}: no ST 0601 local set in it ({len(unit.data)} bytes)")
        for p in got:
            p.offset = unit.pos
            yield p, unit.pts_s


def _standalone_vmti(path, streams, problems) -> list:
    """[(unit pts_s, VmtiSet)] of every standalone ST 0903 set in the file's KLV streams (a separate VMTI
    stream, or sets interleaved with ST 0601 in one stream)."""
    from boresight.io.video import klv_units
    from boresight.io.vmti import VMTI_KEY, decode_vmti_stream

    out = []
    for s in streams:
        if not s.klv:
            continue
        for unit in klv_units(path, s.index, None):
            if VMTI_KEY in unit.data:
                found, bad = decode_vmti_stream(unit.data)
                out += [(unit.pts_s, vs) for _, vs, _ in found]
                problems += [f"stream {s.index}, KLV packet {unit.number}: {b}" for b in bad]
    return out


def _spooled_packets(spool):
    """The (packet, PTS) of :func:`_container_packets` again, from its spool."""
    spool.seek(0)
    head = struct.calcsize("<qdI")
    while True:
        rec = spool.read(head)
        if len(rec) < head:
            return
        pos, pts, n = struct.unpack("<qdI", rec)
        got, _ = decode_stream(spool.read(n))
        for p in got:
            p.offset = pos
            yield p, (None if np.isnan(pts) else pts)


def _chunks(packets, keep, size):
    """Lists of up to *size* kept packets (in stream order), from an iterator over all of them."""
    chunk = []
    for p, k in zip(packets, keep):
        if k:
            chunk.append(p)
            if len(chunk) == size:
                yield chunk
                chunk = []
    if chunk:
        yield chunk


def _write(table: pd.DataFrame, out, header: bool) -> bool:
    """Append *table* as CSV (with the header when *header*); returns False: the header is written."""
    table.to_csv(out, index=False, header=header, lineterminator="\n", float_format="%.12g")
    return False


def _targets_table(path, mapping, base, poses, frame_times, max_gap_s, klv_path) -> pd.DataFrame:
    """Target rows joined to the poses at their times (interpolated), u_px/v_px from the track."""
    track = read_targets(path, mapping, base)
    n = len(track)
    t = np.full(n, np.nan)
    if "frame_index" in track.columns:
        if frame_times is None:
            raise InputError(
                f"{path}: frame numbers need a video to be put on its clock; {klv_path} is raw KLV "
                f"(map a pts_s or time column instead)"
            )
        fi = track["frame_index"].to_numpy(dtype=float)
        ok = np.isfinite(fi) & (fi >= 0) & (fi < frame_times.size)
        t[ok] = frame_times[fi[ok].astype(int)]
    elif "pts_s" in track.columns:
        t = pd.to_numeric(track["pts_s"], errors="coerce").to_numpy(dtype=float)
    else:
        when = pd.to_datetime(track["time"], utc=True, errors="coerce", format="ISO8601")
        ref = pd.to_datetime(poses["time"], utc=True, errors="coerce", format="ISO8601")
        good = ref.notna().to_numpy() & np.isfinite(poses["pts_s"].to_numpy(float))
        if not good.any():
            raise InputError(
                f"{klv_path}: no packet carries both a time stamp and a PTS to map track times"
            )
        off = np.median(
            poses["pts_s"].to_numpy(float)[good]
            - (ref[good] - pd.Timestamp("1970-01-01", tz="UTC")).dt.total_seconds().to_numpy()
        )
        t = (when - pd.Timestamp("1970-01-01", tz="UTC")).dt.total_seconds().to_numpy(
            dtype=float
        ) + off
    interp = interpolate_poses(poses, np.nan_to_num(t, nan=-1e300), max_gap_s)
    interp.loc[~np.isfinite(t), "klv_problem"] = (
        "the track row's frame/time could not be placed on the video"
    )
    interp["frame_id"] = [f"T{k:06d}" for k in range(n)]
    interp["point"] = "target"
    for c in ("u_px", "v_px"):
        interp[c] = pd.to_numeric(track[c], errors="coerce").to_numpy(dtype=float)
    for c in ("frame_index", "track_id"):
        if c in track.columns:
            interp[c] = track[c].to_numpy()
    from boresight.io.klv_frames import ordered_columns

    return ordered_columns(interp)


def _many_files(path) -> list[str] | None:
    """The files a directory or a glob names (sorted), or None for one file."""
    import glob

    p = str(path)
    if os.path.isdir(p):
        files = sorted(
            os.path.join(p, f) for f in os.listdir(p) if os.path.isfile(os.path.join(p, f))
        )
    elif any(c in p for c in "*?[") and not os.path.exists(p):
        files = sorted(f for f in glob.glob(p) if os.path.isfile(f))
    else:
        return None
    if not files:
        raise click.BadParameter(f"{path!r}: no files", param_hint="KLV_PATH")
    return files


def _klv_file(params, path, output_path, sensor_out):
    """One file through this command, its messages captured: (path, exit code, stderr text)."""
    import contextlib
    import io
    import warnings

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


def _many(files, params, output_path, sensor_out, scheduler, scheduler_file, workers, quiet) -> int:
    from pathlib import Path

    from boresight.cli._parallel import open_client, ordered_map, progress

    if output_path in (None, "-"):
        raise click.UsageError("many KLV files: give -o DIRECTORY (one CSV per file)")
    if params["list_streams_"]:
        raise click.UsageError("--list reads one file")
    out_dir = Path(output_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    sensor_dir = None
    if sensor_out is not None:
        sensor_dir = Path(sensor_out)
        sensor_dir.mkdir(parents=True, exist_ok=True)
    stems = [Path(f).stem for f in files]
    dup = {s for s in stems if stems.count(s) > 1}
    items = []
    for k, f in enumerate(files):
        stem = stems[k] if stems[k] not in dup else f"{stems[k]}_{k + 1}"
        items.append(
            (
                f,
                str(out_dir / f"{stem}.csv"),
                None if sensor_dir is None else str(sensor_dir / f"{stem}.toml"),
            )
        )
    worst = 0
    with (
        open_client(scheduler, scheduler_file, workers) as client,
        progress(quiet, len(items), unit="files") as tick,
    ):
        for path, code, text in ordered_map(client, _klv_file, params, items):
            for line in text.splitlines():
                click.echo(f"{path}: {line}", err=True)
            worst = max(worst, code)
            tick(1)
    return worst
