"""Benchmark: orthorectify a 4096 × 4096 frame at 75° off nadir onto a 4096 × 4096 grid over a 30 m DEM with
2 km relief (issue 13), side by side with Orthority and GDAL's warp (through rasterio) in the same run.

- boresight: occlusion (first-hit march of every visible pixel's chord) and refraction (US-76), bilinear;
  the arrays (``ortho_blocks``), then the whole product (``write_cog``: tiled GeoTIFF → COG with overviews).
- Orthority (``pip install "boresight[bench]"``): its frame (pinhole) camera with the same pose, converted to
  its world = UTM grid coordinates (it models a flat Earth in the map projection), the same DEM, the same
  resolution (it picks its own extent), bilinear, no occlusion (not supported), no refraction.
- GDAL warp: ``rasterio.warp.reproject`` from GCPs (a 33 × 33 lattice of image pixels located on the DEM by
  boresight) with the thin-plate-spline transformer onto the same grid: a 2-D warp, no occlusion.

Geometric error of the peers: the same runs on an image whose two float bands hold each pixel's (u, v): the
value an ortho pixel holds is the image position the method used for its ground point, compared with the exact
inverse (``boresight.project``, which the tests pin) — in image pixels and in metres on the ground.

Memory: ``--big`` also writes a 16 384 × 16 384 COG from the same frame in a child process and reports its
peak RSS (requirement ≤ 2 GiB).

Run:  python benchmarks/bench_ortho.py [--size 4096] [--big] [--no-peers]
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

import boresight as bs
from boresight import status as st
from boresight.orthorectify import OrthoGrid, ortho_blocks, pixel_gsd, write_cog
from boresight.simulate.terrain import fractal_dem


def scene(size: int):
    dem = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=80.0, post_m=30.0, relief_m=2000.0, seed=3
    )
    sensor = bs.SensorModel(
        bs.Camera.from_focal_mm(size, size, 300.0 * size / 4096, 7.5), "roll-pitch"
    )
    lat0 = 34.0 + 40.0 / 111.32
    lon0 = 108.0 + 5.0 / (111.32 * np.cos(np.radians(34.0)))
    frame = bs.Frames.from_degrees(lat0, lon0, 10_000.0, 0.0, 0.0, 0.0, [-75.0, 0.0], 0.0, 0.0)
    return dem, sensor, frame


def centre_grid(sensor, frame, dem, n: int, scale: float = 1.0) -> OrthoGrid:
    """An n × n grid centred on the image centre's ground point, at the centre's GSD × scale."""
    from affine import Affine
    import pyproj

    cu, cv = sensor.camera.centre_px
    f = frame.with_pixels(np.array([cu]), np.array([cv]))
    loc = bs.locate(sensor, f, dem=dem, refraction=bs.STANDARD)
    res = float(f"{pixel_gsd(sensor, frame, cu, cv, dem=dem, refraction=bs.STANDARD) * scale:.3g}")
    fwd = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32649", always_xy=True)
    x, y = fwd.transform(np.degrees(loc.lon[0]), np.degrees(loc.lat[0]))
    return OrthoGrid("EPSG:32649", Affine(res, 0, x - res * n / 2, 0, -res, y + res * n / 2), n, n)


def run_boresight(sensor, frame, image, grid, dem, out=None, occlusion="sampled"):
    t0 = time.perf_counter()
    counts = np.zeros(6, dtype=np.int64)
    if out is None:
        for b in ortho_blocks(
            sensor,
            frame,
            image,
            grid,
            dem=dem,
            refraction=bs.STANDARD,
            with_gsd=False,
            occlusion=occlusion,
        ):
            counts += np.bincount(b.status.ravel(), minlength=6)[:6]
    else:

        def blocks():
            for b in ortho_blocks(
                sensor, frame, image, grid, dem=dem, refraction=bs.STANDARD, with_gsd=False
            ):
                counts[:] += np.bincount(b.status.ravel(), minlength=6)[:6]
                yield b

        write_cog(out, blocks(), grid, image.shape[0], image.dtype, 0, {}, ())
    return time.perf_counter() - t0, counts


def write_dem_tif(dem, path):
    from affine import Affine
    import rasterio

    d = np.degrees
    t = Affine(
        d(dem.dlon),
        0,
        d(dem.lon0) - d(dem.dlon) / 2,
        0,
        -d(dem.dlat),
        d(dem.lat0) + (dem.h.shape[0] - 0.5) * d(dem.dlat),
    )
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=dem.h.shape[1],
        height=dem.h.shape[0],
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=t,
        nodata=np.nan,
        tiled=True,
    ) as dst:
        dst.write(dem.h[::-1].astype(np.float32)[None])


def write_dem_on_grid(dem_path, grid, path, post_m=30.0):
    """The DEM resampled (bilinear) onto the grid's extent in its CRS: Orthority's ortho covers the camera's
    footprint ∩ the DEM, so this gives it the same output grid as boresight's."""
    from affine import Affine
    import rasterio
    from rasterio.warp import Resampling, reproject

    t = grid.transform
    w = int(round(grid.width * t.a / post_m))
    h = int(round(grid.height * -t.e / post_m))
    dst_t = Affine(t.a * grid.width / w, 0, t.c, 0, t.e * grid.height / h, t.f)
    out = np.full((1, h, w), np.nan, dtype=np.float32)
    with rasterio.open(dem_path) as src:
        reproject(
            src.read(),
            out,
            src_transform=src.transform,
            src_crs=src.crs,
            dst_transform=dst_t,
            dst_crs=grid.crs,
            resampling=Resampling.bilinear,
            src_nodata=np.nan,
            dst_nodata=np.nan,
        )
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=w,
        height=h,
        count=1,
        dtype="float32",
        crs=grid.crs,
        transform=dst_t,
        nodata=np.nan,
    ) as dst:
        dst.write(out)


