"""MISB ST 0601 KLV — a raw stream or a video's data stream — → frames tables: the job behind ``boresight klv``
and the frames a live stream or the workbench locates.

:class:`KlvConversion` reads the packets (a video's KLV in two streamed passes: a few bytes a packet for time
alignment, then the packets decoded in chunks from a spool, so memory stays bounded), then
:meth:`KlvConversion.tables` yields the tables: a row per packet, per video frame (the pose interpolated to
it), per VMTI detection or per tracked target.  Problems (malformed, truncated, checksum) are collected in
:attr:`KlvConversion.problems`; warnings are :class:`~boresight.errors.BoresightWarning`.
"""

from __future__ import annotations

from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
import os
import struct
import tempfile
import warnings

import numpy as np
import pandas as pd

from boresight.errors import BoresightWarning, InputError, OptionError
from boresight.klv.frames import (
    align_pts,
    expand_points,
    interpolate_poses,
    metadata_gaps,
    packet_families,
    packet_poses,
    sensor_for_klv,
    standalone_vmti_rows,
    vmti_rows,
)
from boresight.klv.st0601 import decode_stream

__all__ = [
    "KlvOptions",
    "KlvConversion",
    "video_frames",
    "write_rows",
    "parse_mapping",
    "read_targets",
    "many_files",
    "CHUNK_PACKETS",
    "TARGET_COLUMNS",
]

#: packets decoded into rows at a time when streaming a video's KLV to CSV (bounds memory)
CHUNK_PACKETS = 5000

#: the columns of a target track that --target-columns may map
TARGET_COLUMNS = ("frame_index", "pts_s", "time", "u_px", "v_px", "track_id")


@dataclass(frozen=True)
class KlvOptions:
    """How a KLV source becomes rows (the ``boresight klv`` options of the same names)."""

    stream_index: int | None = None
    at: str = "packets"
    max_gap_s: float = 1.0
    klv_latency_ms: float = 0.0
    width_px: int | None = None
    height_px: int | None = None
    points: str = "centre"
    hfov_deg: float | None = None
    targets_path: str | None = None
    target_columns: dict = field(default_factory=dict)
    frame_index_base: int = 0
    accept_bad_checksum: bool = False
    klv_time: str | None = None


def write_rows(table: pd.DataFrame, out, header: bool) -> None:
    """Append one of :meth:`KlvConversion.tables` to an open text stream as the CSV ``boresight klv`` writes
    (12 significant digits)."""
    table.to_csv(out, index=False, header=header, lineterminator="\n", float_format="%.12g")


def parse_mapping(text: str | None) -> dict[str, str]:
    """``frame_index=Frame,u_px=X pixels`` → {our column: their column}.

    >>> parse_mapping("frame_index=Frame,u_px=X pixels")
    {'frame_index': 'Frame', 'u_px': 'X pixels'}
    """
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise OptionError(
                f"{part!r}: expected OURS=THEIRS, e.g. u_px=X pixels", "--target-columns"
            )
        ours, theirs = (x.strip() for x in part.split("=", 1))
        if ours not in TARGET_COLUMNS:
            raise OptionError(
                f"{ours!r}: expected one of {', '.join(TARGET_COLUMNS)}", "--target-columns"
            )
        out[ours] = theirs
    return out


def read_targets(path, mapping: dict[str, str], frame_index_base: int) -> pd.DataFrame:
    """A target track CSV → columns frame_index / pts_s / time, u_px, v_px, track_id (renamed by *mapping*)."""
    from boresight.io.csv_blocks import read_csv_chunks
    from boresight.io.remote import is_url, open_binary

    src = open_binary(path) if is_url(path) else path
    tables = [t for t, _ in read_csv_chunks(src, name=str(path))]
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


def many_files(path) -> list[str] | None:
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
        raise OptionError(f"{path!r}: no files", "KLV_PATH")
    return files


