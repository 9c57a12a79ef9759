"""Benchmark: metadata-only demux of a long STANAG 4609 MPEG-TS, against klvdata on the extracted KLV; demuxer fuzz.

1. Builds a 1080p H.264 MPEG-TS with a 30 Hz ST 0601 KLV stream (one encoded second of video repeated with
   shifted timestamps — the demuxer does not care what the pictures show), of 5 and 10 minutes.
2. Times `boresight klv FILE -o /dev/null` (the whole CLI: demux, decode, align, CSV) and its peak RSS for
   both lengths (streamed: memory should not grow with the length), and the library demux alone.
3. Extracts the KLV stream to a raw file and decodes it with klvdata (PyPI) and with boresight, same run.
4. Fuzz: mutated small TS files (bytes flipped, truncated, a TS packet replaced) through `klv_units` +
   `decode_stream` + `align_pts`: no exception may escape.

Run:  python benchmarks/bench_video.py [--minutes 10] [--fuzz 10000] [--keep DIR]
"""

from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def build_ts(path: Path, minutes: float, fps: int = 30) -> int:
    """A 1080p H.264 TS with 30 Hz KLV; returns the number of KLV packets."""
    import av

    from _media import encode_0601

    tb = Fraction(1, 90000)
    # one second of 1080p H.264 (ultrafast), encoded once
    enc = av.CodecContext.create("libx264", "w")
    enc.width, enc.height, enc.pix_fmt = 1920, 1080, "yuv420p"
    enc.time_base = Fraction(1, fps)
    enc.framerate = Fraction(fps)
    enc.gop_size = fps
    enc.options = {"preset": "ultrafast", "tune": "zerolatency"}
    rng = np.random.default_rng(0)
    # textured but compressible, like terrain seen from the air: ≈ 5 Mbit/s with x264 ultrafast
    yy, xx = np.mgrid[0:1080, 0:1920]
    base = (128 + 60 * np.sin(xx / 37.0) * np.cos(yy / 23.0))[..., None] + rng.normal(
        0, 6, (1080, 1920, 1)
    )
    base = np.clip(np.repeat(base, 3, axis=2), 0, 255).astype(np.uint8)
    gop = []
    for k in range(fps):
        frame = av.VideoFrame.from_ndarray(np.roll(base, 8 * k, axis=1), format="rgb24")
        frame.pts = k
        gop.extend(bytes(p) for p in enc.encode(frame))
    gop.extend(bytes(p) for p in enc.encode())
    container = av.open(str(path), "w", format="mpegts")
    vs = container.add_stream("h264", rate=fps)
    vs.width, vs.height, vs.pix_fmt = 1920, 1080, "yuv420p"
    ds = container.add_data_stream(codec_name="klv")
    n_frames = int(minutes * 60 * fps)
    t0 = 1_600_000_000_000_000
    for k in range(n_frames):
        pkt = av.Packet(gop[k % len(gop)])
        pkt.stream = vs
        pkt.time_base = tb
        pkt.pts = pkt.dts = k * 90000 // fps
        pkt.is_keyframe = k % fps == 0
        container.mux(pkt)
        t = k / fps
        v = {
            "precision_time_us": t0 + int(t * 1e6),
            "platform_heading_deg": (10.0 + 2.0 * t) % 360.0,
            "platform_pitch_deg": 1.0,
            "platform_roll_deg": -2.0,
            "sensor_lat_deg": 34.0 + 1e-5 * t,
            "sensor_lon_deg": 108.0 + 2e-5 * t,
            "sensor_true_alt_m_msl": 8000.0,
            "sensor_hfov_deg": 4.0,
            "sensor_vfov_deg": 2.25,
            "sensor_rel_az_deg": 270.0,
            "sensor_rel_el_deg": -20.0,
            "sensor_rel_roll_deg": 0.0,
        }
        kp = av.Packet(encode_0601(v))
        kp.stream = ds
        kp.time_base = tb
        kp.pts = kp.dts = k * 90000 // fps
        container.mux(kp)
    container.close()
    return n_frames


def run_cli(path: Path) -> tuple[float, float]:
    """(seconds, peak RSS MB) of `boresight klv PATH -o /dev/null` in a child process: the whole process
    (interpreter start and imports included).  Peak RSS is the child's VmHWM — ru_maxrss would carry the
    parent's high-water mark across fork + exec on Linux."""
    code = (
        "import sys; from boresight.cli import main\n"
        "try:\n    main(['klv', sys.argv[1], '-o', '/dev/null'])\nexcept SystemExit: pass\n"
        "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0])"
    )
    t = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True
    )
    secs = time.perf_counter() - t
    return secs, float(out.stdout.split()[-1]) / 1024


