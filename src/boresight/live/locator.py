"""Each KLV packet of a live stream through the batch pipeline: the same decoder, poses, surface, refraction and
uncertainty as ``boresight klv`` + ``boresight locate`` (the same functions), one packet at a time.

A packet gives its frame centre (``point`` = ``centre``, the sensor point of interest), the four image corners
(the footprint) and every VMTI detection nested in it (tag 74), each located with CE90/LE90; a packet that
fails its checksum or is malformed gives no rows (it is counted and said), never an event.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
import math
from typing import NamedTuple
import warnings

import numpy as np
import pandas as pd

from boresight.errors import BoresightWarning, InputError
from boresight.io.columns import ColumnTable, column_numpy
from boresight.io.targets_csv import with_columns
from boresight.klv.frames import packet_families, packet_rows, pose_columns, sensor_for_klv
from boresight.klv.st0601 import decode_stream
from boresight.klv.st0903 import VMTI_KEY
from boresight.live.cot import COLUMNS as COT_COLUMNS
from boresight.pipeline.locate import (
    OUTPUT_COLUMNS,
    LocatedColumns,
    LocateJob,
    columns_read,
    locate_chunk,
    locate_columns,
)

__all__ = [
    "LocatedPacket",
    "PacketLocator",
    "Consistency",
    "VMTI_COLUMNS",
    "packet_tables",
    "locate_together",
    "prepare_together",
    "finish_together",
    "split_located",
    "Together",
    "warm_up",
]

#: the columns a VMTI detection's row adds (:func:`boresight.klv.frames.vmti_rows`)
VMTI_COLUMNS = (
    "vmti_target_id",
    "vmti_box_u0_px",
    "vmti_box_v0_px",
    "vmti_box_u1_px",
    "vmti_box_v1_px",
    "vmti_confidence_pct",
    "vmti_frame_number",
    "vmti_time",
    "vmti_system",
)


@dataclass(frozen=True)
class _Origin:
    """What a packet's full rows are built from when they are asked for (the log, a caller): the decoded
    ST 0601 packet and the settings its rows were located with."""

    packet: object
    index: int
    pts_s: float
    families: frozenset
    time_scale: str
    width_px: int
    height_px: int
    hfov_deg: float | None
    located: tuple  # the located columns' names, in the order locate_chunk appends them
    replaced: tuple  # those of them that replaced an input column where it stands


@dataclass(eq=False)
class LocatedPacket:
    """One packet located.  :attr:`columns`: what the events and the consistency monitor read, as arrays
    (name → one value a row) — the pose, point and KLV status columns, the VMTI target id and every located
    column (``refraction`` one label); :attr:`table`: the full rows as the batch commands write them (every
    klv column + the located ones), built from the packet when first asked for (the log builds many packets'
    at once: :func:`packet_tables`).  Also the consistency figures of its frame centre, and when it
    arrived."""

    columns: dict
    arrived: float
    consistency_m: float = math.nan
    consistency_pct: float = math.nan
    origin: _Origin | None = field(default=None, repr=False)
    #: located with σ_h unknown (taken as 0): its CoT events say ce/le "unknown" (9999999)
    height_error_unknown: bool = False
    _table: pd.DataFrame | None = field(default=None, repr=False)

    @property
    def table(self) -> pd.DataFrame:
        """The full rows (``boresight klv --points all`` + ``locate --uncertainty``'s columns)."""
        if self._table is None:
            self._table = packet_tables([self])
        return self._table

    @classmethod
    def of_table(cls, table: pd.DataFrame, arrived: float) -> LocatedPacket:
        """A packet whose full rows are at hand (a standalone VMTI set's)."""
        columns = {
            c: column_numpy(table, c) for c in _READ_LIVE | set(OUTPUT_COLUMNS) if c in table
        }
        return cls(columns, arrived, _table=table)


def _same_run(a: _Origin, b: _Origin) -> bool:
    """Whether *b* follows *a* in one :func:`pose_columns` call (consecutive frame ids, the same settings)."""
    return b.index == a.index + 1 and (
        a.families,
        a.time_scale,
        a.width_px,
        a.height_px,
        a.hfov_deg,
        a.located,
        a.replaced,
    ) == (b.families, b.time_scale, b.width_px, b.height_px, b.hfov_deg, b.located, b.replaced)


def packet_tables(packets) -> pd.DataFrame:
    """The full rows of located packets (:attr:`LocatedPacket.table`; a frame among them taken as it is), in
    order, as one frame: the values ``pd.concat`` of their tables gives, each run of consecutive packets
    built with one frame (where a run holds VMTI detections, each of its rows carries the VMTI columns, empty
    where there are none — as a chunk located together gives them).  A packet made of columns alone (no
    origin) gives a frame of its columns."""
    parts, run = [], []

    def close():
        if run:
            parts.append(_run_table(run))
            run.clear()

    for p in packets:
        if isinstance(p, pd.DataFrame) or p._table is not None:  # rows at hand: taken as they are
            close()
            parts.append(p if isinstance(p, pd.DataFrame) else p._table)
            continue
        o = p.origin
        if o is None:
            close()
            parts.append(pd.DataFrame(p.columns, index=range(_rows_of(p.columns))))
            continue
        if run and not _same_run(run[-1].origin, o):
            close()
        run.append(p)
    close()
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]


