"""KLV metadata straight from video files (STANAG 4609 MPEG-TS, and anything FFmpeg demuxes), by PyAV.

Only demuxing happens here — no video frame is ever decoded to read metadata: KLV data packets and the
video stream's packet timestamps are read from the container, in one streamed pass.

- :func:`detect` tells a raw KLV byte stream from a container **by content** (the ST 0601 / ST 0903 key at
  the start, else FFmpeg's probe), never by extension.
- :func:`list_streams` describes every stream; a data stream is KLV when FFmpeg maps it to SMPTE 336 KLV
  (MPEG-TS stream type 0x06 with a ``KLVA`` registration descriptor — asynchronous metadata — or 0x15 with a
  metadata descriptor — synchronous), or when its first packets start with a KLV universal key.
- :func:`klv_units` yields each KLV data packet with its presentation time ``pts_s`` (seconds from the
  container's start time, the same clock as :func:`video_frame_times`) and its byte position.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from boresight.errors import FileFormatError, InputError

__all__ = [
    "StreamInfo",
    "KlvUnit",
    "detect",
    "open_media",
    "list_streams",
    "select_klv_stream",
    "klv_units",
    "video_frame_times",
    "decode_frame",
]

_KLV_PREFIX = bytes.fromhex("060E2B34")
_UL_0601 = bytes.fromhex("060E2B34020B01010E01030101000000")
#: the legacy EG 0104 set's key: a stream of those reads as ST 0601 (boresight.klv.eg0104)
_UL_0104 = bytes.fromhex("060E2B34020101010E01010201010000")
#: a standalone ST 0903 VMTI set's key
_UL_0903 = bytes.fromhex("060E2B34020B01010E01030306000000")
_SAMPLE_PACKETS = 64


@dataclass(frozen=True)
class StreamInfo:
    """One stream of a container, as ``boresight klv --list`` prints it."""

    index: int
    kind: str  # video, audio, data, subtitle, attachment
    codec: str  # FFmpeg's codec name ("klv", "h264", …; "" if unknown)
    klv: bool  # a KLV data stream
    sync: bool | None  # synchronous (0x15) or asynchronous (0x06) metadata, None if not known
    holds_0601: bool  # its first packets hold an ST 0601 (UAS Datalink) local set
    detail: str = ""
    width_px: int | None = None  # video streams: the picture size
    height_px: int | None = None
    #: the metadata standard its first packets hold: "ST 0601", "EG 0104" (the legacy set), "ST 0903" or ""
    standard: str = ""

    def __str__(self) -> str:
        kind = f"{self.kind} {self.codec}".strip()
        if self.klv:
            mode = {True: "synchronous", False: "asynchronous", None: "KLV"}[self.sync]
            kind += f" ({mode} metadata{', ' + self.standard if self.standard else ''})"
        return f"stream {self.index}: {kind}{'  ' + self.detail if self.detail else ''}"


@dataclass(frozen=True)
class KlvUnit:
    """One KLV data packet of a container: its bytes, presentation time and where it lies in the file."""

    data: bytes
    pts_s: float | None  # seconds from the container's start time; None when the packet has no PTS
    pos: int  # byte position in the file (−1 if FFmpeg does not know it)
    number: int  # 0-based count of the stream's packets


def pyav():
    """The ``av`` module (PyAV), or an InputError saying how to install it."""
    try:
        import av
    except ImportError as exc:  # pragma: no cover - av is a dependency
        raise InputError(f"reading video needs PyAV (`pip install av`): {exc}") from None
    return av


_av = pyav


def detect(path) -> str:
    """``"klv"`` for a raw KLV byte stream, ``"container"`` for a file FFmpeg demuxes.

    Raises
    ------
    FileFormatError
        Empty file, or neither KLV nor a container FFmpeg can demux.
    """
    from boresight.io.remote import is_url, open_binary

    path = path if is_url(path) else Path(path)
    with open_binary(path) as f:
        head = f.read(1 << 16)
    if not head:
        raise FileFormatError(f"{path}: the file is empty")
    # raw KLV: a universal key at the start (or its tail, where a dump lost the first bytes of the key)
    if head.startswith(_KLV_PREFIX) or head[:32].find(_UL_0601[5:]) >= 0 or _UL_0104 in head[:64]:
        return "klv"
    try:
        open_media(path).close()
    except FileFormatError:
        if head.find(_UL_0601[5:]) >= 0:  # a KLV capture that starts mid-packet: resync on the key
            return "klv"
        raise FileFormatError(
            f"{path}: neither a KLV stream (no ST 0601 key in its first 64 KB) nor a "
            f"video/container FFmpeg can demux"
        ) from None
    return "container"


def open_media(path):
    """An open PyAV input container; a file FFmpeg cannot demux is a :class:`FileFormatError`."""
    from boresight.io.remote import is_url, open_input

    av = _av()
    # a URL is read through fsspec by ranges (PyAV demuxes a file object); its absence said as such
    source = open_input(str(path)) if is_url(path) else str(path)
    try:
        container = av.open(source, mode="r", metadata_errors="ignore")
    except (av.error.FFmpegError, UnicodeDecodeError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a video/container FFmpeg can demux ({exc})") from None
    if not container.streams:
        container.close()
        raise FileFormatError(f"{path}: the container holds no stream")
    return container


def _codec_name(stream) -> str:
    name = getattr(stream, "name", None)
    if not name:
        try:
            name = stream.codec_context.name
        except Exception:  # data streams carry no codec context
            name = ""
    return name or ""


def _sync(stream) -> bool | None:
    profile = getattr(stream, "profile", None)
    if isinstance(profile, str):
        low = profile.lower()
        if "sync" in low and "async" not in low:
            return True
        if "async" in low:
            return False
    return None


def _ts_stream_types(path, head_bytes: int = 1 << 20) -> dict[int, int]:
    """{PID: MPEG-TS stream_type} from the program map tables in the first MB of a transport stream.

    FFmpeg does not say whether a KLV stream is synchronous (stream type 0x15, metadata descriptor) or
    asynchronous (0x06, KLVA registration): the PMT does.  Only the PSI tables are read (PAT → PMT), 188-byte
    packets; anything unexpected gives an empty answer, never an error.
    """
    try:
        from boresight.io.remote import open_binary

        with open_binary(path) as f:
            data = f.read(head_bytes)
        start = data.find(b"\x47")
        if start < 0 or len(data) < start + 3 * 188 or data[start + 188] != 0x47:
            return {}
        sections: dict[int, bytes] = {}
        pmt_pids: set[int] = set()
        types: dict[int, int] = {}
        for off in range(start, len(data) - 187, 188):
            pkt = data[off : off + 188]
            if pkt[0] != 0x47:
                continue
            pid = ((pkt[1] & 0x1F) << 8) | pkt[2]
            if pid != 0 and pid not in pmt_pids:
                continue
            if not pkt[1] & 0x40:  # only sections that start in this packet
                continue
            afc = (pkt[3] >> 4) & 3
            pos = 4 + (1 + pkt[4] if afc == 3 else 0)
            if afc not in (1, 3) or pos >= 188:
                continue
            pos += 1 + pkt[pos]  # pointer field
            sec = pkt[pos:]
            if len(sec) < 12:
                continue
            length = ((sec[1] & 0x0F) << 8) | sec[2]
            sec = sec[: 3 + length]
            if sec[0] == 0x00 and pid == 0:
                for k in range(8, 3 + length - 4, 4):
                    if (sec[k] << 8 | sec[k + 1]) != 0:
                        pmt_pids.add(((sec[k + 2] & 0x1F) << 8) | sec[k + 3])
            elif sec[0] == 0x02 and pid not in sections:
                sections[pid] = sec
                info = ((sec[10] & 0x0F) << 8) | sec[11]
                k = 12 + info
                while k + 5 <= 3 + length - 4:
                    es_pid = ((sec[k + 1] & 0x1F) << 8) | sec[k + 2]
                    types[es_pid] = sec[k]
                    k += 5 + (((sec[k + 3] & 0x0F) << 8) | sec[k + 4])
            if pmt_pids and pmt_pids <= set(sections):
                break
        return types
    except (OSError, IndexError):
        return {}


def list_streams(path) -> list[StreamInfo]:
    """Every stream of a container, with KLV data streams recognised (first packets sampled, not decoded)."""
    container = open_media(path)
    try:
        streams = list(container.streams)
        firsts: dict[int, list[bytes]] = {s.index: [] for s in streams if s.type == "data"}
        if firsts:
            av = _av()
            try:
                for pkt in container.demux([s for s in streams if s.type == "data"]):
                    if pkt.size:
                        firsts[pkt.stream.index].append(bytes(pkt))
                    if (
                        all(len(v) >= 4 for v in firsts.values())
                        or sum(map(len, firsts.values())) > _SAMPLE_PACKETS
                    ):
                        break
            except (
                av.error.FFmpegError,
                IndexError,
            ):  # IndexError: PyAV, when streams appear mid-file
                pass
        ts_types = _ts_stream_types(path) if "mpegts" in (container.format.name or "") else {}
        out = []
        for s in streams:
            codec = _codec_name(s)
            sample = b"".join(firsts.get(s.index, []))
            klv = s.type == "data" and (
                codec in ("klv", "smpte_klv") or sample.startswith(_KLV_PREFIX)
            )
            holds = klv and (_UL_0601 in sample or _UL_0601[5:] in sample or _UL_0104 in sample)
            standard = ""
            if klv:
                standard = (
                    "ST 0601"
                    if (_UL_0601 in sample or _UL_0601[5:] in sample)
                    else "EG 0104"
                    if _UL_0104 in sample
                    else "ST 0903"
                    if _UL_0903 in sample
                    else ""
                )
            detail, width, height = "", None, None
            if s.type == "video":
                try:
                    cc = s.codec_context
                    width, height = cc.width or None, cc.height or None
                    detail = f"{cc.width}×{cc.height}, {float(s.average_rate or 0):.5g} fps"
                except Exception:
                    detail = ""
            sync = _sync(s) if klv else None
            if klv and ts_types.get(s.id) in (0x15, 0x06):
                sync = ts_types[s.id] == 0x15
            out.append(
                StreamInfo(
                    s.index, s.type, codec, klv, sync, holds, detail, width, height, standard
                )
            )
        return out
    finally:
        container.close()


def select_klv_stream(
    path, wanted: int | None = None, streams: list[StreamInfo] | None = None
) -> StreamInfo:
    """The KLV stream to read: *wanted* (a stream index), else the first KLV stream holding ST 0601.
    *streams*: :func:`list_streams` of *path*, if already read.

    Raises
    ------
    InputError
        *wanted* is not a KLV data stream, or the file has none (the message lists its streams).
    """
    streams = streams if streams is not None else list_streams(path)
    listing = "; ".join(str(s) for s in streams)
    if wanted is not None:
        for s in streams:
            if s.index == wanted:
                if not s.klv:
                    raise InputError(
                        f"{path}: --stream {wanted} is not a KLV data stream ({listing})"
                    )
                return s
        raise InputError(f"{path}: no stream {wanted} ({listing})")
    klv = [s for s in streams if s.klv]
    if not klv:
        raise InputError(
            f"{path}: no KLV data stream (MISB ST 0601 metadata) in this file; streams: {listing}"
        )
    with_0601 = [s for s in klv if s.holds_0601]
    return (with_0601 or klv)[0]


def _seconds(pts, time_base, start_s: float):
    if pts is None:
        return None
    return float(pts * time_base) - start_s


def container_start_s(container) -> float:
    """The container's start time, s (what every PTS the readers give is counted from)."""
    start = container.start_time
    return float(start) / 1e6 if start is not None else 0.0