def fuzz(n: int, workdir: Path) -> None:
    from _media import make_ts, mutate, synthetic_flight
    from boresight.errors import BoresightError
    from boresight.io.video import detect, klv_units, select_klv_stream
    from boresight.klv.frames import align_pts
    from boresight.klv.st0601 import decode_stream

    pk, _ = synthetic_flight(15)
    base = make_ts(workdir / "fuzz_base.ts", [pk], fps=5.0, width=64, height=48).read_bytes()
    rng = np.random.default_rng(1)
    escaped, refused, slowest, units = 0, 0, 0.0, 0
    t_all = time.perf_counter()
    path = workdir / "fuzz.ts"
    for i in range(n):
        path.write_bytes(mutate(base, rng, i))
        t = time.perf_counter()
        try:
            if detect(path) == "container":
                info = select_klv_stream(path)
                problems: list = []
                pts, times = [], []
                for u in klv_units(path, info.index, problems):
                    got, _ = decode_stream(u.data)
                    units += 1
                    for p in got:
                        pts.append(u.pts_s)
                        times.append(p.values.get("precision_time_us"))
                align_pts(pts, times)
        except BoresightError:
            refused += 1
        except Exception as exc:  # noqa: BLE001 - what the fuzz looks for
            escaped += 1
            import traceback

            print(f"  escaped (file {i}): {type(exc).__name__}: {exc}")
            traceback.print_exc(limit=-3)
        slowest = max(slowest, time.perf_counter() - t)
    total = time.perf_counter() - t_all
    print(
        f"fuzz: {n} mutated TS files in {total:.1f} s: {escaped} exceptions escaped, {refused} refused with a "
        f"message, {units} KLV packets read, slowest file {slowest * 1e3:.0f} ms"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--fuzz", type=int, default=10_000)
    ap.add_argument("--keep", type=Path, default=None)
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp())
    work.mkdir(parents=True, exist_ok=True)
    results = {}
    for minutes in (args.minutes / 2, args.minutes):
        path = work / f"video_{minutes:g}min.ts"
        t = time.perf_counter()
        n = build_ts(path, minutes)
        print(
            f"built {path.name}: {path.stat().st_size / 1e6:.0f} MB, {n} KLV packets ({time.perf_counter() - t:.0f} s)"
        )
        secs, rss = run_cli(path)
        results[minutes] = (secs, rss, n)
        print(
            f"  boresight klv (CLI, whole run): {secs:.2f} s = {minutes * 60 / secs:.0f}× real time, "
            f"peak RSS {rss:.0f} MB"
        )
    from boresight.io.video import klv_units, select_klv_stream

    path = work / f"video_{args.minutes:g}min.ts"
    t = time.perf_counter()
    raw = b"".join(u.data for u in klv_units(path, select_klv_stream(path).index))
    t_demux = time.perf_counter() - t
    print(
        f"  library demux alone (KLV units): {t_demux:.2f} s = {args.minutes * 60 / t_demux:.0f}× real time"
    )
    (work / "extracted.klv").write_bytes(raw)
    from boresight.klv.st0601 import decode_stream

    t = time.perf_counter()
    ours, _ = decode_stream(raw)
    t_ours = time.perf_counter() - t
    try:
        import io

        import klvdata

        t = time.perf_counter()
        theirs = [p.MetadataList() for p in klvdata.StreamParser(io.BytesIO(raw))]
        t_kd = time.perf_counter() - t
        print(
            f"extracted stream, {len(ours)} packets: boresight decode_stream {t_ours:.2f} s, klvdata "
            f"{t_kd:.2f} s ({len(theirs)} packets) → boresight {t_kd / t_ours:.1f}× faster; klvdata cannot "
            f"read the TS itself (it needs the stream extracted by ffmpeg first)"
        )
    except ImportError:
        print("klvdata not installed (pip install -e '.[bench]')")
    (s1, r1, _), (s2, r2, _) = results[args.minutes / 2], results[args.minutes]
    print(
        f"memory: {r1:.0f} MB for {args.minutes / 2:g} min, {r2:.0f} MB for {args.minutes:g} min "
        f"(time ratio {s2 / s1:.2f} for 2× the length)"
    )
    if args.fuzz:
        fuzz(args.fuzz, work)


if __name__ == "__main__":
    main()
