"""docs/ortho-figure.png: an oblique frame at 80° off nadir over 2 km relief, and its true ortho with the
occlusion mask.

The frame is rendered with the forward model (every pixel located on the DEM by first hit, refraction on) from
a ground texture: a 200 m checkerboard shaded by the terrain's hillshade.  The ortho maps it back; ground the
ridges hide from the camera is shown in red, ground outside the image in grey.

Run:  python benchmarks/ortho_figure.py [-o docs/ortho-figure.png] [--size 768]
"""

from __future__ import annotations

import argparse

import numpy as np

import boresight as bs
from boresight import status as st
from boresight.orthorectify import ortho
from boresight.simulate.terrain import fractal_dem
from boresight.terrain.dem import dem_slope


def texture(lat, lon, dem, crs_fwd):
    x, y = crs_fwd.transform(np.degrees(lon), np.degrees(lat))
    x, y = np.asarray(x), np.asarray(y)
    checker = ((np.floor(x / 200.0) + np.floor(y / 200.0)) % 2).astype(float)
    gx, gy = dem_slope(dem, lat, lon).T
    # hillshade, sun from the north-west 45° up
    nx, ny, nz = -gx, -gy, np.ones_like(gx)
    norm = np.sqrt(nx**2 + ny**2 + nz**2)
    sun = np.array([-0.5, 0.5, 0.7071])
    shade = np.clip((nx * sun[0] + ny * sun[1] + nz * sun[2]) / norm, 0, 1)
    return (0.35 + 0.65 * shade) * (0.55 + 0.45 * checker)


def main():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyproj

    ap = argparse.ArgumentParser()
    ap.add_argument("-o", "--output", default="docs/ortho-figure.png")
    ap.add_argument("--size", type=int, default=768)
    args = ap.parse_args()
    n = args.size
    dem = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=80.0, post_m=30.0, relief_m=2000.0, seed=3
    )
    sensor = bs.SensorModel(
        bs.Camera.from_focal_mm(n, n, 300.0 * n / 4096 * 2, 7.5 * 2), "roll-pitch"
    )
    lat0 = 34.0 + 40.0 / 111.32
    lon0 = 108.0 + 5.0 / (111.32 * np.cos(np.radians(34.0)))
    frame = bs.Frames.from_degrees(lat0, lon0, 7_000.0, 0.0, 0.0, 0.0, [-80.0, 0.0], 0.0, 0.0)
    uu, vv = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    f = frame.with_pixels(uu.ravel(), vv.ravel())
    loc = bs.locate(sensor, f, dem=dem, refraction=bs.STANDARD)
    fwd = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32649", always_xy=True)
    hit = loc.status == st.OK
    img = np.full(n * n, 0.85)  # sky
    img[hit] = texture(loc.lat[hit], loc.lon[hit], dem, fwd)
    img = img.reshape(1, n, n).astype(np.float32)
    o = ortho(sensor, frame, img, dem=dem, refraction=bs.STANDARD, crs="EPSG:32649")
    rgb = np.repeat(np.clip(np.nan_to_num(o.data[0]), 0, 1)[..., None], 3, axis=-1)
    rgb[o.status == 2] = (0.85, 0.15, 0.15)
    rgb[(o.status != 1) & (o.status != 2)] = (0.75, 0.75, 0.75)
    counts = np.bincount(o.status.ravel(), minlength=6)
    t = o.grid.transform
    extent = [0, o.grid.width * t.a / 1000, 0, o.grid.height * -t.e / 1000]
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1, 1.9]})
    ax[0].imshow(img[0], cmap="gray", vmin=0, vmax=1)
    ax[0].set_title(f"oblique frame, 80° off nadir from 7 km ({n}×{n} px)")
    ax[0].set_xticks([])
    ax[0].set_yticks([])
    ax[1].imshow(rgb, extent=extent, interpolation="nearest")
    ax[1].set_title(
        f"true ortho ({o.grid.width}×{o.grid.height} at {t.a:g} m, {o.grid.crs}): red = hidden by terrain "
        f"({counts[2] / max(counts[1] + counts[2], 1):.0%} of the footprint), grey = not in the image",
        fontsize=9,
    )
    ax[1].set_xlabel("km east")
    ax[1].set_ylabel("km north")
    fig.tight_layout()
    from boresight.io.atomic import atomic_path

    with atomic_path(args.output) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    print(f"{args.output}: visible {counts[1]:,} px, occluded {counts[2]:,} px")


if __name__ == "__main__":
    main()
