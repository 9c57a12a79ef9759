"""Atmospheric refraction (docs/model.md §6.3): against an independent fine ray trace, magnitudes, round trips."""

from __future__ import annotations

import numpy as np
import pytest

from _factories import random_frames
from boresight.geodesy import geodetic2ecef
from boresight.geolocate import locate, project
from boresight.refraction import STANDARD, Atmosphere, apparent_to_true, true_to_apparent
from conftest import full_error_sensor

R = 6_371_000.0


def ray_trace(atm, h0, nadir, h_t, ds=100.0):
    """Independent reference: RK4 on the ray equation d(n·t̂)/ds = ∇n in the vertical plane (2-D, a sphere of
    radius R), from the camera until the path reaches h_t; the last step's length found by the secant method
    on partial RK4 steps.  Returns the central angle of the hit.

    100 m steps agree with 5 m steps to 0.8 µm on the ground; the crossing is found on the integrated path,
    not on the chord of the last step: a chord's height error of micrometres is tens of micrometres on the
    ground at grazing incidence (the 10 m steps and chord this replaced were themselves 17 µm off)."""
    nadir = np.atleast_1d(np.asarray(nadir, dtype=float))
    pos = np.stack([np.zeros_like(nadir), np.full_like(nadir, R + h0)], axis=1)
    n0 = 1.0 + atm.refractivity(np.array(h0))
    u = n0 * np.stack([np.sin(nadir), -np.cos(nadir)], axis=1)

    def deriv(p, v):
        r = np.linalg.norm(p, axis=1)
        n = 1.0 + atm.refractivity(r - R)
        dn = atm.refractivity(r - R + 0.5) - atm.refractivity(r - R - 0.5)
        return v / n[:, None], (dn / r)[:, None] * p

    def rk4(p, v, step):
        s = step[:, None]
        k1p, k1u = deriv(p, v)
        k2p, k2u = deriv(p + 0.5 * s * k1p, v + 0.5 * s * k1u)
        k3p, k3u = deriv(p + 0.5 * s * k2p, v + 0.5 * s * k2u)
        k4p, k4u = deriv(p + s * k3p, v + s * k3u)
        return p + s / 6 * (k1p + 2 * k2p + 2 * k3p + k4p), v + s / 6 * (
            k1u + 2 * k2u + 2 * k3u + k4u
        )

    def height(p):
        return np.linalg.norm(p, axis=1) - R

    done = np.zeros(len(nadir), dtype=bool)
    theta = np.full(len(nadir), np.nan)
    h_old, full = height(pos), np.full(len(nadir), ds)
    for _ in range(200_000):
        new, u_new = rk4(pos, u, full)
        h_new = height(new)
        cross = ~done & (h_new <= h_t)
        if np.any(cross):
            p0, v0 = pos[cross], u[cross]
            a, fa = np.zeros(p0.shape[0]), h_old[cross] - h_t
            b, fb = full[cross], h_new[cross] - h_t
            for _ in range(8):
                c = b - fb * (b - a) / (fb - fa)
                a, fa, b, fb = b, fb, c, height(rk4(p0, v0, c)[0]) - h_t
                if np.all(np.abs(fb) < 1e-9):
                    break
            p = rk4(p0, v0, b)[0]
            theta[cross] = np.arctan2(p[:, 0], p[:, 1])
            done |= cross
        pos, u, h_old = new, u_new, h_new
        if done.all():
            break
    return theta


@pytest.mark.parametrize("h_t", [0.0, 1500.0])
def test_quadrature_agrees_with_fine_ray_trace(h_t):
    h0 = 10_000.0
    nadirs = np.radians([40.0, 60.0, 70.0, 78.0, 82.0, 84.0])
    reference = ray_trace(STANDARD, h0, nadirs, h_t)
    ours_true, chord = apparent_to_true(STANDARD, R, h0, nadirs, h_t)
    theta_ours = np.arctan2(chord * np.sin(ours_true), R + h0 - chord * np.cos(ours_true))
    ground = np.abs(theta_ours - reference) * (R + h_t)
    assert np.all(chord < 105e3)
    # docs/terrain.md: ≤ 0.5 µm on the ground up to 100 km (measured 0.18 µm)
    assert ground.max() < 5e-7, ground


