"""The multi-look scenario (issue 15, ``boresight simulate multilook``): targets seen 12 times along a 70 km
transit at 50 km stand-off; triangulated in space vs located single-look on a DEM with 8 m of error."""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geolocate import project
from boresight.refraction import STANDARD
from boresight.sensor import Frames, Noise, SensorModel
from boresight.simulate.oblique import demo_camera, point_gimbal
from boresight.simulate.terrain import fractal_dem
from boresight.terrain import dem_from_array

__all__ = ["MultilookScenario", "multilook_scenario"]

CENTRE = (34.0, 108.0)


@dataclass
class MultilookScenario:
    sensor: SensorModel
    frames: Frames  # one row per look, the target's pixel in it
    target_id: np.ndarray  # per look
    truth_lat: np.ndarray  # per target (rad)
    truth_lon: np.ndarray
    truth_h: np.ndarray
    dem_true: object
    dem_survey: object  # the DEM a user has: the truth + 8 m (1σ) of smooth error
    refraction: object


def multilook_scenario(
    n_targets: int = 200,
    looks: int = 12,
    seed: int = 1,
    transit_km: float = 70.0,
    standoff_km: float = 50.0,
    altitude_m: float = 8000.0,
    pixel_px: float = 0.5,
    attitude_deg: float = 0.005,
    dem_error_m: float = 8.0,
    refraction=STANDARD,
) -> MultilookScenario:
    """Targets within ±4 km of a point 50 km south of the middle of an eastbound transit; each seen from
    *looks* points evenly spread along it, with independent pixel and attitude noise per look."""
    rng = np.random.default_rng(seed)
    noise = Noise(
        position_m=(0.1, 0.1, 0.2),
        attitude_rad=(math.radians(attitude_deg),) * 3,
        gimbal_rad=(math.radians(0.001),) * 2,
        pixel_px=pixel_px,
    )
    sensor = SensorModel(demo_camera(), "roll-pitch", noise=noise)
    dem_true = fractal_dem(
        lat0_deg=CENTRE[0] - 0.25,
        lon0_deg=CENTRE[1] - 0.25,
        size_km=50.0,
        post_m=30.0,
        relief_m=1000.0,
        seed=seed,
    )
    # the survey DEM: smooth error of dem_error_m (1σ) over a few hundred metres
    from scipy.ndimage import gaussian_filter

    err = gaussian_filter(rng.standard_normal(dem_true.h.shape), 6.0)
    err *= dem_error_m / err.std()
    d = math.degrees
    dem_survey = dem_from_array(
        dem_true.h + err,
        d(dem_true.lat0),
        d(dem_true.lon0),
        d(dem_true.dlat),
        d(dem_true.dlon),
        datum="ellipsoid",
        name=f"survey DEM (truth + {dem_error_m:g} m)",
        sigma_h=dem_error_m,
    )
    lat_c, lon_c = math.radians(CENTRE[0]), math.radians(CENTRE[1])
    c0 = geodetic2ecef(np.array([lat_c]), np.array([lon_c]), np.array([0.0]))[0]
    e0 = ecef_from_ned(lat_c, lon_c)
    # the transit: eastbound, standoff north of the targets
    along = np.linspace(-transit_km / 2, transit_km / 2, looks) * 1000.0
    a_lat, a_lon, _ = ecef2geodetic(
        c0 + (e0 @ np.stack([np.full(looks, standoff_km * 1000.0), along, np.zeros(looks)])).T
    )
    # candidate targets; kept: those every point of the transit sees (the terrain hides many)
    m = 8 * n_targets
    tn, te = rng.uniform(-4000, 4000, (2, m))
    p = c0 + (e0 @ np.stack([tn, te, np.zeros(m)])).T
    c_lat, c_lon, _ = ecef2geodetic(p)
    c_h, _ = dem_true.height(c_lat, c_lon)
    k_t = np.repeat(np.arange(m), looks)
    k_a = np.tile(np.arange(looks), m)
    lat, lon = a_lat[k_a], a_lon[k_a]
    h = np.full(k_t.size, altitude_m)
    yaw = np.full(k_t.size, math.pi / 2) + np.radians(rng.normal(0, 1.0, k_t.size))
    pitch = np.radians(rng.normal(2.0, 0.5, k_t.size))
    roll = np.radians(rng.normal(0.0, 1.0, k_t.size))
    gimbal = point_gimbal(
        sensor, lat, lon, h, yaw, pitch, roll, geodetic2ecef(c_lat, c_lon, c_h)[k_t]
    )
    # aim a little off the target (trackers are not perfect) so that pixels spread over the image
    gimbal[:, :2] += np.radians(rng.normal(0, 0.05, (k_t.size, 2)))
    f_true = Frames(lat, lon, h, yaw, pitch, roll, gimbal, 0.0, 0.0)
    px = project(
        sensor, f_true, c_lat[k_t], c_lon[k_t], c_h[k_t], refraction=refraction, dem=dem_true
    )
    seen_all = np.flatnonzero(np.all((px.status == 0).reshape(m, looks), axis=1))
    if seen_all.size < n_targets:
        raise RuntimeError(
            f"multilook: only {seen_all.size} of {m} candidates are seen from every look"
        )
    keep_t = seen_all[:n_targets]
    rows = (keep_t[:, None] * looks + np.arange(looks)[None, :]).ravel()
    t_lat, t_lon, t_h = c_lat[keep_t], c_lon[keep_t], c_h[keep_t]
    k_t = np.repeat(np.arange(n_targets), looks)
    lat, lon, h, yaw, pitch, roll = (a[rows] for a in (lat, lon, h, yaw, pitch, roll))
    gimbal = gimbal[rows]
    u_true, v_true = px.u[rows], px.v[rows]
    n = rows.size
    # measured: pose and gimbal with their noise, the pixel with its own
    att = rng.normal(0, 1, (n, 3)) * np.array(noise.attitude_rad)
    ned = rng.normal(0, 1, (n, 3)) * np.array(noise.position_m)
    pos = geodetic2ecef(lat, lon, h) + np.einsum("nij,nj->ni", ecef_from_ned(lat, lon), ned)
    m_lat, m_lon, m_h = ecef2geodetic(pos)
    g = gimbal.copy()
    g[:, :2] += rng.normal(0, 1, (n, 2)) * np.array(noise.gimbal_rad)
    frames = Frames(
        m_lat,
        m_lon,
        m_h,
        yaw + att[:, 0],
        pitch + att[:, 1],
        roll + att[:, 2],
        g,
        u_true + rng.normal(0, pixel_px, n),
        v_true + rng.normal(0, pixel_px, n),
    )
    ids = np.array([f"T{k + 1:04d}" for k in k_t], dtype=object)
    return MultilookScenario(
        sensor, frames, ids, t_lat, t_lon, t_h, dem_true, dem_survey, refraction
    )


