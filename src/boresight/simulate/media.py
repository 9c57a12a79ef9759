"""Synthetic MPEG-TS files for the simulated scenes: a video beside an asynchronous KLV data stream (PyAV)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

__all__ = ["write_klv_ts"]


def write_klv_ts(
    path, packets, width: int, height: int, fps: int, picture=None, codec: str = "mpeg2video",
    gop: int | None = None, options: dict | None = None,
) -> None:  # fmt: skip
    """An MPEG-TS, atomically: *packets* ([(time s from the start, KLV bytes)]) as an asynchronous KLV data
    stream at their times, beside a video of *fps* frames a second until the last packet — frame *k* is
    ``picture(k)`` (an RGB uint8 array of height × width), grey without one.  *gop*: a key frame every so
    many frames; *options*: the encoder's (``{"preset": "ultrafast"}`` for libx264)."""
    import av

    from boresight.io.atomic import atomic_path

    end = float(packets[-1][0]) if packets else 0.0
    grey = np.full((height, width, 3), 96, dtype=np.uint8)
    with atomic_path(path) as tmp:
        container = av.open(str(tmp), "w", format="mpegts")
        vs = container.add_stream(codec, rate=Fraction(fps, 1))
        vs.width, vs.height, vs.pix_fmt = width, height, "yuv420p"
        if gop is not None:
            vs.codec_context.gop_size = gop
        if options:
            vs.codec_context.options = dict(options)
        ds = container.add_data_stream(codec_name="klv")
        tb = Fraction(1, 90000)
        events = [(k / fps, 0, k) for k in range(int(round(end * fps)) + 1)]
        events += [(float(t), 1, i) for i, (t, _) in enumerate(packets)]
        events.sort(key=lambda e: (e[0], e[1]))
        for when, kind, i in events:
            if kind == 0:
                img = grey if picture is None else picture(i)
                frame = av.VideoFrame.from_ndarray(img, format="rgb24")
                frame.pts, frame.time_base = int(round(when * 90000)), tb
                for pkt in vs.encode(frame):
                    container.mux(pkt)
            else:
                pkt = av.Packet(packets[i][1])
                pkt.stream, pkt.time_base = ds, tb
                pkt.pts = pkt.dts = int(round(when * 90000))
                container.mux(pkt)
        for pkt in vs.encode():
            container.mux(pkt)
        container.close()
