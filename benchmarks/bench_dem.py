"""Benchmark: one 4096 × 4096 frame (16.8 M rays) at 75° tilt over a 30 m DEM with 2 km relief (issue #3).

Side by side in one run: boresight's first-hit kernel (every ray), the common fixed-point `iterate`
scheme and the pure-numpy brute-force march (both on a sample of the rays), with rays/s, agreement
and peak memory.

Then the default path, refraction on, on a --refracted-size² frame (1024²) of the same scene, beside its
straight rays.

Run:  python benchmarks/bench_dem.py [--size 4096] [--sample 20000] [--refracted-size 1024]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

import boresight as bs
from boresight import status as st
from boresight.chain import pixel2ray
from boresight.geodesy import geodetic2ecef
from boresight.geolocate import locate_dem
from boresight.simulate.terrain import fractal_dem
from boresight.terrain import first_hit_bruteforce, intersect_dem


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--sample", type=int, default=20000)
    ap.add_argument("--chunk", type=int, default=1 << 20)
    ap.add_argument("--refracted-size", type=int, default=1024)
    args = ap.parse_args()
    t0 = time.perf_counter()
    dem = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=80.0, post_m=30.0, relief_m=2000.0, seed=3
    )
    print(
        f"DEM: {dem.h.shape[0]}×{dem.h.shape[1]} posts at 30 m, relief {dem.envelope[1] - dem.envelope[0]:.0f} m "
        f"(built in {time.perf_counter() - t0:.1f} s)"
    )
    w = args.size
    sensor = bs.SensorModel(bs.Camera.from_focal_mm(w, w, 300.0 * w / 4096, 7.5), "roll-pitch")
    lat0 = 34.0 + 40.0 / 111.32
    lon0 = 108.0 + 5.0 / (111.32 * np.cos(np.radians(34.0)))
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(w, dtype=float))
    u, v = uu.ravel(), vv.ravel()
    n = u.size
    frame = lambda sel: bs.Frames.from_degrees(
        lat0, lon0, 10_000.0, 0.0, 0.0, 0.0, [-75.0, 0.0], u[sel], v[sel]
    )
    warm = np.arange(1000)
    c, los, s = pixel2ray(sensor, frame(warm))
    intersect_dem(c, los, dem, in_status=s)  # compile outside the timing
    intersect_dem(c, los, dem, method="iterate", in_status=s)

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t1 = time.perf_counter()
    loc = locate_dem(sensor, frame(slice(None)), dem, refraction=None)
    t_api = time.perf_counter() - t1
    rss_api = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"\nboresight.geolocate.locate_dem, the whole frame in one call: {t_api:.1f} s ({n / t_api / 1e6:.2f} M rays/s), "
        f"{loc.ok.mean():.1%} ok; peak RSS {rss_api:.0f} MiB (DEM, pixel arrays and results: {rss0:.0f} MiB before)"
    )
    del loc

    t_ray = t_hit = 0.0
    counts = {}
    for start in range(0, n, args.chunk):
        sel = slice(start, min(start + args.chunk, n))
        t1 = time.perf_counter()
        c, los, s = pixel2ray(sensor, frame(sel))
        t2 = time.perf_counter()
        out = intersect_dem(c, los, dem, in_status=s)
        t3 = time.perf_counter()
        t_ray += t2 - t1
        t_hit += t3 - t2
        for code, k in zip(*np.unique(out[4], return_counts=True)):
            counts[st.NAMES[int(code)]] = counts.get(st.NAMES[int(code)], 0) + int(k)
    total = t_ray + t_hit
    print(
        f"\nthe same in {args.chunk:,}-ray chunks, timed apart: {total:.1f} s ({n / total / 1e6:.2f} M rays/s; "
        f"pixel→ray {t_ray:.1f} s, DEM march {t_hit:.1f} s = {n / t_hit / 1e6:.2f} M rays/s) statuses {counts}"
    )

    rng = np.random.default_rng(0)
    sample = rng.choice(n, args.sample, replace=False)
    c, los, s = pixel2ray(sensor, frame(sample))
    t1 = time.perf_counter()
    first = intersect_dem(c, los, dem, in_status=s)
    t_first = time.perf_counter() - t1
    t1 = time.perf_counter()
    it = intersect_dem(c, los, dem, method="iterate", in_status=s)
    t_it = time.perf_counter() - t1
    k = min(300, args.sample)
    t1 = time.perf_counter()
    brute = first_hit_bruteforce(c[:k], los[:k], dem, step_m=1.0)
    t_brute = time.perf_counter() - t1
    hit = first[4] == st.OK
    d_it = np.linalg.norm(geodetic2ecef(*first[:3]) - geodetic2ecef(*it[:3]), axis=-1)
    failed = hit & (it[4] != st.OK)
    wrong = hit & (it[4] == st.OK) & (d_it > 1.0)
    d_b = np.linalg.norm(
        geodetic2ecef(*(x[:k] for x in first[:3])) - geodetic2ecef(*brute[:3]), axis=-1
    )
    both = hit[:k] & (brute[4] == st.OK)
    print(f"\nsample of {args.sample} rays:")
    print(f"  first-hit kernel   {args.sample / t_first / 1e6:8.3f} M rays/s")
    print(
        f"  iterate (numpy)    {args.sample / t_it / 1e6:8.3f} M rays/s; fails on {failed.mean() / hit.mean():.1%} of the "
        f"hitting rays, converges to a wrong (hidden) point on {wrong.mean() / hit.mean():.1%}"
    )
    print(
        f"  brute force 1 m    {k / t_brute / 1e6:8.5f} M rays/s (pure numpy, {k} rays); agreement with first-hit: "
        f"median {np.median(d_b[both]) * 1000:.2f} mm, max {d_b[both].max() * 1000:.1f} mm, "
        f"status mismatches {(brute[4] != first[4][:k]).sum()}"
    )
    print(
        f"  ratio first-hit / iterate speed {t_it / t_first:.1f}×, first-hit / brute force {t_brute / k / (t_first / args.sample):.0f}×"
    )
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")

    # the default path: refraction on (US-76), on a smaller frame of the same scene, beside its straight rays
    m = args.refracted_size
    sensor_m = bs.SensorModel(bs.Camera.from_focal_mm(m, m, 300.0 * m / 4096, 7.5), "roll-pitch")
    um, vm = (a.ravel() for a in np.meshgrid(np.arange(m, dtype=float), np.arange(m, dtype=float)))
    frames_m = bs.Frames.from_degrees(lat0, lon0, 10_000.0, 0.0, 0.0, 0.0, [-75.0, 0.0], um, vm)
    locate_dem(sensor_m, frames_m.take(np.arange(20_000)), dem)  # compiled outside the timing
    best = {}
    for label, refraction in (
        ("straight rays", None),
        ("refraction on (the default)", bs.STANDARD),
    ):
        times = []
        for _ in range(3):
            t1 = time.perf_counter()
            locate_dem(sensor_m, frames_m, dem, refraction=refraction)
            times.append(time.perf_counter() - t1)
        best[label] = min(times)
        print(f"{m}² frame, locate_dem, {label:28s} {m * m / min(times) / 1e6:6.2f} M rays/s "
              f"(median {m * m / np.median(times) / 1e6:.2f})")  # fmt: skip
    print(
        f"  ratio refraction on / straight: {best['straight rays'] / best['refraction on (the default)']:.2f}×"
    )


if __name__ == "__main__":
    main()
