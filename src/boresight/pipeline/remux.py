"""The corrected geolocation written back into the video: the job behind ``boresight remux`` and ``live
--restream``.

Every stream of the input is copied packet for packet (the same bytes, PTS and DTS; nothing re-encoded); each
ST 0601 packet of the KLV stream is rewritten (:mod:`boresight.klv.edit`) with what this project computes
with the given sensor and surface, by the same functions as ``boresight klv --points all`` + ``boresight
locate`` (:func:`~boresight.klv.frames.pose_columns`, :func:`~boresight.klv.frames.packet_rows`,
:func:`~boresight.pipeline.locate.locate_columns`):

- frame centre (tags 23, 24; 25 its MSL height by EGM96 at the point; 78 its height above the ellipsoid),
  slant range (21), ground range (57: the geodesic from the sensor's nadir to the frame centre), target width
  (22: from the left to the right edge through the image centre), the four corners at full precision (82–89)
  and as offsets from the frame centre (26–33);
- the target (40–42), where the packet carries one: its pixel is where the encoder's own target falls in the
  encoder's own geometry (the packet's pose, no installation error, no refraction), located again with the
  sensor given; its CE90/LE90 (45/46) where the packet carries them;
- each ST 0903 detection nested in tag 74: its VTarget pack's Target Location (tag 17).

What cannot be located gets the standard's error value where the tag has one (ST 0601's "N/A (Off-Earth)"),
else the item is left out — never the encoder's value passed off as ours.  A unit whose packets fail their
checksum (or are not ST 0601: EG 0104 sets) is passed on untouched and counted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from boresight.errors import InputError, OptionError
from boresight.klv.edit import rewrite_packet
from boresight.klv.st0601 import TAGS

__all__ = ["PacketRewriter", "RemuxReport", "remux", "output_stream", "REWRITTEN_TAGS"]

#: the ST 0601 tags every rewritten packet carries (or lacks, where its value is unknown and the tag has no
#: error value); 40–42 and 45/46 only where the input packet has them
REWRITTEN_TAGS = (
    21,
    22,
    23,
    24,
    25,
    26,
    27,
    28,
    29,
    30,
    31,
    32,
    33,
    57,
    78,
    82,
    83,
    84,
    85,
    86,
    87,
    88,
    89,
)
_TARGET_TAGS = (40, 41, 42)
_TARGET_ERROR_TAGS = (45, 46)
#: KLV units rewritten per locating call
CHUNK_UNITS = 256


@dataclass
class RemuxReport:
    """What a remux did: counts of KLV units and packets, and the problems said."""

    units: int = 0
    rewritten: int = 0
    passed_bad_checksum: int = 0
    passed_other: int = 0
    centre_unlocated: int = 0
    vmti_located: int = 0
    vmti_unlocated: int = 0
    vmti_untouched: int = 0
    copied: dict = field(default_factory=dict)  # stream index → packets copied
    problems: list = field(default_factory=list)

    def summary(self) -> str:
        copied = ", ".join(f"stream {k}: {n}" for k, n in sorted(self.copied.items()))
        parts = [f"{self.rewritten} of {self.units} KLV units rewritten"]
        if self.passed_bad_checksum:
            parts.append(
                f"{self.passed_bad_checksum} passed on untouched (checksum does not verify)"
            )
        if self.passed_other:
            parts.append(f"{self.passed_other} passed on untouched (no ST 0601 packet in them)")
        if self.centre_unlocated:
            parts.append(
                f"{self.centre_unlocated} frame centres not located (error values written)"
            )
        if self.vmti_located or self.vmti_unlocated:
            parts.append(f"VMTI detections {self.vmti_located} located, {self.vmti_unlocated} not")
        if self.vmti_untouched:
            parts.append(f"{self.vmti_untouched} damaged VMTI sets passed on untouched")
        return "; ".join(parts) + (f"; packets copied: {copied}" if copied else "")


class PacketRewriter:
    """Rewrite KLV units (the bytes of one data packet each) with the geolocation of *sensor* on *surface*
    (a :class:`~boresight.pipeline.surface.Surface`), *refraction* as for
    :class:`~boresight.pipeline.locate.LocateJob`.  *width_px* × *height_px*: the video's picture size;
    *hfov_deg*: for packets without tag 16."""

    def __init__(self, sensor, surface, refraction="standard", *, width_px: int, height_px: int,
                 hfov_deg: float | None = None, klv_time: str | None = None):  # fmt: skip
        from boresight.geodesy.geoid import egm96
        from boresight.pipeline.locate import LocateJob

        if sensor.gimbal_type != "az-el":
            raise OptionError(
                f"the sensor file's gimbal is {sensor.gimbal_type!r}; ST 0601 packets carry az-el "
                "angles (tags 18–20): give an az-el sensor (`boresight klv --sensor-out` writes one, "
                "`boresight calibrate` keeps its type)",
                "--sensor",
            )
        self.job = LocateJob(sensor, surface, refraction, with_uncertainty=True, label="remux")
        self.width_px, self.height_px, self.hfov_deg = int(width_px), int(height_px), hfov_deg
        self.time_scale = klv_time or "misp"  # the rows' time is not used here: no warning about it
        self.geoid = egm96()
        self.report = RemuxReport()
        self.count = 0
        self._geod = None

    # -- the located rows of a chunk of packets --

    def _table(self, packets) -> pd.DataFrame:
        from boresight.klv.frames import packet_rows, pose_columns

        poses = pd.DataFrame(
            pose_columns(packets, self.geoid, self.hfov_deg, first_index=self.count,
                         time_scale=self.time_scale)
        )  # fmt: skip
        n = len(packets)
        poses["remux_k"] = np.arange(n)
        parts = [packet_rows(packets, poses, self.width_px, self.height_px)]
        # the edges through the image centre (target width), and the encoder's target where there is one
        mid_v = (self.height_px - 1) / 2.0
        edges = poses.take(np.repeat(np.arange(n), 2)).reset_index(drop=True)
        edges["point"] = np.tile(np.array(["left_edge", "right_edge"], dtype=object), n)
        edges["u_px"] = np.tile([-0.5, self.width_px - 0.5], n)
        edges["v_px"] = mid_v
        parts.append(edges)
        target = self._target_rows(packets, poses)
        if target is not None:
            parts.append(target)
        return pd.concat(parts, ignore_index=True)

    def _target_rows(self, packets, poses) -> pd.DataFrame | None:
        """Rows at the pixel where each packet's own target (tags 40–42) falls in the encoder's geometry."""
        from boresight.geolocate import project
        from boresight.io.frames_csv import frames_from_table
        from boresight.klv.frames import sensor_for_klv

        have = [
            k
            for k, p in enumerate(packets)
            if p.values.get("target_lat_deg") is not None
            and p.values.get("target_lon_deg") is not None
        ]
        if not have:
            return None
        rows = poses.take(have).reset_index(drop=True)
        rows["point"], rows["u_px"], rows["v_px"] = "target", np.nan, np.nan
        hfov = rows["hfov_deg"].to_numpy(float)
        usable = hfov[np.isfinite(hfov)]
        if not usable.size:
            return (
                rows  # no field of view: the target cannot be placed (its row is then not located)
            )
        nominal = sensor_for_klv(self.width_px, self.height_px, float(usable[0]))
        lat = np.array([packets[k].values["target_lat_deg"] for k in have], dtype=float)
        lon = np.array([packets[k].values["target_lon_deg"] for k in have], dtype=float)
        elev = np.array(
            [
                np.nan
                if packets[k].values.get("target_elev_m_msl") is None
                else packets[k].values["target_elev_m_msl"]
                for k in have
            ],
            dtype=float,
        )
        lat_r, lon_r = np.radians(lat), np.radians(lon)
        with np.errstate(invalid="ignore"):
            h = self.geoid.ellipsoidal(lat_r, lon_r, np.nan_to_num(elev))
        probe = rows.copy()
        probe["u_px"], probe["v_px"] = 0.0, 0.0
        frames, _ = frames_from_table(probe, nominal, 0)
        got = project(nominal, frames, lat_r, lon_r, h, refraction=None)
        inside = (
            np.isfinite(got.u) & np.isfinite(got.v) & np.isfinite(elev) & (got.status != 4)
        )  # 4: invalid input
        rows["u_px"] = np.where(inside, got.u, np.nan)
        rows["v_px"] = np.where(inside, got.v, np.nan)
        return rows

    # -- rewriting --

    def rewrite(self, units: list[bytes]) -> list[bytes]:
        """The units rewritten (a unit without a verified ST 0601 packet as it was), in order."""
        from boresight.klv.st0601 import decode_stream
        from boresight.pipeline.locate import locate_columns

        rep = self.report
        decoded, good = [], []
        for data in units:
            packets, _ = decode_stream(data)
            mine = [p for p in packets if p.checksum_ok and p.end > 0]
            decoded.append((data, mine))
            good += mine
            rep.units += 1
            if not mine:
                if any(not p.checksum_ok for p in packets):
                    rep.passed_bad_checksum += 1
                else:
                    rep.passed_other += 1
        if not good:
            return list(units)
        table = self._table(good)
        located = locate_columns(self.job, table)
        self.count += len(good)
        cols = located.columns
        k_of = table["remux_k"].to_numpy(int)
        point = table["point"].to_numpy(object)
        status = np.asarray(cols["status"], dtype=object)
        order = np.argsort(k_of, kind="stable")
        bounds = np.searchsorted(k_of[order], np.arange(len(good) + 1))
        values = []
        for k, p in enumerate(good):
            rows = order[bounds[k] : bounds[k + 1]]
            values.append(self._values(p, rows, point, status, cols, table))
        out, at = [], 0
        for data, mine in decoded:
            if not mine:
                out.append(data)
                continue
            pieces, pos = [], 0
            for p in mine:
                tags, vmti_locations = values[at]
                at += 1
                if p.vmti is not None:
                    tags[74] = self._vmti(p.vmti, vmti_locations)
                pieces += [data[pos : p.offset], rewrite_packet(data, p, tags)]
                pos = p.end
            pieces.append(data[pos:])
            out.append(b"".join(pieces))
            rep.rewritten += 1
        return out

    def _vmti(self, value: bytes, locations: list) -> bytes | None:
        from boresight.klv.edit import rewrite_vmti

        rep = self.report
        try:
            new = rewrite_vmti(value, self.width_px, iter(locations))
        except (ValueError, StopIteration) as exc:
            rep.vmti_untouched += 1
            rep.problems.append(f"a nested VMTI set (tag 74) passed on untouched: {exc}")
            return value
        rep.vmti_located += sum(loc is not None for loc in locations)
        rep.vmti_unlocated += sum(loc is None for loc in locations)
        return new

    def _values(self, packet, rows, point, status, cols, table) -> tuple[dict, list]:
        """({tag: encoded value or None} for one packet, [VMTI Location pack or None] in order)."""
        from boresight.klv.edit import encode_value, location_pack

        lat, lon = cols["target_lat_deg"], cols["target_lon_deg"]
        h, rng = cols["target_h_m"], cols["slant_range_m"]
        at = {point[i]: i for i in rows if not str(point[i]).startswith("vmti_")}
        ok = {name: status[i] == "ok" for name, i in at.items()}
        tags: dict = {}

        def place(name):
            i = at.get(name)
            if i is None or not ok[name]:
                return math.nan, math.nan, math.nan, math.nan
            return float(lat[i]), float(lon[i]), float(h[i]), float(rng[i])

        c_lat, c_lon, c_h, c_rng = place("centre")
        if not math.isfinite(c_lat):
            self.report.centre_unlocated += 1
        c_msl = self._msl(c_lat, c_lon, c_h)
        tags[23], tags[24] = encode_value(23, c_lat), encode_value(24, c_lon)
        tags[25], tags[78] = encode_value(25, c_msl), encode_value(78, c_h)
        tags[21] = encode_value(21, c_rng)
        tags[57] = encode_value(57, self._distance(packet_sensor(packet), (c_lat, c_lon)))
        left, right = place("left_edge"), place("right_edge")
        tags[22] = encode_value(22, self._distance(left[:2], right[:2]))
        from boresight.klv.frames import CORNER_NAMES

        for c, name in enumerate(CORNER_NAMES, start=1):
            k_lat, k_lon = place(name)[:2]
            tags[80 + 2 * c], tags[81 + 2 * c] = (
                encode_value(80 + 2 * c, k_lat),
                encode_value(81 + 2 * c, k_lon),
            )
            d_lat = k_lat - c_lat
            d_lon = (k_lon - c_lon + 180.0) % 360.0 - 180.0
            tags[24 + 2 * c], tags[25 + 2 * c] = (
                encode_value(24 + 2 * c, d_lat),
                encode_value(25 + 2 * c, d_lon),
            )
        if any(t in packet_tags(packet) for t in _TARGET_TAGS):
            t_lat, t_lon, t_h, _ = place("target")
            tags[40], tags[41] = encode_value(40, t_lat), encode_value(41, t_lon)
            tags[42] = encode_value(42, self._msl(t_lat, t_lon, t_h))
            i = at.get("target")
            for tag, column in zip(_TARGET_ERROR_TAGS, ("ce90_m", "le90_m")):
                if tag in packet_tags(packet):
                    x = float(cols[column][i]) if i is not None and ok["target"] else math.nan
                    tags[tag] = encode_value(tag, x)
        vmti = []
        for i in rows:
            if str(point[i]).startswith("vmti_"):
                good = status[i] == "ok"
                vmti.append(
                    location_pack(float(lat[i]), float(lon[i]), float(h[i])) if good else None
                )
        return tags, vmti

    def _msl(self, lat_deg, lon_deg, h) -> float:
        if not math.isfinite(lat_deg):
            return math.nan
        n = float(self.geoid.undulation(np.radians([lat_deg]), np.radians([lon_deg]))[0])
        return h - n

    def _distance(self, a, b) -> float:
        if not all(math.isfinite(x) for x in (*a, *b)):
            return math.nan
        if self._geod is None:
            from pyproj import Geod

            self._geod = Geod(ellps="WGS84")
        return float(self._geod.inv(a[1], a[0], b[1], b[0])[2])


def packet_sensor(packet) -> tuple[float, float]:
    """(lat, lon) of the packet's sensor, deg (NaN where absent)."""
    v = packet.values
    lat, lon = v.get("sensor_lat_deg"), v.get("sensor_lon_deg")
    return (math.nan if lat is None else lat, math.nan if lon is None else lon)