_start_s = container_start_s


def klv_units(path, stream_index: int, problems: list | None = None) -> Iterator[KlvUnit]:
    """Stream the KLV data packets of one stream (demux only).  A demuxer error ends the stream with a
    message appended to *problems* (what was read stays read)."""
    av = _av()
    container = open_media(path)
    try:
        found = [s for s in container.streams if s.index == stream_index]
        if not found:  # a damaged file can probe differently from one open to the next
            if problems is not None:
                problems.append(f"stream {stream_index} not found when the file was opened again")
            return
        stream = found[0]
        start = _start_s(container)
        number = 0
        try:
            for pkt in container.demux(stream):
                if not pkt.size:  # the demuxer's flush packet
                    continue
                pts = pkt.pts if pkt.pts is not None else None
                yield KlvUnit(
                    bytes(pkt),
                    _seconds(pts, pkt.time_base or stream.time_base, start),
                    int(pkt.pos) if pkt.pos is not None else -1,
                    number,
                )
                number += 1
        except (
            av.error.FFmpegError,
            IndexError,
        ) as exc:  # IndexError: PyAV, when streams appear mid-file
            if problems is not None:
                problems.append(
                    f"demuxing stopped after {number} KLV packets: {exc or type(exc).__name__}"
                )
    finally:
        container.close()


