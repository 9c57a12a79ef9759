"""Benchmark: the per-target uncertainty (`locate --uncertainty`) — `predict_uncertainty` on N located points, and
its CEP/CE90 radii by the safeguarded Newton root (what boresight runs) against sixty bisection halvings of the
same 96-point quadrature (what it ran until 2026-12-17), measured in the same run on the same ellipses.

Run:  python benchmarks/bench_uncertainty.py [--points 100000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def best(fn, runs=3):
    out, t_best = None, float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        t_best = min(t_best, time.perf_counter() - t)
    return out, t_best


def bisection(inside, s1, probability):
    lo, hi = np.zeros_like(s1), 4.0 * s1 + 1e-12
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = inside(mid)[0] < probability
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=100_000)
    n = ap.parse_args().points

    from boresight.camera import Camera
    from boresight.geolocate import locate
    from boresight.sensor import Frames, Noise, SensorModel
    from boresight.uncertainty import _Inside, ellipse_radius, predict_uncertainty

    rng = np.random.default_rng(1)
    noise = Noise(
        position_m=(0.1, 0.1, 0.2), attitude_rad=(1e-4,) * 3, gimbal_rad=(3e-5,) * 2, pixel_px=0.5
    )
    sensor = SensorModel(Camera.from_focal_mm(4096, 4096, 1000.0, 7.5), "roll-pitch", noise=noise)
    gimbal = np.stack(
        [rng.uniform(-80, -60, n), np.zeros(n)], axis=1
    )  # 60–80° off nadir, any heading
    frames = Frames.from_degrees(34.0, 108.0, 10_000.0, rng.uniform(0, 360, n), 0.0, 0.0, gimbal,
                                 rng.uniform(0, 4095, n), rng.uniform(0, 4095, n))  # fmt: skip
    g = locate(sensor, frames, height=500.0, refraction=None)
    ok = np.flatnonzero(g.status == 0)
    sub = frames.take(ok)
    u, t_all = best(
        lambda: predict_uncertainty(sensor, sub, g.lat[ok], g.lon[ok], g.h[ok], sigma_h=8.0)
    )
    print(f"predict_uncertainty, {ok.size} points at 60–80° off nadir: {t_all:.2f} s "
          f"({ok.size / t_all / 1e3:.1f} k points/s); CE90 median {np.median(u.ce90):.2f} m")  # fmt: skip
    s1, s2 = u.major, u.minor
    inside = _Inside(np.maximum(s1, 1e-12), np.maximum(s2, 1e-12))
    for p in (0.5, 0.9):
        newton, t_newton = best(lambda: ellipse_radius(s1, s2, p))
        bisected, t_bisect = best(lambda: bisection(inside, np.maximum(s1, 1e-12), p))
        rel = np.max(np.abs(newton / bisected - 1.0))
        print(f"radius holding {p:.0%}: Newton {t_newton:.3f} s, bisection {t_bisect:.3f} s "
              f"({t_bisect / t_newton:.1f}× faster), max relative difference {rel:.1e}")  # fmt: skip


if __name__ == "__main__":
    main()
