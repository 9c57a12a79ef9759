"""Synthetic media for the video tests, built with PyAV inside the tests (never committed files)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

TB = Fraction(1, 90000)


def split_klv(data: bytes):
    """The ST 0601 packets of a raw KLV stream as separate byte strings, with their precision time (s)."""
    from boresight.klv.st0601 import decode_stream

    packets, _ = decode_stream(data)
    out = []
    for k, p in enumerate(packets):
        end = packets[k + 1].offset if k + 1 < len(packets) else len(data)
        out.append((data[p.offset : end], p.values.get("precision_time_us") / 1e6))
    return out


def frame_image(k: int, width: int, height: int) -> np.ndarray:
    """Frame k: a grey ramp with k written in binary across the top band (16 blocks, white = 1), so that a
    decoded still can be identified through lossy compression (:func:`frame_number`)."""
    img = np.zeros((height, width, 3), np.uint8)
    img[...] = (np.arange(width)[None, :, None] * 200 // max(width - 1, 1)).astype(np.uint8)
    block = width // 16
    for bit in range(16):
        img[:16, bit * block : (bit + 1) * block] = 255 if (k >> bit) & 1 else 0
    return img


def frame_number(img: np.ndarray) -> int:
    """The k that :func:`frame_image` wrote into a (decoded) frame."""
    block = img.shape[1] // 16
    bits = [int(img[8, bit * block + block // 2].mean() > 128) for bit in range(16)]
    return sum(b << i for i, b in enumerate(bits))


def make_ts(
    path: Path,
    klv_streams,
    fps: float = 29.97,
    width: int = 160,
    height: int = 90,
    duration_s=None,
    codec: str = "mpeg2video",
    container_format: str = "mpegts",
    video: bool = True,
) -> Path:
    """A video file with one or more KLV data streams.

    *klv_streams*: a list (one per stream) of (bytes, pts_s or None[, at_s]) packets; pts_s is the presentation
    time (s from the start of the video), at_s where the packet sits in the stream (default: pts_s) — give it to
    write a wrong PTS in the right place.  The video runs from 0 to *duration_s* (default: last time + 1 s).
    """
    import av

    last = max((p[-1] if p[-1] is not None else 0.0 for s in klv_streams for p in s), default=1.0)
    duration_s = duration_s if duration_s is not None else last + 1.0
    container = av.open(str(path), "w", format=container_format)
    events = []
    if video:
        rate = (
            Fraction(30000, 1001)
            if abs(fps - 29.97) < 1e-6
            else Fraction(fps).limit_denominator(1001)
        )
        fps = float(rate)
        vs = container.add_stream(codec, rate=rate)
        vs.width, vs.height, vs.pix_fmt = width, height, "yuv420p"
        n_frames = int(round(duration_s * fps))
        for k in range(n_frames):
            events.append((k / fps, 0, k))
    ds = [container.add_data_stream(codec_name="klv") for _ in klv_streams]
    for j, s in enumerate(klv_streams):
        for i, p in enumerate(s):
            at = p[2] if len(p) > 2 else p[1]
            events.append((at if at is not None else 0.0, 1 + j, i))
    events.sort(key=lambda e: (e[0], e[1]))
    for t, kind, i in events:
        if kind == 0:
            frame = av.VideoFrame.from_ndarray(frame_image(i, width, height), format="rgb24")
            frame.pts = int(round(i * 90000 / fps))
            frame.time_base = TB
            for pkt in vs.encode(frame):
                container.mux(pkt)
        else:
            data, pts = klv_streams[kind - 1][i][:2]
            pkt = av.Packet(data)
            pkt.stream = ds[kind - 1]
            pkt.time_base = TB
            if pts is not None:
                pkt.pts = pkt.dts = int(round(pts * 90000))
            container.mux(pkt)
    if video:
        for pkt in vs.encode():
            container.mux(pkt)
    container.close()
    return path


# --- a minimal ST 0601 encoder (the inverse of boresight.klv.st0601's mappings), for synthetic streams ------------

_LENGTHS = {
    2: 8,
    136: 4,
    137: 8,
    5: 2,
    6: 2,
    7: 2,
    13: 4,
    14: 4,
    15: 2,
    16: 2,
    17: 2,
    18: 4,
    19: 4,
    20: 4,
    21: 4,
    23: 4,
    24: 4,
    25: 2,
    75: 2,
    90: 4,
    91: 4,
}


def encode_0601(values: dict, vmti: bytes | None = None, break_checksum: bool = False) -> bytes:
    """An ST 0601 packet from {tag name: value} (boresight.klv.st0601.TAGS names), tag 74 = *vmti*, BCC-16."""
    from boresight.klv.st0601 import TAGS, UNIVERSAL_KEY, bcc16
    from boresight.klv.st0903 import encode_item as _item
    from boresight.klv.st0903 import encode_length as _ber

    by_name = {name: (tag, kind, par) for tag, (name, kind, par) in TAGS.items()}
    body = b""
    for name, value in values.items():
        tag, kind, par = by_name[name]
        n = _LENGTHS[tag]
        if kind == "raw":
            raw = int(value).to_bytes(n, "big")
        elif kind == "int":
            raw = int(value).to_bytes(n, "big", signed=True)
        elif kind == "u":
            lo, hi = par
            raw = int(round((value - lo) / (hi - lo) * (2 ** (8 * n) - 1))).to_bytes(n, "big")
        else:
            raw = int(round(value / (2.0 * par) * (2 ** (8 * n) - 2))).to_bytes(
                n, "big", signed=True
            )
        body += _item(tag, raw)
    if vmti is not None:
        body += _item(74, vmti)
    length = len(body) + 4
    head = UNIVERSAL_KEY + _ber(length)
    partial = head + body + b"\x01\x02"
    crc = bcc16(partial) ^ (1 if break_checksum else 0)
    return partial + crc.to_bytes(2, "big")


def synthetic_flight(
    n: int,
    rate_hz: float = 5.0,
    t0_us: int = 1_600_000_000_000_000,
    heading0: float = 350.0,
    turn_deg_s: float = 4.0,
    **extra,
):
    """(packets as (bytes, pts_s)), values list): a level orbit whose heading wraps through 360°."""
    out, vals = [], []
    for k in range(n):
        t = k / rate_hz
        v = {
            "precision_time_us": t0_us + int(round(t * 1e6)),
            "platform_heading_deg": (heading0 + turn_deg_s * t) % 360.0,
            "platform_pitch_deg": 1.5,
            "platform_roll_deg": -3.0,
            "sensor_lat_deg": 34.0 + 1e-4 * k,
            "sensor_lon_deg": 108.0 + 2e-4 * k,
            "sensor_true_alt_m_msl": 3000.0,
            "sensor_hfov_deg": 5.0,
            "sensor_vfov_deg": 2.8125,
            "sensor_rel_az_deg": (270.0 + 0.5 * k) % 360.0,
            "sensor_rel_el_deg": -30.0,
            "sensor_rel_roll_deg": 0.0,
        }
        v.update(extra)
        vals.append(v)
        out.append((encode_0601(v), t))
    return out, vals


# --- synchronous metadata: a minimal MPEG-TS writer (PyAV's muxer writes KLV as asynchronous 0x06 only) --------


def _crc32_mpeg(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b << 24
        for _ in range(8):
            crc = (
                ((crc << 1) ^ 0x04C11DB7) & 0xFFFFFFFF
                if crc & 0x80000000
                else (crc << 1) & 0xFFFFFFFF
            )
    return crc


def _section(table_id: int, ext: int, body: bytes) -> bytes:
    length = 5 + len(body) + 4
    head = bytes(
        [table_id, 0xB0 | (length >> 8), length & 0xFF, ext >> 8, ext & 0xFF, 0xC1, 0x00, 0x00]
    )
    sec = head + body
    return sec + _crc32_mpeg(sec).to_bytes(4, "big")


def _ts_packets(pid: int, payload: bytes, counter: list) -> bytes:
    out = b""
    first = True
    while payload or first:
        chunk = payload[:184]
        payload = payload[184:]
        head = bytes([0x47, (0x40 if first else 0) | (pid >> 8), pid & 0xFF])
        cc = counter[0]
        counter[0] = (cc + 1) & 0x0F
        if len(chunk) < 184:  # adaptation field of stuffing
            stuff = 184 - len(chunk) - 1
            af = bytes([stuff]) + (bytes([0x00]) + b"\xff" * (stuff - 1) if stuff > 0 else b"")
            out += head + bytes([0x30 | cc]) + af + chunk
        else:
            out += head + bytes([0x10 | cc]) + chunk
        first = False
    return out


def _pts_bytes(pts: int) -> bytes:
    return bytes(
        [
            0x21 | ((pts >> 29) & 0x0E),
            (pts >> 22) & 0xFF,
            0x01 | ((pts >> 14) & 0xFE),
            (pts >> 7) & 0xFF,
            0x01 | ((pts << 1) & 0xFE),
        ]
    )


def write_sync_klv_ts(path: Path, packets, pid: int = 0x101, sync: bool = True) -> Path:
    """A TS with one KLV metadata stream and no video, every PTS as given (None: a PES without PTS).

    ``sync``: synchronous metadata (stream type 0x15, metadata_descriptor ``KLVA``; PES stream id 0xFC whose
    payload is metadata AU cells — ISO/IEC 13818-1 §2.12, MISB ST 1402); else asynchronous (stream type 0x06,
    registration descriptor ``KLVA``, PES stream id 0xBD) — written by hand so that PTS the FFmpeg muxer
    refuses (out of order, missing) can be put in a file."""
    pat = _section(0x00, 1, bytes([0x00, 0x01, 0xF0, 0x00]))  # program 1 → PMT PID 0x1000
    if sync:
        md = bytes([0xFF, 0xFF]) + b"KLVA" + bytes([0xFF]) + b"KLVA" + bytes([0x00, 0x0F])
        es = bytes([0x15, 0xE0 | (pid >> 8), pid & 0xFF, 0xF0, len(md) + 2, 0x26, len(md)]) + md
        mpd = bytes([0xFF, 0xFF]) + b"KLVA" + bytes([0xFF]) + b"KLVA" + bytes([0x00, 0x1F, 0xFF])
        prog_info = bytes([0x25, len(mpd)]) + mpd
    else:
        es = bytes([0x06, 0xE0 | (pid >> 8), pid & 0xFF, 0xF0, 6, 0x05, 4]) + b"KLVA"
        prog_info = b""
    pmt = _section(
        0x02, 1, bytes([0xE0 | (pid >> 8), pid & 0xFF, 0xF0, len(prog_info)]) + prog_info + es
    )
    cc = {0: [0], 0x1000: [0], pid: [0]}
    out = b""
    for k, (data, t) in enumerate(packets):
        if k % 5 == 0:
            out += _ts_packets(0, b"\x00" + pat, cc[0]) + _ts_packets(
                0x1000, b"\x00" + pmt, cc[0x1000]
            )
        payload = (
            (bytes([0x00, k & 0xFF, 0xDF]) + len(data).to_bytes(2, "big") + data) if sync else data
        )
        if t is None:
            pes_body = bytes([0x84, 0x00, 0x00]) + payload
        else:
            pes_body = (
                bytes([0x84, 0x80, 0x05]) + _pts_bytes(int(round(t * 90000)) + 90000) + payload
            )
        pes = (
            b"\x00\x00\x01"
            + bytes([0xFC if sync else 0xBD])
            + len(pes_body).to_bytes(2, "big")
            + pes_body
        )
        out += _ts_packets(pid, pes, cc[pid])
    path.write_bytes(out)
    return path


def mutate(base: bytes, rng: np.random.Generator, i: int) -> bytes:
    """Damage a file the *i*-th way of three: flip 1–19 bytes, truncate, or replace 188 bytes by noise."""
    data = bytearray(base)
    kind = i % 3
    if kind == 0:
        for _ in range(rng.integers(1, 20)):
            data[rng.integers(0, len(data))] = rng.integers(0, 256)
    elif kind == 1:
        data = data[: rng.integers(1, len(data))]
    else:
        k = rng.integers(0, len(data) - 200)
        data[k : k + 188] = rng.integers(0, 256, 188, dtype=np.uint8).tobytes()
    return bytes(data)


def strip_pes_pts(ts: bytes, pid: int) -> bytes:
    """The MPEG-TS *ts* with every PES of *pid* stripped of its PTS/DTS (what encoders that write asynchronous
    KLV without time stamps send): the header's flags and length fixed, each TS packet padded back to 188 bytes
    with adaptation-field stuffing."""
    out = bytearray()
    for off in range(0, len(ts) - 187, 188):
        pkt = bytearray(ts[off : off + 188])
        p = ((pkt[1] & 0x1F) << 8) | pkt[2]
        if p != pid or not pkt[1] & 0x40:
            out += pkt
            continue
        afc = (pkt[3] >> 4) & 3
        af_len = pkt[4] if afc == 3 else -1
        pos = 4 + (1 + af_len if afc == 3 else 0)
        pes = pkt[pos:]
        if pes[:3] != b"\x00\x00\x01" or len(pes) < 9 or not pes[7] & 0xC0:
            out += pkt
            continue
        removed = 10 if pes[7] & 0x40 else 5
        pes_len = (pes[4] << 8) | pes[5]
        new = bytearray(pes[:9]) + pes[9 + removed :]
        new[7] &= 0x3F
        new[8] -= removed
        if pes_len:
            new[4:6] = (pes_len - removed).to_bytes(2, "big")
        if afc == 3:  # more stuffing in the adaptation field there is
            af = bytearray(pkt[4 : 5 + af_len])
            af[0] += removed
            af += b"\xff" * removed if af_len > 0 else b"\x00" + b"\xff" * (removed - 1)
            head = bytearray(pkt[:4])
        else:  # an adaptation field of stuffing only
            head = bytearray(pkt[:4])
            head[3] = (head[3] & 0xCF) | 0x30
            af = bytearray([removed - 1]) + (
                b"\x00" + b"\xff" * (removed - 2) if removed > 1 else b""
            )
        pkt = head + af + new
        assert len(pkt) == 188, len(pkt)
        out += pkt
    return bytes(out)


# --- a field-coded (PAFF) H.264 stream, written bit by bit: no encoder here writes field pictures -------------
# x264 codes interlaced video as MBAFF (frame pictures); broadcast encoders send PAFF, each field a picture and a
# packet of its own.  This writer codes every macroblock as I_PCM (the samples as they are), so the syntax is
# only the parameter sets and slice headers (H.264 §7.3): SPS (Main profile, frame_mbs_only_flag = 0), PPS
# (CAVLC), and per frame an IDR top field and a reference bottom field.


class _Bits:
    def __init__(self):
        self.b = []

    def u(self, n, v):
        self.b.extend((v >> i) & 1 for i in range(n - 1, -1, -1))

    def ue(self, v):
        v += 1
        self.u(v.bit_length() - 1, 0)
        self.u(v.bit_length(), v)

    def se(self, v):
        self.ue(2 * v - 1 if v > 0 else -2 * v)

    def align(self):
        while len(self.b) % 8:
            self.b.append(0)

    def rbsp(self) -> bytes:
        self.b.append(1)
        self.align()
        return bytes(int("".join(map(str, self.b[i : i + 8])), 2) for i in range(0, len(self.b), 8))


def _nal(ref: int, typ: int, rbsp: bytes) -> bytes:
    out, zeros = bytearray(), 0
    for x in rbsp:  # emulation prevention
        if zeros >= 2 and x <= 3:
            out.append(3)
            zeros = 0
        out.append(x)
        zeros = zeros + 1 if x == 0 else 0
    return b"\x00\x00\x00\x01" + bytes([(ref << 5) | typ]) + bytes(out)


def paff_h264(pictures) -> list:
    """Annex B packets, one per field (top, bottom, top, …), of grey uint8 *pictures* (H × W, H a multiple of
    32, W of 16); the first packet carries the SPS and PPS."""
    h, w = pictures[0].shape
    sps = _Bits()
    (
        sps.u(8, 77),
        sps.u(8, 0),
        sps.u(8, 30),
        sps.ue(0),
        sps.ue(0),
        sps.ue(0),
        sps.ue(2),
        sps.ue(1),
        sps.u(1, 0),
    )
    (
        sps.ue(w // 16 - 1),
        sps.ue(h // 32 - 1),
        sps.u(1, 0),
        sps.u(1, 0),
        sps.u(1, 1),
        sps.u(1, 0),
        sps.u(1, 0),
    )
    pps = _Bits()
    for v in (0, 0):
        pps.ue(v)
    pps.u(1, 0), pps.u(1, 0), pps.ue(0), pps.ue(0), pps.ue(0), pps.u(1, 0), pps.u(2, 0)
    pps.se(0), pps.se(0), pps.se(0), pps.u(1, 1), pps.u(1, 0), pps.u(1, 0)
    head = _nal(3, 7, sps.rbsp()) + _nal(3, 8, pps.rbsp())
    out = []
    for k, img in enumerate(pictures):
        for bottom in (0, 1):
            b = _Bits()
            b.ue(0), b.ue(7), b.ue(0), b.u(4, 0), b.u(1, 1), b.u(1, bottom)  # frame_num 0, a field
            if not bottom:
                b.ue(k % 2)  # idr_pic_id
            b.u(6, bottom)  # pic_order_cnt_lsb
            b.u(1, 0)
            if not bottom:
                b.u(
                    1, 0
                )  # dec_ref_pic_marking of an IDR: no_output_of_prior_pics, long_term_reference
            b.se(0), b.ue(1)  # slice_qp_delta, deblocking off
            field = img[bottom::2]
            for my in range(field.shape[0] // 16):
                for mx in range(w // 16):
                    b.ue(25)  # I_PCM
                    b.align()
                    for v in field[my * 16 : (my + 1) * 16, mx * 16 : (mx + 1) * 16].ravel():
                        b.u(8, int(v))
                    b.u(8 * 128, 0)
                    b.b[-8 * 128 :] = [1, 0, 0, 0, 0, 0, 0, 0] * 128  # chroma 128
            nal = _nal(3, 1 if bottom else 5, b.rbsp())
            out.append((head if k == 0 and not bottom else b"") + nal)
    return out


def make_paff_ts(path: Path, pictures, klv_packets, fps: int = 25) -> Path:
    """An MPEG-TS of a field-coded H.264 video (:func:`paff_h264`: each field a PES packet, a field period apart)
    and a KLV data stream of (bytes, pts_s) packets."""
    import av

    raw = path.with_suffix(".h264")
    raw.write_bytes(b"".join(paff_h264(pictures)))
    src = av.open(str(raw))
    container = av.open(str(path), "w", format="mpegts")
    vs = container.add_stream_from_template(src.streams.video[0])
    ds = container.add_data_stream(codec_name="klv")
    field_ticks = 90000 // (2 * fps)
    events = [
        (k * field_ticks, 0, p)
        for k, p in enumerate(p for p in src.demux(src.streams.video[0]) if p.size)
    ]
    events += [(int(round(t * 90000)), 1, b) for b, t in klv_packets]
    events.sort(key=lambda e: (e[0], e[1]))
    for ticks, kind, item in events:
        pkt = item if kind == 0 else av.Packet(item)
        pkt.stream = vs if kind == 0 else ds
        pkt.time_base = TB
        pkt.pts = pkt.dts = ticks
        container.mux(pkt)
    container.close()
    src.close()
    return path
