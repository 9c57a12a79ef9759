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
def test_path_integral_agrees_with_fine_ray_trace(h_t):
    h0 = 10_000.0
    nadirs = np.radians([40.0, 60.0, 70.0, 78.0, 82.0, 84.0])
    reference = ray_trace(STANDARD, h0, nadirs, h_t)
    ours_true, chord = apparent_to_true(STANDARD, R, h0, nadirs, h_t)
    theta_ours = np.arctan2(chord * np.sin(ours_true), R + h0 - chord * np.cos(ours_true))
    ground = np.abs(theta_ours - reference) * (R + h_t)
    assert np.all(chord < 105e3)
    # docs/terrain.md: ≤ 0.5 µm on the ground up to 100 km (measured 0.25 µm; 0.18 µm with the integral over r)
    assert ground.max() < 5e-7, ground


def quadpack_central_angle(atm, radius, h0, nadir, h_t):
    """Independent reference: the central angle as the integral over r, c/(r·sqrt(n²r² − c²)), by QUADPACK
    (scipy.integrate.quad, adaptive) on each layer's piece, n from Atmosphere.refractivity; r = r_b + Δr·x²
    on each piece takes the square root away at a grazing bottom."""
    from scipy.integrate import quad

    bounds = atm.layers[1:, 4]
    n_of = lambda h: 1.0 + float(atm.refractivity(h))  # noqa: E731
    c = n_of(h0) * (radius + h0) * np.sin(nadir)
    cuts = [h_t, *(b for b in bounds if h_t < b < h0), h0]
    total = 0.0
    for a, b in zip(cuts[:-1], cuts[1:]):

        def f(x, a=a, b=b):
            r = radius + a + (b - a) * x * x
            return c / (r * np.sqrt((n_of(r - radius) * r) ** 2 - c * c)) * 2.0 * (b - a) * x

        total += quad(f, 0.0, 1.0, epsabs=1e-16, epsrel=1e-14, limit=500)[0]
    return total


