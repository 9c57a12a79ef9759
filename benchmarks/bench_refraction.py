"""Benchmark: the refraction path integral (MODEL.md §6.3), compiled kernel vs the numpy reference, same rays.

Run:  python benchmarks/bench_refraction.py [--n 200000]
"""

from __future__ import annotations

import argparse

import numpy as np

from bench_locate_ellipsoid import best_of  # run as a script: benchmarks/ is on sys.path
from boresight.refraction import STANDARD, path_central_angle


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000)
    n = ap.parse_args().n
    rng = np.random.default_rng(0)
    radius = rng.uniform(6.33e6, 6.40e6, n)
    h0 = rng.uniform(1000.0, 15000.0, n)
    h_t = rng.uniform(-400.0, 900.0, n)
    nadir = np.radians(rng.uniform(0.0, 89.5, n))
    path_central_angle(
        STANDARD, radius[:10], h0[:10], nadir[:10], h_t[:10]
    )  # compile outside the timing
    tk, mk, a = best_of(lambda: path_central_angle(STANDARD, radius, h0, nadir, h_t), 5)
    tn, mn, b = best_of(
        lambda: path_central_angle(STANDARD, radius, h0, nadir, h_t, engine="numpy"), 3
    )
    d = np.abs(a - b)[~np.isnan(a)]
    print(f"{n:,} rays, 0–89.5° nadir, camera 1–15 km, target −0.4–0.9 km")
    print(f"  compiled kernel   {tk:.3f} s best ({mk:.3f} median)  {n / tk / 1e6:6.2f} M rays/s")
    print(f"  numpy reference   {tn:.3f} s best ({mn:.3f} median)  {n / tn / 1e6:6.2f} M rays/s")
    print(
        f"  ratio {tn / tk:.0f}×; agreement max {d.max():.1e} rad, p99.9 {np.quantile(d, 0.999):.1e} rad; "
        f"same turning rays: {np.array_equal(np.isnan(a), np.isnan(b))}"
    )


if __name__ == "__main__":
    main()