def field_pairs(stream):
    """A :class:`~boresight.io.h264.FieldPairs` for an H.264 video stream (whose packets may each hold one field
    of a field-coded picture), else None."""
    if _codec_name(stream) != "h264":
        return None
    from boresight.io.h264 import FieldPairs

    return FieldPairs()


def video_frame_times(path, problems: list | None = None) -> np.ndarray:
    """Presentation times (s, the clock of :func:`klv_units`) of the first video stream's frames, in display
    order — read from packet timestamps, no frame decoded.  Frame *k* of the video is element *k*."""
    av = _av()
    container = open_media(path)
    try:
        if not container.streams.video:
            raise InputError(f"{path}: no video stream to align frames to")
        stream = container.streams.video[0]
        start = _start_s(container)
        pts = []
        # a field-coded (PAFF) H.264 stream carries each field in a packet of its own: a picture is a pair
        # (issue 43 item 4); the second field's time stamp is not a frame
        pairs = field_pairs(stream)
        try:
            for pkt in container.demux(stream):
                if not pkt.size:
                    continue
                if pairs is not None and pairs.second_field(pkt):
                    continue
                t = pkt.pts if pkt.pts is not None else pkt.dts
                if t is not None:
                    pts.append(float(t * (pkt.time_base or stream.time_base)) - start)
        except (av.error.FFmpegError, IndexError) as exc:
            if problems is not None:
                problems.append(
                    f"demuxing the video stopped after {len(pts)} frames: {exc or type(exc).__name__}"
                )
        return np.unique(np.asarray(pts, dtype=float))
    finally:
        container.close()


