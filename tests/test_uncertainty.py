"""Per-target uncertainty (docs/model.md §10): calibrated against Monte-Carlo, CEP/CE90 from the ellipse itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from boresight.accuracy import position_errors
from boresight.camera import Camera
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.geolocate import locate, project
from boresight.sensor import Frames, Noise, SensorModel
from boresight.simulate.oblique import point_gimbal
from boresight.terrain import intersect_height
from boresight.uncertainty import ellipse_radius, predict_uncertainty

TRIALS = 4000


def test_ellipse_radius_against_sampling(rng):
    for s1, s2 in ((1.0, 1.0), (6.0, 1.0), (20.0, 1.0), (3.0, 2.0)):
        r = np.hypot(rng.normal(0, s1, 400_000), rng.normal(0, s2, 400_000))
        cep = ellipse_radius(np.array([s1]), np.array([s2]), 0.5)[0]
        ce90 = ellipse_radius(np.array([s1]), np.array([s2]), 0.9)[0]
        assert abs(np.mean(r <= cep) - 0.5) < 0.003 and abs(np.mean(r <= ce90) - 0.9) < 0.002
    # circular formulas are wrong for the 6:1 ellipses of 80° tilt: 2.146·σ_max overstates CE90 by 30 %,
    # 2.146·σ_rms understates it by 7 %
    s1, s2 = 6.0, 1.0
    exact = ellipse_radius(np.array([s1]), np.array([s2]), 0.9)[0]
    assert 1.28 < 2.146 * s1 / exact < 1.31
    assert 0.92 < 2.146 * math.sqrt((s1 * s1 + s2 * s2) / 2) / exact < 0.94


NOISE = Noise(
    position_m=(0.1, 0.1, 0.2),
    attitude_rad=tuple(math.radians(x) for x in (0.008, 0.005, 0.005)),
    gimbal_rad=(math.radians(0.002),) * 2,
    pixel_px=0.5,
)


def _oblique_scene(tilt_deg, range_km, h_t=800.0):
    """A camera looking east at *tilt_deg* off nadir at a point of height h_t about *range_km* away: (sensor,
    the exact frames with the point's pixel, the point (lat, lon, h))."""
    sensor = SensorModel(Camera.from_focal_mm(4096, 4096, 1000.0, 7.5), "roll-pitch", noise=NOISE)
    lat_a, lon_a = math.radians(34.0), math.radians(108.0)
    # aircraft altitude so that the LOS at this tilt reaches h_t at about this slant range
    tilt = math.radians(tilt_deg)
    h_a = (
        h_t
        + range_km * 1e3 * math.cos(tilt)
        + (range_km * 1e3 * math.sin(tilt)) ** 2 / (2 * 6.37e6)
    )
    los_ned = np.array([0.0, math.sin(tilt), math.cos(tilt)])  # looking east
    centre = geodetic2ecef(lat_a, lon_a, h_a)[None]
    los = (ecef_from_ned(lat_a, lon_a) @ los_ned)[None]
    lat_t, lon_t, h_hit, rng_m, status = intersect_height(centre, los, h_t)
    target = geodetic2ecef(lat_t, lon_t, h_hit)
    gimbal = point_gimbal(
        sensor,
        np.array([lat_a]),
        np.array([lon_a]),
        np.array([h_a]),
        np.zeros(1),
        np.zeros(1),
        np.zeros(1),
        target,
    )
    exact = Frames(
        np.array([lat_a]),
        np.array([lon_a]),
        np.array([h_a]),
        np.zeros(1),
        np.zeros(1),
        np.zeros(1),
        gimbal,
        np.zeros(1),
        np.zeros(1),
    )
    pix = project(sensor, exact, lat_t, lon_t, h_hit)
    frames = Frames(
        exact.lat,
        exact.lon,
        exact.h,
        exact.yaw,
        exact.pitch,
        exact.roll,
        exact.gimbal,
        pix.u,
        pix.v,
    )
    return sensor, frames, (lat_t, lon_t, h_hit)


def _noisy(frames, rng, n):
    """*n* noisy measurements (position, attitude, gimbal, pixel — the sensor's noise) of one exact frame."""
    from boresight.geodesy import ecef2geodetic

    d_ned = rng.normal(0, 1, (n, 3)) * np.asarray(NOISE.position_m)
    ant = (
        geodetic2ecef(frames.lat, frames.lon, frames.h)
        + (ecef_from_ned(frames.lat[0], frames.lon[0]) @ d_ned[..., None])[..., 0]
    )
    la, lo, hh = ecef2geodetic(ant)
    att = rng.normal(0, 1, (n, 3)) * np.asarray(NOISE.attitude_rad)
    gim = rng.normal(0, 1, (n, 2)) * np.asarray(NOISE.gimbal_rad)
    px = rng.normal(0, NOISE.pixel_px, (n, 2))
    return Frames(
        la,
        lo,
        hh,
        att[:, 0],
        att[:, 1],
        att[:, 2],
        frames.gimbal + np.c_[gim, np.zeros(n)],
        frames.u + px[:, 0],
        frames.v + px[:, 1],
    )


@pytest.mark.parametrize(
    "tilt_deg, range_km, sigma_h",
    [(70.0, 25.0, 0.0), (78.0, 50.0, 0.0), (85.0, 100.0, 0.0), (78.0, 50.0, 8.0)],
)
def test_predicted_cep_ce90_are_calibrated(tilt_deg, range_km, sigma_h):
    rng = np.random.default_rng(int(tilt_deg * 10 + range_km))
    sensor, frames_exact, (lat_t, lon_t, h_hit) = _oblique_scene(tilt_deg, range_km)
    pred = predict_uncertainty(sensor, frames_exact, lat_t, lon_t, h_hit, sigma_h=sigma_h)
    assert pred.major[0] / pred.minor[0] > 1.5  # elongated along the range
    # Monte-Carlo: noisy measurements of the same truth, located on the true height
    n = TRIALS
    noisy = _noisy(frames_exact, rng, n)
    # a height error of the (flat) surface: every trial meets the terrain dh higher or lower (DTED1: σ ≈ 8 m)
    dh = rng.normal(0.0, 1.0, n) * sigma_h
    loc = locate(sensor, noisy, h_hit + dh)
    assert loc.ok.all()
    err, _ = position_errors(lat_t, lon_t, h_hit, loc.lat, loc.lon, loc.h - dh)
    inside_cep = np.mean(err <= pred.cep[0])
    inside_ce90 = np.mean(err <= pred.ce90[0])
    assert abs(inside_cep - 0.5) <= 0.02, inside_cep  # issue #5: 50 ± 2 %
    assert abs(inside_ce90 - 0.9) <= 0.02, inside_ce90  # 90 ± 2 %


@pytest.mark.parametrize("slope_en", [(0.3, 0.1), (-0.1, 0.25)])
def test_predicted_uncertainty_on_a_slope_is_calibrated(slope_en):
    """The slope term: Monte-Carlo on a DEM that is a tilted plane through the target (facing the camera, and
    falling away from it), located by the first-hit kernel — CEP/CE90 hold 50/90 ± 2 %, LE90 90 ± 2 %."""
    from boresight.geolocate import locate_dem
    from boresight.terrain.dem import dem_from_array, dem_slope

    rng = np.random.default_rng(int(100 * abs(slope_en[0])) + 7)
    sensor, frames_exact, (lat_t, lon_t, h_hit) = _oblique_scene(78.0, 50.0)
    # a plane in (east, north) about the target, on 10 m posts over ± 4 km
    step, half = 10.0, 400
    r_n, r_e = 6_356_000.0 + h_hit[0], 6_386_000.0 + h_hit[0]  # metres per radian, near 34° N
    north = step * np.arange(-half, half + 1)
    east = step * np.arange(-half, half + 1)
    h = h_hit[0] + slope_en[0] * east[None, :] + slope_en[1] * north[:, None]
    dlat, dlon = step / r_n, step / (r_e * math.cos(lat_t[0]))
    dem = dem_from_array(
        h,
        math.degrees(lat_t[0] - half * dlat),
        math.degrees(lon_t[0] - half * dlon),
        math.degrees(dlat),
        math.degrees(dlon),
    )
    slope = dem_slope(dem, lat_t, lon_t)
    assert np.allclose(slope, [slope_en], atol=0.003)  # the plane's slope, as the DEM reports it
    pred = predict_uncertainty(sensor, frames_exact, lat_t, lon_t, h_hit, slope=slope)
    loc = locate_dem(sensor, _noisy(frames_exact, rng, TRIALS), dem)
    assert loc.ok.all()
    err, dz = position_errors(lat_t, lon_t, h_hit, loc.lat, loc.lon, loc.h)
    assert abs(np.mean(err <= pred.cep[0]) - 0.5) <= 0.02
    assert abs(np.mean(err <= pred.ce90[0]) - 0.9) <= 0.02
    assert abs(np.mean(np.abs(dz) <= pred.le90[0]) - 0.9) <= 0.02


def test_predicted_uncertainty_with_calibration_covariance_is_calibrated():
    """The calibration-covariance term: each Monte-Carlo trial locates with a boresight drawn from the
    calibration's covariance (a correlated 3 × 3, larger than the measurement noise) — CEP/CE90 hold
    50/90 ± 2 %; without the term they would not."""
    rng = np.random.default_rng(31)
    sensor, frames_exact, (lat_t, lon_t, h_hit) = _oblique_scene(78.0, 50.0)
    sig = np.radians([0.02, 0.015, 0.01])
    corr = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, -0.3], [0.0, -0.3, 1.0]])
    cov = corr * np.outer(sig, sig)
    pred = predict_uncertainty(
        sensor, frames_exact, lat_t, lon_t, h_hit, param_cov=cov, param_free=["boresight"]
    )
    plain = predict_uncertainty(sensor, frames_exact, lat_t, lon_t, h_hit)
    assert pred.ce90[0] > 1.5 * plain.ce90[0]  # the term matters here
    n = 2000
    draws = rng.multivariate_normal(np.zeros(3), cov, n)
    noisy = _noisy(frames_exact, rng, n)
    lat, lon, h = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        loc = locate(sensor.with_values(boresight=draws[k]), noisy.take(np.array([k])), h_hit)
        lat[k], lon[k], h[k] = loc.lat[0], loc.lon[0], loc.h[0]
    err, _ = position_errors(lat_t, lon_t, h_hit, lat, lon, h)
    assert abs(np.mean(err <= pred.cep[0]) - 0.5) <= 0.025, np.mean(err <= pred.cep[0])
    assert abs(np.mean(err <= pred.ce90[0]) - 0.9) <= 0.02, np.mean(err <= pred.ce90[0])
    assert np.mean(err <= plain.ce90[0]) < 0.8


