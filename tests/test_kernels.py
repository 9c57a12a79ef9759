"""The compiled kernels agree with their pure-numpy references (ARCHITECTURE: kernels behind plain functions)."""

from __future__ import annotations

import numpy as np
import pytest

from _factories import random_frames
from boresight import status as st
from boresight.geodesy import geodetic2ecef
from boresight.geolocate import locate
from boresight.sensor import Frames
from boresight.terrain import intersect_height
from conftest import full_error_sensor

AGREE_M = 2e-6  # both exact to < 0.1 mm; the kernel latitude (one Bowring update) is good to 2e-13 rad ≈ 1.3 µm


def _xyz(loc):
    return geodetic2ecef(loc.lat, loc.lon, loc.h)


def test_locate_kernel_matches_numpy_reference(rng):
    for gimbal_type in ("roll-pitch", "az-el", "absolute"):
        sensor = full_error_sensor(gimbal_type)
        frames = random_frames(rng, 20_000, sensor)
        h_t = rng.uniform(-400, 12_500, len(frames))  # both sides of the 12 km switch
        a = locate(sensor, frames, h_t)
        b = locate(sensor, frames, h_t, engine="numpy")
        assert np.array_equal(a.status, b.status)
        ok = a.ok
        assert ok.sum() > 5000
        assert np.linalg.norm(_xyz(a) - _xyz(b), axis=-1)[ok].max() < AGREE_M
        assert (
            np.abs(a.lat - b.lat)[ok].max() < 5e-13
        )  # one Bowring update below 12 km: ≤ 3e-13 rad measured
        assert np.abs(a.slant_range - b.slant_range)[ok].max() < AGREE_M
        assert np.abs(a.h - h_t)[ok].max() < 1e-4


@pytest.mark.slow
def test_locate_kernel_one_pose_many_pixels_with_zoom_and_bad_pixels(rng):
    sensor = full_error_sensor("az-el")
    n = 5000
    u = rng.uniform(0, 4095, n)
    v = rng.uniform(0, 3071, n)
    u[7] = np.nan
    f_u = np.where(rng.random(n) < 0.5, np.nan, rng.uniform(8000, 16000, n))
    f_u[9] = -1.0
    frames = Frames.from_degrees(
        34.0, 108.0, 9000.0, 30.0, 1.0, -2.0, [[40.0, -20.0, 3.0]], u, v, f_u_px=f_u
    )
    h_t = np.full(n, 800.0)
    h_t[11] = np.inf
    a = locate(sensor, frames, h_t)
    b = locate(sensor, frames, h_t, engine="numpy")
    assert np.array_equal(a.status, b.status)
    assert a.status[7] == a.status[9] == a.status[11] == st.INVALID_INPUT
    assert np.linalg.norm(_xyz(a) - _xyz(b), axis=-1)[a.ok].max() < AGREE_M


def test_intersect_kernel_matches_numpy_reference(rng):
    n = 50_000
    lat = rng.uniform(-np.pi / 2, np.pi / 2, n)
    lon = rng.uniform(-np.pi, np.pi, n)
    origin = geodetic2ecef(lat, lon, rng.uniform(100, 2e6, n))
    los = rng.normal(size=(n, 3))
    los /= np.linalg.norm(los, axis=-1, keepdims=True)
    h_t = rng.uniform(-100, 20_000, n)
    a = intersect_height(origin, los, h_t)
    b = intersect_height(origin, los, h_t, engine="numpy")
    assert np.array_equal(a[4], b[4])
    ok = a[4] == st.OK
    assert {st.OK, st.NO_INTERSECTION, st.BEHIND_CAMERA} <= set(np.unique(a[4]).tolist())
    xa = geodetic2ecef(a[0], a[1], a[2])
    xb = geodetic2ecef(b[0], b[1], b[2])
    assert np.linalg.norm(xa - xb, axis=-1)[ok].max() < 1e-5  # ranges to thousands of km here


def test_chain_kernel_matches_numpy_chain(rng):
    from boresight._numba import CHAIN_MIN_ROWS
    from boresight.chain import (
        ecef_from_det,
        ecef_from_det_and_centre,
        projection_centre_ecef,
    )
    from boresight.rotation import compose

    for gimbal_type in ("roll-pitch", "az-el", "absolute"):
        sensor = full_error_sensor(gimbal_type)
        frames = random_frames(rng, CHAIN_MIN_ROWS + 10, sensor)
        rot, centre = ecef_from_det_and_centre(sensor, frames)
        assert np.abs(rot - ecef_from_det(sensor, frames)).max() < 2e-15
        assert (
            np.abs(centre - projection_centre_ecef(sensor, frames)).max() < 1e-8
        )  # 7e6 m coordinates
    a, b = rng.normal(size=(2, 5000, 3, 3))
    assert np.abs(compose(a, b) - a @ b).max() < 1e-14
    assert np.abs(compose(a[:1], b) - a[:1] @ b).max() < 1e-14


def test_pixel2ray_kernel_matches_numpy_reference(rng):
    from boresight.chain import pixel2ray

    for gimbal_type in ("roll-pitch", "az-el", "absolute"):
        sensor = full_error_sensor(gimbal_type)
        frames = random_frames(rng, 20_000, sensor)
        a = pixel2ray(sensor, frames)
        b = pixel2ray(sensor, frames, engine="numpy")
        assert np.array_equal(a[2], b[2])
        assert (a[2] == st.OK).sum() > 5000
        assert np.abs(a[0] - b[0]).max() < 1e-6  # m: the same centre (numpy chain vs kernel chain)
        assert (
            np.abs(a[1] - b[1]).max() < 1e-12
        )  # rad; the two distortion inverses stop ≈ 1e-13 apart
    # one pose, many pixels, per-row zoom, bad pixels and a bad focal length
    sensor = full_error_sensor("az-el")
    u = rng.uniform(0, 4095, 5000)
    u[7] = np.nan
    f_u = np.where(rng.random(5000) < 0.5, np.nan, rng.uniform(8000, 16000, 5000))
    f_u[9] = -1.0
    frames = Frames.from_degrees(
        34.0,
        108.0,
        9000.0,
        30.0,
        1.0,
        -2.0,
        [[40.0, -20.0, 3.0]],
        u,
        rng.uniform(0, 3071, 5000),
        f_u_px=f_u,
    )
    a = pixel2ray(sensor, frames)
    b = pixel2ray(sensor, frames, engine="numpy")
    assert np.array_equal(a[2], b[2]) and a[2][7] == a[2][9] == st.INVALID_INPUT
    assert np.abs(a[0] - b[0]).max() < 1e-6 and np.abs(a[1] - b[1]).max() < 1e-12
    assert np.array_equal(a[1][7], [0.0, 0.0, 1.0])  # placeholders for bad rows, like numpy