def write_image(image, path):
    import rasterio

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with rasterio.open(
            path,
            "w",
            driver="GTiff",
            width=image.shape[2],
            height=image.shape[1],
            count=image.shape[0],
            dtype=image.dtype.name,
            tiled=True,
        ) as dst:
            dst.write(image)


def orthority_camera(sensor, frame):
    """Orthority's pinhole camera for our frame: position in UTM grid coordinates + ellipsoidal height, the
    rotation from its PATB camera axes (x right, y up, z back) to grid (E, N, up) axes."""
    from orthority.camera import PinholeCamera
    from orthority.param_io import _rotation_to_opk
    import pyproj

    from boresight.chain import ecef_from_det, projection_centre_ecef
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.conversions import ecef_from_ned

    centre = projection_centre_ecef(sensor, frame)[0]
    lat, lon, h = (float(a[0]) for a in ecef2geodetic(centre[None]))
    fwd = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32649", always_xy=True)
    x, y = fwd.transform(math.degrees(lon), math.degrees(lat))
    # grid axes vs east/north at the camera (conformal: a rotation by the meridian convergence)
    e = 1e-6
    xe, ye = fwd.transform(math.degrees(lon + e), math.degrees(lat))
    xn, yn = fwd.transform(math.degrees(lon), math.degrees(lat + e))
    je = np.array([xe - x, ye - y])
    jn = np.array([xn - x, yn - y])
    je /= np.linalg.norm(je)
    jn /= np.linalg.norm(jn)
    grid_from_en = np.column_stack([je, jn])
    enu_from_ecef = ecef_from_ned(lat, lon).T[[1, 0, 2]] * np.array([[1], [1], [-1]])
    r = np.eye(3)
    r[:2, :2] = grid_from_en
    world_from_cv = r @ enu_from_ecef @ ecef_from_det(sensor, frame)[0]
    world_from_patb = world_from_cv @ np.diag([1.0, -1.0, -1.0])
    cam = sensor.camera
    f_norm = cam.f_u_px / max(cam.width_px, cam.height_px)
    return PinholeCamera(
        (cam.width_px, cam.height_px), f_norm, xyz=(x, y, h), opk=_rotation_to_opk(world_from_patb)
    )