class KlvConversion:
    """One KLV source → frames tables.  Construction reads what time alignment needs (and the VMTI sets, the
    video's frame times when asked); :attr:`problems` then holds every problem packet, before any row."""

    def __init__(self, path, options: KlvOptions = KlvOptions()):
        from boresight.io.video import detect

        self.path, self.options = str(path), options
        self.problems: list[str] = []
        self.frame_times = None
        self.vmti_sets: list = []
        self.n_rows = self.n_flagged = 0
        self.hfov = options.hfov_deg
        self.kind = detect(self.path)
        if self.kind == "klv":
            self._read_raw()
        else:
            self._read_container()
        self.keep = np.asarray(self.ok_flags, dtype=bool) | options.accept_bad_checksum
        # the pass-through families the stream carries: every chunk then has the same columns

    def _read_raw(self):
        o = self.options
        if o.at == "frames":
            raise OptionError("--at frames needs a video: this is a raw KLV stream")
        from boresight.io.remote import read_bytes

        data = read_bytes(self.path)
        packets, raw_problems = decode_stream(data)
        self.problems += [f"{p}" for p in raw_problems]
        if o.points == "vmti":
            from boresight.klv.st0903 import decode_vmti_stream

            found, vmti_problems = decode_vmti_stream(data)
            self.vmti_sets = [(None, vs) for _, vs, _ in found]
            self.problems += vmti_problems
        self.packets, self.pts = packets, [None] * len(packets)
        self.width_px, self.height_px = o.width_px or 1920, o.height_px or 1080
        # EG 0104 sets define their time (UTC): only ST 0601 ones leave the scale to the leap seconds
        self.has_leap = any(
            p.values.get("leap_seconds") is not None or p.values.get("eg0104") for p in packets
        )
        self.families = packet_families(packets)
        self.ok_flags = np.array([p.checksum_ok for p in packets], dtype=bool)
        self.times = np.array(
            [
                np.nan
                if p.values.get("precision_time_us") is None
                else float(p.values["precision_time_us"])
                for p in packets
            ]
        )

    def _read_container(self):
        from boresight.io.video import list_streams, select_klv_stream, video_frame_times

        o, problems = self.options, self.problems
        streams = list_streams(self.path)
        info = select_klv_stream(self.path, o.stream_index, streams)
        videos = [s for s in streams if s.kind == "video"]
        # pass 1, streamed: what time alignment needs (checksum, time stamp, PTS) — a few bytes a packet
        ok_flags, times, pts = array("b"), array("d"), array("d")
        has_leap, families = False, set()
        self.spool = tempfile.SpooledTemporaryFile(max_size=64 << 20)  # the KLV bytes, for pass 2
        for p, unit_pts in container_packets(self.path, info.index, problems, self.spool):
            ok_flags.append(p.checksum_ok)
            has_leap = (
                has_leap or p.values.get("leap_seconds") is not None or p.values.get("eg0104")
            )
            families |= packet_families([p])
            t_us = p.values.get("precision_time_us")
            times.append(np.nan if t_us is None else float(t_us))
            pts.append(np.nan if unit_pts is None else unit_pts)
        self.packets, self.has_leap, self.ok_flags = None, has_leap, ok_flags
        self.families = families
        self.times, self.pts = np.asarray(times, dtype=float), pts
        if o.points == "vmti":  # standalone ST 0903 sets, in any KLV stream
            self.vmti_sets = standalone_vmti(self.path, streams, problems)
        width, height = o.width_px, o.height_px
        if videos:
            width, height = width or videos[0].width_px, height or videos[0].height_px
        self.width_px, self.height_px = width or 1920, height or 1080
        if o.at == "frames" or (o.targets_path and "frame_index" in o.target_columns):
            self.frame_times = video_frame_times(self.path, problems)

    @property
    def n_packets(self) -> int:
        """The packets kept (checksum verified, or all with accept_bad_checksum)."""
        return int(self.keep.sum())

    def sensor(self):
        """A sensor model for these frames (az-el gimbal, this image size, no installation errors)."""
        return sensor_for_klv(self.width_px, self.height_px, self.hfov)

    def _clock(self):
        """(pts_s, pts_source, time scale) of the kept packets; the no-usable-packet refusal and the warnings
        about time (tag 136 absent, gaps in the metadata)."""
        o, keep = self.options, self.keep
        if not keep.any():
            why = (
                "no ST 0601 packet found"
                if not keep.size
                else f"all {keep.size} packets fail their checksum (--accept-bad-checksum keeps them)"
            )
            raise InputError(f"{self.path}: no usable ST 0601 packet: {why}")
        times_us = np.asarray(self.times, dtype=float)[keep]
        if self.kind == "klv":
            # no video clock: the precision time stamps are the clock (s from the first packet)
            t0 = times_us[np.isfinite(times_us)][0] if np.isfinite(times_us).any() else np.nan
            pts_s = (times_us - t0) / 1e6
            source = np.where(np.isfinite(pts_s), "time", "none").astype(object)
        else:
            raw_pts = np.asarray(self.pts, dtype=float)[keep]
            pts_s, source = align_pts(
                [None if not np.isfinite(x) else x for x in raw_pts],
                [None if not np.isfinite(x) else int(x) for x in times_us],
            )
            self._say_missing_pts(raw_pts, source)
        pts_s = pts_s - o.klv_latency_ms / 1000.0
        scale = time_scale(self.path, o.klv_time, self.has_leap, times_us)
        gap_note = metadata_gaps(np.asarray(self.times, dtype=float))  # every packet, kept or not
        if gap_note:
            warnings.warn(f"{self.path}: {gap_note}", BoresightWarning, stacklevel=3)
        return pts_s, source, scale

    def _say_missing_pts(self, raw_pts, source) -> None:
        """Packets without PTS said up front: placed on the video's clock by their time stamps against the
        packets that have one; where none has one, frame alignment is refused with that reason (never every
        frame ``klv_gap`` "no KLV packets ≤ 1 s apart" with nothing said)."""
        missing = int((~np.isfinite(raw_pts)).sum())
        if not missing:
            return
        n = raw_pts.size
        if missing == n:
            why = (
                f"{self.path}: none of the {n} KLV packets carries a PTS (asynchronous KLV written without "
                "time stamps): nothing places them on the video's clock"
            )
            o = self.options
            if o.at == "frames" or (o.targets_path and "frame_index" in o.target_columns):
                raise InputError(
                    why
                    + ": frames cannot be aligned with them — `--at packets` gives a row per packet, "
                    "its time from tag 2"
                )
            warnings.warn(why + ": their rows have no pts_s", BoresightWarning, stacklevel=4)
            return
        placed = int(((source == "time") & ~np.isfinite(raw_pts)).sum())
        warnings.warn(
            f"{self.path}: {missing} of {n} KLV packets carry no PTS: {placed} placed on the video's clock by "
            "their time stamps against the packets that have one (pts_source time), "
            f"{missing - placed} without a time stamp left unplaced",
            BoresightWarning,
            stacklevel=4,
        )

    def _chunks(self):
        if self.kind == "klv":
            return iter([[p for p, k in zip(self.packets, self.keep) if k]])
        return _chunks((p for p, _ in spooled_packets(self.spool)), self.keep, CHUNK_PACKETS)

    def tables(self) -> Iterator[pd.DataFrame]:
        """The rows, in order: streamed chunks of a row per packet (the first table carries the header's
        columns; an empty stream gives one empty table), or one whole table for frames, targets and VMTI.
        Counts :attr:`n_rows` and :attr:`n_flagged` (rows whose klv_status is not ok)."""
        o = self.options
        pts_s, source, scale = self._clock()
        whole = o.at == "frames" or o.targets_path or (o.points == "vmti" and bool(self.vmti_sets))
        pose_parts, vmti_parts, first, wrote, empty = [], [], 0, False, None
        for chunk in self._chunks():
            poses = packet_poses(
                chunk,
                hfov_deg=o.hfov_deg,
                pts_s=pts_s[first : first + len(chunk)],
                pts_source=source[first : first + len(chunk)],
                first_index=first,
                time_scale=scale,
                passthrough=self.families,
            )
            if self.hfov is None:
                self.hfov = next(
                    (p.values["sensor_hfov_deg"] for p in chunk if p.values.get("sensor_hfov_deg")),
                    None,
                )
            first += len(chunk)
            if whole:
                pose_parts.append(poses)
                if o.points == "vmti":
                    vmti_parts.append(vmti_rows(chunk, poses, self.width_px, self.problems))
                continue
            table = (
                vmti_rows(chunk, poses, self.width_px, self.problems)
                if o.points == "vmti"
                else expand_points(poses, self.width_px, self.height_px, o.points)
            )
            self._count(table)
            if len(table):
                wrote = True
                yield table
            empty = table
        if not whole:
            if not wrote:  # nothing to write: the header alone
                yield empty if first else pd.DataFrame()
            return
        table = self._whole(pd.concat(pose_parts, ignore_index=True), vmti_parts)
        self.n_rows = self.n_flagged = (
            0  # (a stream without VMTI gives no row, and no klv_status column)
        )
        self._count(table)
        yield table

    def _count(self, table):
        self.n_rows += len(table)
        self.n_flagged += int((table.get("klv_status", pd.Series([], dtype=object)) != "ok").sum())

    def _whole(self, poses, vmti_parts) -> pd.DataFrame:
        o = self.options
        if o.targets_path:
            return targets_table(
                o.targets_path,
                o.target_columns,
                o.frame_index_base,
                poses,
                self.frame_times,
                o.max_gap_s,
                self.path,
            )
        if o.points == "vmti":
            parts = [t for t in vmti_parts if len(t)]
            parts.append(standalone_vmti_rows(self.vmti_sets, poses, self.width_px, o.max_gap_s))
            return pd.concat([t for t in parts if len(t)] or parts[-1:], ignore_index=True)
        interp = interpolate_poses(poses, self.frame_times, o.max_gap_s)
        interp.insert(0, "frame_id", [f"F{k:06d}" for k in range(len(interp))])
        interp.insert(1, "frame_index", np.arange(len(interp)))
        return expand_points(interp, self.width_px, self.height_px, o.points)


