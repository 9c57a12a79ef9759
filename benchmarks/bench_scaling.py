"""Benchmark (issue 14): `boresight locate --height` end to end, CSV vs Parquet, serial vs
`--scheduler processes --workers 2`, on this machine; wall time, rows/s, the ratio, and the peak memory of the
command and of each worker process (sampled every 0.1 s with psutil).

Also: serial with ``--refraction none``; serial pinned to one core (``taskset -c 0``, with
NUMBA_NUM_THREADS=1), the baseline a worker's share of the machine is measured against; and ``--dem-only``:
``locate --dem`` on a synthetic DEM held whole vs read in windows (``--dem-memory-mb``), time, peak memory
and whether the CSVs are the same bytes.

Run:  python benchmarks/bench_scaling.py [--rows 10000000] [--chunk-rows 250000] [--dem-only]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

SENSOR = Path(__file__).resolve().parents[1] / "tests" / "data" / "sensor_rp.toml"


def make_inputs(n: int, out: Path, frame_rows: int = 1000):
    rng = np.random.default_rng(0)
    k = np.arange(n) // frame_rows
    nf = int(k.max()) + 1
    frames = {
        "frame_id": np.array([f"F{j}" for j in range(nf)])[k],
        "lat_deg": (34.0 + rng.uniform(-0.5, 0.5, nf))[k],
        "lon_deg": (108.0 + rng.uniform(-0.5, 0.5, nf))[k],
        "h_m": rng.uniform(8000, 10000, nf)[k],
        "yaw_deg": rng.uniform(0, 360, nf)[k],
        "pitch_deg": rng.uniform(-2, 2, nf)[k],
        "roll_deg": rng.uniform(-2, 2, nf)[k],
        "alpha_deg": rng.uniform(-80, 80, nf)[k],
        "beta_deg": rng.uniform(-10, 10, nf)[k],
        "u_px": rng.uniform(0, 4095, n),
        "v_px": rng.uniform(0, 4095, n),
    }
    table = pa.table(frames)
    pq.write_table(table, out / "frames.parquet", row_group_size=250_000)
    csv = out / "frames.csv"
    with open(csv, "w") as f:
        step = 1_000_000
        for s in range(0, n, step):
            pd.DataFrame({c: v[s : s + step] for c, v in frames.items()}).to_csv(
                f, index=False, header=s == 0, float_format="%.9g"
            )
    return out / "frames.parquet", csv


def run(args, label, env=None):
    import psutil

    t0 = time.perf_counter()
    p = subprocess.Popen(
        args,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=None if env is None else {**os.environ, **env},
    )
    proc = psutil.Process(p.pid)
    peaks: dict[int, tuple[str, int]] = {}
    done = threading.Event()

    def sample():
        while not done.is_set():
            try:
                for q in [proc] + proc.children(recursive=True):
                    try:
                        rss = q.memory_info().rss
                        name = " ".join(q.cmdline()[1:3])[:60]
                    except (psutil.NoSuchProcess, psutil.AccessDenied):
                        continue
                    if rss > peaks.get(q.pid, ("", 0))[1]:
                        peaks[q.pid] = (name, rss)
            except psutil.NoSuchProcess:
                pass
            time.sleep(0.1)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, err = p.communicate()
    done.set()
    th.join()
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"{label} failed ({p.returncode}): {err[-2000:]}")
    main = peaks.get(p.pid, ("", 0))[1] / 2**20
    workers = sorted(
        (rss / 2**20 for pid, (name, rss) in peaks.items() if pid != p.pid), reverse=True
    )
    return dt, main, workers


def ortho_frames(n_frames: int, tmp: Path, size: int = 1024):
    """`boresight ortho` of *n_frames* size × size frames at 75° off nadir (a frames CSV with an image column),
    serial vs `--scheduler processes --workers 2`."""
    import rasterio

    sensor = tmp / "ortho_sensor.toml"
    sensor.write_text(
        "[camera]\nwidth_px = 640\nheight_px = 480\npixel_pitch_um = 7.5\nfocal_length_mm = 100.0\n"
        '[gimbal]\ntype = "roll-pitch"\n'
    )
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (3, 480, 640), dtype=np.uint8)
    with rasterio.open(
        tmp / "frame.tif", "w", driver="GTiff", width=640, height=480, count=3, dtype="uint8"
    ) as d:
        d.write(img)
    rows = ["lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,image"]
    for k in range(n_frames):
        rows.append(f"{34.0 + 0.001 * k},108.0,10000,0,0,0,-75,{rng.uniform(-3, 3):.4f},frame.tif")
    (tmp / "ortho_frames.csv").write_text("\n".join(rows) + "\n")
    base = [
        sys.executable,
        "-m",
        "boresight.cli",
        "ortho",
        "--sensor",
        str(sensor),
        "--frames",
        str(tmp / "ortho_frames.csv"),
        "--height",
        "500",
        "--resolution-m",
        "8",
        "--quiet",
    ]
    times = {}
    for label, extra in (
        ("serial", ["-o", str(tmp / "ortho_s")]),
        (
            "processes ×2",
            ["-o", str(tmp / "ortho_p"), "--scheduler", "processes", "--workers", "2"],
        ),
    ):
        dt, main_mb, workers = run(base + extra, label)
        times[label] = dt
        wk = ", ".join(f"{w:.0f}" for w in workers[:3])
        print(
            f"ortho {n_frames} frames of {size}², {label:14s} {dt:6.1f} s  {n_frames / dt:5.1f} frames/s  peak RSS: "
            f"command {main_mb:.0f} MiB" + (f", workers {wk} MiB" if workers else "")
        )
    print(f"ortho: processes ×2 / serial {times['serial'] / times['processes ×2']:.2f}×")


def dem_windows(tmp: Path, size: int = 8000, rows: int = 1_000_000):
    """`locate --dem` of *rows* oblique rows over a size × size DEM (1″ posts, ridges), held whole vs read in
    windows of at most 256 MB; the frames in random order over the DEM (every chunk reaches all of it) and
    sorted along a track (consecutive chunks reach neighbouring windows)."""
    import rasterio
    from rasterio.transform import from_origin

    dem = tmp / "big_dem.tif"
    y = np.arange(size)[:, None]
    with rasterio.open(
        dem,
        "w",
        driver="GTiff",
        width=size,
        height=size,
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=from_origin(108.0, 36.0, 1 / 3600, 1 / 3600),
        tiled=True,
        compress="deflate",
    ) as f:
        for r0 in range(0, size, 1000):
            x = np.arange(size)[None, :]
            block = 800 + 600 * np.sin(x / 37.0) * np.cos((y[r0 : r0 + 1000]) / 53.0)
            f.write(block.astype("float32")[None], window=((r0, r0 + 1000), (0, size)))
    rng = np.random.default_rng(2)
    nf = rows // 1000
    k = np.arange(rows) // 1000
    deg = size / 3600
    table = pd.DataFrame(
        {
            "lat_deg": (36.0 - deg * rng.uniform(0.1, 0.9, nf))[k],
            "lon_deg": (108.0 + deg * rng.uniform(0.1, 0.9, nf))[k],
            "h_m": rng.uniform(6000, 9000, nf)[k],
            "yaw_deg": rng.uniform(0, 360, nf)[k],
            "pitch_deg": 0.0,
            "roll_deg": 0.0,
            "alpha_deg": rng.uniform(-78, -62, nf)[k],
            "beta_deg": 0.0,
            "u_px": rng.uniform(0, 4095, rows),
            "v_px": rng.uniform(0, 4095, rows),
        }
    )
    table.to_csv(tmp / "dem_random.csv", index=False)
    table.sort_values(["lat_deg", "lon_deg"], kind="stable").to_csv(
        tmp / "dem_track.csv", index=False
    )
    out = {}
    for order in ("random", "track"):
        base = [
            sys.executable, "-m", "boresight.cli", "locate", "--sensor", str(SENSOR), "--frames",
            str(tmp / f"dem_{order}.csv"), "--dem", str(dem), "--dem-datum", "egm96", "--quiet",
        ]  # fmt: skip
        for label, extra in (
            ("whole", ["--dem-memory-mb", "100000"]),
            ("windows ≤ 256 MB", ["--dem-memory-mb", "256"]),
            ("windows ≤ 1 GB", ["--dem-memory-mb", "1024"]),
        ):
            path = tmp / f"dem_{order}_{extra[-1]}.csv"
            dt, main_mb, _ = run(base + extra + ["-o", str(path)], label)
            out[order, label] = path.read_bytes()
            print(
                f"locate --dem {size}² posts, {rows:,} rows in {order} order, {label:17s} {dt:6.1f} s  "
                f"peak RSS {main_mb:.0f} MiB"
            )
        same = out[order, "whole"] == out[order, "windows ≤ 256 MB"] == out[order, "windows ≤ 1 GB"]
        print(f"  same bytes: {same}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=10_000_000)
    ap.add_argument("--chunk-rows", type=int, default=250_000)
    ap.add_argument("--ortho-frames", type=int, default=200)
    ap.add_argument("--ortho-only", action="store_true")
    ap.add_argument("--ortho-size", type=int, default=1024)
    ap.add_argument("--dem-only", action="store_true")
    ap.add_argument("--dem-size", type=int, default=8000)
    args = ap.parse_args()
    if args.dem_only:
        dem_windows(Path(tempfile.mkdtemp(prefix="bench_scaling-")), args.dem_size)
        return
    if args.ortho_only:
        ortho_frames(
            args.ortho_frames, Path(tempfile.mkdtemp(prefix="bench_scaling-")), args.ortho_size
        )
        return
    n = args.rows
    tmp = Path(tempfile.mkdtemp(prefix="bench_scaling-"))
    t0 = time.perf_counter()
    pqin, csvin = make_inputs(n, tmp)
    print(
        f"{n:,} rows (1000 a frame): CSV {os.path.getsize(csvin) / 1e9:.2f} GB, Parquet "
        f"{os.path.getsize(pqin) / 1e9:.2f} GB (made in {time.perf_counter() - t0:.0f} s)"
    )
    base = [
        sys.executable,
        "-m",
        "boresight.cli",
        "locate",
        "--sensor",
        str(SENSOR),
        "--height",
        "1000",
        "--chunk-rows",
        str(args.chunk_rows),
        "--quiet",
    ]
    # warm the kernel cache once
    subprocess.run(
        base[:-1] + ["--frames", str(pqin), "-o", str(tmp / "warm.parquet")],
        check=False,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        timeout=3600,
    ) if n <= 10**5 else None
    results = {}
    for label, extra in (
        ("CSV → CSV, serial", ["--frames", str(csvin), "-o", str(tmp / "s.csv")]),
        ("Parquet → Parquet, serial", ["--frames", str(pqin), "-o", str(tmp / "s.parquet")]),
        (
            "Parquet → Parquet, no refraction",
            ["--frames", str(pqin), "-o", str(tmp / "n.parquet"), "--refraction", "none"],
        ),
        (
            "Parquet → parts, serial, 1 core",
            ["--frames", str(pqin), "-o", str(tmp / "parts_1") + "/"],
        ),
        (
            "Parquet → Parquet, processes ×2",
            [
                "--frames",
                str(pqin),
                "-o",
                str(tmp / "p.parquet"),
                "--scheduler",
                "processes",
                "--workers",
                "2",
            ],
        ),
        (
            "CSV → CSV, processes ×2",
            [
                "--frames",
                str(csvin),
                "-o",
                str(tmp / "p.csv"),
                "--scheduler",
                "processes",
                "--workers",
                "2",
            ],
        ),
        ("Parquet → parts, serial", ["--frames", str(pqin), "-o", str(tmp / "parts_s") + "/"]),
        (
            "Parquet → parts, processes ×2",
            [
                "--frames",
                str(pqin),
                "-o",
                str(tmp / "parts_p") + "/",
                "--scheduler",
                "processes",
                "--workers",
                "2",
            ],
        ),
    ):
        one_core = "1 core" in label
        dt, main_mb, workers = run(
            (["taskset", "-c", "0"] if one_core else []) + base + extra,
            label,
            env={"NUMBA_NUM_THREADS": "1"} if one_core else None,
        )
        results[label] = dt
        wk = ", ".join(f"{w:.0f}" for w in workers[:4])
        print(
            f"{label:34s} {dt:7.1f} s  {n / dt / 1e6:5.2f} M rows/s  peak RSS: command {main_mb:.0f} MiB"
            + (f", workers/children {wk} MiB" if workers else "")
        )
    same_csv = (tmp / "s.csv").read_bytes() == (tmp / "p.csv").read_bytes()
    a = pq.read_table(tmp / "s.parquet")
    b = pq.read_table(tmp / "p.parquet")
    print(
        f"\nprocesses ×2 / serial: CSV {results['CSV → CSV, serial'] / results['CSV → CSV, processes ×2']:.2f}×, "
        f"Parquet {results['Parquet → Parquet, serial'] / results['Parquet → Parquet, processes ×2']:.2f}×; "
        f"Parquet / CSV serial {results['CSV → CSV, serial'] / results['Parquet → Parquet, serial']:.1f}×"
    )
    import pyarrow.dataset as ds

    parts_equal = (
        ds.dataset(tmp / "parts_s").to_table().equals(ds.dataset(tmp / "parts_p").to_table())
    )
    print(
        f"parts: processes ×2 / serial {results['Parquet → parts, serial'] / results['Parquet → parts, processes ×2']:.2f}×, "
        f"processes ×2 / serial on 1 core {results['Parquet → parts, serial, 1 core'] / results['Parquet → parts, processes ×2']:.2f}×"
    )
    print(
        f"CSV outputs byte-identical: {same_csv}; Parquet tables equal: {a.equals(b)}; parts equal: {parts_equal}"
    )


if __name__ == "__main__":
    main()