def run_orthority(sensor, frame, image_path, dem_path, res, out, product=False):
    from orthority.ortho import Ortho

    camera = orthority_camera(sensor, frame)
    t0 = time.perf_counter()
    o = Ortho(image_path, dem_path, camera, crs="EPSG:32649")
    o.process(
        out,
        resolution=(res, res),
        interp="bilinear",
        dem_interp="bilinear",
        compress="deflate",
        build_ovw=product,
        driver="cog" if product else "gtiff",
        overwrite=True,
        dtype=None,
    )
    return time.perf_counter() - t0


def gcps_for(sensor, frame, dem, n=33):
    from rasterio.control import GroundControlPoint

    cam = sensor.camera
    uu, vv = np.meshgrid(np.linspace(0, cam.width_px - 1, n), np.linspace(0, cam.height_px - 1, n))
    f = frame.with_pixels(uu.ravel(), vv.ravel())
    loc = bs.locate(sensor, f, dem=dem, refraction=bs.STANDARD)
    ok = loc.status == st.OK
    d = np.degrees
    return [
        GroundControlPoint(row=v + 0.5, col=u + 0.5, x=d(lo), y=d(la), z=h)
        for u, v, la, lo, h in zip(
            uu.ravel()[ok], vv.ravel()[ok], loc.lat[ok], loc.lon[ok], loc.h[ok]
        )
    ]


def run_gdal(image, gcps, grid):
    from rasterio.crs import CRS
    import rasterio.warp

    dst = np.zeros((image.shape[0], grid.height, grid.width), dtype=image.dtype)
    t0 = time.perf_counter()
    rasterio.warp.reproject(
        image,
        dst,
        gcps=gcps,
        src_crs=CRS.from_epsg(4326),
        dst_crs=grid.crs,
        dst_transform=grid.transform,
        resampling=rasterio.warp.Resampling.bilinear,
        SRC_METHOD="GCP_TPS",
        num_threads=2,
        dst_nodata=0,
    )
    return time.perf_counter() - t0, dst


def peer_errors(sensor, frame, dem, grid_uv, uv_ortho, label):
    """Max/median error (px, m) of an ortho of the (u, v) image against the exact inverse."""
    import pyproj

    t = grid_uv.transform
    r, c = np.mgrid[0 : grid_uv.height, 0 : grid_uv.width]
    tr = pyproj.Transformer.from_crs(grid_uv.crs, "EPSG:4326", always_xy=True)
    lon, lat = tr.transform((t.c + t.a * (c + 0.5)).ravel(), (t.f + t.e * (r + 0.5)).ravel())
    lat, lon = np.radians(lat), np.radians(lon)
    h, hs = dem.height(lat, lon)
    p = bs.project(sensor, frame, lat, lon, h, refraction=bs.STANDARD, dem=dem)
    u_o, v_o = uv_ortho[0].ravel(), uv_ortho[1].ravel()
    have = np.isfinite(u_o) & np.isfinite(v_o) & (u_o != 0) & (hs == st.OK) & np.isfinite(p.u)
    err_px = np.hypot(u_o - p.u, v_o - p.v)[have]
    gsd = pixel_gsd(sensor, frame, *sensor.camera.centre_px, dem=dem, refraction=bs.STANDARD)
    occluded_filled = np.mean(p.status[have] == st.OCCLUDED)
    print(
        f"  {label}: {have.sum():,} pixels with data; image position error vs the exact inverse: median "
        f"{np.median(err_px):.3g} px, p95 {np.percentile(err_px, 95):.3g} px, max {err_px.max():.3g} px "
        f"(≈ {np.median(err_px) * gsd:.3g} m median on the ground at the centre GSD); {occluded_filled:.2%} of "
        "its pixels are ground the terrain hides from the camera, filled anyway"
    )


