"""Benchmark: pixel → lat/lon/h on the ellipsoid for 10⁶ rays, against peers measured in the same run.

Peers (each given only the part of the job it can do):
- pymap3d ``lookAtSpheroid`` (LOS → ellipsoid point, lat/lon/range; it calls ``ecef2geodetic``
  inside) on the same rays, h_T = 0 (the only surface it supports);
- pyproj (PROJ) for the ECEF → geodetic step alone;
- boresight's own pure-numpy reference (``engine="numpy"``): the naive vectorised method.

Run:  python benchmarks/bench_locate_ellipsoid.py [--n 1000000]
Prints rays/s, ratios and the agreement between methods; results go to docs/performance.md by hand.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time

import numpy as np

import boresight as bs
from boresight.chain import pixel2ray
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.terrain import intersect_height


def best_of(fn, repeat=5):
    """Best wall time of *repeat* calls (s) and the last result."""
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times)), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = args.n
    rng = np.random.default_rng(1)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, numpy {np.__version__}"
    )
    import numba

    print(f"numba {numba.__version__}, threads {numba.get_num_threads()}")

    sensor = bs.SensorModel(bs.Camera.from_focal_mm(4096, 4096, 1000.0, 7.5)).with_values_deg(
        principal_point=[12, -8],
        lever_arm=[0.4, 0.2, -1.5],
        boresight=[0.07, -0.045, 0.035],
        attitude_bias=[0.03, -0.015, 0.012],
        gimbal_misalignment=[0.01, -0.02],
    )
    u = rng.uniform(-0.5, 4095.5, n)
    v = rng.uniform(-0.5, 4095.5, n)
    one_frame = bs.Frames.from_degrees(34.0, 108.0, 9000.0, 20.0, 1.0, -0.5, [72.0, 3.0], u, v)
    many = bs.Frames.from_degrees(
        rng.uniform(30, 38, n),
        rng.uniform(100, 115, n),
        rng.uniform(8000, 10000, n),
        rng.uniform(-180, 180, n),
        rng.uniform(-2, 2, n),
        rng.uniform(-2, 2, n),
        np.c_[rng.uniform(-80, 80, n), rng.uniform(-5, 5, n)],
        u,
        v,
    )
    bs.locate(
        sensor, one_frame.take(np.arange(10)), 0.0, refraction=None
    )  # compile outside the timing

    bs.locate(sensor, one_frame, 0.0)  # the refracted kernels compiled outside the timing
    rows = []
    t_r, med_r, loc_r = best_of(lambda: bs.locate(sensor, one_frame, 0.0), args.repeat)
    rows.append(("locate, one frame × 10⁶ px, refraction on (default)", t_r, med_r))
    t, med, loc = best_of(lambda: bs.locate(sensor, one_frame, 0.0, refraction=None), args.repeat)
    rows.append(("boresight locate, one frame × 10⁶ pixels (numba)", t, med))
    from boresight import refraction

    exact_rows = refraction.TABLE_MIN_RAYS
    refraction.TABLE_MIN_RAYS = 10**12  # the integral ray by ray, as before the frame's table
    t_e, med_e, loc_e = best_of(lambda: bs.locate(sensor, one_frame, 0.0), 2)
    refraction.TABLE_MIN_RAYS = exact_rows
    rows.append(("locate, refraction by the integral ray by ray", t_e, med_e))
    t_ref, med_ref, loc_ref = best_of(
        lambda: bs.locate(sensor, one_frame, 0.0, engine="numpy", refraction=None), 2
    )
    rows.append(("boresight locate, numpy reference (naive vectorised)", t_ref, med_ref))
    t_many, med_many, loc_many = best_of(
        lambda: bs.locate(sensor, many, 0.0, refraction=None), args.repeat
    )
    rows.append(("boresight locate, 10⁶ distinct frames (numba)", t_many, med_many))
    t_many_r, med_many_r, _ = best_of(lambda: bs.locate(sensor, many, 0.0), 2)
    rows.append(("locate, 10⁶ distinct frames, refraction on (default)", t_many_r, med_many_r))

    # ground → pixel: the frame's located points projected back (one pose, 10⁶ points)
    pose = one_frame.take(np.arange(1))
    pts = loc_r.lat[loc_r.ok], loc_r.lon[loc_r.ok], loc_r.h[loc_r.ok]
    bs.project(sensor, pose, *pts)  # compiled outside the timing
    t_p, med_p, _ = best_of(lambda: bs.project(sensor, pose, *pts, refraction=None), args.repeat)
    rows.append(("project, one frame, straight rays", t_p, med_p))
    t_pr, med_pr, proj_r = best_of(lambda: bs.project(sensor, pose, *pts), args.repeat)
    rows.append(("project, one frame, refraction on (default)", t_pr, med_pr))
    refraction.TABLE_MIN_RAYS = 10**12
    t_pe, med_pe, proj_e = best_of(lambda: bs.project(sensor, pose, *pts), 2)
    refraction.TABLE_MIN_RAYS = exact_rows
    rows.append(("project, refraction by the integral point by point", t_pe, med_pe))

    # peers get the rays boresight built (their input form), h_T = 0
    centre, los, _ = pixel2ray(sensor, one_frame)
    t_int, med_int, _ = best_of(lambda: intersect_height(centre, los, 0.0), args.repeat)
    rows.append(("boresight intersect_height only (numba)", t_int, med_int))
    lat0, lon0, h0 = ecef2geodetic(centre[:1])
    ned = (ecef_from_ned(lat0, lon0)[0].T @ los.T).T
    az = np.degrees(np.arctan2(ned[:, 1], ned[:, 0]))
    tilt = np.degrees(np.arccos(np.clip(ned[:, 2], -1, 1)))
    try:
        from pymap3d.los import lookAtSpheroid

        lat_c, lon_c, h_c = (float(np.degrees(lat0[0])), float(np.degrees(lon0[0])), float(h0[0]))
        t_pm, med_pm, (plat, plon, prange) = best_of(
            lambda: lookAtSpheroid(lat_c, lon_c, h_c, az, tilt), 2
        )
        rows.append(("pymap3d lookAtSpheroid (ray → lat/lon/range)", t_pm, med_pm))
        ok = loc.ok & np.isfinite(plat)
        d = geodetic2ecef(np.radians(plat[ok]), np.radians(plon[ok]), 0.0) - geodetic2ecef(
            loc.lat[ok], loc.lon[ok], loc.h[ok]
        )
        agree_pm = float(np.linalg.norm(d, axis=-1).max())
    except ImportError:
        t_pm, agree_pm = None, None

    pts = geodetic2ecef(loc.lat, loc.lon, loc.h)
    t_geo, med_geo, _ = best_of(lambda: ecef2geodetic(pts), args.repeat)
    rows.append(("boresight ecef2geodetic (numpy, converged)", t_geo, med_geo))
    try:
        import pyproj

        tr = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979")
        x, y, z = pts[:, 0].copy(), pts[:, 1].copy(), pts[:, 2].copy()
        t_pp, med_pp, _ = best_of(lambda: tr.transform(x, y, z), args.repeat)
        rows.append(("pyproj ECEF → geodetic (EPSG:4978 → 4979)", t_pp, med_pp))
    except ImportError:
        t_pp = None

    print(f"\n{n:,} rays; best of {args.repeat} (median in brackets)\n")
    print(f"{'method':58s} {'time s':>8s} {'M rays/s':>9s}")
    for name, best, median in rows:
        print(f"{name:58s} {best:8.3f} {n / best / 1e6:9.2f}   ({n / median / 1e6:.2f})")
    print()
    ok = loc_r.ok & loc_e.ok
    gap = np.linalg.norm(
        geodetic2ecef(loc_r.lat[ok], loc_r.lon[ok], loc_r.h[ok])
        - geodetic2ecef(loc_e.lat[ok], loc_e.lon[ok], loc_e.h[ok]),
        axis=-1,
    )
    print(
        f"refraction on / straight rays, one frame: {t / t_r:5.2f}× the straight ray's speed "
        f"(median {med / med_r:.2f}); the integral ray by ray was {t / t_e:.3f}×; frame table vs integral "
        f"max {gap.max() * 1e3:.4f} mm over {ok.sum():,} rays"
    )
    print(f"refraction on / straight rays, 10⁶ distinct frames: {t_many / t_many_r:5.2f}×")
    px = np.hypot(proj_r.u - proj_e.u, proj_r.v - proj_e.v)
    print(
        f"project, refraction on / straight rays: {t_p / t_pr:5.2f}× (median {med_p / med_pr:.2f}); the integral "
        f"point by point was {t_p / t_pe:.3f}×; the frame's table vs the integral max {np.nanmax(px):.1e} px; "
        f"round trip pixel → ground → pixel max {np.nanmax(np.hypot(proj_r.u - u[loc_r.ok], proj_r.v - v[loc_r.ok])):.1e} px"
    )
    print(f"ratio boresight full pipeline / numpy reference: {t_ref / t:6.1f}× faster")
    if t_pm:
        print(
            f"ratio boresight full pipeline / pymap3d lookAtSpheroid: {t_pm / t:6.1f}× faster "
            f"(intersection only: {t_pm / t_int:.1f}×); max disagreement {agree_pm * 1e3:.3f} mm"
        )
    if t_pp:
        print(f"ratio pyproj ECEF→geodetic / boresight ecef2geodetic (numpy): {t_pp / t_geo:6.2f}")
    ok = loc.ok & loc_ref.ok
    d = geodetic2ecef(loc.lat[ok], loc.lon[ok], loc.h[ok]) - geodetic2ecef(
        loc_ref.lat[ok], loc_ref.lon[ok], loc_ref.h[ok]
    )
    print(
        f"numba vs numpy reference: max {np.linalg.norm(d, axis=-1).max() * 1e6:.3f} µm over {ok.sum():,} rays"
    )
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