def _poses(packets, pts, first: int, hfov_deg, scale: str, families) -> dict:
    """The packets' pose columns (:func:`pose_columns`) — when located, and again when their full rows are
    built: the same call."""
    return pose_columns(
        packets,
        hfov_deg=hfov_deg,
        pts_s=pts,
        pts_source=np.where(np.isfinite(pts), "pts", "none").astype(object),
        first_index=first,
        time_scale=scale,
        passthrough=families,
    )


def _rows_of(columns: dict) -> int:
    return next((len(x) for x in columns.values() if np.ndim(x)), 0)


def row_count(rows) -> int:
    """How many full rows a located packet (:attr:`LocatedPacket.table`), or a frame, is."""
    if isinstance(rows, pd.DataFrame):
        return len(rows)
    return len(rows._table) if rows._table is not None else _rows_of(rows.columns)


def _run_table(run) -> pd.DataFrame:
    """One run of consecutive packets: their klv rows (:func:`packet_rows`, as locate_many built them before
    locating only what it reads) with each packet's located columns."""
    o = run[0].origin
    packets = [p.origin.packet for p in run]
    pts = np.array([p.origin.pts_s for p in run], dtype=float)
    poses = _poses(packets, pts, o.index, o.hfov_deg, o.time_scale, o.families)
    table = packet_rows(packets, poses, o.width_px, o.height_px)
    if len(run) > 1:  # packet by packet, each in its own order (frame points, then its detections)
        table = table.take(_by_packet(poses["frame_id"], table["frame_id"])[0]).reset_index(
            drop=True
        )
    # each packet's located columns, run after run: as locate_chunk's frame holds them (with_columns)
    located = {}
    for name in o.located:
        values = [p.columns[name] for p in run]
        located[name] = values[0] if np.ndim(values[0]) == 0 else np.concatenate(values)
    return with_columns(table, located)


def _by_packet(frame_ids, row_frame_ids):
    """(the order that groups rows by their packet, stably, and each packet's bounds in it)."""
    at = {frame_id: k for k, frame_id in enumerate(frame_ids)}
    of = np.array([at[x] for x in np.asarray(row_frame_ids, dtype=object)])
    order = np.argsort(of, kind="stable")
    return order, np.searchsorted(of[order], np.arange(len(at) + 1))


#: what the events, the consistency monitor and the status line read of a packet's rows (with the located
#: columns), beside the columns the locating reads (:func:`boresight.pipeline.locate.columns_read`)
_READ_LIVE = frozenset(
    (
        *COT_COLUMNS,
        "frame_id",
        "klv_precision_time_us",
        "klv_frame_center_lat_deg",
        "klv_frame_center_lon_deg",
    )
)


