"""Benchmark: `boresight locate` streaming a large frames CSV (time and peak memory of the CLI process).

Run:  python benchmarks/bench_csv.py [--rows 1000000] [--refraction standard|none] [--keep DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
import pandas as pd

SENSOR = Path(__file__).resolve().parents[1] / "tests" / "data" / "sensor_rp.toml"


def make_frames(path: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    block = 1_000_000
    for start in range(0, n, block):
        k = min(block, n - start)
        pd.DataFrame(
            {
                "frame_id": (start + np.arange(k)) // 1000,
                "lat_deg": 34.0 + rng.uniform(0, 0.1, k),
                "lon_deg": 108.0 + rng.uniform(0, 0.1, k),
                "h_m": 9000 + rng.uniform(0, 100, k),
                "yaw_deg": rng.uniform(0, 360, k),
                "pitch_deg": rng.uniform(-2, 2, k),
                "roll_deg": rng.uniform(-2, 2, k),
                "alpha_deg": rng.uniform(-75, -70, k),
                "beta_deg": rng.uniform(-2, 2, k),
                "u_px": rng.uniform(0, 4095, k),
                "v_px": rng.uniform(0, 3071, k),
            }
        ).to_csv(
            path, mode="a" if start else "w", header=not start, index=False, float_format="%.9g"
        )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--refraction", default="standard")
    ap.add_argument(
        "--keep", default=None, help="directory for the files (default: a temporary one)"
    )
    args = ap.parse_args()
    work = Path(args.keep or tempfile.mkdtemp())
    work.mkdir(parents=True, exist_ok=True)
    frames = work / f"frames_{args.rows}.csv"
    if not frames.exists():
        make_frames(frames, args.rows)
    out = work / "located.csv"
    cmd = [
        sys.executable,
        "-c",
        "from boresight.cli import main; main()",
        "locate",
        "--sensor",
        str(SENSOR),
        "--frames",
        str(frames),
        "--height",
        "1000",
        "--refraction",
        args.refraction,
        "-o",
        str(out),
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=False)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import boresight.cli"], check=True)
    imports = time.perf_counter() - t0
    size = frames.stat().st_size / 1e9
    print(
        f"{args.rows:,} rows ({size:.2f} GB), refraction {args.refraction}: {wall:.1f} s "
        f"({args.rows / wall / 1e3:.0f} k rows/s), peak RSS {rss:.0f} MiB; importing boresight alone: {imports:.1f} s"
    )


if __name__ == "__main__":
    main()
