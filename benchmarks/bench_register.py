"""Benchmark: registration of oblique frames against a reference orthoimage and DEM (issue 44).

The scene of tests/test_register.py, on real data: the Landsat 5 TM crop (band 3, public domain) draped over
the SRTM DTED1 tile of São Tomé (georeferenced onto it: not the same place), frames at ≈ 45 km, 77° off
nadir, from three looks (side, forward, aft), shot through a boresight error of (0.05, −0.08, 0.03)° under
the Landsat scene's sun with haze, blur and noise; registered through the nominal sensor against a reference
DEM smoothed and noisy (13.7 m RMS from the truth) and a reference ortho lit by another sun.

Per frame size (640 × 480 and 1920 × 1080, the same 3° field of view) it prints: seconds per registered frame
(the predicted view's rendering and the matching apart), SIFT matches and homography inliers, pseudo-GCPs,
then the boresight `calibrate` recovers from the three frames, its error and its σ.

Peers: none does this — no open tool registers oblique video to a reference ortho through a DEM.  The
design's alternative, SIFT straight against the nadir ortho (``match_direct``), is timed and scored too.

Run:  python benchmarks/bench_register.py [--data ../shared/data] [--sizes 640x480,1920x1080]
"""

from __future__ import annotations

import argparse
import io
import os
from pathlib import Path
import time

import numpy as np

TRUE_DEG = np.array([0.05, -0.08, 0.03])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = os.environ.get(
        "BORESIGHT_SHARED_DATA", str(Path(__file__).resolve().parents[2] / "shared/data")
    )
    ap.add_argument("--data", default=default)
    ap.add_argument("--sizes", default="640x480,1920x1080")
    args = ap.parse_args()

    from boresight.calibrate import estimate_nonlinear
    from boresight.io.observations_csv import read_observations_csv
    from boresight.register import bin_image, match_frame, register_frames, render, working_step
    from boresight.register.match import MatchOptions, match_direct
    from boresight.sensor import Noise, SensorModel, concat_frames
    from boresight.simulate.registration import (
        LOOKS,
        frame_at,
        frame_look,
        reference_of,
        registration_scene,
        scene_camera,
    )

    t = time.perf_counter()
    scene = registration_scene(args.data, smooth_posts=1.0, noise_m=3.0)
    ref = reference_of(scene)
    print(
        f"scene: {time.perf_counter() - t:.2f} s (DEM window, reference DEM σ {scene.dem_reference.sigma_h:.1f} m)"
    )
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        cam = scene_camera(w, h, 3.0)
        zero = Noise(position_m=(0, 0, 0), attitude_rad=(0, 0, 0), gimbal_rad=(0, 0), pixel_px=0.3)
        nominal = SensorModel(cam, noise=zero)
        true = nominal.with_values_deg(boresight=list(TRUE_DEG))
        frames, images = [], []
        for k, (az, rel) in enumerate(LOOKS):
            f, _ = frame_at(scene, nominal, az, relative_az_deg=rel)
            frames.append(f)
            images.append(
                render(true, f, scene.albedo[3], scene.dem_true, look=frame_look(k)).image
            )
        frames = concat_frames(frames)
        # the parts of one frame's registration, timed apart (the first frame warms the kernels)
        step = working_step(w, MatchOptions().work_px)
        render(nominal, frames.take([0]), ref, scene.dem_reference, step=step)
        t_render, t_match = [], []
        for k in range(len(LOOKS)):
            t0 = time.perf_counter()
            view = render(nominal, frames.take([k]), ref, scene.dem_reference, step=step)
            t1 = time.perf_counter()
            match_frame(bin_image(images[k].astype(np.float64), step), view)
            t2 = time.perf_counter()
            t_render.append(t1 - t0)
            t_match.append(t2 - t1)
        t0 = time.perf_counter()
        reg = register_frames(nominal, frames, images, ref, scene.dem_reference)
        total = time.perf_counter() - t0
        print(f"\n{w} × {h} (matched at 1/{step}): {total / len(LOOKS):.2f} s per frame (predicted view "
              f"{np.median(t_render):.2f} s, matching {np.median(t_match):.2f} s; median of {len(LOOKS)})")  # fmt: skip
        for _, r in reg.report.iterrows():
            print(f"  frame {r['frame']}: {r['status']:<15} SIFT {r['n_features']:>4} matches, "
                  f"{r['n_inliers']:>4} of {r['n_gated']:>4} on the homography, {r['n_observations']:>4} "
                  f"pseudo-GCPs of {r['n_tiles_tried']:>4} tiles, χ² {r['chi2_dof']:.2f}")  # fmt: skip
        if reg.registered:
            obs, _, _ = read_observations_csv(
                io.StringIO(reg.observations.to_csv(index=False)), nominal
            )
            cal = estimate_nonlinear(nominal, obs, ["boresight"])
            err = np.degrees(cal.estimate) - TRUE_DEG
            sig = np.degrees(cal.fit.sigma)
            print(f"  boresight error after calibrate: {np.array2string(err, precision=4)}° "
                  f"(σ {np.array2string(sig, precision=4)}°, {np.max(np.abs(err) / sig):.2f}σ at most, "
                  f"reduced χ² {cal.fit.chi2_reduced:.2f})")  # fmt: skip
        t0 = time.perf_counter()
        n, inl, _ = match_direct(images[0], ref.data[0])
        print(f"  direct SIFT against the nadir ortho (the alternative): {n} matches, {inl} inliers, "
              f"{time.perf_counter() - t0:.2f} s")  # fmt: skip
    print(f"\n(one pixel is {3.0 / 640:.4f}° at 640 px, {3.0 / 1920:.4f}° at 1920 px)")


if __name__ == "__main__":
    main()
