"""A synthetic replica of the paper's flight test (§5, Fig. 6; docs/model.md §11 ``flight-test``).

Deterministic mountainous terrain (fractal, 2.5 km relief, 90 m posts, heights above EGM96 mean sea
level), an aircraft at 8–10 km flying legs at several headings, a roll-pitch camera looking sideways at
targets more than 25 km away and more than 70° off nadir, with a stated budget of installation errors
(:data:`FLIGHT_TEST_ERRORS`) and realistic measurement noise (the sensor file defaults of docs/model.md §13).

**The truth comes from the full model**: each target is where the *true* line of sight (true sensor,
exact pose, US-76 refraction) first meets the terrain (EGM96 applied), so the pixel is what the
inverse model (ground → pixel, with refraction and geoid) gives for it; then noise is added to the
pose, gimbal and pixel readings.  A separate set of GCP images serves for calibration; the check points
are never used for it.

Rows of the table (each locates the same check points):

1. no correction — the paper's pipeline with the nominal sensor;
2. + detector — principal point known (lab calibration);
3. + POS — lever arm and IMU boresight known (ground calibration);
4. all corrected, the paper's pipeline — residual attitude bias and gimbal misalignment from the GCPs by
   the paper's linear estimator; eq. 2 surface, DEM by fixed-point iteration, geoid ignored, no refraction;
5. this project's pipeline — the same GCPs, nonlinear estimator; first-hit DEM with the geoid, refraction;
6. the noise floor — every systematic error known exactly, this project's pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight.accuracy import ErrorSummary, position_errors, summarize
from boresight.calibrate import Observations, estimate_linear, estimate_nonlinear
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geolocate import locate_dem
from boresight.refraction import STANDARD
from boresight.sensor import Frames, Noise, SensorModel
from boresight.simulate.oblique import demo_camera, point_gimbal
from boresight.simulate.terrain import fractal_heights
from boresight.terrain.dem import DEM, dem_from_array

__all__ = ["FLIGHT_TEST_ERRORS", "FlightTest", "flight_test", "fig6_table", "ROW_LABELS"]

#: The replica's installation-error budget (file units: px, m, deg), sized so that the uncorrected mean error
#: is ≈ 400 m at 25–50 km and 70–80° tilt, like the paper's flight.  The residuals (attitude bias, gimbal
#: misalignment) are what the GCPs must estimate.
FLIGHT_TEST_ERRORS = {
    "principal_point": [130.0, 95.0],
    "lever_arm": [0.4, 0.2, -1.5],
    "boresight": [0.05, -0.035, 0.03],
    "attitude_bias": [0.056, 0.029, -0.022],
    "gimbal_misalignment": [0.056, -0.093],
}

ROW_LABELS = (
    "no correction",
    "+ detector (principal point)",
    "+ POS (lever arm, boresight)",
    "all corrected, paper's pipeline",
    "this project's pipeline",
    "noise floor (all errors known)",
)
_PAPER_KNOWN = {1: ("principal_point",), 2: ("principal_point", "lever_arm", "boresight")}


@dataclass(frozen=True)
class FlightTest:
    """The simulated flight: terrain, sensors, calibration images and check points (truth included)."""

    dem: DEM  # the true terrain, EGM96 applied (ellipsoidal heights)
    dem_no_geoid: DEM  # the same MSL heights taken as ellipsoidal (what ignoring the geoid does)
    sensor_true: SensorModel
    sensor_nominal: SensorModel
    gcps: Observations
    checks: Frames
    check_lat: np.ndarray
    check_lon: np.ndarray
    check_h: np.ndarray
    slant_range: np.ndarray
    tilt: np.ndarray


def _terrain(seed: int):
    lat0, lon0, size_km, post_m = 33.6, 107.5, 100.0, 90.0
    n = int(size_km * 1000 / post_m) + 1
    dlat = post_m / 111_320.0
    dlon = post_m / (111_320.0 * math.cos(math.radians(lat0 + 0.45)))
    h_msl = 400.0 + fractal_heights(n, n, 2500.0, seed, beta=3.4)
    true = dem_from_array(
        h_msl,
        lat0,
        lon0,
        dlat,
        dlon,
        datum="egm96",
        name=f"flight-test terrain (seed {seed})",
        sigma_h=5.0,
    )
    no_geoid = dem_from_array(
        h_msl, lat0, lon0, dlat, dlon, datum="ellipsoid", name="same, geoid ignored"
    )
    return true, no_geoid


def _observe(rng, dem, true, nominal, noise, n, range_km, tilt_deg):
    """n observations of terrain points that the true line of sight meets (pixel near the image centre)."""
    lat_min, lat_max, lon_min, lon_max = dem.bounds
    out = []
    got = 0
    while got < n:
        m = 3 * n
        # legs at several headings along the terrain's west and south edges, looking into it
        leg = rng.integers(0, 4, m)
        heading = np.radians(np.choose(leg, [0.0, 180.0, 90.0, 270.0]) + rng.uniform(-10, 10, m))
        f = rng.uniform(0.05, 0.95, m)
        lat = np.where(
            leg < 2, lat_min + f * (lat_max - lat_min), lat_min + 0.02 * (lat_max - lat_min)
        )
        lon = np.where(
            leg < 2, lon_min + 0.02 * (lon_max - lon_min), lon_min + f * (lon_max - lon_min)
        )
        alt = rng.uniform(8000.0, 10000.0, m)
        pitch = np.radians(rng.uniform(-2, 2, m))
        roll = np.radians(rng.uniform(-3, 3, m))
        # look into the terrain: east from the west edge, north from the south edge
        look_az = np.where(leg < 2, np.pi / 2, 0.0) + np.radians(rng.uniform(-25, 25, m))
        tilt = np.radians(rng.uniform(*tilt_deg, m))
        centre = geodetic2ecef(lat, lon, alt)
        los_ned = np.stack(
            [np.sin(tilt) * np.cos(look_az), np.sin(tilt) * np.sin(look_az), np.cos(tilt)], axis=1
        )
        aim = centre + 40e3 * (ecef_from_ned(lat, lon) @ los_ned[..., None])[..., 0]
        gimbal = point_gimbal(nominal, lat, lon, alt, heading, pitch, roll, aim)
        u = 2047.5 + rng.uniform(-1500, 1500, m)
        v = 2047.5 + rng.uniform(-1500, 1500, m)
        exact = Frames(lat, lon, alt, heading, pitch, roll, gimbal, u, v)
        truth = locate_dem(true, exact, dem, refraction=STANDARD)
        ok = (
            truth.ok
            & (truth.slant_range > range_km[0] * 1e3)
            & (truth.slant_range < range_km[1] * 1e3)
        )
        # measured = exact + noise
        d_ned = rng.normal(0, 1, (m, 3)) * np.asarray(noise.position_m)
        la, lo, hh = ecef2geodetic(centre + (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0])
        att = rng.normal(0, 1, (m, 3)) * np.asarray(noise.attitude_rad)
        gim = rng.normal(0, 1, (m, 2)) * np.asarray(noise.gimbal_rad)
        px = rng.normal(0, noise.pixel_px, (m, 2))
        measured = Frames(
            la,
            lo,
            hh,
            heading + att[:, 0],
            pitch + att[:, 1],
            roll + att[:, 2],
            gimbal + np.c_[gim, np.zeros(m)],
            u + px[:, 0],
            v + px[:, 1],
        )
        idx = np.flatnonzero(ok)[: n - got]
        # the tilt of the true line of sight at the camera
        out.append(
            (
                measured.take(idx),
                truth.lat[idx],
                truth.lon[idx],
                truth.h[idx],
                truth.slant_range[idx],
                tilt[idx],
            )
        )
        got += idx.size
    frames = Frames(
        *(
            np.concatenate([getattr(o[0], k) for o in out])
            for k in ("lat", "lon", "h", "yaw", "pitch", "roll", "gimbal", "u", "v")
        )
    )
    cat = [np.concatenate([o[k] for o in out]) for k in range(1, 6)]
    return frames, *cat


def flight_test(
    seed: int = 7, n_checks: int = 200, n_gcps: int = 60, noise: Noise | None = None
) -> FlightTest:
    """Build the replica (deterministic for a seed)."""
    rng = np.random.default_rng(seed)
    noise = noise or Noise()
    dem, dem_no_geoid = _terrain(seed)
    nominal = SensorModel(demo_camera(), "roll-pitch", noise=noise)
    true = nominal.with_values_deg(**FLIGHT_TEST_ERRORS)
    g_frames, g_lat, g_lon, g_h, _, _ = _observe(
        rng, dem, true, nominal, noise, n_gcps, (25.0, 60.0), (70.0, 80.0)
    )
    c_frames, c_lat, c_lon, c_h, c_rng, c_tilt = _observe(
        rng, dem, true, nominal, noise, n_checks, (25.0, 60.0), (70.0, 80.0)
    )
    gcps = Observations(g_frames, g_lat, g_lon, g_h)
    return FlightTest(
        dem, dem_no_geoid, true, nominal, gcps, c_frames, c_lat, c_lon, c_h, c_rng, c_tilt
    )


def _errors(ft: FlightTest, loc) -> tuple[ErrorSummary, np.ndarray, np.ndarray]:
    horiz, _ = position_errors(ft.check_lat, ft.check_lon, ft.check_h, loc.lat, loc.lon, loc.h)
    d = geodetic2ecef(loc.lat, loc.lon, loc.h) - geodetic2ecef(
        ft.check_lat, ft.check_lon, ft.check_h
    )
    en = (np.swapaxes(_enu(ft.check_lat, ft.check_lon), -1, -2) @ d[..., None])[..., 0][:, :2]
    horiz = np.where(loc.ok, horiz, np.nan)
    en[~loc.ok] = np.nan
    return summarize(horiz), horiz, en


def _enu(lat, lon):
    from boresight.geodesy import ecef_from_enu

    return ecef_from_enu(lat, lon)


def fig6_table(ft: FlightTest):
    """Locate the check points for each row (see the module docstring).

    Returns
    -------
    rows : list of (label, ErrorSummary, horizontal errors (m), east/north errors (m), n located)
    calibrations : dict with the two estimates (``paper``, ``ours``)
    """
    rows = []
    known = {k: ft.sensor_true.value(k) for k in ("principal_point", "lever_arm", "boresight")}
    paper = dict(dem=ft.dem_no_geoid, method="iterate", refraction=None, surface="paper")
    ours = dict(dem=ft.dem, method="first-hit", refraction=STANDARD, surface="exact")

    def run(sensor, how):
        loc = locate_dem(
            sensor,
            ft.checks,
            how["dem"],
            method=how["method"],
            refraction=how["refraction"],
            surface=how["surface"],
        )
        summary, horiz, en = _errors(ft, loc)
        return summary, horiz, en, int(loc.ok.sum())

    rows.append((ROW_LABELS[0], *run(ft.sensor_nominal, paper)))
    s_det = ft.sensor_nominal.with_values(principal_point=known["principal_point"])
    rows.append((ROW_LABELS[1], *run(s_det, paper)))
    s_pos = s_det.with_values(lever_arm=known["lever_arm"], boresight=known["boresight"])
    rows.append((ROW_LABELS[2], *run(s_pos, paper)))
    cal_paper = estimate_linear(s_pos, ft.gcps, iterations=1, refraction=None)
    rows.append((ROW_LABELS[3], *run(cal_paper.sensor, paper)))
    cal_ours = estimate_nonlinear(
        s_pos, ft.gcps, free=["attitude_bias", "gimbal_misalignment"], refraction=STANDARD
    )
    rows.append((ROW_LABELS[4], *run(cal_ours.sensor, ours)))
    rows.append((ROW_LABELS[5], *run(ft.sensor_true, ours)))
    return rows, {"paper": cal_paper, "ours": cal_ours}
