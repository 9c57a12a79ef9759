"""Per-target uncertainty (MODEL.md §10): calibrated against Monte-Carlo, CEP/CE90 from the ellipse itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from boresight.accuracy import position_errors
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.geolocate import locate, project
from boresight.sensor import Camera, Frames, Noise, SensorModel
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


@pytest.mark.parametrize("tilt_deg, range_km, sigma_h", [(70.0, 25.0, 0.0), (78.0, 50.0, 0.0), (85.0, 100.0, 0.0),
                                                         (78.0, 50.0, 8.0)])
def test_predicted_cep_ce90_are_calibrated(tilt_deg, range_km, sigma_h):
    rng = np.random.default_rng(int(tilt_deg * 10 + range_km))
    noise = Noise(position_m=(0.1, 0.1, 0.2), attitude_rad=tuple(math.radians(x) for x in (0.008, 0.005, 0.005)),
                  gimbal_rad=(math.radians(0.002),) * 2, pixel_px=0.5)
    sensor = SensorModel(Camera.from_focal_mm(4096, 4096, 1000.0, 7.5), "roll-pitch", noise=noise)
    lat_a, lon_a = math.radians(34.0), math.radians(108.0)
    h_t = 800.0
    # aircraft altitude so that the LOS at this tilt reaches h_t at about this slant range
    tilt = math.radians(tilt_deg)
    h_a = h_t + range_km * 1e3 * math.cos(tilt) + (range_km * 1e3 * math.sin(tilt)) ** 2 / (2 * 6.37e6)
    los_ned = np.array([0.0, math.sin(tilt), math.cos(tilt)])          # looking east
    centre = geodetic2ecef(lat_a, lon_a, h_a)[None]
    los = (ecef_from_ned(lat_a, lon_a) @ los_ned)[None]
    lat_t, lon_t, h_hit, rng_m, status = intersect_height(centre, los, h_t)
    target = geodetic2ecef(lat_t, lon_t, h_hit)
    gimbal = point_gimbal(sensor, np.array([lat_a]), np.array([lon_a]), np.array([h_a]), np.zeros(1), np.zeros(1),
                          np.zeros(1), target)
    exact = Frames(np.array([lat_a]), np.array([lon_a]), np.array([h_a]), np.zeros(1), np.zeros(1), np.zeros(1),
                   gimbal, np.zeros(1), np.zeros(1))
    pix = project(sensor, exact, lat_t, lon_t, h_hit)
    frames_exact = Frames(exact.lat, exact.lon, exact.h, exact.yaw, exact.pitch, exact.roll, exact.gimbal, pix.u, pix.v)
    pred = predict_uncertainty(sensor, frames_exact, lat_t, lon_t, h_hit, sigma_h=sigma_h)
    assert pred.major[0] / pred.minor[0] > 1.5                        # elongated along the range
    # Monte-Carlo: noisy measurements of the same truth, located on the true height
    n = TRIALS
    d_ned = rng.normal(0, 1, (n, 3)) * np.asarray(noise.position_m)
    ant = geodetic2ecef(lat_a, lon_a, h_a) + (ecef_from_ned(lat_a, lon_a) @ d_ned[..., None])[..., 0]
    from boresight.geodesy import ecef2geodetic

    la, lo, hh = ecef2geodetic(ant)
    att = rng.normal(0, 1, (n, 3)) * np.asarray(noise.attitude_rad)
    gim = rng.normal(0, 1, (n, 2)) * np.asarray(noise.gimbal_rad)
    px = rng.normal(0, noise.pixel_px, (n, 2))
    noisy = Frames(la, lo, hh, att[:, 0], att[:, 1], att[:, 2], gimbal + np.c_[gim, np.zeros(n)],
                   pix.u + px[:, 0], pix.v + px[:, 1])
    # a height error of the (flat) surface: every trial meets the terrain dh higher or lower (DTED1: σ ≈ 8 m)
    dh = rng.normal(0.0, 1.0, n) * sigma_h
    loc = locate(sensor, noisy, h_hit + dh)
    assert loc.ok.all()
    err, _ = position_errors(lat_t, lon_t, h_hit, loc.lat, loc.lon, loc.h - dh)
    inside_cep = np.mean(err <= pred.cep[0])
    inside_ce90 = np.mean(err <= pred.ce90[0])
    assert abs(inside_cep - 0.5) <= 0.02, inside_cep                # issue #5: 50 ± 2 %
    assert abs(inside_ce90 - 0.9) <= 0.02, inside_ce90              # 90 ± 2 %
