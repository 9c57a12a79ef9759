"""A long-range, high-obliquity imaging scenario and what each correction is worth.

Used by ``boresight demo``.  An aircraft at 8–10 km flies several headings;
a roll-pitch camera (the paper's) is pointed by its gimbal at targets 25–60
km away, 70–85° off nadir, on terrain 0–2500 m high.  The camera has a
stated budget of installation errors.  The pixel of each target is computed
by the *inverse* model (:func:`boresight.geolocate.project`) with the true
sensor and then measurement noise is added to the POS, attitude, gimbal and
pixel readings, so locating it again is an honest test.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight import status as st
from boresight.accuracy import ErrorSummary, position_errors, summarize
from boresight.chain import ned_from_body
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geolocate import locate, project
from boresight.rotation import ypr
from boresight.sensor import Camera, Frames, Noise, SensorModel

__all__ = ["DEMO_ERRORS_FILE_UNITS", "demo_camera", "ObliqueScenario", "point_gimbal", "oblique_scenario",
           "correction_table"]

#: The installation-error budget of the demo camera, in file units
#: (px, ppm, m, deg).  Sized like the paper's flight test: ≈ 400 m uncorrected at 25–60 km.
DEMO_ERRORS_FILE_UNITS = {
    "principal_point": [140.0, 105.0],
    "lever_arm": [0.4, 0.2, -1.5],
    "boresight": [0.07, -0.045, 0.035],
    "attitude_bias": [0.035, -0.018, 0.014],
    "gimbal_misalignment": [0.035, -0.058],
}

# Which rows of the correction table apply which parameters (cumulative), as in the paper's Fig. 6.
_STAGES = (
    ("no correction", ()),
    ("+ detector (principal point)", ("principal_point",)),
    ("+ POS (lever arm, boresight, attitude bias)", ("principal_point", "lever_arm", "boresight", "attitude_bias")),
    ("+ gimbal axes (all known: noise floor)", tuple(DEMO_ERRORS_FILE_UNITS)),
)


def demo_camera() -> Camera:
    """A long-focal-length reconnaissance camera: 4096 × 4096, 7.5 µm pixels, 1.0 m focal length."""
    return Camera.from_focal_mm(4096, 4096, 1000.0, 7.5)


def point_gimbal(sensor_known: SensorModel, lat, lon, h, yaw, pitch, roll, target_ecef) -> np.ndarray:
    """Roll-pitch gimbal angles (α, β) that point the LOS at a target, using the *known* model.

    With ``housing_from_gimbal = Rx(α)·Ry(β)`` the LOS +Z_G is
    ``(sin β, −sin α cos β, cos α cos β)`` in the housing frame, so
    β = asin(d_x), α = atan2(−d_y, d_z).  Returns shape (N, 3) with ρ = 0.
    """
    centre = geodetic2ecef(lat, lon, h)
    d_ned = (np.swapaxes(ecef_from_ned(lat, lon), -1, -2) @ (target_ecef - centre)[..., None])[..., 0]
    ned_from_housing = ned_from_body(sensor_known, yaw, pitch, roll) @ ypr(*sensor_known.value("boresight"))
    d_h = (np.swapaxes(ned_from_housing, -1, -2) @ d_ned[..., None])[..., 0]
    d_h /= np.linalg.norm(d_h, axis=-1, keepdims=True)
    beta = np.arcsin(np.clip(d_h[:, 0], -1, 1))
    alpha = np.arctan2(-d_h[:, 1], d_h[:, 2])
    return np.stack([alpha, beta, np.zeros_like(alpha)], axis=1)


@dataclass(frozen=True)
class ObliqueScenario:
    """A simulated set of observations of targets with known coordinates.

    ``frames`` hold the *measured* (noisy) pose, gimbal and pixel of each
    target; ``lat, lon, h`` the truth (rad, rad, m).
    """

    sensor_true: SensorModel
    sensor_nominal: SensorModel
    frames: Frames
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    tilt: np.ndarray
    slant_range: np.ndarray


def oblique_scenario(n: int = 400, seed: int = 2026, noise: Noise | None = None,
                     range_km=(25.0, 60.0), tilt_deg=(70.0, 85.0)) -> ObliqueScenario:
    """Simulate *n* observations of distinct targets (see the module docstring).

    Targets are drawn around 34° N, 108° E (the paper's test area).  The
    aircraft altitude is 8–10 km; heading uniform; pitch and roll ±2°.  Each
    target sits at a random range and azimuth from the aircraft such that the
    LOS tilt lies in *tilt_deg*; targets that fall outside the image with the
    true errors are redrawn.
    """
    rng = np.random.default_rng(seed)
    noise = noise or Noise()
    nominal = SensorModel(demo_camera(), "roll-pitch", noise=noise)
    true = nominal.with_values_deg(**DEMO_ERRORS_FILE_UNITS)
    keep: list[dict] = []
    while sum(len(k["lat"]) for k in keep) < n:
        m = 2 * n
        lat_a = np.radians(34.0 + rng.uniform(-0.5, 0.5, m))
        lon_a = np.radians(108.0 + rng.uniform(-0.5, 0.5, m))
        h_a = rng.uniform(8000.0, 10000.0, m)
        yaw = rng.uniform(-np.pi, np.pi, m)
        pitch = np.radians(rng.uniform(-2.0, 2.0, m))
        roll = np.radians(rng.uniform(-2.0, 2.0, m))
        # target: look out sideways (±60° off the wing) with the wanted tilt, then find the ground
        h_t = rng.uniform(0.0, 2500.0, m)
        side = rng.choice([-1.0, 1.0], m)
        az = yaw + side * np.pi / 2 + np.radians(rng.uniform(-60.0, 60.0, m))
        tilt = np.radians(rng.uniform(*tilt_deg, m))
        los_ned = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], axis=1)
        centre = geodetic2ecef(lat_a, lon_a, h_a)
        los = (ecef_from_ned(lat_a, lon_a) @ los_ned[..., None])[..., 0]
        from boresight.terrain import intersect_height

        lat_t, lon_t, h_hit, rng_m, status = intersect_height(centre, los, h_t)
        ok = (status == st.OK) & (rng_m >= range_km[0] * 1e3) & (rng_m <= range_km[1] * 1e3)
        target = geodetic2ecef(lat_t, lon_t, h_hit)
        gimbal = point_gimbal(nominal, lat_a, lon_a, h_a, yaw, pitch, roll, target)
        exact = Frames(lat_a, lon_a, h_a, yaw, pitch, roll, gimbal, np.zeros(m), np.zeros(m))
        pix = project(true, exact, lat_t, lon_t, h_hit)
        ok &= pix.status == st.OK
        # measured = true + noise (what the POS, encoders and detector report)
        pos_err = rng.normal(0.0, 1.0, (m, 3)) * np.asarray(noise.position_m)
        antenna = geodetic2ecef(lat_a, lon_a, h_a) + (ecef_from_ned(lat_a, lon_a) @ pos_err[..., None])[..., 0]
        lat_m, lon_m, h_m = ecef2geodetic(antenna)
        att = rng.normal(0.0, 1.0, (m, 3)) * np.asarray(noise.attitude_rad)
        gim = rng.normal(0.0, 1.0, (m, 2)) * np.asarray(noise.gimbal_rad)
        px = rng.normal(0.0, noise.pixel_px, (m, 2))
        keep.append(dict(lat=lat_m[ok], lon=lon_m[ok], h=h_m[ok], yaw=(yaw + att[:, 0])[ok],
                         pitch=(pitch + att[:, 1])[ok], roll=(roll + att[:, 2])[ok],
                         gimbal=(gimbal + np.c_[gim, np.zeros(m)])[ok], u=(pix.u + px[:, 0])[ok],
                         v=(pix.v + px[:, 1])[ok], lat_t=lat_t[ok], lon_t=lon_t[ok], h_t=h_hit[ok],
                         tilt=tilt[ok], range=rng_m[ok]))
    cat = {k: np.concatenate([d[k] for d in keep])[:n] for k in keep[0]}
    frames = Frames(cat["lat"], cat["lon"], cat["h"], cat["yaw"], cat["pitch"], cat["roll"], cat["gimbal"],
                    cat["u"], cat["v"])
    return ObliqueScenario(true, nominal, frames, cat["lat_t"], cat["lon_t"], cat["h_t"], cat["tilt"], cat["range"])


def correction_table(scenario: ObliqueScenario) -> list[tuple[str, ErrorSummary]]:
    """Locate the scenario's targets with the corrections applied stage by stage (Fig. 6 of the paper).

    Each row locates every observation at the target's known height with a
    sensor model that knows the listed error parameters exactly; the last
    rows are the fully corrected model with the paper's eq. 2 surface, and
    the noise floor is the fully corrected row itself.
    """
    rows = []
    for label, names in _STAGES:
        sensor = scenario.sensor_nominal.with_values(**{k: scenario.sensor_true.value(k) for k in names})
        rows.append((label, _errors(sensor, scenario, "exact")))
    rows.append(("all corrected, paper's eq. 2 surface", _errors(scenario.sensor_true, scenario, "paper")))
    return rows


def _errors(sensor: SensorModel, scenario: ObliqueScenario, method: str) -> ErrorSummary:
    loc = locate(sensor, scenario.frames, scenario.h, method=method)
    horiz, _ = position_errors(scenario.lat, scenario.lon, scenario.h, loc.lat, loc.lon, loc.h)
    return summarize(np.where(loc.ok, horiz, np.nan))
