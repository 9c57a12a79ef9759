"""Geodesy against GeographicLib, pyproj and pymap3d (docs/model.md §1, §6)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from boresight.geodesy import (
    ecef2geodetic,
    ecef2geodetic_paper,
    ecef_from_enu,
    ecef_from_ned,
    geodetic2ecef,
    up_ecef,
)
from boresight.geodesy.ellipsoid import WGS84

ATOL_M = 1e-6  # 1 µm: the reference files print 9 decimals
ATOL_DEG = 1e-10  # ≈ 0.01 mm on the ground
CONTRACT_H_M = 1e-4  # docs/model.md §6: 0.1 mm in height
CONTRACT_LAT_RAD = 1e-11


def test_wgs84_constants():
    assert WGS84.a == 6378137.0
    assert WGS84.b == pytest.approx(6356752.314245179, abs=1e-9)
    assert WGS84.e2 == pytest.approx(6.69437999014e-3, abs=1e-14)


def test_geodetic2ecef_matches_geographiclib(shared_data):
    ref = pd.read_csv(shared_data / "geodesy_vectors" / "geodetic_ecef_wgs84_geographiclib.csv")
    xyz = geodetic2ecef(np.radians(ref.lat_deg), np.radians(ref.lon_deg), ref.h_m)
    err = np.abs(xyz - ref[["x_m", "y_m", "z_m"]].to_numpy()).max()
    assert (
        err < ATOL_M * 10
    )  # values up to 4e7 m printed with 9 decimals; ≤ 1e-5 m relative 2.5e-13


def test_ecef2geodetic_matches_geographiclib(shared_data):
    ref = pd.read_csv(shared_data / "geodesy_vectors" / "ecef_geodetic_wgs84_geographiclib.csv")
    # the contract's domain: 10 km below to 10 000 km above (deep-interior points are ill-posed)
    ref = ref[(ref.h_m > -1e4) & (ref.h_m < 1e7)]
    assert len(ref) >= 20
    lat, lon, h = ecef2geodetic(ref[["x_m", "y_m", "z_m"]].to_numpy())
    near = (ref.h_m.abs() < 1e5).to_numpy()
    assert np.abs(np.degrees(lat) - ref.lat_deg).max() < ATOL_DEG
    lon_err = np.abs((np.degrees(lon) - ref.lon_deg + 180.0) % 360.0 - 180.0)
    polar = np.abs(ref.lat_deg) > 90 - 1e-9
    assert lon_err[~polar].max() < ATOL_DEG
    assert np.abs(h - ref.h_m)[near].max() < ATOL_M
    assert np.abs(h - ref.h_m).max() < CONTRACT_H_M


def test_roundtrip_million_points_full_domain(rng):
    """1e6 points from 10 km below to 10 000 km above, poles and equator forced in."""
    n = 1_000_000
    lat = rng.uniform(-np.pi / 2, np.pi / 2, n)
    lat[:6] = [np.pi / 2, -np.pi / 2, 0.0, np.pi / 2 - 1e-10, -np.pi / 2 + 1e-10, 1e-14]
    lon = rng.uniform(-np.pi, np.pi, n)
    h = np.where(rng.random(n) < 0.5, rng.uniform(-1e4, 1e5, n), rng.uniform(-1e4, 1e7, n))
    h[:6] = [-1e4, 1e7, 1e7, -1e4, 1e7, -1e4]
    lat2, lon2, h2 = ecef2geodetic(geodetic2ecef(lat, lon, h))
    assert np.abs(lat2 - lat).max() < CONTRACT_LAT_RAD / 100
    assert np.abs(h2 - h).max() < CONTRACT_H_M / 1000
    off_axis = np.abs(lat) < np.pi / 2 - 1e-9
    assert np.abs(np.angle(np.exp(1j * (lon2 - lon))))[off_axis].max() < 1e-13


def test_ecef2geodetic_matches_pyproj_million_points(rng):
    pyproj = pytest.importorskip("pyproj")
    n = 1_000_000
    lat = np.degrees(rng.uniform(-np.pi / 2, np.pi / 2, n))
    lon = np.degrees(rng.uniform(-np.pi, np.pi, n))
    # PROJ's inverse is itself a one-step Bowring approximation: 1e-6 m at the surface but 1e-4 m at
    # 100 km (measured), so the comparison is made where PROJ is good to 1e-5 m
    h = rng.uniform(-1e4, 3e4, n)
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978")
    x, y, z = to_ecef.transform(lat, lon, h)
    xyz = np.stack([x, y, z], axis=-1)
    ours = geodetic2ecef(np.radians(lat), np.radians(lon), h)
    assert np.abs(ours - xyz).max() < 1e-4
    lat2, lon2, h2 = ecef2geodetic(xyz)
    back = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979")
    plat, plon, ph = back.transform(x, y, z)
    assert np.abs(h2 - ph).max() < CONTRACT_H_M
    assert np.abs(np.degrees(lat2) - plat).max() < 1e-9


def test_paper_four_iterations_are_not_converged():
    """Eqs. 3–4 as printed (4 lagged fixed-point steps): decimetres of height error — the reason
    boresight converts with a converged method.  Measured: 0.06 m at 30°, 0.12 m at 45°, 0.4 m at 80°."""
    lat = np.radians([33.980849, 45.0, 80.0])
    h = np.array([3132.10, 10_000.0, 1e6])
    xyz = geodetic2ecef(lat, 0.5, h)
    lat_p, _, h_p = ecef2geodetic_paper(xyz)
    assert np.all(np.abs(h_p - h) > 1e-2)  # far outside the 0.1 mm contract
    lat_c, _, h_c = ecef2geodetic(xyz)
    assert np.abs(h_c - h).max() < 1e-8
    # more iterations of the same scheme do converge (slowly): 40 steps reach the contract
    _, _, h_40 = ecef2geodetic_paper(xyz, iterations=40)
    assert np.abs(h_40 - h).max() < CONTRACT_H_M


def test_ned_convention_pins():
    # at (0°, 0°): north = +Z, east = +Y, down = −X
    m = ecef_from_ned(0.0, 0.0)
    assert np.allclose(m[:, 0], [0, 0, 1], atol=1e-15, rtol=0)
    assert np.allclose(m[:, 1], [0, 1, 0], atol=1e-15, rtol=0)
    assert np.allclose(m[:, 2], [-1, 0, 0], atol=1e-15, rtol=0)
    # at the north pole, down = −Z; at (0°, 90°E) north is still +Z and east is −X
    assert np.allclose(ecef_from_ned(np.pi / 2, 0.0)[:, 2], [0, 0, -1], atol=1e-15, rtol=0)
    assert np.allclose(ecef_from_ned(0.0, np.pi / 2)[:, 1], [-1, 0, 0], atol=1e-15, rtol=0)
    # orthonormal, right-handed, and down = −up
    lat, lon = np.radians([12.3, -45.6, 89.9]), np.radians([170.0, -10.0, 33.0])
    r = ecef_from_ned(lat, lon)
    assert np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max() < 1e-15
    assert np.abs(np.linalg.det(r) - 1.0).max() < 1e-15
    assert np.abs(r[..., :, 2] + up_ecef(lat, lon)).max() < 1e-15


def test_enu_matches_geographiclib(shared_data):
    ref = pd.read_csv(shared_data / "geodesy_vectors" / "geodetic_enu_wgs84_geographiclib.csv")
    o = geodetic2ecef(np.radians(ref.lat0_deg), np.radians(ref.lon0_deg), ref.h0_m)
    p = geodetic2ecef(np.radians(ref.lat_deg), np.radians(ref.lon_deg), ref.h_m)
    m = ecef_from_enu(np.radians(ref.lat0_deg), np.radians(ref.lon0_deg))
    enu = (np.swapaxes(m, -1, -2) @ (p - o)[..., None])[..., 0]
    # inputs are printed with 1e-10° (≈ 1e-5 m), so agreement is bounded by that
    assert np.abs(enu - ref[["e_m", "n_m", "u_m"]].to_numpy()).max() < 2e-5


def test_pymap3d_vectors(shared_data):
    vec = json.loads((shared_data / "geodesy_vectors" / "pymap3d_test_vectors.json").read_text())
    for case in vec["geodetic2ecef"]:
        lat, lon, h = case["lla"]
        assert np.abs(geodetic2ecef(np.radians(lat), np.radians(lon), h) - case["xyz"]).max() < 1e-5
    # aer2ned through the project's own chain: an az-el turret on a level platform, gimbal (az, el), looks along
    # pymap3d's (az, el) — the centre pixel's line of sight, in NED, times the range
    from boresight.camera import Camera
    from boresight.chain import pixel2ray
    from boresight.sensor import Frames, SensorModel

    turret = SensorModel(Camera(101, 101, 500.0, 500.0), "az-el")
    for case in vec["aer2ned"]:
        az, el, rng_m = case["aer"]
        lat0, lon0 = np.radians(34.0), np.radians(108.0)
        frames = Frames.from_degrees(34.0, 108.0, 1000.0, 0.0, 0.0, 0.0, [az, el, 0.0], 50.0, 50.0)
        _, los, _ = pixel2ray(turret, frames)
        ned = rng_m * (ecef_from_ned(lat0, lon0).T @ los[0])
        assert np.abs(ned - case["ned"]).max() < 1e-3  # upstream prints 4 decimals
    for case in vec["aer2geodetic"]:
        az, el, rng_m = np.radians(case["aer"][0]), np.radians(case["aer"][1]), case["aer"][2]
        lat0, lon0, h0 = case["lla0"]
        ned = rng_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        p = (
            geodetic2ecef(np.radians(lat0), np.radians(lon0), h0)
            + ecef_from_ned(np.radians(lat0), np.radians(lon0)) @ ned
        )
        lat, lon, h = ecef2geodetic(p)
        assert abs(np.degrees(lat) - case["lla"][0]) < 1e-8
        assert abs(np.degrees(lon) - case["lla"][1]) < 1e-5  # upstream prints 5 decimals
        assert abs(h - case["lla"][2]) < 1e-3


def test_ray_ellipsoid_against_pymap3d_look_at_spheroid():
    """terrain/height_surface.py's claim: the ray ∩ ellipsoid (h_T = 0) agrees with pymap3d's lookAtSpheroid, an
    independent implementation (pymap3d 3.x, test extras), over 2000 random rays 0–85° off nadir from 0.5–20 km."""
    los_mod = pytest.importorskip("pymap3d.los")
    from boresight.terrain import intersect_height

    rng = np.random.default_rng(8)
    n = 2000
    lat0, lon0, h0 = rng.uniform(-80, 80, n), rng.uniform(-180, 180, n), rng.uniform(500, 20_000, n)
    az, tilt = rng.uniform(0, 360, n), rng.uniform(0, 85, n)
    r = np.radians
    d_ned = np.stack(
        [np.sin(r(tilt)) * np.cos(r(az)), np.sin(r(tilt)) * np.sin(r(az)), np.cos(r(tilt))], axis=1
    )
    centre = geodetic2ecef(r(lat0), r(lon0), h0)
    los = (ecef_from_ned(r(lat0), r(lon0)) @ d_ned[..., None])[..., 0]
    lat, lon, h, t, status = intersect_height(centre, los, 0.0)
    plat, plon, prange = los_mod.lookAtSpheroid(lat0, lon0, h0, az, tilt)
    assert (status == 0).all() and np.isfinite(plat).all()
    d = np.linalg.norm(geodetic2ecef(r(plat), r(plon), 0.0) - geodetic2ecef(lat, lon, h), axis=-1)
    assert d.max() < 1e-7  # measured 2.8e-8 m
    assert np.abs(prange - t).max() < 1e-7