def test_path_integral_agrees_with_quadpack_over_the_envelope():
    """The path integral over the issue-45 envelope — cameras 300 m–20 km (across the 11 km layer boundary),
    targets −500–9 000 m, rays to within 0.01° of grazing the target's height (slant ranges to 550 km) — against
    QUADPACK on the integral over r: ≤ 1 µm on the ground to 89.9° of incidence at the target (measured
    0.57 µm), ≤ 10 µm to 89.99° (measured 6.0 µm, where the reference's own near-singularity sets the
    figure).  The former 48-node quadrature over r was 0.4 m off at 20 km and 89.4°."""
    import warnings

    from boresight.refraction import path_central_angle

    worst = {89.9: 0.0, 89.99: 0.0}
    cases = (
        (300.0, -500.0),
        (5000.0, 0.0),
        (12000.0, 3000.0),
        (20000.0, -500.0),
        (20000.0, 9000.0),
    )
    for k, (h0, h_t) in enumerate(cases):
        radius = (6.335e6, 6.40e6)[k % 2]
        n0, n_t = 1.0 + STANDARD.refractivity(np.array([h0, h_t]))
        w = np.radians([30.0, 70.0, 85.0, 89.0, 89.9, 89.99])
        nadir = np.arcsin(n_t * (radius + h_t) * np.sin(w) / (n0 * (radius + h0)))
        ours = path_central_angle(STANDARD, radius, h0, nadir, h_t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # QUADPACK's roundoff notice at its 1e-14 tolerance
            ref = np.array([quadpack_central_angle(STANDARD, radius, h0, z, h_t) for z in nadir])
        ground = np.abs(ours - ref) * radius
        worst[89.9] = max(worst[89.9], ground[:5].max())
        worst[89.99] = max(worst[89.99], ground[5])
    assert worst[89.9] < 1e-6 and worst[89.99] < 1e-5, worst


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
    """The compiled central angle (n from cubic Hermite on a 4 m table, Newton stopped at 1e-7 m) against the
    numpy evaluation of US-76's formulas at every node (12 Newton steps): same turning rays; < 1e-13 rad at worst
    (0.6 µm on the ground; measured 2.0e-14 rad, 0.13 µm) and < 3e-14 rad for 99.9 % of rays (measured
    1.2e-14)."""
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
        assert d.max() < 1e-13 and np.quantile(d, 0.999) < 3e-14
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
    # the numpy path integral throughout (its central angle too, since session 25) against the compiled table:
    # measured 7.3e-13 rad at most (grazing rays: 0.4 µm at 500 km), 99.9 % within 2.6e-13 rad
    gap = np.linalg.norm(a - b, axis=1)
    assert gap.max() < 1e-12 and np.quantile(gap, 0.999) < 3e-13


def _gap_m(a, b):
    """Distance (m) between two Located results' points, on the rows *a* locates."""
    ok = a.ok
    return np.linalg.norm(
        geodetic2ecef(a.lat[ok], a.lon[ok], a.h[ok]) - geodetic2ecef(b.lat[ok], b.lon[ok], b.h[ok]),
        axis=1,
    )


def _envelope():
    """(latitude, camera height, target height, degrees off nadir) of the frames the table tests cover: 195."""
    for lat in (0.0, 45.0, 80.0):
        for h0 in (50.0, 5000.0, 12000.0, 20000.0):
            for h_t in (-500.0, 0.0, 3000.0, 9000.0):
                if h_t < h0 - 40.0:
                    for tilt in (30.0, 70.0, 80.0, 85.0, 88.0):
                        yield lat, h0, h_t, tilt


def _frame_grid(lat, h0, tilt, n_side=128, distortion=None):
    from boresight.camera import Camera
    from boresight.sensor import Frames, SensorModel

    cam = Camera.from_focal_mm(1000, 1000, 100.0, 10.0)  # 5.7° across
    if distortion is not None:
        cam = Camera.from_focal_mm(1000, 1000, 100.0, 10.0, distortion=distortion)
    u, v = np.meshgrid(np.linspace(0, 999, n_side), np.linspace(0, 999, n_side))
    frames = Frames.from_degrees(lat, 10.0, h0, 20.0, 0, 0, [tilt, 0.0], u.ravel(), v.ravel())
    return SensorModel(cam), frames


def test_a_frames_table_agrees_with_the_integral_over_the_envelope(monkeypatch):
    """A frame's pixels are refracted through a table of the frame's own — one polynomial in the incidence w and
    the radius (the fused kernel) or, where it does not hold, a pieced table whose pieces that fail their check
    are integrated ray by ray (refract_los).  Against the integral ray by ray, over cameras 50 m–20 km, targets
    −500–9 000 m, latitudes 0–80° and views from 30° off nadir to past the horizon (slant ranges to 511 km): the
    same statuses, ≤ 0.1 mm on the ground (measured 0.048 mm, a ray 500 km out; the requirement is 1 mm); the
    fused kernel takes 177 of the 195 frames — the others reach the horizon, and the pieced table takes them."""
    from boresight import geolocate, refraction

    worst, fused, frames_seen = 0.0, 0, 0
    for lat, h0, h_t, tilt in _envelope():
        sensor, frames = _frame_grid(lat, h0, tilt)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 16384)
        table = locate(sensor, frames, h_t)
        fused += geolocate._locate_refracted(sensor, frames, h_t, STANDARD) is not None
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 10**12)
        exact = locate(sensor, frames, h_t)
        assert np.array_equal(table.status, exact.status), (lat, h0, h_t, tilt)
        if table.ok.any():
            worst = max(worst, float(_gap_m(table, exact).max()))
        frames_seen += 1
    assert worst < 1e-4 and frames_seen == 195, (worst, frames_seen)
    assert fused >= 170, fused


