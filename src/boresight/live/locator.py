"""Each KLV packet of a live stream through the batch pipeline: the same decoder, poses, surface, refraction and
uncertainty as ``boresight klv`` + ``boresight locate`` (the same functions), one packet at a time.

A packet gives its frame centre (``point`` = ``centre``, the sensor point of interest), the four image corners
(the footprint) and every VMTI detection nested in it (tag 74), each located with CE90/LE90; a packet that
fails its checksum or is malformed gives no rows (it is counted and said), never an event.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math
import warnings

import numpy as np
import pandas as pd

from boresight.errors import BoresightWarning, InputError
from boresight.io.klv import decode_stream
from boresight.io.klv_frames import packet_families, packet_rows, pose_columns, sensor_for_klv
from boresight.io.vmti import VMTI_KEY
from boresight.pipeline.locate import LocateJob, locate_chunk

__all__ = ["LocatedPacket", "PacketLocator", "Consistency", "VMTI_COLUMNS"]

#: the columns a VMTI detection's row adds (:func:`boresight.io.klv_frames.vmti_rows`)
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


@dataclass
class LocatedPacket:
    """One packet located: the rows (klv columns + located columns, as the batch commands write them), the
    consistency figures of its frame centre, and when it arrived."""

    table: pd.DataFrame
    arrived: float
    consistency_m: float = math.nan
    consistency_pct: float = math.nan


@dataclass
class Consistency:
    """Our frame centre against the KLV's own (tags 23–25): the last value and a running record."""

    warn_pct: float = 2.0
    last_m: float = math.nan
    last_pct: float = math.nan
    worst_pct: float = 0.0
    warned: bool = False
    history: list = field(default_factory=list)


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
    ):
        self.surface, self.sensor, self.refraction = surface, sensor, refraction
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
        #: the latest chunks of poses (:func:`~boresight.io.klv_frames.pose_columns`), to place standalone VMTI sets
        self._recent: deque = deque(maxlen=RECENT_POSES)
        self.vmti_count = 0
        self._geod = None
        self.families: set[str] = set()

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
                sensor = sensor_for_klv(self.width_px, self.height_px, hfov)
            self.job = LocateJob(
                sensor, self.surface, self.refraction, with_uncertainty=True, label="live"
            )
        return self.job

    def _time_scale(self, packets) -> str:
        if self.klv_time is None:
            timed = [p for p in packets if p.values.get("precision_time_us") is not None]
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
        good, pts, arrived = [], [], []
        for data, pts_s, when in units:
            if VMTI_KEY in data:
                self._standalone(data, pts_s, when)
            packets, bad = decode_stream(data)
            if (
                packets
            ):  # the sets queued so far have an ST 0601 packet after them: they can be placed
                for item in self.pending_vmti:
                    item[3] = True
            self.problems += [f"KLV packet {self.count + 1}: {b.reason}" for b in bad]
            for p in packets:
                if p.checksum_ok or self.accept_bad_checksum:
                    good.append(p)
                    pts.append(np.nan if pts_s is None else pts_s)
                    arrived.append(when)
                else:
                    self.problems.append(
                        f"KLV packet {self.count + 1}: checksum does not verify: skipped"
                    )
        if not good:
            return []
        waiting = [x for x in self.pending_vmti if x[3]]
        self.pending_vmti = [x for x in self.pending_vmti if not x[3]]
        scale = self._time_scale(good)
        self.families |= packet_families(good)  # once seen, a family's columns stay
        try:
            job = self._job(good)
        except InputError as exc:
            self.problems.append(f"KLV packet {self.count + 1}: {exc}")
            return []
        n = len(good)
        pts = np.asarray(pts, dtype=float)
        # packet_poses's columns, no frame: the rows below are built from them
        poses = pose_columns(
            good,
            hfov_deg=self.hfov_deg,
            pts_s=pts,
            pts_source=np.where(np.isfinite(pts), "pts", "none").astype(object),
            first_index=self.count,
            time_scale=scale,
            passthrough=self.families,
        )
        self.count += n
        # the frame centre and corners, then the VMTI detections: expand_points + vmti_rows, concatenated
        table = packet_rows(good, poses, self.width_px, self.height_px)
        chunk = locate_chunk(job, table)
        self.problems += [f"KLV packet {self.count}: {e}" for e in chunk.errors]
        out = []
        if n > 1:  # the rows packet by packet (each in its own order): one take, then a slice each
            at = {frame_id: k for k, frame_id in enumerate(poses["frame_id"])}
            of = np.array([at[x] for x in chunk.table["frame_id"].to_numpy(dtype=object)])
            order = np.argsort(of, kind="stable")
            grouped = chunk.table.take(order)
            bounds = np.searchsorted(of[order], np.arange(n + 1))
        for k in range(n):
            # one packet (the usual case): its rows are the whole table
            rows = (
                chunk.table
                if n == 1
                else grouped.iloc[bounds[k] : bounds[k + 1]].reset_index(drop=True)
            )
            packet = LocatedPacket(rows, arrived[k])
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
        from boresight.io.vmti import decode_vmti_stream

        found, bad = decode_vmti_stream(data)
        self.problems += [f"standalone VMTI: {b}" for b in bad]
        self.pending_vmti += [[pts_s, vs, when, False] for _, vs, _ in found]

    def _locate_standalone(self, job, waiting) -> list[LocatedPacket]:
        """Standalone ST 0903 sets at the pose interpolated to their time (as ``klv --points vmti`` does),
        one :class:`LocatedPacket` per set."""
        from boresight.io.klv_frames import standalone_vmti_rows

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
            out.append(LocatedPacket(chunk.table, when))
        return out

    def _monitor(self, packet: LocatedPacket) -> None:
        """Our frame centre against the KLV's (tags 23–25), in metres and % of the slant range."""
        t = packet.table
        point, status = t["point"].to_numpy(dtype=object), t["status"].to_numpy(dtype=object)
        at = np.flatnonzero((point == "centre") & (status == "ok"))
        if at.size == 0:
            return
        i = int(at[-1])
        if "klv_frame_center_lat_deg" not in t or "klv_frame_center_lon_deg" not in t:
            return
        try:
            lat = float(t["klv_frame_center_lat_deg"].to_numpy()[i])
            lon = float(t["klv_frame_center_lon_deg"].to_numpy()[i])
        except (TypeError, ValueError):
            return
        if not (math.isfinite(lat) and math.isfinite(lon)):
            return
        if self._geod is None:
            from pyproj import Geod

            self._geod = Geod(ellps="WGS84")
        ours = [
            float(t[c].to_numpy()[i]) for c in ("target_lon_deg", "target_lat_deg", "slant_range_m")
        ]
        _, _, d = self._geod.inv(ours[0], ours[1], lon, lat)
        pct = 100.0 * d / ours[2]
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