def compare(sc: MultilookScenario, loss: str = "huber") -> dict:
    """Triangulated vs single-look on the survey DEM: horizontal/vertical error statistics of both (m), and
    the triangulation's predicted-uncertainty coverage."""
    from boresight.accuracy import position_errors
    from boresight.geolocate import locate
    from boresight.triangulate import triangulate

    ids, tri = triangulate(sc.sensor, sc.frames, sc.target_id, refraction=sc.refraction, loss=loss)
    hz, vt = position_errors(sc.truth_lat, sc.truth_lon, sc.truth_h, tri.lat, tri.lon, tri.h)
    u = tri.uncertainty()
    loc = locate(sc.sensor, sc.frames, dem=sc.dem_survey, refraction=sc.refraction)
    k = np.unique(sc.target_id.astype(str), return_inverse=True)[1]
    hz1, vt1 = position_errors(
        sc.truth_lat[k], sc.truth_lon[k], sc.truth_h[k], loc.lat, loc.lon, loc.h
    )
    ok1 = loc.status == 0

    def stats(h, v):
        h, v = h[np.isfinite(h)], v[np.isfinite(v)]
        return {
            "n": int(h.size),
            "mean_m": float(np.mean(h)),
            "rms_m": float(np.sqrt(np.mean(h**2))),
            "cep_m": float(np.median(h)),
            "ce90_m": float(np.percentile(h, 90)),
            "le90_m": float(np.percentile(np.abs(v), 90)),
        }

    good = tri.status == 0
    return {
        "triangulated": stats(hz[good], vt[good]),
        "single_look_dem": stats(hz1[ok1], vt1[ok1]),
        "coverage": {
            "cep": float(np.mean(hz[good] <= u.cep[good])),
            "ce90": float(np.mean(hz[good] <= u.ce90[good])),
            "le90": float(np.mean(np.abs(vt[good]) <= u.le90[good])),
        },
        "median_intersection_angle_deg": float(np.degrees(np.median(tri.intersection_angle[good]))),
        "statuses_ok": int(good.sum()),
        "targets": int(tri.status.size),
    }