@dataclass
class Consistency:
    """Our frame centre against the KLV's own (tags 23–25): the last value and a running record."""

    warn_pct: float = 2.0
    last_m: float = math.nan
    last_pct: float = math.nan
    worst_pct: float = 0.0
    warned: bool = False
    history: list = field(default_factory=list)


class Prepared(NamedTuple):
    """One stream's units decoded and their rows built, to be located (:meth:`PacketLocator.prepare`); *first*
    the number of its first packet in the stream and *families* the stream's pass-through families then (a
    service may prepare the next units before these are finished)."""

    job: LocateJob
    table: ColumnTable
    good: list
    pts: np.ndarray
    arrived: list
    scale: str
    poses: dict
    waiting: list
    first: int
    families: frozenset
    #: the number of the KLV unit (0-based, in the order the stream gave them) each good packet came in: what
    #: a problem names, as batch `klv` names a packet
    units: tuple = ()


class Together(NamedTuple):
    """Several streams' units prepared (:func:`prepare_together`): each stream's :class:`Prepared` (None when
    its units hold no usable packet) and the groups to locate — ``(members, job, table)``, the rows of the
    streams *members* (indices into *prepared*) with one job, as one table."""

    items: list
    prepared: list
    groups: list


def locate_together(items) -> list[list[LocatedPacket]]:
    """``[(locator, units), …]`` (several streams' queued units) → each one's :meth:`PacketLocator.locate_many`,
    in order — the rows of streams with the same job (one sensor, surface and refraction: the same
    :class:`~boresight.pipeline.locate.LocateJob`) and the same columns located in one call: rows are
    independent, so each stream's numbers are those it gets alone (tested), and the per-call cost (most of a
    packet's, on a few dozen rows) is paid once a turn, not once a stream.  :func:`prepare_together`, the
    groups located, then :func:`finish_together` (a service whose locating runs in a process of its own does
    the three apart)."""
    together = prepare_together(items)
    return finish_together(together, [locate_columns(job, t) for _, job, t in together.groups])


def prepare_together(items) -> Together:
    """:func:`locate_together` up to the locating: each stream's units prepared, the groups' tables built."""
    items = list(items)
    prepared = [loc.prepare(units) for loc, units in items]
    by_key: dict = {}
    for k, p in enumerate(prepared):
        if p is not None:
            t = p.table
            key = (id(p.job), tuple((c, t.array(c).dtype) for c in t.columns))
            by_key.setdefault(key, []).append(k)
    groups = []
    for members in by_key.values():
        tables = [prepared[k].table for k in members]
        whole = tables[0]
        if len(members) > 1:
            whole = ColumnTable(
                {c: np.concatenate([t.array(c) for t in tables]) for c in tables[0].columns},
                sum(len(t) for t in tables),
            )
        groups.append((members, prepared[members[0]].job, whole))
    return Together(items, prepared, groups)


def finish_together(together: Together, located: list) -> list[list[LocatedPacket]]:
    """:func:`locate_together` from the located columns of each of *together*'s groups (in order)."""
    items, prepared, groups = together
    got: dict = {}
    for (members, _, _), columns in zip(groups, located):
        parts = split_located(columns, [len(prepared[k].table) for k in members])
        got.update(zip(members, parts))
    return [
        [] if p is None else loc.finish(p, got[k])
        for k, ((loc, _), p) in enumerate(zip(items, prepared))
    ]


def split_located(located, sizes) -> list:
    """The located columns of consecutive tables of *sizes* rows, from those of their concatenation: each
    one's rows and its row errors (numbered in it)."""
    if len(sizes) == 1:
        return [located]
    out, lo = [], 0
    for size in sizes:
        hi = lo + size
        out.append(
            located._replace(
                columns={c: x if np.ndim(x) == 0 else x[lo:hi] for c, x in located.columns.items()},
                errors=[replace(e, row=e.row - lo) for e in located.errors if lo <= e.row < hi],
            )
        )
        lo = hi
    return out