def test_magnitudes_from_10_km():
    """≈ 11 m at 25 km and ≈ 100 m at 50 km slant range (docs/model.md §6.3), within 20 %."""
    from scipy.optimize import brentq

    h0 = 10_000.0
    for slant_km, expected in ((25.0, 11.0), (50.0, 100.0), (75.0, 350.0)):
        nu = brentq(
            lambda x: apparent_to_true(STANDARD, R, h0, x, 0.0)[1] - slant_km * 1e3,
            0.1,
            np.radians(86.5),
        )
        nt, chord = apparent_to_true(STANDARD, R, h0, nu, 0.0)
        r0 = R + h0
        b = r0 * np.cos(nu)
        t = b - np.sqrt(b * b - (r0 * r0 - R * R))
        shift = (
            np.arctan2(t * np.sin(nu), r0 - t * np.cos(nu))
            - np.arctan2(chord * np.sin(nt), r0 - chord * np.cos(nt))
        ) * R
        assert abs(shift - expected) < 0.2 * expected, (slant_km, shift)


def test_us76_profile_and_surface_conditions():
    t, p = STANDARD.temperature_pressure(
        np.array([0.0, 11_019.1, 20_063.1])
    )  # geometric heights of 11/20 km geopotential
    assert abs(t[0] - 288.15) < 1e-9 and abs(p[0] - 1013.25) < 1e-9
    assert abs(t[1] - 216.65) < 0.01 and abs(p[1] - 226.32) < 0.05
    assert abs(p[2] - 54.75) < 0.05
    assert abs(STANDARD.refractivity(0.0) - 77.6e-6 * 1013.25 / 288.15) < 1e-15
    dense = Atmosphere(1040.0, 263.15)
    nu = np.radians(80.0)
    assert (nu - apparent_to_true(dense, R, 10e3, nu, 0.0)[0]) > (
        nu - apparent_to_true(STANDARD, R, 10e3, nu, 0.0)[0]
    )
    with pytest.raises(ValueError, match="surface_pressure_hpa"):
        Atmosphere(50.0)


def test_inverse_and_roundtrip_with_refraction(rng):
    nu = np.radians(rng.uniform(30, 84, 1000))
    h_t = rng.uniform(0, 3000, 1000)
    nt, _ = apparent_to_true(STANDARD, R, 9000.0, nu, h_t)
    ok = np.isfinite(nt)
    assert np.abs(true_to_apparent(STANDARD, R, 9000.0, nt[ok], h_t[ok]) - nu[ok]).max() < 1e-12
    sensor = full_error_sensor("roll-pitch")
    frames = random_frames(rng, 20_000, sensor)
    h = rng.uniform(-100, 2500, len(frames))
    loc = locate(sensor, frames, h, refraction=STANDARD)
    ok = loc.ok & (loc.slant_range < 150e3)
    assert ok.sum() > 10_000
    assert np.abs(loc.h[ok] - h[ok]).max() < 1e-4
    back = project(sensor, frames, loc.lat, loc.lon, loc.h, refraction=STANDARD)
    assert np.hypot(back.u - frames.u, back.v - frames.v)[ok].max() < 1e-3  # issue #3
    plain = locate(sensor, frames, h, refraction=None)
    shift = np.linalg.norm(
        geodetic2ecef(loc.lat, loc.lon, loc.h) - geodetic2ecef(plain.lat, plain.lon, plain.h),
        axis=-1,
    )
    assert np.median(shift[ok & plain.ok]) > 0.1  # it does something


def test_compiled_path_integral_matches_numpy_reference():
    """The compiled central angle (n − 1 from a 1 m geopotential table) against the numpy evaluation of US-76
    at every node: same turning rays; < 1.5e-10 rad (≤ 1 mm on the ground) at worst — near-tangent rays
    amplify the table's 2e-9 relative error — and < 1e-11 rad for 99.9 % of rays."""
    from boresight.refraction import path_central_angle

    rng = np.random.default_rng(0)
    n = 50_000
    radius = rng.uniform(6.33e6, 6.40e6, n)
    h0 = rng.uniform(1000.0, 15000.0, n)
    h_t = rng.uniform(-400.0, 900.0, n)
    nadir = np.radians(rng.uniform(0.0, 89.5, n))
    for atm in (STANDARD, Atmosphere(950.0, 300.0)):
        a = path_central_angle(atm, radius, h0, nadir, h_t)
        b = path_central_angle(atm, radius, h0, nadir, h_t, engine="numpy")
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.isnan(a).sum() > 100
        d = np.abs(a - b)[~np.isnan(a)]
        assert d.max() < 1.5e-10 and np.quantile(d, 0.999) < 1e-11
    assert path_central_angle(STANDARD, 6.37e6, 10_000.0, 1.2, 0.0).shape == ()


