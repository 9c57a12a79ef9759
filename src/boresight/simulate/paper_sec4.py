"""The paper's §4 simulation (docs/model.md §11 ``paper-sec4``): one GCP imaged K times, five residuals to recover.

GCP 33.980849° N, 107.523239° E, 3132.10 m; true residuals (δy, δp, δr, δα, δβ) =
(0.030°, −0.015°, 0.012°, 0.010°, −0.020°).  Camera positions are spread all
around the GCP at 25–40 km horizontal distance and 8–10 km altitude; each
aircraft flies with the GCP abeam (±40°), so the headings cover the compass;
pitch and roll vary by ±3°.  The gimbal is pointed at the GCP with the
*nominal* model (no residuals), the pixel is computed by the inverse model
with the *true* one, and measurement noise is added.  The paper does not
state its noise; the default here is issue #4's: attitude 0.005°, gimbal
0.002°, pixel 0.5 px, position 0.1 m (1σ).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight import status as st
from boresight.calibrate.observations import Observations
from boresight.camera import Camera
from boresight.defaults import REFRACTION, atmosphere
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geolocate import project
from boresight.sensor import Frames, Noise, SensorModel
from boresight.simulate.oblique import point_gimbal

__all__ = [
    "GCP_DEG",
    "TRUE_RESIDUALS_DEG",
    "PAPER_ESTIMATES_DEG",
    "PAPER_QUOTED_ERRORS_DEG",
    "DEFAULT_NOISE",
    "PaperSec4",
    "paper_sec4_camera",
    "paper_sec4",
]

GCP_DEG = (33.980849, 107.523239, 3132.10)
TRUE_RESIDUALS_DEG = {
    "attitude_bias": [0.030, -0.015, 0.012],
    "gimbal_misalignment": [0.010, -0.020],
}
PAPER_ESTIMATES_DEG = [0.0312, -0.0156, 0.0111, 0.0100, -0.0196]
PAPER_QUOTED_ERRORS_DEG = [0.0013, -0.0003, 0.0010, 0.0000, -0.0003]
DEFAULT_NOISE = Noise(
    position_m=(0.1, 0.1, 0.1),
    attitude_rad=(math.radians(0.005),) * 3,
    gimbal_rad=(math.radians(0.002),) * 2,
    pixel_px=0.5,
)


def paper_sec4_camera() -> Camera:
    """4096 × 4096, 7.5 µm pixels, 300 mm focal length (40 000 px; IFOV 25 µrad)."""
    return Camera.from_focal_mm(4096, 4096, 300.0, 7.5)


@dataclass(frozen=True)
class PaperSec4:
    """The simulated observations and the truth they were made from."""

    sensor_true: SensorModel
    sensor_nominal: SensorModel
    observations: Observations
    blunder: np.ndarray  # (K,) bool: observations replaced by blunders


def paper_sec4(
    n: int = 5000,
    seed: int = 1,
    noise: Noise = DEFAULT_NOISE,
    blunder_fraction: float = 0.0,
    blunder_px: float = 50.0,
    headings: str = "all",
    camera: Camera | None = None,
    refraction=REFRACTION,
) -> PaperSec4:
    """Simulate *n* observations of the paper's GCP.

    Parameters
    ----------
    blunder_fraction : float
        Fraction of observations whose pixel is moved by *blunder_px* in a random direction (a wrong
        GCP identification).
    headings : {"all", "single"}
        ``single`` puts every camera on one side of the GCP flying one heading (±5°): the degenerate
        geometry the diagnostics must warn about.
    refraction : boresight.refraction.Atmosphere or None
        Make the pixels through this atmosphere (the paper's simulation has none; the CLI uses US-76,
        as do its locate and calibrate defaults).
    """
    refraction = atmosphere(refraction)
    rng = np.random.default_rng(seed)
    nominal = SensorModel(camera or paper_sec4_camera(), "roll-pitch", noise=noise)
    true = nominal.with_values_deg(**TRUE_RESIDUALS_DEG)
    lat_g, lon_g, h_g = math.radians(GCP_DEG[0]), math.radians(GCP_DEG[1]), GCP_DEG[2]
    gcp = geodetic2ecef(lat_g, lon_g, h_g)
    kept: list[dict] = []
    while sum(len(k["u"]) for k in kept) < n:
        m = 2 * n
        if headings == "single":
            bearing = np.radians(rng.uniform(-5.0, 5.0, m))  # cameras south of the GCP...
            heading = bearing + np.pi / 2 + np.radians(rng.uniform(-5.0, 5.0, m))
        else:
            bearing = rng.uniform(-np.pi, np.pi, m)
            heading = (
                bearing
                + rng.choice([-1.0, 1.0], m) * np.pi / 2
                + np.radians(rng.uniform(-40, 40, m))
            )
        dist = rng.uniform(25e3, 40e3, m)
        alt = rng.uniform(8000.0, 10000.0, m)
        # camera position: from the GCP, go `dist` towards bearing + π (the camera looks at bearing)
        ned = np.stack([-dist * np.cos(bearing), -dist * np.sin(bearing), np.zeros(m)], axis=1)
        p = gcp + (ecef_from_ned(lat_g, lon_g) @ ned[..., None])[..., 0]
        lat_c, lon_c, _ = ecef2geodetic(p)
        yaw = np.angle(np.exp(1j * heading))
        pitch = np.radians(rng.uniform(-3.0, 3.0, m))
        roll = np.radians(rng.uniform(-3.0, 3.0, m))
        gimbal = point_gimbal(
            nominal, lat_c, lon_c, alt, yaw, pitch, roll, np.broadcast_to(gcp, (m, 3))
        )
        exact = Frames(lat_c, lon_c, alt, yaw, pitch, roll, gimbal, np.zeros(m), np.zeros(m))
        pix = project(true, exact, lat_g, lon_g, h_g, refraction=refraction)
        ok = pix.status == st.OK
        pos_err = rng.normal(0.0, 1.0, (m, 3)) * np.asarray(noise.position_m)
        antenna = (
            geodetic2ecef(lat_c, lon_c, alt)
            + (ecef_from_ned(lat_c, lon_c) @ pos_err[..., None])[..., 0]
        )
        lat_m, lon_m, h_m = ecef2geodetic(antenna)
        att = rng.normal(0.0, 1.0, (m, 3)) * np.asarray(noise.attitude_rad)
        gim = rng.normal(0.0, 1.0, (m, 2)) * np.asarray(noise.gimbal_rad)
        px = rng.normal(0.0, noise.pixel_px, (m, 2))
        kept.append(
            dict(
                lat=lat_m[ok],
                lon=lon_m[ok],
                h=h_m[ok],
                yaw=(yaw + att[:, 0])[ok],
                pitch=(pitch + att[:, 1])[ok],
                roll=(roll + att[:, 2])[ok],
                gimbal=(gimbal + np.c_[gim, np.zeros(m)])[ok],
                u=(pix.u + px[:, 0])[ok],
                v=(pix.v + px[:, 1])[ok],
            )
        )
    cat = {k: np.concatenate([d[k] for d in kept])[:n] for k in kept[0]}
    blunder = np.zeros(n, dtype=bool)
    if blunder_fraction > 0:
        idx = rng.choice(n, int(round(blunder_fraction * n)), replace=False)
        blunder[idx] = True
        ang = rng.uniform(0, 2 * np.pi, idx.size)
        cat["u"][idx] += blunder_px * np.cos(ang)
        cat["v"][idx] += blunder_px * np.sin(ang)
    frames = Frames(
        cat["lat"],
        cat["lon"],
        cat["h"],
        cat["yaw"],
        cat["pitch"],
        cat["roll"],
        cat["gimbal"],
        cat["u"],
        cat["v"],
    )
    obs = Observations(frames, np.full(n, lat_g), np.full(n, lon_g), np.full(n, h_g))
    return PaperSec4(true, nominal, obs, blunder)