def test_ellipse_radius_newton_equals_bisection_and_is_row_independent(rng):
    """The safeguarded Newton root equals sixty bisection halvings of the same quadrature to ≤ 2e-15 relative
    (measured 1.3e-15 over these 20 000 rows: a few ulp), near-segment ellipses (1e-9:1, Gauss–Hermite)
    included; and a row's radius is the same whatever other rows share the call (so a live packet and the
    batch chunk give the same digits)."""
    from boresight.uncertainty import _Inside

    s1 = rng.uniform(0.1, 100.0, 20_000)
    s2 = s1 * rng.uniform(0.001, 1.0, 20_000)
    s2[:50] = s1[:50] * 1e-9
    inside = _Inside(s1, s2)
    for p in (0.5, 0.9):
        got = ellipse_radius(s1, s2, p)
        lo, hi = np.zeros_like(s1), 4.0 * s1 + 1e-12
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            below = inside(mid)[0] < p
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        assert np.max(np.abs(got / (0.5 * (lo + hi)) - 1.0)) <= 2e-15
        alone = [ellipse_radius(s1[i : i + 1], s2[i : i + 1], p)[0] for i in range(0, 20_000, 97)]
        assert np.array_equal(alone, got[::97])


def test_the_half_rules_give_the_full_rules_probability():
    """P(R) and dP/dR from the 48 Gauss–Legendre nodes below π/2 at twice their weights, and from the 32 positive
    Gauss–Hermite nodes, against the 96-node rule over [0, π] and the 64-node rule written out here: the
    integrands read the angle through cos² and sin² and z through z², and the nodes are symmetric, so only the
    rounding differs (measured on these 20 000 rows: ≤ 6.9e-16 and 2.0e-15 relative for the polar branch's P and
    dP/dR, ≤ 3.9e-16 and 6.5e-16 for the segment's)."""
    from scipy.special import erf

    from boresight.uncertainty import _Inside

    rng = np.random.default_rng(3)
    n = 20_000
    s1 = np.exp(rng.uniform(-3.0, 6.0, n))
    s2 = s1 / np.exp(rng.uniform(0.0, np.log(1e4), n))
    r = s1 * rng.uniform(0.05, 3.0, n)
    p, dp = _Inside(s1, s2)(r)
    x, w = np.polynomial.legendre.leggauss(96)
    theta, w = 0.5 * np.pi * (x + 1.0), 0.5 * np.pi * w
    polar = s1 / s2 < 8.0
    a, b, rr = s1[polar], s2[polar], r[polar]
    q = np.cos(theta)[None] ** 2 / (a * a)[:, None] + np.sin(theta)[None] ** 2 / (b * b)[:, None]
    e = np.exp(-0.5 * (rr * rr)[:, None] * q)
    full_p = ((1.0 - e) / q * w).sum(axis=1) / (np.pi * a * b)
    full_dp = rr * (e * w).sum(axis=1) / (np.pi * a * b)
    assert np.max(np.abs(p[polar] / full_p - 1.0)) <= 1.5e-15
    assert np.max(np.abs(dp[polar] / full_dp - 1.0)) <= 4e-15
    z, wz = np.polynomial.hermite_e.hermegauss(64)
    wz = wz / np.sqrt(2.0 * np.pi)
    seg = ~polar
    a, b, rr = s1[seg], s2[seg], r[seg]
    x2 = b[:, None] * z[None]
    r2 = (rr * rr)[:, None]
    rest = np.sqrt(np.maximum(r2 - x2 * x2, 0.0))
    scale = np.sqrt(2.0) * a
    t = rest / scale[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(rest > 0, np.exp(-t * t) * r2 / rest, 0.0)
    full_p = (erf(t) * wz).sum(axis=1)
    full_dp = (slope * wz).sum(axis=1) * (2.0 / np.sqrt(np.pi)) / scale / rr
    assert seg.sum() > 10_000
    assert np.max(np.abs(p[seg] / full_p - 1.0)) <= 1e-15
    assert np.max(np.abs(dp[seg] / full_dp - 1.0)) <= 1.5e-15


def test_the_root_finders_start_is_what_fit_start_makes_and_ends_in_two_evaluations():
    """The stored start of CEP and CE90 (``data/radius_start.json``) is what ``_fit_start`` makes now, lies within
    1.2e-8 of the root over 200 000 random axis ratios from 1e-12 to 1 (measured 1.15e-8 for 0.5, 5.3e-11 for
    0.9), and Newton's method then takes 1.9 evaluations of P a row where the circular start took 4.7 (measured
    1.88 and 1.83 against 4.74 and 4.77) — the root the same to 2e-15 (both stop within 16 ulp of it)."""
    from boresight import uncertainty
    from boresight.uncertainty import _Inside, _plain_start, _radius, _start_radius

    np.testing.assert_allclose(
        uncertainty._fit_start(), uncertainty._start_coef(), rtol=0, atol=1e-15
    )
    rng = np.random.default_rng(11)
    n = 100_000
    rho = np.maximum(
        np.concatenate([rng.uniform(0, 1, n), np.exp(rng.uniform(np.log(1e-12), 0, n))]), 1e-12
    )
    s1 = np.exp(rng.uniform(-5.0, 8.0, rho.size))
    s2 = s1 * rho
    inside = _Inside(s1, s2)
    for p, start_err in ((0.5, 1.2e-8), (0.9, 1e-10)):
        prob = np.full(rho.size, p)
        evaluations = []

        def counting(r, rows=None):
            evaluations[-1] += r.size
            return inside(r, rows)

        roots = []
        for start in (None, _plain_start(s1, s2, prob)):
            evaluations.append(0)
            roots.append(_radius(counting, s1, s2, prob, start))
        assert np.max(np.abs(_start_radius(s1, s2, prob) / roots[0] - 1.0)) <= start_err
        assert np.max(np.abs(roots[0] / roots[1] - 1.0)) <= 2e-15
        ours, circular = (e / rho.size for e in evaluations)
        assert ours <= 1.95 and circular >= 4.6, (ours, circular)


def test_inside_derivative_against_finite_differences():
    """dP/dR of both branches (polar below an 8:1 axis ratio, Gauss–Hermite beyond) against central
    differences (measured ≤ 5.0e-10 relative; asserted 1e-9)."""
    from boresight.uncertainty import _Inside

    s1, s2 = np.array([1.0, 6.0, 20.0, 50.0]), np.array([1.0, 1.0, 1.0, 0.5])
    inside = _Inside(s1, s2)
    for r in (0.5 * s1, 1.2 * s1, 2.0 * s1):
        h = 1e-6 * r
        fd = (inside(r + h)[0] - inside(r - h)[0]) / (2 * h)
        assert np.allclose(inside(r)[1], fd, rtol=1e-9, atol=0)


def _radius_agree(x, y, p):
    """The compiled and the numpy radius of the same rows within what floating point allows: the radius r
    solves F(r) = p, F summed by a quadrature whose last bits depend on the CPU (FMA contraction, vector
    width: issue 42 item 15) — an error δF of a few ε moves the root by δF / F'(r), i.e. relatively
    δF / (r F'(r)), and r F'(r) = −2 (1 − p) ln(1 − p) for a circle (the ellipse's is of the same order):
    8 ε over that. Measured on a generic x86-64 target: 1.74 ε over it; bit for bit on the CPU they were
    written on."""
    eps = np.finfo(float).eps
    g = -2.0 * (1.0 - p) * np.log1p(-p)
    assert np.all(np.abs(x - y) <= 8.0 * eps * np.abs(y) / g)


def test_compiled_radius_is_the_numpy_radius(rng, monkeypatch):
    """The compiled root finder (what the live locator turns on) gives the polar rows' radii of the numpy
    quadrature and Newton iteration (the sums in numpy's pairwise order), within floating point's conditioning
    of the root (:func:`_radius_agree`), over 200 random calls — axes over twenty decades, ratios 1 to 20 (both
    branches in one call), circles, probabilities 0.01–0.999 — and a call of 5 000 rows."""
    from boresight import uncertainty
    from boresight.uncertainty import _Inside, _radii, _radius

    monkeypatch.setattr(uncertainty, "compiled_radii", True)
    rows = 0
    for trial in range(200):
        n = int(rng.integers(1, 300))
        a = np.exp(rng.uniform(-8.0, 12.0, n))
        b = a if trial % 5 == 0 else a / np.exp(rng.uniform(0.0, np.log(20.0), n))
        p = rng.choice([0.5, 0.9, 0.95, 0.99, rng.uniform(0.01, 0.999)], n)
        s1, s2 = np.maximum(a, b), np.minimum(a, b)
        _radius_agree(_radii(s1, s2, p), _radius(_Inside(s1, s2), s1, s2, p), p)
        rows += n
    assert rows > 25_000
    s1 = np.exp(rng.uniform(-3.0, 6.0, 5000))
    s2 = s1 / np.exp(rng.uniform(0.0, np.log(20.0), 5000))
    _radius_agree(_radii(s1, s2, 0.9), _radius(_Inside(s1, s2), s1, s2, 0.9), np.full(5000, 0.9))


def test_a_projection_jacobian_row_is_the_same_whatever_else_is_in_the_call(rng):
    """``predict_uncertainty`` projects the points and their three moves in one call: each row's pixel and
    derivatives must be those of a call of its own rows — bit for bit, with free parameters and without."""
    from _factories import random_frames
    from boresight.jacobian import projection_jacobian
    from conftest import full_error_sensor

    sensor = full_error_sensor("az-el")
    frames = random_frames(rng, 30, sensor, max_gimbal_deg=60.0)
    out = locate(sensor, frames, height=0.0)
    ok = out.ok
    frames, lat, lon, h = frames.take(ok), out.lat[ok], out.lon[ok], out.h[ok]
    n = len(frames)
    assert n > 10
    moved = (lat + 1e-7, lon - 1e-7, h + 0.01)
    for free in ([], ["boresight", "focal_scale"]):
        alone = projection_jacobian(sensor, frames, lat, lon, h, free)
        both = projection_jacobian(
            sensor, frames.take(np.tile(np.arange(n), 2)),
            *(np.concatenate([a, b]) for a, b in zip((lat, lon, h), moved)), free,
        )  # fmt: skip
        for field in ("u", "v", "d_params", "d_meas", "depth"):
            assert np.array_equal(getattr(both, field)[:n], getattr(alone, field)), field


def test_predicted_uncertainty_is_the_same_in_one_projection_call_or_two(rng, monkeypatch):
    """A small job projects its points and their moves in one call, a large one in two: the same bits."""
    from _factories import random_frames
    import boresight.uncertainty
    from conftest import full_error_sensor

    sensor = full_error_sensor("az-el")
    frames = random_frames(rng, 200, sensor, max_gimbal_deg=60.0)
    out = locate(sensor, frames, height=0.0)
    args = (sensor, frames.take(out.ok), out.lat[out.ok], out.lon[out.ok], out.h[out.ok])
    one = predict_uncertainty(*args, sigma_h=5.0)
    monkeypatch.setattr(boresight.uncertainty, "_ONE_CALL_ROWS", 0)
    two = predict_uncertainty(*args, sigma_h=5.0)
    import dataclasses

    for f in dataclasses.fields(one):
        assert np.array_equal(getattr(one, f.name), getattr(two, f.name)), f.name