def warm_up(locator: PacketLocator) -> int:
    """Load (or compile, the first time) every kernel a packet runs, on a throwaway packet seen from 3 km above
    the middle of *locator*'s surface with one VMTI detection, by a throwaway locator of its settings — so that
    a service that does this before it listens does not make its first packets wait for them (≈ 1.1–1.5 s with
    every kernel cached, docs/live.md).  Returns how many of the packet's rows were located (6 when all were);
    never raises (a warm-up that fails only leaves the first packet to load the kernels).  Its pose is only an
    aim: the DEM's mean height + 3 km written as tag 15 puts the sensor ~3 km above the terrain."""
    from boresight.klv.st0601 import encode_packet
    from boresight.klv.st0903 import encode_vmti
    from boresight.live.cot import packet_events

    located = 0
    try:
        from boresight._numba import load

        load()  # the kernels, not numpy: a packet's few rows would otherwise be a small job (boresight._numba.for_job)
        dem = locator.surface.dem
        lat, lon, ground = 0.0, 0.0, 0.0
        if dem is not None:
            lat0, lat1, lon0, lon1 = dem.bounds
            # the middle of the posts, wrapped to ±180° (a DEM across the antimeridian runs past 180°)
            mid = math.degrees(lon0 + lon1) / 2
            lat, lon, ground = (
                math.degrees(lat0 + lat1) / 2,
                (mid + 180.0) % 360.0 - 180.0,
                dem.h_mean,
            )
        w, h = locator.width_px, locator.height_px
        stamp = 1_800_000_000_000_000
        values = {
            "precision_time_us": stamp, "leap_seconds": 37, "sensor_lat_deg": lat, "sensor_lon_deg": lon,
            "sensor_true_alt_m_msl": ground + 3000.0, "platform_heading_deg": 0.0, "platform_pitch_deg": 0.0,
            "platform_roll_deg": 0.0, "sensor_rel_az_deg": 0.0, "sensor_rel_el_deg": -89.0,
            "sensor_rel_roll_deg": 0.0, "sensor_hfov_deg": locator.hfov_deg or 10.0, "sensor_vfov_deg": 6.0,
            "frame_center_lat_deg": lat, "frame_center_lon_deg": lon, "frame_center_elev_m_msl": ground,
        }  # fmt: skip
        vmti = encode_vmti([(1, w // 2, h // 2, None, 90)], w, h, precision_time_us=stamp)
        throwaway = PacketLocator(
            locator.surface, sensor=locator.sensor, refraction=locator.refraction, width_px=w,
            height_px=h, hfov_deg=locator.hfov_deg, klv_time="misp", jobs={},
        )  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for packet in throwaway.locate_many([(encode_packet(values, vmti=vmti), 0.0, 0.0)]):
                packet_events(packet.columns, "warm-up")
                located += int(np.sum(np.asarray(packet.columns["status"], object) == "ok"))
    except Exception:  # noqa: BLE001 - a warm-up is an optimisation: the first packet does it instead
        pass
    return located


#: how many of the latest poses a standalone VMTI set is placed between
RECENT_POSES = 20


class PacketLocator:
    """Locate the packets of one stream.  *surface* and *refraction* as for :class:`LocateJob`; *sensor* the
    sensor file's model, or None to derive an az-el sensor from the first packet's field of view and the
    video's size (*width_px* × *height_px*, as ``boresight klv --sensor-out`` does)."""

    def __init__(
        self,
        surface,
        *,
        sensor=None,
        refraction="standard",
        width_px: int | None = None,
        height_px: int | None = None,
        hfov_deg: float | None = None,
        klv_time: str | None = None,
        accept_bad_checksum: bool = False,
        warn_pct: float = 2.0,
        jobs: dict | None = None,
    ):
        self.surface, self.sensor, self.refraction = surface, sensor, refraction
        import boresight.terrain.dem
        import boresight.uncertainty

        # a packet's CEP/CE90 by the compiled root finder (the same bits as numpy's, a tenth of the time on its
        # few dozen rows; a batch run need not compile it)
        boresight.uncertainty.compiled_radii = True
        boresight.terrain.dem.compiled_slope = True  # its slopes too (the same bits)
        #: jobs shared with the other streams' locators (given: one dict for all): streams of one sensor on one
        #: surface then hold the same job, and :func:`locate_together` locates their rows in one call
        self.jobs = {} if jobs is None else jobs
        # the image size: given, else the video's (set by the service once the stream is open), else 1080p
        self.size_given = width_px is not None or height_px is not None
        self.width_px, self.height_px, self.hfov_deg = width_px or 1920, height_px or 1080, hfov_deg
        self.klv_time, self.accept_bad_checksum = klv_time, accept_bad_checksum
        self.job: LocateJob | None = None
        self.count = 0
        self.problems: list[str] = []
        self.consistency = Consistency(warn_pct)
        self.max_gap_s = 1.0
        #: standalone ST 0903 sets waiting for the ST 0601 packet after them (to interpolate the pose)
        self.pending_vmti: list = []
        #: the latest chunks of poses (:func:`~boresight.klv.frames.pose_columns`), to place standalone VMTI sets
        self._recent: deque = deque(maxlen=RECENT_POSES)
        self.vmti_count = 0
        self.families: set[str] = set()
        self._read: frozenset | None = None
        self._said_exact = False
        #: KLV units received so far (each problem names its unit's number)
        self.units_seen = 0

    def _job(self, packets) -> LocateJob:
        if self.job is None:
            sensor = self.sensor
            if sensor is None:
                hfov = self.hfov_deg or next(
                    (
                        p.values["sensor_hfov_deg"]
                        for p in packets
                        if p.values.get("sensor_hfov_deg")
                    ),
                    None,
                )
                key = ("klv", self.width_px, self.height_px, hfov)
            else:
                key = ("sensor", id(sensor))
            key += (id(self.surface), id(self.refraction))
            if key not in self.jobs:
                if sensor is None:
                    sensor = sensor_for_klv(self.width_px, self.height_px, hfov)
                self.jobs[key] = LocateJob(
                    sensor, self.surface, self.refraction, with_uncertainty=True, label="live"
                )
                if sensor.noise.source == "defaults":
                    from boresight.pipeline.locate import DEFAULT_NOISE

                    warnings.warn(DEFAULT_NOISE, BoresightWarning, stacklevel=3)
            self.job = self.jobs[key]
        return self.job

    def _time_scale(self, packets) -> str:
        if self.klv_time is None:
            timed = [
                p
                for p in packets
                if p.values.get("precision_time_us") is not None and not p.values.get("eg0104")
            ]
            if timed:
                self.klv_time = "misp"
                if not any(p.values.get("leap_seconds") is not None for p in timed):
                    warnings.warn(
                        "the stream's packets carry no tag 136 (Leap Seconds): tag 2 read as MISP time "
                        "(ST 0603); if this encoder writes POSIX time give --klv-time posix "
                        "(--klv-time misp silences this)",
                        BoresightWarning,
                        stacklevel=3,
                    )
        return self.klv_time or "misp"

    def locate(self, data: bytes, pts_s: float | None, arrived: float) -> LocatedPacket | None:
        """The rows of one KLV unit (None when it holds no usable ST 0601 packet; problems in
        :attr:`problems`)."""
        got = self.locate_many([(data, pts_s, arrived)])
        return got[0] if got else None

    def locate_many(self, units) -> list[LocatedPacket]:
        """Several KLV units ``(bytes, pts_s, arrived)`` located as one chunk (what a service that has fallen
        behind does: the per-call cost is paid once), one :class:`LocatedPacket` per usable ST 0601 packet,
        in order — the same rows as one at a time."""
        prepared = self.prepare(units)
        if prepared is None:
            return []
        return self.finish(prepared, locate_columns(prepared.job, prepared.table))

    def prepare(self, units) -> Prepared | None:
        """:meth:`locate_many` up to the locating: the units decoded and their rows built (None when they hold
        no usable ST 0601 packet).  :func:`locate_together` locates several streams' in one call."""
        good, pts, arrived, numbers = [], [], [], []
        for data, pts_s, when in units:
            number = self.units_seen  # each unit named by its own number, as batch `klv` names it
            self.units_seen += 1
            standalone = VMTI_KEY in data
            if standalone:
                self._standalone(data, pts_s, when)
            packets, bad = decode_stream(data)
            if (
                packets
            ):  # the sets queued so far have an ST 0601 packet after them: they can be placed
                for item in self.pending_vmti:
                    item[3] = True
            where = f"KLV packet {number}"
            self.problems += [f"{where}: {b.reason}" for b in bad]
            if not packets and not bad and not standalone:  # garbage: no key at all — counted, said
                self.problems.append(f"{where}: no ST 0601 local set in it ({len(data)} bytes)")
            for p in packets:
                if p.checksum_ok or self.accept_bad_checksum:
                    good.append(p)
                    pts.append(np.nan if pts_s is None else pts_s)
                    arrived.append(when)
                    numbers.append(number)
                elif not any(b.offset == p.offset for b in bad):
                    self.problems.append(f"{where}: checksum does not verify: skipped")
        if not good:
            return None
        waiting = [x for x in self.pending_vmti if x[3]]
        self.pending_vmti = [x for x in self.pending_vmti if not x[3]]
        scale = self._time_scale(good)
        self.families |= packet_families(good)  # once seen, a family's columns stay
        try:
            job = self._job(good)
        except InputError as exc:
            self.problems.append(f"KLV packet {self.count + 1}: {exc}")
            return None
        pts = np.asarray(pts, dtype=float)
        # packet_poses's columns, no frame: the rows below are built from them
        poses = _poses(good, pts, self.count, self.hfov_deg, scale, self.families)
        # the frame centre and corners, then the VMTI detections (packet_rows) — of the pose columns, only those
        # the locating, the events and the monitor read: the others (half of the columns, most of them text)
        # are joined when the full rows are asked for (the log, in one frame a flush)
        if self._read is None:
            self._read = columns_read(job) | _READ_LIVE | set(OUTPUT_COLUMNS)
        table = packet_rows(
            good,
            {c: x for c, x in poses.items() if c in self._read},
            self.width_px,
            self.height_px,
            frame=False,
            problems=self.problems,  # what a damaged nested VMTI set lost, by frame id
        )
        first = self.count
        self.count += len(good)
        return Prepared(
            job,
            table,
            good,
            pts,
            arrived,
            scale,
            poses,
            waiting,
            first,
            frozenset(self.families),
            tuple(numbers),
        )

    def finish(self, prepared: Prepared, got: LocatedColumns) -> list[LocatedPacket]:
        """The :class:`LocatedPacket` of :meth:`prepare`'s rows located (*got*: their
        :func:`~boresight.pipeline.locate.locate_columns`)."""
        job, table, good, pts, arrived, scale, poses, waiting, first, families, numbers = prepared
        n = len(good)
        if got.errors:  # each row error named by its own packet (its unit's number) and point
            ids, points = column_numpy(table, "frame_id"), column_numpy(table, "point")
            for e in got.errors:
                i = e.row - 1
                k = int(str(ids[i])[1:]) - first if 0 <= i < len(ids) else -1
                unit = numbers[k] if 0 <= k < len(numbers) else "?"
                self.problems.append(
                    f"KLV packet {unit} ({points[i] if 0 <= i < len(points) else '?'}): "
                    f"{e.field}={e.value!r}: {e.expected}"
                )
        # what the events and the monitor read: the input columns they need, then the located ones
        columns = {c: column_numpy(table, c) for c in _READ_LIVE if c in table.columns}
        columns.update(got.columns)
        # σ_h unknown (taken as 0): the events say "unknown", not a number that claims a perfect height
        unknown = bool(got.exact_zero and not self.surface.height_sigma_known)
        if unknown:
            if not self._said_exact:
                from boresight.pipeline.locate import EXACT_HEIGHT_COT

                self._said_exact = True
                warnings.warn(EXACT_HEIGHT_COT, BoresightWarning, stacklevel=2)
        settings = (
            families,
            scale,
            self.width_px,
            self.height_px,
            self.hfov_deg,
            tuple(got.columns),
            tuple(got.replaced),
        )
        out = []
        if n > 1:  # the rows packet by packet (each in its own order): one take, then a slice each
            order, bounds = _by_packet(poses["frame_id"], columns["frame_id"])
            grouped = {c: x if np.ndim(x) == 0 else x[order] for c, x in columns.items()}
        for k in range(n):
            # one packet (the usual case): its rows are the whole chunk
            mine = (
                columns
                if n == 1
                else {
                    c: x if np.ndim(x) == 0 else x[bounds[k] : bounds[k + 1]]
                    for c, x in grouped.items()
                }
            )
            origin = _Origin(good[k], first + k, pts[k], *settings)
            packet = LocatedPacket(mine, arrived[k], origin=origin, height_error_unknown=unknown)
            self._monitor(packet)
            out.append(packet)
        self._recent.append(poses)  # concatenated only when a standalone VMTI set needs them
        if waiting:
            out += self._locate_standalone(job, waiting)
        return out

    @property
    def recent_poses(self) -> pd.DataFrame | None:
        """The latest :data:`RECENT_POSES` poses (None before the first)."""
        if not self._recent:
            return None
        window = pd.concat([pd.DataFrame(c) for c in self._recent])
        return window.tail(RECENT_POSES).reset_index(drop=True)

    def _standalone(self, data: bytes, pts_s, when) -> None:
        from boresight.klv.st0903 import decode_vmti_stream

        found, bad = decode_vmti_stream(data)
        self.problems += [f"standalone VMTI: {b}" for b in bad]
        self.pending_vmti += [[pts_s, vs, when, False] for _, vs, _ in found]

    def _locate_standalone(self, job, waiting) -> list[LocatedPacket]:
        """Standalone ST 0903 sets at the pose interpolated to their time (as ``klv --points vmti`` does),
        one :class:`LocatedPacket` per set."""
        from boresight.klv.frames import standalone_vmti_rows

        out = []
        recent = self.recent_poses
        for pts_s, vs, when, _ in waiting:
            table = standalone_vmti_rows([(pts_s, vs)], recent, self.width_px, self.max_gap_s)
            if not len(table):
                continue
            table["frame_id"] = [f"V{self.vmti_count + k:06d}" for k in range(len(table))]
            self.vmti_count += len(table)
            chunk = locate_chunk(job, table)
            self.problems += [f"standalone VMTI: {e}" for e in chunk.errors]
            out.append(LocatedPacket.of_table(chunk.table, when))
        return out

    def _monitor(self, packet: LocatedPacket) -> None:
        """Our frame centre against the KLV's (tags 23–25), in metres and % of the slant range: the
        ``klv_consistency_*`` columns every locating gives (:func:`~boresight.pipeline.locate.consistency_columns`),
        read here for the status line and the warning."""
        t = packet.columns
        if "point" not in t or "status" not in t or "klv_consistency_m" not in t:
            return
        point, status = np.asarray(t["point"], object), np.asarray(t["status"], object)
        at = np.flatnonzero((point == "centre") & (status == "ok"))
        if at.size == 0:
            return
        i = int(at[-1])
        d = float(t["klv_consistency_m"][i])
        if not math.isfinite(d):
            return
        pct = float(t["klv_consistency_pct"][i])
        c = self.consistency
        packet.consistency_m, packet.consistency_pct = d, pct
        c.last_m, c.last_pct, c.worst_pct = d, pct, max(c.worst_pct, pct)
        if pct > c.warn_pct and not c.warned:
            c.warned = True
            warnings.warn(
                f"consistency: our frame centre is {d:.0f} m ({pct:.1f} % of the slant range) from the one "
                "in the KLV (tags 23–25): a sensor file that does not match this camera, a calibration gone "
                "stale, or a different surface (--dem/--height) than the encoder's",
                BoresightWarning,
                stacklevel=2,
            )