def decode_frame(path, pts_s: float | None = None, frame_index: int | None = None):
    """Decode one video frame: the one at *frame_index* (display order) or the first whose presentation time
    is ≥ *pts_s* − half a frame.  Returns (RGB array (H, W, 3) uint8, frame_index, pts_s).

    Raises
    ------
    InputError
        No such frame (the message gives the video's frame count and time span).
    """
    times = video_frame_times(path)
    if times.size == 0:
        raise InputError(f"{path}: the video stream has no frames")
    if frame_index is not None:
        if not 0 <= frame_index < times.size:
            raise InputError(
                f"--frame-index {frame_index}: the video has frames 0…{times.size - 1}"
            )
        target = times[frame_index]
    else:
        half = 0.5 * float(np.median(np.diff(times))) if times.size > 1 else 0.0
        k = int(np.searchsorted(times, pts_s - half - 1e-9))
        if k >= times.size or pts_s < times[0] - half:
            raise InputError(f"--pts-s {pts_s}: the video spans {times[0]:.3f}…{times[-1]:.3f} s")
        frame_index, target = k, times[k]
    av = _av()
    tol = 1e-4
    # MPEG-TS seeking is by timestamp and lands near, not on, a keyframe: seek a few seconds early and decode
    # forward; if even that lands late, decode from the start
    for lead_s in (5.0, None):
        container = open_media(path)
        try:
            stream = container.streams.video[0]
            start = _start_s(container)
            tb = stream.time_base
            if lead_s is not None and target > lead_s and tb:
                container.seek(
                    int((target - lead_s + start) / tb),
                    stream=stream,
                    backward=True,
                    any_frame=False,
                )
            for frame in container.decode(stream):
                if frame.time is None:
                    continue
                t = float(frame.time) - start
                if t > target + tol:
                    break  # landed after the frame: try from further back
                if t >= target - tol:
                    return frame.to_ndarray(format="rgb24"), frame_index, t
        except (av.error.FFmpegError, IndexError) as exc:
            raise FileFormatError(
                f"{path}: the frame at {target:.3f} s could not be decoded ({exc})"
            ) from None
        finally:
            container.close()
    raise InputError(f"{path}: no decodable frame at {target:.3f} s")
