"""Synthetic media for the video tests, built with PyAV inside the tests (never committed files)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

TB = Fraction(1, 90000)


def split_klv(data: bytes):
    """The ST 0601 packets of a raw KLV stream as separate byte strings, with their precision time (s)."""
    from boresight.io.klv import decode_stream

    packets, _ = decode_stream(data)
    out = []
    for k, p in enumerate(packets):
        end = packets[k + 1].offset if k + 1 < len(packets) else len(data)
        out.append((data[p.offset:end], p.values.get("precision_time_us") / 1e6))
    return out


def frame_image(k: int, width: int, height: int) -> np.ndarray:
    """Frame k: a grey ramp with k written in binary across the top band (16 blocks, white = 1), so that a
    decoded still can be identified through lossy compression (:func:`frame_number`)."""
    img = np.zeros((height, width, 3), np.uint8)
    img[...] = (np.arange(width)[None, :, None] * 200 // max(width - 1, 1)).astype(np.uint8)
    block = width // 16
    for bit in range(16):
        img[:16, bit * block:(bit + 1) * block] = 255 if (k >> bit) & 1 else 0
    return img


def frame_number(img: np.ndarray) -> int:
    """The k that :func:`frame_image` wrote into a (decoded) frame."""
    block = img.shape[1] // 16
    bits = [int(img[8, bit * block + block // 2].mean() > 128) for bit in range(16)]
    return sum(b << i for i, b in enumerate(bits))


def make_ts(path: Path, klv_streams, fps: float = 29.97, width: int = 160, height: int = 90, duration_s=None,
            codec: str = "mpeg2video", container_format: str = "mpegts", video: bool = True) -> Path:
    """A video file with one or more KLV data streams.

    *klv_streams*: a list (one per stream) of (bytes, pts_s or None) packets; pts_s is the presentation time
    (s from the start of the video).  The video runs from 0 to *duration_s* (default: last KLV time + 1 s).
    """
    import av

    last = max((t for s in klv_streams for _, t in s if t is not None), default=1.0)
    duration_s = duration_s if duration_s is not None else last + 1.0
    container = av.open(str(path), "w", format=container_format)
    events = []
    if video:
        rate = Fraction(30000, 1001) if abs(fps - 29.97) < 1e-6 else Fraction(fps).limit_denominator(1001)
        fps = float(rate)
        vs = container.add_stream(codec, rate=rate)
        vs.width, vs.height, vs.pix_fmt = width, height, "yuv420p"
        n_frames = int(round(duration_s * fps))
        for k in range(n_frames):
            events.append((k / fps, 0, k))
    ds = [container.add_data_stream(codec_name="klv") for _ in klv_streams]
    for j, s in enumerate(klv_streams):
        for i, (_, t) in enumerate(s):
            events.append((t if t is not None else (events[-1][0] if events else 0.0), 1 + j, i))
    events.sort(key=lambda e: (e[0], e[1]))
    for t, kind, i in events:
        if kind == 0:
            frame = av.VideoFrame.from_ndarray(frame_image(i, width, height), format="rgb24")
            frame.pts = int(round(i * 90000 / fps))
            frame.time_base = TB
            for pkt in vs.encode(frame):
                container.mux(pkt)
        else:
            data, pts = klv_streams[kind - 1][i]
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
