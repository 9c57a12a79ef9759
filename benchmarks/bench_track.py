"""Benchmark: the tracker's time per scan (one frame's detections) at 10 and 40 targets (issue 46).

The scene of tests/test_track.py (boresight.simulate.tracks): a platform 40 km away at 2 Hz, vehicles at
5–20 m/s, 0.003° of pointing error per frame, 0.7 px of pixel noise, 90 % detection, 2 false detections a
frame.  Timed apart: locating the detections with their covariance (`locate` + `predict_uncertainty`), and
the tracker (Stone Soup: GNN association, Kalman updates, M-of-N initiation).  The live service's per-packet
latency with `--track` is the tracker's per-scan time on top of its locating (docs/live.md).

Then the live service's per-packet latency, `boresight live STREAM --realtime` (the scene as ST 0601 + ST 0903
VMTI, replayed at its own pace) with and without `--track`, from its status line.

Run:  python benchmarks/bench_track.py [--targets 10,40] [--seconds 30] [--no-live]
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", default="10,40")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--live", action=argparse.BooleanOptionalAction, default=True)
    args = ap.parse_args()

    from boresight.pipeline.surface import surface_from
    from boresight.pipeline.track import locate_detections
    from boresight.simulate.tracks import score_tracks, track_scene
    from boresight.track import run_tracker

    surface = surface_from(height_m=300.0, height_sigma_m=0.0)
    warm = track_scene(seed=9, n_vehicles=2, duration_s=3.0)
    run_tracker(locate_detections(warm.sensor, warm.detections, surface)[0])
    for n in (int(x) for x in args.targets.split(",")):
        sc = track_scene(seed=5, n_vehicles=n, duration_s=args.seconds)
        scans = len(sc.times)
        t0 = time.perf_counter()
        det, located, _ = locate_detections(sc.sensor, sc.detections, surface)
        t1 = time.perf_counter()
        tracks = run_tracker(det)
        t2 = time.perf_counter()
        s = score_tracks(sc, tracks, located)
        per_scan = len(sc.detections) / scans
        print(f"{n:>3} targets: {per_scan:5.1f} detections a scan; locating {1e3 * (t1 - t0) / scans:6.2f} ms a "
              f"scan, tracker {1e3 * (t2 - t1) / scans:6.2f} ms a scan ({scans} scans); {s['tracks']} tracks, "
              f"{s['false_tracks']} false, {s['id_switches']} switches, coverage ≥ "
              f"{min(s['coverage_by_one_track']):.2f}, track RMS {s['track_rms_m']:.1f} m vs single "
              f"{s['single_rms_m']:.1f} m")  # fmt: skip
    if args.live:
        _live(args.seconds)


def _live(seconds: float) -> None:
    from pathlib import Path
    import re
    import subprocess
    import sys
    import tempfile

    from boresight.simulate.tracks import track_scene, track_stream, write_stream_ts

    with tempfile.TemporaryDirectory() as d:
        sc = track_scene(seed=1, duration_s=seconds)
        ts = Path(d) / "stream.ts"
        write_stream_ts(ts, track_stream(sc))
        base = [sys.executable, "-m", "boresight"]
        subprocess.run(base + ["klv", str(ts), "-o", str(Path(d) / "f.csv"), "--width-px", "1280", "--height-px",
                               "720", "--sensor-out", str(Path(d) / "s.toml")], check=True, capture_output=True)  # fmt: skip
        for extra in ([], ["--track"]):
            r = subprocess.run(base + ["live", str(ts), "--realtime", "--sensor", str(Path(d) / "s.toml"), "--height",
                                       "300", "--height-sigma-m", "0", *extra], capture_output=True, text=True)  # fmt: skip
            line = [x for x in r.stderr.splitlines() if x.startswith("live:") and "latency" in x][
                -1
            ]
            m = re.search(r"latency p50 ([0-9.]+) ms p95 ([0-9.]+) ms", line)
            print(f"live {' '.join(extra) or '(no tracking)':<14} per-packet latency p50 {m.group(1)} ms, p95 "
                  f"{m.group(2)} ms ({len(sc.times)} packets, {len(sc.detections) / len(sc.times):.1f} "
                  "detections each)")  # fmt: skip


if __name__ == "__main__":
    main()