#: decoder name → ST 0601 tag
_NAME_TAG = {name: tag for tag, (name, _, _) in TAGS.items()}


def packet_tags(packet) -> set[int]:
    """The ST 0601 tags a decoded packet carries values of (by the decoder's names)."""
    return {_NAME_TAG[n] for n in packet.values if n in _NAME_TAG}


def same_file(a, b) -> bool:
    """Whether two paths name one file (the output would overwrite the input)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def remux(
    input_path,
    output_path,
    make_rewriter: Callable[[int, int], PacketRewriter],
    *,
    stream_index: int | None = None,
    width_px: int | None = None,
    height_px: int | None = None,
) -> RemuxReport:
    """Copy *input_path* to *output_path* (MPEG-TS, written atomically) with its ST 0601 packets rewritten by
    ``make_rewriter(width_px, height_px)`` (the video's size unless given).  Two streamed passes: the KLV
    stream's packets rewritten (demux only; their bytes held, a few hundred a second of video), then every
    packet of every stream muxed at its own PTS/DTS.

    Raises
    ------
    InputError
        No ST 0601 KLV stream, or no ST 0601 packet that verifies; the output would be the input.
    """
    from boresight.io.atomic import atomic_path
    from boresight.io.video import klv_units, list_streams, open_media, pyav, select_klv_stream

    if not str(output_path).startswith(("s3://", "gs://", "az://")) and Path(output_path).exists():
        if same_file(input_path, output_path):
            raise OptionError(
                f"{output_path}: the output is the input; write to another file", "--output"
            )
    streams = list_streams(input_path)
    info = select_klv_stream(input_path, stream_index, streams)
    if not info.holds_0601:
        raise InputError(
            f"{input_path}: stream {info.index} holds no MISB ST 0601 packet: nothing to rewrite "
            f"(streams: {'; '.join(str(s) for s in streams)})"
        )
    videos = [s for s in streams if s.kind == "video"]
    width = width_px or (videos[0].width_px if videos else None)
    height = height_px or (videos[0].height_px if videos else None)
    if not width or not height:
        raise InputError(
            f"{input_path}: the video's picture size is not known: give --width-px and --height-px"
        )
    rewriter = make_rewriter(int(width), int(height))
    rep = rewriter.report
    # pass 1: the KLV stream, rewritten chunk by chunk
    rewritten: list[bytes] = []
    chunk: list[bytes] = []
    for unit in klv_units(input_path, info.index, rep.problems):
        chunk.append(unit.data)
        if len(chunk) == CHUNK_UNITS:
            rewritten += rewriter.rewrite(chunk)
            chunk = []
    if chunk:
        rewritten += rewriter.rewrite(chunk)
    if not rep.rewritten:
        raise InputError(
            f"{input_path}: no ST 0601 packet of stream {info.index} verifies its checksum: nothing "
            f"rewritten ({rep.summary()})"
        )
    # pass 2: every stream copied, the KLV stream's packets replaced one for one
    av = pyav()
    with atomic_path(output_path) as tmp:
        source = open_media(input_path)
        try:
            out = av.open(str(tmp), "w", format="mpegts")
            try:
                mapping = {}
                for s in source.streams:
                    mapping[s.index] = output_stream(out, s)
                number = 0
                for pkt in source.demux():
                    if not pkt.size or pkt.stream.index not in mapping:
                        continue
                    target = mapping[pkt.stream.index]
                    k = pkt.stream.index
                    if k == info.index:
                        new = av.Packet(
                            rewritten[number] if number < len(rewritten) else bytes(pkt)
                        )
                        new.pts, new.dts, new.time_base = pkt.pts, pkt.dts, pkt.time_base
                        new.is_keyframe = pkt.is_keyframe
                        number += 1
                        pkt = new
                    pkt.stream = target
                    out.mux(pkt)
                    rep.copied[k] = rep.copied.get(k, 0) + 1
            finally:
                out.close()
        finally:
            source.close()
    return rep


def output_stream(out, stream):
    """The output stream copying *stream* (its codec parameters; its MPEG-TS PID kept)."""
    try:
        made = out.add_stream_from_template(stream)
    except (
        ValueError,
        TypeError,
        NotImplementedError,
    ):  # an older PyAV: data streams by their codec
        if stream.type != "data":
            raise
        made = out.add_data_stream(codec_name="klv")
    try:
        if stream.id and 16 < stream.id < 0x1FFF:
            made.id = stream.id
    except (AttributeError, TypeError, ValueError):
        pass
    return made