def big(size: int, out: str):
    dem, sensor, frame = scene(size)
    image = np.random.default_rng(0).integers(0, 255, (3, size, size), dtype=np.uint8)
    grid = centre_grid(sensor, frame, dem, 16384, scale=0.25)
    t, counts = run_boresight(sensor, frame, image, grid, dem, out=out)
    print(f"{t:.1f} {counts[1]} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument(
        "--uv-size", type=int, default=1024, help="frame and grid size of the accuracy runs"
    )
    ap.add_argument("--big", action="store_true")
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--child-big", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_big:
        big(args.size, args.child_big)
        return
    n = args.size
    dem, sensor, frame = scene(n)
    print(
        f"DEM {dem.h.shape[0]}×{dem.h.shape[1]} posts at 30 m, relief {dem.envelope[1] - dem.envelope[0]:.0f} m; "
        f"frame {n}×{n} px at 75° off nadir from 10 km"
    )
    image = np.random.default_rng(0).integers(0, 255, (3, n, n), dtype=np.uint8)
    grid = centre_grid(sensor, frame, dem, n)
    print(f"output grid {grid.width}×{grid.height} at {grid.resolution[0]} m ({grid.crs})")
    # compile outside the timing
    run_boresight(sensor, frame, image, OrthoGrid(grid.crs, grid.transform, 64, 64), dem)
    tmp = tempfile.mkdtemp(prefix="bench_ortho-")
    times = []
    for _ in range(3):
        t, counts = run_boresight(sensor, frame, image, grid, dem)
        times.append(t)
    t_b = min(times)
    npx = grid.width * grid.height
    print(
        f"\nboresight ortho_blocks (occlusion + refraction, bilinear): best {t_b:.2f} s of 3 "
        f"({', '.join(f'{x:.2f}' for x in times)}), {npx / t_b / 1e6:.2f} M px/s; statuses "
        + ", ".join(
            f"{bs.orthorectify.STATUS_NAMES[k]} {c / npx:.1%}" for k, c in enumerate(counts) if c
        )
    )
    t_exact, _ = run_boresight(sensor, frame, image, grid, dem, occlusion="exact")
    print(
        f"boresight with occlusion='exact' (every visible pixel marched): {t_exact:.2f} s, "
        f"{npx / t_exact / 1e6:.2f} M px/s ({t_exact / t_b:.1f}× the sampled default)"
    )
    t_cog, _ = run_boresight(sensor, frame, image, grid, dem, out=os.path.join(tmp, "b.tif"))
    print(
        f"boresight the whole COG product (write_cog: stage GeoTIFF → COG, DEFLATE, overviews): {t_cog:.2f} s; "
        f"peak RSS so far {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB"
    )
    if not args.no_peers:
        dem_path = os.path.join(tmp, "dem.tif")
        img_path = os.path.join(tmp, "img.tif")
        write_dem_tif(dem, dem_path)
        grid_dem = os.path.join(tmp, "dem_grid.tif")
        write_dem_on_grid(dem_path, grid, grid_dem)
        write_image(image, img_path)
        try:
            # best of 3, as boresight's figure is: a single run of it varied 1.0–1.8 s on this machine
            t_os = [
                run_orthority(
                    sensor,
                    frame,
                    img_path,
                    grid_dem,
                    grid.resolution[0],
                    os.path.join(tmp, "o.tif"),
                )
                for _ in range(3)
            ]
            t_o = min(t_os)
            t_op = run_orthority(
                sensor,
                frame,
                img_path,
                grid_dem,
                grid.resolution[0],
                os.path.join(tmp, "op.tif"),
                product=True,
            )
            import rasterio

            with rasterio.open(os.path.join(tmp, "o.tif")) as src:
                n_o = src.width * src.height
                print(
                    f"Orthority 0.7 (no occlusion, no refraction, flat Earth in UTM), the DEM cut to the grid: "
                    f"best {t_o:.2f} s of 3 ({', '.join(f'{x:.2f}' for x in t_os)}) for {src.width}×{src.height} px at {src.res[0]:.3g} m, {n_o / t_o / 1e6:.2f} M px/s"
                )
            print(
                f"  Orthority writing a COG with overviews (driver='cog'): {t_op:.2f} s, {n_o / t_op / 1e6:.2f} M px/s"
            )
            print(
                f"  ratio boresight / Orthority throughput per output pixel: ortho without writing (boresight's arrays "
                f"vs Orthority's GeoTIFF) {(npx / t_b) / (n_o / t_o):.2f}×, COG product vs COG "
                f"product {(npx / t_cog) / (n_o / t_op):.2f}×"
            )
        except ImportError:
            print("Orthority not installed (pip install 'boresight[bench]'): skipped")
        gcps = gcps_for(sensor, frame, dem)
        t_g, _ = run_gdal(image, gcps, grid)
        print(
            f"GDAL warp, thin-plate spline on {len(gcps)} GCPs (no occlusion, no refraction): {t_g:.2f} s, "
            f"{npx / t_g / 1e6:.2f} M px/s; ratio boresight / GDAL {(npx / t_b) / (npx / t_g):.1f}× (arrays)"
        )

        # accuracy of the peers on a (u, v) image
        m = args.uv_size
        dem_s, sensor_s, frame_s = (
            dem,
            bs.SensorModel(
                bs.Camera.from_focal_mm(m, m, 300.0 * m / 4096, 7.5 * 4096 / 4096), "roll-pitch"
            ),
            frame,
        )
        uu, vv = np.meshgrid(np.arange(m, dtype=np.float32), np.arange(m, dtype=np.float32))
        uv = np.stack([uu, vv])
        grid_s = centre_grid(sensor_s, frame_s, dem_s, m)
        print(
            f"\naccuracy on a {m}×{m} (u, v) frame, same pose, grid {m}×{m} at {grid_s.resolution[0]} m:"
        )
        from boresight.orthorectify import ortho

        o = ortho(sensor_s, frame_s, uv, dem=dem_s, grid=grid_s, refraction=bs.STANDARD)
        peer_errors(sensor_s, frame_s, dem_s, grid_s, np.where(o.mask, o.data, np.nan), "boresight")
        uv_path = os.path.join(tmp, "uv.tif")
        write_image(uv, uv_path)
        try:
            uv_dem = os.path.join(tmp, "dem_uv.tif")
            write_dem_on_grid(dem_path, grid_s, uv_dem)
            run_orthority(
                sensor_s,
                frame_s,
                uv_path,
                uv_dem,
                grid_s.resolution[0],
                os.path.join(tmp, "uv_o.tif"),
            )
            import rasterio
            from rasterio.warp import Resampling, reproject

            with rasterio.open(os.path.join(tmp, "uv_o.tif")) as src:
                on_grid = np.full((2, m, m), np.nan, dtype=np.float32)
                reproject(
                    src.read(),
                    on_grid,
                    src_transform=src.transform,
                    src_crs=src.crs,
                    dst_transform=grid_s.transform,
                    dst_crs=grid_s.crs,
                    resampling=Resampling.nearest,
                    src_nodata=src.nodata,
                    dst_nodata=np.nan,
                )
            # Orthority samples pixel centres at integer + 0.5 (OpenCV remap on corner-based coordinates)
            peer_errors(sensor_s, frame_s, dem_s, grid_s, on_grid, "Orthority")
        except ImportError:
            pass
        _, warped = run_gdal(uv, gcps_for(sensor_s, frame_s, dem_s), grid_s)
        peer_errors(
            sensor_s, frame_s, dem_s, grid_s, np.where(warped == 0, np.nan, warped), "GDAL TPS warp"
        )
    if args.big:
        out = os.path.join(tmp, "big.tif")
        r = subprocess.run(
            [sys.executable, __file__, "--size", str(n), "--child-big", out],
            capture_output=True,
            text=True,
            check=True,
        )
        t_big, vis, rss = r.stdout.split()[-3:]
        print(
            f"\n16384×16384 COG (4× finer grid, same frame): {float(t_big):.1f} s, peak RSS {rss} MiB "
            f"(requirement ≤ 2048), file {os.path.getsize(out) / 2**20:.0f} MiB"
        )


if __name__ == "__main__":
    main()