class EncoderConsistency:
    """The encoder's metadata against itself, as ``boresight klv`` writes it: each packet's image centre located
    along its own pose and angles (the KLV's sensor, straight rays — what encoders compute) on the encoder's
    own frame-centre height, compared with the encoder's frame centre (tags 23/24). A pose that does not point
    at its own frame centre — angles in another convention, a field of view or a height wrong — is said with the
    figures; ``locate`` then gives the comparison of our centre as columns (``klv_consistency_m``/``_pct``)."""

    def __init__(self, conv: KlvConversion):
        self.conv, self.sensor, self.m, self.pct = conv, None, [], []
        self.failed: str | None = None

    def add(self, table: pd.DataFrame) -> None:
        """Compare one table's image-centre rows; a check that cannot run on them is left out, never the rows."""
        try:
            self._add(table)
        except (InputError, ValueError, ArithmeticError) as exc:
            self.failed = str(exc)

    def _add(self, table: pd.DataFrame) -> None:
        need = ("point", "klv_status", "klv_frame_center_lat_deg", "klv_frame_center_h_msl_m")
        if not all(c in table.columns for c in need) or table.empty:
            return
        rows = table[(table["point"] == "centre") & (table["klv_status"] == "ok")]
        h_msl = pd.to_numeric(rows["klv_frame_center_h_msl_m"], errors="coerce")
        rows = rows[h_msl.notna().to_numpy()].reset_index(drop=True)
        if rows.empty:
            return
        if self.sensor is None:
            try:
                self.sensor = self.conv.sensor()
            except InputError:
                return
        from boresight.geolocate import locate_msl
        from boresight.io.frames_csv import frames_from_table
        from boresight.pipeline.locate import consistency_columns

        frames, errors = frames_from_table(rows, self.sensor, 0)
        got = locate_msl(self.sensor, frames, rows["klv_frame_center_h_msl_m"].to_numpy(float),
                         engine="numpy", refraction=None)  # fmt: skip
        cols = consistency_columns(rows, got)
        ok = np.isfinite(cols.get("klv_consistency_m", np.array([])))
        self.m += list(cols["klv_consistency_m"][ok]) if ok.size else []
        self.pct += list(cols["klv_consistency_pct"][ok]) if ok.size else []

    def warning(self, label: str) -> str | None:
        from boresight.pipeline.locate import consistency_warning

        if not self.m:
            return None
        table = pd.DataFrame({"klv_consistency_m": self.m, "klv_consistency_pct": self.pct})
        text = consistency_warning(table, label)
        if text is None:
            return None
        return (
            text.replace(
                "frame centres in",
                "packets' own poses (straight rays, their frame-centre height) in",
            )
            .replace(
                " — a sensor file that does not match this camera, a calibration gone stale, or another surface "
                "than the encoder's",
                " — the encoder's angles, field of view or heights do not point at its own frame centre",
            )
            .replace(" (columns klv_consistency_m, klv_consistency_pct)", "")
        )


