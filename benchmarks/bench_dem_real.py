"""Benchmark: the first hit on real relief against Embree, a general triangle ray tracer, on the same rays.

The scene of issue 45: the shared SRTM DTED1 tile (n00_e006, São Tomé: 0–2 km of volcanic relief, 3″ posts),
a 1024 × 768 frame, 15° across, 9 km up and 45 km from the island's summit, 79° off nadir.  Embree (``embreex``,
the ``[bench]`` extra) gets the DEM as two triangles a cell in ECEF about a local origin (float32, as Embree
takes it) and is timed on its traversal only (its BVH build is printed apart); boresight's first hit is timed
on the same rays, straight and with refraction (the default).

Run:  python benchmarks/bench_dem_real.py [--repeat 5]   (needs BORESIGHT_SHARED_DATA or ../shared/data)
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import time

import numpy as np

from bench_locate_ellipsoid import best_of  # run as a script: benchmarks/ is on sys.path
import boresight as bs
from boresight.chain import pixel2ray
from boresight.geodesy import ecef2geodetic, geodetic2ecef
from boresight.geolocate import locate_dem
from boresight.terrain import intersect_dem, read_dem


def scene():
    root = Path(
        os.environ.get("BORESIGHT_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared/data")
    )
    dem = read_dem(root / "dem" / "n00_e006_3arc_v2.dt1")
    k = np.nanargmax(dem.h)
    lat_p = dem.lat0 + (k // dem.h.shape[1]) * dem.dlat
    lon_p = dem.lon0 + (k % dem.h.shape[1]) * dem.dlon
    w, h = 1024, 768
    f_px = 0.5 * w / np.tan(np.radians(7.5))
    sensor = bs.SensorModel(bs.Camera(w, h, f_px, f_px), "roll-pitch")
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    # the camera 45 km from the summit, looking at it 79° off nadir: moved until its centre ray lands there
    lat_c, lon_c = lat_p, lon_p
    target = geodetic2ecef(lat_p, lon_p, float(np.nanmax(dem.h)))
    for _ in range(4):
        one = bs.Frames(
            lat_c,
            lon_c,
            9000.0,
            0.0,
            0.0,
            0.0,
            np.radians([79.0, 0.0]),
            0.5 * (w - 1),
            0.5 * (h - 1),
        )
        c, d, _ = pixel2ray(sensor, one)
        t = np.linalg.norm(target - c[0])
        miss = target - (c[0] + t * d[0])
        lat_c, lon_c, _ = (
            float(x) for x in ecef2geodetic(geodetic2ecef(lat_c, lon_c, 9000.0) + miss)
        )
    frames = bs.Frames(
        lat_c, lon_c, 9000.0, 0.0, 0.0, 0.0, np.radians([79.0, 0.0]), uu.ravel(), vv.ravel()
    )
    return dem, sensor, frames


def embree_scene(dem, origin):
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    rows, cols = dem.h.shape
    lat = dem.lat0 + dem.dlat * np.arange(rows)
    lon = dem.lon0 + dem.dlon * np.arange(cols)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    xyz = (geodetic2ecef(la.ravel(), lo.ravel(), np.nan_to_num(dem.h.ravel())) - origin).astype(
        np.float32
    )
    i = np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]
    a, b, c, d = i, i + 1, i + cols, i + cols + 1
    tri = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, xyz, tri.astype(np.int32))
    return scene, tri.shape[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    dem, sensor, frames = scene()
    centre, los, status = pixel2ray(sensor, frames)
    n = len(frames)
    print(
        f"DEM {dem.h.shape[0]}×{dem.h.shape[1]} posts, {np.nanmin(dem.h):.0f}–{np.nanmax(dem.h):.0f} m; {n:,} rays"
    )
    intersect_dem(
        centre[:1000], los[:1000], dem, in_status=status[:1000]
    )  # compiled outside the timing
    t_ours, med_ours, hit = best_of(
        lambda: intersect_dem(centre, los, dem, in_status=status), args.repeat
    )
    locate_dem(sensor, frames.take(np.arange(20000)), dem)
    t_ref, med_ref, loc = best_of(lambda: locate_dem(sensor, frames, dem), max(2, args.repeat // 2))
    print(
        f"boresight first hit, straight rays      {t_ours:7.3f} s  {n / t_ours / 1e6:6.2f} M rays/s ({n / med_ours / 1e6:.2f})"
    )
    print(
        f"boresight locate_dem, refraction on     {t_ref:7.3f} s  {n / t_ref / 1e6:6.2f} M rays/s ({n / med_ref / 1e6:.2f})"
    )
    try:
        t0 = time.perf_counter()
        origin = centre[0]
        scene_e, n_tri = embree_scene(dem, origin)
        o = (centre - origin).astype(np.float32)
        d = los.astype(np.float32)
        scene_e.run(o[:1000], d[:1000], output=1)  # the BVH is built on the first query
        t_build = time.perf_counter() - t0
        t_e, med_e, res = best_of(lambda: scene_e.run(o, d, output=1), args.repeat)
    except ImportError:
        print("embreex is not installed (pip install 'boresight[bench]'): no peer")
        return
    print(f"Embree (embreex), {n_tri:,} triangles      {t_e:7.3f} s  {n / t_e / 1e6:6.2f} M rays/s ({n / med_e / 1e6:.2f}); "
          f"mesh + BVH {t_build:.1f} s, not in its time")  # fmt: skip
    both = (hit[4] == 0) & (res["geomID"] >= 0)
    dt = np.abs(hit[3][both] - res["tfar"][both])
    print(
        f"\nratio boresight / Embree, straight rays: {t_e / t_ours:.2f}×; with refraction: {t_e / t_ref:.2f}×"
    )
    print(f"hits: ours {np.mean(hit[4] == 0):.1%}, Embree {np.mean(res['geomID'] >= 0):.1%}; range difference on "
          f"the common hits (bilinear posts vs two triangles a cell, float32): median {np.median(dt):.2f} m, "
          f"p99 {np.quantile(dt, 0.99):.1f} m")  # fmt: skip


if __name__ == "__main__":
    main()
