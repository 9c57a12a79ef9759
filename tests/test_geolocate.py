"""locate / project: round trips, an independent cross-check, SPICE vectors, statuses (docs/model.md §5–7)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from _factories import random_frames
from boresight import status as st
from boresight.camera import Camera
from boresight.geodesy import ecef2geodetic, geodetic2ecef
from boresight.geolocate import locate, project
from boresight.sensor import Frames, SensorModel
from boresight.terrain import intersect_height
from conftest import full_error_sensor

ROUNDTRIP_PX = 1e-6  # docs/model.md §7
ROUNDTRIP_M = 1e-3  # issue 2: ground → pixel → ground
HEIGHT_TOL_M = 1e-4


@pytest.mark.parametrize("gimbal_type", ["roll-pitch", "az-el"])
def test_roundtrips_every_parameter_nonzero(rng, gimbal_type):
    sensor = full_error_sensor(gimbal_type)
    frames = random_frames(rng, 40_000, sensor)
    h_t = rng.uniform(-100, 2500, len(frames))  # aircraft at 3–15 km: ranges 0.5–150 km
    loc = locate(sensor, frames, h_t)
    ok = loc.ok & (loc.slant_range < 150e3)
    assert ok.sum() > 10_000
    assert np.abs(loc.h[ok] - h_t[ok]).max() < HEIGHT_TOL_M
    # pixel → ground → pixel
    pr = project(sensor, frames, loc.lat, loc.lon, loc.h)
    assert np.all(pr.status[ok] == st.OK)
    err_px = np.hypot(pr.u - frames.u, pr.v - frames.v)[ok]
    assert err_px.max() < ROUNDTRIP_PX
    # ground → pixel → ground: locate the projected pixel again
    again = Frames(
        frames.lat,
        frames.lon,
        frames.h,
        frames.yaw,
        frames.pitch,
        frames.roll,
        frames.gimbal,
        np.where(ok, pr.u, 0.0),
        np.where(ok, pr.v, 0.0),
    )
    loc2 = locate(sensor, again, h_t)
    d = geodetic2ecef(loc2.lat, loc2.lon, loc2.h) - geodetic2ecef(loc.lat, loc.lon, loc.h)
    assert np.linalg.norm(d, axis=-1)[ok].max() < ROUNDTRIP_M


def _independent_locate(sensor, frame_deg, h_target):
    """docs/model.md §5–6.1 written again with scipy Rotation, pyproj geodesy and a bracketing root finder."""
    pyproj = pytest.importorskip("pyproj")
    from scipy.optimize import brentq
    from scipy.spatial.transform import Rotation

    lat, lon, h, yaw, pitch, roll, alpha, beta, u, v = frame_deg
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978")
    to_geo = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979")
    R = lambda seq, angles: Rotation.from_euler(seq, angles, degrees=True).as_matrix()
    vals = {
        k: np.asarray(sensor.value(k))
        for k in (
            "principal_point",
            "focal_scale",
            "lever_arm",
            "boresight",
            "attitude_bias",
            "gimbal_misalignment",
            "gimbal_offset",
        )
    }
    deg = np.degrees
    cam = sensor.camera
    f_u, f_v = cam.f_u_px * (1 + vals["focal_scale"][0]), cam.f_v_px * (1 + vals["focal_scale"][0])
    c_u = (cam.width_px - 1) / 2 + vals["principal_point"][0]
    c_v = (cam.height_px - 1) / 2 + vals["principal_point"][1]
    d_s = np.array([(u - c_u) / f_u, (v - c_v) / f_v, 1.0])
    phi, lam = np.radians(lat), np.radians(lon)
    n_e = np.array(
        [
            [-np.sin(phi) * np.cos(lam), -np.sin(lam), -np.cos(phi) * np.cos(lam)],
            [-np.sin(phi) * np.sin(lam), np.cos(lam), -np.cos(phi) * np.sin(lam)],
            [np.cos(phi), 0.0, -np.sin(phi)],
        ]
    )
    ned_b = R("ZYX", deg(vals["attitude_bias"])) @ R("ZYX", [yaw, pitch, roll])
    b_a = R("ZYX", deg(vals["boresight"]))
    a_g = (
        R("X", deg(vals["gimbal_misalignment"][0]))
        @ R("Y", deg(vals["gimbal_misalignment"][1]))
        @ R("X", alpha + deg(vals["gimbal_offset"][0]))
        @ R("Y", beta + deg(vals["gimbal_offset"][1]))
    )
    los = n_e @ ned_b @ b_a @ a_g @ d_s
    los /= np.linalg.norm(los)
    s = np.array(to_ecef.transform(lat, lon, h)) + n_e @ ned_b @ vals["lever_arm"]
    height = lambda t: to_geo.transform(*(s + t * los))[2] - h_target
    # bracket the first crossing by stepping out along the ray
    t0, step = 0.0, 500.0
    while height(t0 + step) > 0:
        t0 += step
        if t0 > 5e5:
            return None
    t = brentq(height, t0, t0 + step, xtol=1e-7)
    return np.array(to_ecef.transform(*to_geo.transform(*(s + t * los)))), t


def test_locate_agrees_with_independent_implementation(rng):
    sensor = full_error_sensor("roll-pitch", distortion=(0.0,) * 5, mount=(0, "none"))
    frames = random_frames(rng, 300, sensor, max_gimbal_deg=75.0)
    h_t = rng.uniform(0, 3000, len(frames))
    loc = locate(sensor, frames, h_t, refraction=None)
    ours = geodetic2ecef(loc.lat, loc.lon, loc.h)
    checked = 0
    d = np.degrees
    for i in np.flatnonzero(loc.ok)[:150]:
        ref = _independent_locate(
            sensor,
            (
                d(frames.lat[i]),
                d(frames.lon[i]),
                frames.h[i],
                d(frames.yaw[i]),
                d(frames.pitch[i]),
                d(frames.roll[i]),
                d(frames.gimbal[i, 0]),
                d(frames.gimbal[i, 1]),
                frames.u[i],
                frames.v[i],
            ),
            h_t[i],
        )
        if ref is None:
            continue
        xyz, t = ref
        assert np.linalg.norm(ours[i] - xyz) < 1e-3, i
        assert abs(loc.slant_range[i] - t) < 1e-3
        checked += 1
    assert checked > 100


def test_ray_ellipsoid_matches_spice(shared_data):
    ref = pd.read_csv(shared_data / "geodesy_vectors" / "ray_ellipsoid_wgs84_spice.csv")
    origin = ref[["obs_x_m", "obs_y_m", "obs_z_m"]].to_numpy()
    los = ref[["dir_x", "dir_y", "dir_z"]].to_numpy()
    wgs = (ref.surface_offset_m == 0).to_numpy()
    lat, lon, h, t, status = intersect_height(origin[wgs], los[wgs], 0.0)
    hit = ref.hit.to_numpy()[wgs] == 1
    assert np.array_equal(status == st.OK, hit)
    assert np.all(status[~hit] == st.NO_INTERSECTION)
    xyz = geodetic2ecef(lat, lon, h)
    spice = ref[["hit_x_m", "hit_y_m", "hit_z_m"]].to_numpy()[wgs]
    # the file prints 1e-6 m; grazing hits stretch that rounding along the ray (measured max 5.4e-6 m)
    assert np.linalg.norm(xyz - spice, axis=-1)[hit].max() < 1e-5
    assert np.abs(t - ref.range_m.to_numpy()[wgs])[hit].max() < 1e-5
    # the +1500 m rows are SPICE's inflated ellipsoid, not the h = 1500 m surface: ours lies on the true
    # surface, and within the 2.2 mm height difference (stretched along grazing rays) of SPICE's point
    # (one row has its observer exactly on the h = 1500 m surface: SPICE's hit 1.3 cm away is an
    # artefact of its inflated ellipsoid lying 2 mm lower; the true surface is met at t = 0 there)
    raised = ~wgs & (ref.hit.to_numpy() == 1) & (ref.obs_h_m.to_numpy() != 1500.0)
    lat, lon, h, t, status = intersect_height(origin[raised], los[raised], 1500.0)
    assert np.all(status == st.OK)
    assert np.abs(h - 1500.0).max() < HEIGHT_TOL_M
    assert np.abs(t - ref.range_m.to_numpy()[raised]).max() < 5.0


def test_nadir_and_exact_height_surface(plain_sensor):
    frames = Frames.from_degrees(33.980849, 107.523239, 12000.0, 0, 0, 0, [0, 0], 2047.5, 1535.5)
    loc = locate(plain_sensor, frames, 3132.10)
    assert abs(loc.lat_deg[0] - 33.980849) < 1e-12 and abs(loc.lon_deg[0] - 107.523239) < 1e-12
    assert abs(loc.h[0] - 3132.10) < 1e-6 and abs(loc.slant_range[0] - (12000.0 - 3132.10)) < 1e-6


def test_paper_eq2_surface_is_metres_low():
    """MODEL §6.1 / §12: eq. 2's polar semi-axis is short: ≈ 3.3 m of height at the paper's GCP."""
    lat, lon = np.radians(33.980849), np.radians(107.523239)
    above = geodetic2ecef(lat, lon, 20000.0)[None]
    down = -geodetic2ecef(lat, lon, 1.0)[None] + geodetic2ecef(lat, lon, 0.0)[None]
    from boresight.geodesy.ellipsoid import SQRT_ONE_MINUS_E2, A
    from boresight.terrain import ray_ellipsoid_roots

    t_near, _ = ray_ellipsoid_roots(above, down, A + 3132.10, (A + 3132.10) * SQRT_ONE_MINUS_E2)
    _, _, h = ecef2geodetic(above + t_near[:, None] * down)
    assert 3.0 < 3132.10 - h[0] < 3.6
    # and at 70° tilt that height error moves the point ≈ 9 m on the ground
    exact = locate(
        SensorModel(Camera(1000, 1000, 1000.0, 1000.0)),
        Frames.from_degrees(33.5, 107.5, 9000.0, 0, 0, 0, [70.0, 0.0], 499.5, 499.5),
        3132.10,
    )
    paper = locate(
        SensorModel(Camera(1000, 1000, 1000.0, 1000.0)),
        Frames.from_degrees(33.5, 107.5, 9000.0, 0, 0, 0, [70.0, 0.0], 499.5, 499.5),
        3132.10,
        method="paper",
    )
    d = np.linalg.norm(
        geodetic2ecef(exact.lat, exact.lon, exact.h) - geodetic2ecef(paper.lat, paper.lon, 3132.10)
    )
    assert 6.0 < d < 12.0


@pytest.mark.slow
def test_locate_statuses(plain_sensor):
    # row 0 nadir; row 1 looks up (surface behind); row 2 above the horizon; row 3 NaN yaw; row 4 lat 95
    frames = Frames.from_degrees(
        [34, 34, 34, 34, 95],
        108,
        9000,
        [0, 0, 0, np.nan, 0],
        [0, 0, 0, 0, 0],
        0,
        [[0, 0], [180, 0], [89.5, 0], [0, 0], [0, 0]],
        2047.5,
        1535.5,
    )
    loc = locate(plain_sensor, frames, 0.0)
    assert st.names(loc.status).tolist() == [
        "ok",
        "behind_camera",
        "no_intersection",
        "invalid_input",
        "invalid_input",
    ]
    # a failed ray is no place: NaN coordinates and range with its status (issue 21 item 11: was 0, 0)
    bad = ~loc.ok
    for a in (loc.lat, loc.lon, loc.h, loc.slant_range):
        assert np.all(np.isnan(a[bad])) and np.all(np.isfinite(a[~bad]))
    # the good row is the same as when located alone
    alone = locate(plain_sensor, frames.take(np.array([0])), 0.0)
    assert alone.lat[0] == loc.lat[0] and alone.lon[0] == loc.lon[0]
    with pytest.raises(ValueError, match="height"):
        locate(plain_sensor, frames, np.zeros(3))
    nan_height = locate(plain_sensor, frames, np.array([np.nan, 0, 0, 0, 0]))
    assert nan_height.status[0] == st.INVALID_INPUT


def test_project_statuses(plain_sensor):
    frames = Frames.from_degrees(34.0, 108.0, 10000.0, 0, 0, 0, [[0, 0]], 0, 0)
    lat0, lon0 = np.radians(34.0), np.radians(108.0)
    pts_lat = np.array([lat0, lat0, lat0 + np.radians(6.0), lat0 + np.radians(0.05), lat0])
    pts_h = np.array([0.0, 20000.0, 0.0, 0.0, np.nan])
    pr = project(plain_sensor, frames, pts_lat, lon0, pts_h)
    names = st.names(pr.status).tolist()
    # below: in view; above the aircraft: behind; 667 km north: beyond the horizon; 5.5 km north
    # of nadir: off a 0.1 rad-wide image; NaN height: invalid
    assert names[0] == "ok" and names[1] == "behind_camera" and names[4] == "invalid_input"
    assert (
        names[2] == "beyond_horizon"
    )  # below the camera's horizontal plane (in front), hidden by the Earth
    assert names[3] == "outside_image" and np.isfinite(pr.u[3])
    assert abs(pr.u[0] - 2047.5) < 1e-6 and abs(pr.v[0] - 1535.5) < 1e-6
    # a point far beyond the horizon but in front of a camera looking at the horizon
    side = SensorModel(Camera(4096, 3072, 2000.0, 2000.0), "az-el")
    fr = Frames.from_degrees(0.0, 0.0, 10000.0, 0, 0, 0, [[0, -1.0, 0]], 0, 0)
    pr = project(side, fr, np.radians(5.0), 0.0, 0.0)  # 553 km north, horizon at 357 km
    assert st.names(pr.status).tolist() == ["beyond_horizon"]
    pr = project(side, fr, np.radians(2.0), 0.0, 0.0)  # 221 km: visible
    assert st.names(pr.status).tolist() == ["ok"]


def test_single_pose_many_pixels_broadcasts(plain_sensor, rng):
    n = 1000
    u = rng.uniform(0, 4095, n)
    v = rng.uniform(0, 3071, n)
    one = Frames.from_degrees(34.0, 108.0, 9000.0, 10, 2, -1, [60.0, 5.0], u, v)
    many = Frames.from_degrees(
        np.full(n, 34.0), 108.0, 9000.0, 10, 2, -1, np.tile([60.0, 5.0], (n, 1)), u, v
    )
    a = locate(plain_sensor, one, 500.0)
    b = locate(plain_sensor, many, 500.0)
    assert a.lat.shape == (n,) and np.abs(a.lat - b.lat).max() == 0.0


@pytest.mark.slow
def test_msl_heights_take_the_geoid_at_the_target_not_at_the_aircraft():
    """Issue 10 item 1: on the surface H = 3000 m MSL, 60 km from the aircraft in the Himalaya, the ground
    point
    satisfies h − N(target) = H to 0.1 mm; the old shortcut (N under the aircraft) is up to 187 m off on the ground."""
    from boresight.accuracy import position_errors
    from boresight.camera import Camera
    from boresight.geodesy.geoid import egm96
    from boresight.geolocate import locate_msl
    from boresight.sensor import Frames, SensorModel

    sensor = SensorModel(Camera(1000, 1000, 5000.0, 5000.0), "az-el")
    rng = np.random.default_rng(1)
    n = 200
    az = rng.uniform(0.0, 360.0, n)
    frames = Frames.from_degrees(
        28.0,
        85.0,
        12000.0,
        0.0,
        0.0,
        0.0,
        np.stack([az, np.full(n, -8.0), np.zeros(n)], 1),
        rng.uniform(0, 999, n),
        rng.uniform(300, 699, n),
    )  # 5.7–10.3° below horizontal
    g = egm96()
    out = locate_msl(sensor, frames, 3000.0)
    assert out.ok.all()
    assert np.abs(out.h - (3000.0 + g.undulation(out.lat, out.lon))).max() < 1e-4
    old = locate(sensor, frames, 3000.0 + g.undulation(frames.lat, frames.lon))
    e, _ = position_errors(out.lat, out.lon, out.h, old.lat, old.lon, old.h)
    # the shortcut's error on the ground, 52–98 km out, where N differs from the aircraft's by up to 17.8 m:
    # measured 1.0–187 m (median 79 m)
    assert 75.0 < np.median(e) < 83.0 and 1.0 < e.min() and 180.0 < e.max() < 195.0