def video_frames(path, *, points: str = "centre", at: str = "frames", **options) -> pd.DataFrame:
    """A video's (or a raw KLV file's) frames table in one call — what ``boresight klv PATH --at frames`` writes,
    as a frame: a row per video frame (``at="packets"``: per KLV packet), the pose interpolated to it, the
    image centre (``points="all"``: and its corners; ``"vmti"``: the VMTI detections) ready for
    :func:`boresight.locate`-style jobs (:class:`~boresight.pipeline.locate.LocateJob`).  *options*: the
    other :class:`KlvOptions` (``stream_index``, ``max_gap_s``, ``width_px``, ``klv_time`` …) — e.g.
    ``boresight.video_frames("sample/flight.ts")``, the sample kit's 246 frames.
    """
    conv = KlvConversion(path, KlvOptions(at=at, points=points, **options))
    tables = list(conv.tables())
    return pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]


def time_scale(klv_path, klv_time, has_leap, times_us) -> str:
    """*klv_time*, or misp with one warning where no packet says (tag 136) how its tag 2 relates to UTC."""
    if klv_time is not None:
        return klv_time
    finite = times_us[np.isfinite(times_us)]
    if finite.size and not has_leap:
        from boresight.klv.misp_time import packet_utc_us, tai_minus_utc

        leap = tai_minus_utc(packet_utc_us(int(finite[0])) / 1e6)
        warnings.warn(
            f"{klv_path}: no packet carries tag 136 (Leap Seconds): tag 2 read as MISP time "
            f"(ST 0603), UTC = tag 2 − {leap} s; if this encoder writes POSIX time give --klv-time posix "
            "(--klv-time misp silences this)",
            BoresightWarning,
            stacklevel=4,
        )
    return "misp"