def test_a_runs_height_polynomials_agree_with_the_integral_over_the_envelope(monkeypatch):
    """A run of one camera whose rays end at heights of their own (a DEM's pass) is refracted through the run's
    polynomials in w at five Chebyshev nodes in height (refract_los, height_polynomials) or, where they do not
    hold, the pieced table.  Over the envelope of the frames' table test (cameras 50 m–20 km, targets −500–9 000 m,
    latitudes 0–80°, 30° off nadir to past the horizon), each pixel's target height spread over 1 km above the
    frame's (to 300 m below the camera), against the integral ray by ray: the same statuses; the polynomials take
    111 of the 183 frames refracted through a table and agree to ≤ 5 µm on the ground (measured 4.2 µm, from 50 m
    at 85° off nadir); the pieced table takes the others — rays that reach the horizon, spans across the
    tropopause — to ≤ 0.12 mm (measured 0.098 mm, a ray 388 km out; the requirement is 1 mm)."""
    from boresight import refraction

    taken = []
    polynomial_run = refraction._polynomial_run

    def counted(*args, **kwargs):
        redo = polynomial_run(*args, **kwargs)
        taken.append(redo is not None)
        return redo

    monkeypatch.setattr(refraction, "_polynomial_run", counted)
    worst = {True: 0.0, False: 0.0}
    frames_seen = 0
    rng = np.random.default_rng(11)
    for lat, h0, h_t, tilt in _envelope():
        sensor, frames = _frame_grid(lat, h0, tilt)
        h = np.minimum(h_t + rng.uniform(0.0, 1000.0, len(frames)), h0 - 300.0)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 16384)
        calls = len(taken)
        table = locate(sensor, frames, h)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 10**12)
        exact = locate(sensor, frames, h)
        assert np.array_equal(table.status, exact.status), (lat, h0, h_t, tilt)
        if len(taken) > calls and table.ok.any():
            path = taken[-1]
            worst[path] = max(worst[path], float(_gap_m(table, exact).max()))
        frames_seen += 1
    # the count may move by a frame or two where a check's miss is within a CPU's last bits of its tolerance
    assert frames_seen == 195 and sum(taken) >= 108 and len(taken) == 183, (sum(taken), len(taken))
    assert worst[True] < 5e-6 and worst[False] < 1.2e-4, worst


def test_a_distorted_frames_pieced_table_agrees_with_the_integral(monkeypatch):
    """With distortion the fused kernel does not apply: refract_los's pieced table per run, against the integral
    ray by ray — the same statuses, ≤ 2 µm (measured 0.014 µm at 43 km, 0.87 µm to the horizon at 312 km),
    45° N, 9 km, 75° and 86.5° off nadir."""
    from boresight import refraction

    for tilt in (75.0, 86.5):
        sensor, frames = _frame_grid(45.0, 9000.0, tilt, distortion=(-0.05, 0.01, 0.0, 1e-4, -1e-4))
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 16384)
        table = locate(sensor, frames, 0.0)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 10**12)
        exact = locate(sensor, frames, 0.0)
        assert np.array_equal(table.status, exact.status) and table.ok.sum() > 1000
        assert _gap_m(table, exact).max() < 2e-6


def test_a_frames_table_on_a_dem_agrees_with_the_integral(monkeypatch):
    """On a DEM each ray's pass ends at its own height: the run's table gains a height axis — the run's
    polynomials in w at five Chebyshev nodes in height (height_polynomials; the pieced table where they do not
    hold).  A frame 75° off nadir from 10 km over 2 km of fractal relief, located with the table and with the
    integral ray by ray: the same statuses, ≤ 5 µm apart (measured 3.5 µm here, median 54 nm; 11.6 µm on the
    benchmark frame's 1024² rays and 1.0 µm on the DTED scene of benchmarks/bench_dem_real.py).  The polynomials
    miss the integral's central angle by 2e-14 rad; the chord's angle moves ≈ 50× as much (R / range), and a hit
    on a slope seen at a grazing angle several times that again.  The pieced table it replaced was within
    0.25 µm here, 0.77 µm on the 1024² rays: both are far inside the 1 mm the model asks."""
    from _factories import oblique_over_relief
    from boresight import refraction
    from boresight.geolocate import locate_dem

    dem, sensor, frames = oblique_over_relief(256)
    monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 16384)
    table = locate_dem(sensor, frames, dem)
    monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 10**12)
    exact = locate_dem(sensor, frames, dem)
    assert np.array_equal(table.status, exact.status) and table.ok.mean() > 0.99
    assert _gap_m(table, exact).max() < 5e-6


