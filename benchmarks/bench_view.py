"""Benchmark: `boresight view` as the analyst feels it, measured in the browser (headless Chromium via
Playwright) — click → point drawn, frame step, random seek — on a 1080p, 30 fps MPEG-TS with a DEM.

The video is synthetic: the sample kit's flight (its DEM and ST 0601 geometry) resampled to 30 packets/s and
muxed with a 1920 × 1080 MPEG-2 video (GOP 30 frames, a textured moving picture so that decoding and JPEG
encoding cost what real footage costs).  The server is `boresight view … --port 0 --no-browser` on 127.0.0.1;
the times are the page's own (performance.now() from the click / the frame asked to the marker drawn / the
image loaded: `window.boresightStats`).  Goals (issue 25): click p95 ≤ 100 ms, step ≤ 50 ms, random seek ≤ 250
ms.

Run:  python benchmarks/bench_view.py [--seconds 60] [--clicks 60] [--steps 60] [--seeks 40] [--keep DIR]
"""

from __future__ import annotations

import argparse
from fractions import Fraction
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

RATE_HZ = 30
WIDTH, HEIGHT = 1920, 1080


def make_video(d: Path, seconds: float) -> Path:
    import av

    from boresight.klv.st0601 import decode_stream, encode_packet
    from boresight.simulate.sample import write_sample

    write_sample(d)
    base, _ = decode_stream((d / "flight.klv").read_bytes())
    t_base = np.array([p.values["precision_time_us"] for p in base], float)
    keys = [k for k, v in base[0].values.items() if isinstance(v, float)]
    span = t_base[-1] - t_base[0]
    n = int(seconds * RATE_HZ)
    rng = np.random.default_rng(5)
    texture = rng.integers(0, 255, (HEIGHT + 64, WIDTH + 64), dtype=np.uint8)
    texture = (
        (texture.astype(np.uint16) + np.roll(texture, 1, 0) + np.roll(texture, 1, 1)) // 3
    ).astype(np.uint8)
    path = d / "view1080.ts"
    with av.open(str(path), "w", format="mpegts") as out:
        vs = out.add_stream("mpeg2video", rate=RATE_HZ)
        vs.width, vs.height, vs.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        vs.bit_rate = 8_000_000
        vs.codec_context.gop_size = 30
        ds = out.add_data_stream(codec_name="klv")
        for k in range(n):
            t = t_base[0] + (k / RATE_HZ * 1e6) % span
            values = {
                key: float(np.interp(t, t_base, [p.values[key] for p in base])) for key in keys
            }
            values["sensor_rel_az_deg"] %= 360.0
            values["platform_heading_deg"] %= 360.0
            values.update(precision_time_us=int(t_base[0] + k / RATE_HZ * 1e6),
                          leap_seconds=base[0].values.get("leap_seconds", 37),
                          uas_ls_version=base[0].values.get("uas_ls_version", 17))  # fmt: skip
            y = texture[(k % 64) : (k % 64) + HEIGHT, (2 * k % 64) : (2 * k % 64) + WIDTH]
            img = np.dstack([y, np.roll(y, 7, 1), np.roll(y, 13, 0)])
            frame = av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format="yuv420p")
            frame.pts, frame.time_base = k, Fraction(1, RATE_HZ)
            for pkt in vs.encode(frame):
                out.mux(pkt)
            pkt = av.Packet(encode_packet(values))
            pkt.stream, pkt.time_base = ds, Fraction(1, 90_000)
            pkt.pts = pkt.dts = int(round(k / RATE_HZ * 90_000))
            out.mux(pkt)
        for pkt in vs.encode(None):
            out.mux(pkt)
    return path


def pct(x, q):
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clicks", type=int, default=60)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--seeks", type=int, default=40)
    ap.add_argument("--keep", default=None)
    a = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("needs Debian's chromium", file=sys.stderr)
        return 2
    d = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench-view-"))
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    video = make_video(d, a.seconds)
    print(f"video: {video.name}, {WIDTH}×{HEIGHT}, {int(a.seconds * RATE_HZ)} frames, GOP 30, "
          f"{video.stat().st_size / 1e6:.1f} MB (made in {time.perf_counter() - t0:.1f} s)")  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "boresight", "view", str(video), "--dem", str(d / "dem.tif"), "--dem-datum",
         "egm96", "--port", "0", "--no-browser"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    url = proc.stdout.readline().strip()
    print(f"server up in {time.perf_counter() - t0:.1f} s: {url.split('?')[0]}")
    n = int(a.seconds * RATE_HZ)
    rng = np.random.default_rng(11)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=[
                "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"])  # fmt: skip
            page = browser.new_page(viewport={"width": 1600, "height": 1100})
            t0 = time.perf_counter()
            page.goto(url.replace("/?", "/?frame=0&"))
            page.wait_for_selector("body[data-ready='1']")
            page.wait_for_selector("img[data-frame='0']")
            print(f"page ready with frame 0 in {time.perf_counter() - t0:.2f} s")
            frame = page.get_by_test_id("frame")
            # clicks: one frame (warm-up 3), at random fractions
            box = frame.bounding_box()
            for k in range(a.clicks + 3):
                rows = page.locator("#points tbody tr").count()
                frame.click(position={"x": box["width"] * rng.uniform(0.05, 0.95),
                                      "y": box["height"] * rng.uniform(0.05, 0.95)})  # fmt: skip
                page.wait_for_selector(f"#points tbody tr:nth-child({rows + 1})")
            # steps: ▶ from a random start (each waits for its image)
            start = int(rng.integers(0, n - a.steps - 1))
            page.get_by_test_id("frame-number").fill(str(start))
            page.get_by_test_id("frame-number").dispatch_event("change")
            page.wait_for_selector(f"img[data-frame='{start}']")
            for k in range(1, a.steps + 1):
                page.get_by_test_id("next").click()
                page.wait_for_selector(f"img[data-frame='{start + k}']")
            # random seeks
            for k in rng.integers(0, n, a.seeks):
                page.get_by_test_id("frame-number").fill(str(int(k)))
                page.get_by_test_id("frame-number").dispatch_event("change")
                page.wait_for_selector(f"img[data-frame='{int(k)}']")
            stats = page.evaluate("() => window.boresightStats")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    click = stats["click_ms"][3:]
    step = stats["step_ms"][-a.steps :]
    seek = stats["seek_ms"][-a.seeks :]
    print(f"click → point drawn: p50 {pct(click, 50):.0f} ms, p95 {pct(click, 95):.0f} ms, max {max(click):.0f} ms "
          f"({len(click)} clicks; goal p95 ≤ 100 ms)")  # fmt: skip
    print(f"frame step:          p50 {pct(step, 50):.0f} ms, p95 {pct(step, 95):.0f} ms, max {max(step):.0f} ms "
          f"({len(step)} steps; goal ≤ 50 ms)")  # fmt: skip
    print(f"random seek:         p50 {pct(seek, 50):.0f} ms, p95 {pct(seek, 95):.0f} ms, max {max(seek):.0f} ms "
          f"({len(seek)} seeks; goal ≤ 250 ms)")  # fmt: skip
    if not a.keep:
        shutil.rmtree(d, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