def container_packets(path, index, problems, spool=None):
    """(ST 0601 packet, unit PTS) for every local set in the KLV stream, streamed; problems appended; each
    unit also written to *spool* (a file) for :func:`spooled_packets`, so that a second pass needs no demux."""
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


def standalone_vmti(path, streams, problems) -> list:
    """[(unit pts_s, VmtiSet)] of every standalone ST 0903 set in the file's KLV streams (a separate VMTI
    stream, or sets interleaved with ST 0601 in one stream)."""
    from boresight.io.video import klv_units
    from boresight.klv.st0903 import VMTI_KEY, decode_vmti_stream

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


def spooled_packets(spool):
    """The (packet, PTS) of :func:`container_packets` again, from its spool."""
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


def targets_table(path, mapping, base, poses, frame_times, max_gap_s, klv_path) -> pd.DataFrame:
    """Target rows joined to the poses at their times (interpolated), u_px/v_px from the track."""
    from boresight.klv.frames import ordered_columns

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
        epoch = pd.Timestamp("1970-01-01", tz="UTC")
        off = np.median(
            poses["pts_s"].to_numpy(float)[good] - (ref[good] - epoch).dt.total_seconds().to_numpy()
        )
        t = (when - epoch).dt.total_seconds().to_numpy(dtype=float) + off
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
    return ordered_columns(interp)