def test_vertical_frame_conventions():
    """Nadir angle 0 straight down, azimuth 0 north / 90° east, the in-plane unit vector ⟂ the ray towards
    the nadir — pinned against the NED rotation of boresight.geodesy."""
    from boresight.geodesy import ecef_from_ned
    from boresight.refraction import vertical_frame

    lat, lon = np.radians(34.0), np.radians(108.0)
    centre = np.broadcast_to(geodetic2ecef(lat, lon, 9000.0), (4, 3))
    c = np.cos(np.radians(30.0))
    ned = np.array([[0.0, 0.0, 1.0], [c, 0.0, 0.5], [0.0, c, 0.5], [-0.6, -0.8, 0.0]])
    d = (ecef_from_ned(lat, lon) @ ned[..., None])[..., 0]
    la, h0, nadir, az, perp, _ = vertical_frame(centre, d)
    assert np.allclose(la, lat, atol=1e-15) and np.allclose(h0, 9000.0, atol=1e-8)
    assert np.allclose(np.degrees(nadir), [0.0, 60.0, 60.0, 90.0], atol=1e-12)
    assert np.allclose(
        np.degrees(az[1:]), [0.0, 90.0, np.degrees(np.arctan2(-0.8, -0.6))], atol=1e-12
    )
    assert np.all(perp[0] == 0.0)  # straight down: no vertical plane
    assert np.allclose(np.sum(perp[1:] * d[1:], axis=-1), 0.0, atol=1e-15)
    down = ecef_from_ned(lat, lon)[:, 2]
    assert np.all(perp[1:] @ down > 0) and np.allclose(np.linalg.norm(perp[1:], axis=-1), 1.0)


def test_atmosphere_is_referenced_to_mean_sea_level():
    """Issue 10 item 9: the same look from 10 km above mean sea level down to the sea deviates by the same
    angle where the geoid is 105 m below the ellipsoid (south of India) and 63 m above it (New Guinea); with the
    atmosphere referenced to h = 0 the two differed by 1.4 % (measured before the fix)."""
    from boresight.geodesy import ecef_from_ned, geodetic2ecef
    from boresight.geodesy.geoid import egm96
    from boresight.refraction import refract_los

    r = np.radians
    deviations = []
    for lon in (78.0, 145.0):
        n = float(egm96().undulation(r(5.0), r(lon)))
        centre = geodetic2ecef(r(5.0), r(lon), 10_000.0 + n)[None]
        nadir = r(np.array([70.0, 80.0, 84.0]))
        d_ned = np.stack([np.sin(nadir), np.zeros(3), np.cos(nadir)], axis=1)
        los = (ecef_from_ned(r(5.0), r(lon)) @ d_ned[..., None])[..., 0]
        chord, reaches = refract_los(STANDARD, np.repeat(centre, 3, 0), los, n)
        assert reaches.all()
        deviations.append(np.arccos(np.clip(np.sum(chord * los, axis=1), -1, 1)))
        assert -110.0 < n < -100.0 if lon == 78.0 else 60.0 < n < 65.0
    rel = np.abs(deviations[0] / deviations[1] - 1.0)
    assert rel.max() < 3e-6  # measured 2e-7 … 2.7e-6 (the spheres' radii differ by 168 m)


def test_compiled_refraction_equals_numpy():
    """The compiled vertical frame and refraction pass against the numpy path, on 200 000 random rays (nadir
    to 5° above the horizon, cameras 100 m–20 km, targets −100 m–5 km, some above the camera)."""
    from boresight.geodesy import ecef_from_ned, geodetic2ecef
    from boresight.refraction import STANDARD, refract_los, vertical_frame

    rng = np.random.default_rng(0)
    n = 200_000
    lat = np.radians(rng.uniform(-80, 80, n))
    lon = np.radians(rng.uniform(-180, 180, n))
    c = geodetic2ecef(lat, lon, rng.uniform(100, 20000, n))
    tilt, az = np.radians(rng.uniform(0, 95, n)), np.radians(rng.uniform(0, 360, n))
    d_ned = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], 1)
    d = (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0]
    h_t = rng.uniform(-100, 5000, n)
    for a, b in zip(vertical_frame(c, d, engine="numpy"), vertical_frame(c, d)):
        assert np.max(np.abs(a - b)) <= 4.5e-16  # measured 4.4e-16 (azimuth), others identical
    a, reach_a = refract_los(STANDARD, c, d, h_t, engine="numpy")
    b, reach_b = refract_los(STANDARD, c, d, h_t)
    assert np.array_equal(reach_a, reach_b) and 190_000 < reach_a.sum() < n
    # measured: 2.4e-14 rad at most (grazing rays), 87 % of the chords identical to the bit
    assert np.max(np.linalg.norm(a - b, axis=1)) < 3e-14
    assert np.mean(np.all(a == b, axis=1)) > 0.8