def test_project_through_a_frames_table_agrees_with_the_integral_over_the_envelope(monkeypatch):
    """`project` with refraction: a frame's points (a run of one camera) are turned to their apparent directions
    by the run's polynomials of the deviation at five height nodes or, where they do not hold, a pieced table of
    deviations, each checked against the secant on the integral (apparent_los); the polynomials take 116 of the
    186 runs (measured).  Against the secant on the integral ray by ray, over cameras 50 m–20 km, targets −500–9 000 m
    (heights spread by 300 m about them off the equator: the table's height axis), latitudes 0–80° and views
    from 30° off nadir to the horizon: the same statuses, ≤ 1e-6 px and ≤ 20 µm on the ground (measured 1.9e-7 px
    and 6.2 µm, 64² points a frame); the table does ≥ 97 % of the points (measured 97.8 %; the rest: the pieces
    that fail their check, near grazing)."""
    from boresight import refraction
    from boresight.geolocate import project

    rows = {"integral": 0, "all": 0, "fell": 0}
    integral = refraction._apparent_integral

    def counted(atm, chord, *frame, **kw):
        rows["integral"] += len(chord)
        return integral(atm, chord, *frame, **kw)

    monkeypatch.setattr(refraction, "_apparent_integral", counted)
    taken = []
    polynomial_run = refraction._polynomial_run

    def polynomials(*args, **kw):
        redo = polynomial_run(*args, **kw)
        taken.append(redo is not None)
        return redo

    monkeypatch.setattr(refraction, "_polynomial_run", polynomials)
    worst_px, worst_m, frames_seen = 0.0, 0.0, 0
    for lat, h0, h_t, tilt in _envelope():
        sensor, frames = _frame_grid(lat, h0, tilt, n_side=64)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 10**12)
        ground = locate(sensor, frames, h_t)
        ok = ground.ok
        if not ok.any():
            continue
        one = frames.take(np.flatnonzero(ok)[:1])
        spread = 0.0 if lat == 0.0 else 300.0
        h = ground.h[ok] + spread * np.random.default_rng(7).uniform(0.0, 1.0, ok.sum())
        exact = project(sensor, one, ground.lat[ok], ground.lon[ok], h)
        monkeypatch.setattr(refraction, "TABLE_MIN_RAYS", 1000)
        before = rows["integral"]
        table = project(sensor, one, ground.lat[ok], ground.lon[ok], h)
        if ok.sum() >= 1000:  # a run the table takes
            rows["all"] += int(ok.sum())
            rows["fell"] += rows["integral"] - before
        assert np.array_equal(table.status, exact.status), (lat, h0, h_t, tilt)
        gap = np.hypot(table.u - exact.u, table.v - exact.v)
        seen = np.isfinite(gap)
        if seen.any():
            worst_px = max(worst_px, float(gap[seen].max()))
            ifov = 1e-4  # rad a pixel: 10 µm at 100 mm
            worst_m = max(worst_m, float((gap[seen] * ifov * exact.slant_range[seen]).max()))
        frames_seen += 1
    assert frames_seen == 195, frames_seen
    assert worst_px < 1e-6 and worst_m < 2e-5, (worst_px, worst_m)
    assert rows["fell"] <= 0.03 * rows["all"], rows
    assert sum(taken) >= 110 and len(taken) == 186, (sum(taken), len(taken))


def test_a_frame_refracted_without_its_vertical_planes_gives_the_same_chords():
    """refract_los of one camera's ≥ 16 384 rays given no frame takes its polynomials' span of nadir angles from the
    rays' cosines and makes the vertical planes only for the rays the polynomials do not hold (session 29): the
    same chords and reaches, bit for bit, as through vertical_frame — to one height and to each ray's own, from
    30° off nadir to past the horizon (paths that turn back above their height among them); and needs_frame says where a
    caller must make the frame itself (several cameras, a small job)."""
    from boresight.chain import pixel2ray
    from boresight.refraction import needs_frame, refract_los, vertical_frame

    rng = np.random.default_rng(29)
    redone = 0
    for lat, h0, tilt in (
        (0.0, 9000.0, 30.0),
        (45.0, 10_000.0, 75.0),
        (60.0, 20_000.0, 88.0),
        (10.0, 3000.0, 89.0),
    ):
        sensor, frames = _frame_grid(lat, h0, tilt)
        centre, los, _ = pixel2ray(sensor, frames)
        assert not needs_frame(centre, los)
        frame = vertical_frame(centre, los)
        for h in (np.full(len(los), 150.0), rng.uniform(-500.0, 2500.0, len(los))):
            a = refract_los(STANDARD, centre, los, h)
            b = refract_los(STANDARD, centre, los, h, frame=frame)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), (lat, h0, tilt)
            redone += int(np.count_nonzero(~a[1]))
    assert redone > 0  # paths that turn back above their height among them
    two = np.concatenate([centre[:10], centre[10:] + 1.0])
    assert needs_frame(two, los) and needs_frame(centre[:100], los[:100])
