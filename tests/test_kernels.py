"""The compiled kernels agree with their pure-numpy references (ARCHITECTURE: kernels behind plain functions)."""

from __future__ import annotations

import numpy as np
import pytest

from _factories import random_frames
from boresight import status as st
from boresight.camera import Camera
from boresight.geodesy import geodetic2ecef
from boresight.geolocate import locate, project
from boresight.sensor import Frames, SensorModel
from boresight.terrain import intersect_height
from conftest import full_error_sensor

AGREE_M = 2e-6  # both exact to < 0.1 mm; the kernel latitude (one Bowring update) is good to 2e-13 rad ≈ 1.3 µm


def _xyz(loc):
    return geodetic2ecef(loc.lat, loc.lon, loc.h)


#: what floating point leaves of a ray's height, m: its origin and direction come out of a few dozen operations
#: each rounded to ε relative on coordinates of ≈ 6.4e6 m (16 ε · 6.4e6 m ≈ 2.3e-8 m); how those last bits fall
#: depends on the CPU — FMA contraction, vector widths (issue 42 item 15) — in the kernel, not in numpy
FP_HEIGHT_M = 16 * np.finfo(float).eps * 6.4e6


def _agree_m(frames, loc) -> np.ndarray:
    """Per ray, how far the kernel's point may lie from numpy's: AGREE_M (the kernel's one Bowring update) plus
    FP_HEIGHT_M over the sine of the grazing angle — a height error δh moves the point where the ray meets the
    surface by δh / sin γ along the ray (at 0.004° of grazing, 2e-5 m: measured on a generic x86-64 target)."""
    n = len(loc.lat)
    hit = np.asarray(_xyz(loc), float)
    origin = geodetic2ecef(*(np.broadcast_to(x, (n,)) for x in (frames.lat, frames.lon, frames.h)))
    ray = hit - origin
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    up = np.stack(
        [np.cos(loc.lat) * np.cos(loc.lon), np.cos(loc.lat) * np.sin(loc.lon), np.sin(loc.lat)], -1
    )
    sin_g = np.maximum(np.abs(np.sum(ray * up, axis=-1)), 1e-6)
    return AGREE_M + FP_HEIGHT_M / sin_g


def _one_pose(beta_deg, u, v, **kw) -> Frames:
    """One oblique pose (34° N 108° E, 9 km, yaw 30°, gimbal 40°/β/3°) over many pixels."""
    return Frames.from_degrees(
        34.0, 108.0, 9000.0, 30.0, 1.0, -2.0, [[40.0, beta_deg, 3.0]], u, v, **kw
    )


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
        bound = _agree_m(frames, a)[ok]
        assert np.all(np.linalg.norm(_xyz(a) - _xyz(b), axis=-1)[ok] <= bound)
        # one Bowring update below 12 km: ≤ 3e-13 rad measured, plus the grazing rays' floating point
        assert np.all(np.abs(a.lat - b.lat)[ok] <= 5e-13 + bound / 6.3e6)
        assert np.all(np.abs(a.slant_range - b.slant_range)[ok] <= bound)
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
    frames = _one_pose(-20.0, u, rng.uniform(0, 3071, 5000), f_u_px=f_u)
    a = pixel2ray(sensor, frames)
    b = pixel2ray(sensor, frames, engine="numpy")
    assert np.array_equal(a[2], b[2]) and a[2][7] == a[2][9] == st.INVALID_INPUT
    assert np.abs(a[0] - b[0]).max() < 1e-6 and np.abs(a[1] - b[1]).max() < 1e-12
    assert np.array_equal(a[1][7], [0.0, 0.0, 1.0])  # placeholders for bad rows, like numpy


def _scalar_kernel_locate(sensor, frames, h_t):
    """locate_ellipsoid_kernel on every row: the one-ray-at-a-time loop the vectorised pass must equal."""
    from boresight._geolocate_kernel import locate_ellipsoid_kernel
    from boresight.chain import kernel_inputs
    from boresight.geolocate import Located

    rot, centre, u, v, f_u, f_v, c_u, c_v, dist, status = kernel_inputs(sensor, frames)
    n = len(u)
    out = [np.empty(n) for _ in range(4)]
    s = np.empty(n, dtype=np.int8)
    h = np.ascontiguousarray(np.atleast_1d(np.asarray(h_t, dtype=float)))
    locate_ellipsoid_kernel(rot, centre, u, v, f_u, f_v, c_u, c_v, dist, h, status, *out, s)
    return Located(*out, s).failed_as_nan()


def _same(a, b):
    return all(
        np.array_equal(x, y, equal_nan=True)
        for x, y in zip(
            (a.lat, a.lon, a.h, a.slant_range, a.status),
            (b.lat, b.lon, b.h, b.slant_range, b.status),
        )
    )


def test_vectorised_first_pass_equals_the_scalar_kernel_bit_for_bit(rng):
    """Without distortion `locate` runs the vectorised pass and re-locates only the rows it flags: every output
    bit equals the one-ray-at-a-time kernel's, over poses per row and one pose, heights per row on both sides of
    the 12 km switch, grazing and missing rays, poles and bad rows."""
    sensor = full_error_sensor("az-el", distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    n = 40_000
    frames = random_frames(rng, n, sensor, max_gimbal_deg=89.9)
    frames = Frames.from_degrees(
        np.r_[np.degrees(frames.lat[:-2]), 90.0, -90.0],  # two at the poles
        np.degrees(frames.lon),
        frames.h,
        np.degrees(frames.yaw),
        np.degrees(frames.pitch),
        np.degrees(frames.roll),
        np.degrees(frames.gimbal),
        np.r_[frames.u[:-3], np.nan, frames.u[-2:]],  # a NaN pixel
        frames.v,
    )
    h_t = rng.uniform(-400, 14_000, n)
    h_t[5] = np.nan
    for h in (h_t, 250.0):
        a = locate(sensor, frames, h, refraction=None)
        b = _scalar_kernel_locate(sensor, frames, h)
        assert _same(a, b)
        assert {st.OK, st.NO_INTERSECTION, st.INVALID_INPUT} <= set(np.unique(a.status).tolist())
    one = Frames.from_degrees(
        34.0, 108.0, 9000.0, 30.0, 1.0, -2.0, [[40.0, -84.0, 3.0]], frames.u, frames.v
    )  # one pose, 84° off nadir: rays past the horizon too
    for h in (h_t, 800.0, 13_000.0):
        a = locate(sensor, one, h, refraction=None)
        b = _scalar_kernel_locate(sensor, one, h)
        assert _same(a, b)
        assert a.ok.sum() > n // 4


def test_vectorised_pass_finishes_nearly_every_ray(rng):
    """The pass is worth having only if it finishes the rays itself: on the benchmark's frame (72° off nadir,
    h = 0) it leaves 0.66 % to the scalar loop (measured 6 639 of 10⁶)."""
    from boresight._geolocate_kernel import locate_ellipsoid_first_pass
    from boresight.chain import kernel_inputs

    sensor = SensorModel(Camera.from_focal_mm(4096, 4096, 1000.0, 7.5))
    n = 200_000
    frames = Frames.from_degrees(
        34.0,
        108.0,
        9000.0,
        20.0,
        1.0,
        -0.5,
        [72.0, 3.0],
        rng.uniform(0, 4095, n),
        rng.uniform(0, 4095, n),
    )
    rot, centre, u, v, f_u, f_v, c_u, c_v, _, status = kernel_inputs(sensor, frames)
    out = [np.empty(n) for _ in range(4)]
    s, redo = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.bool_)
    locate_ellipsoid_first_pass(
        rot.reshape(9, 1),
        centre.reshape(3, 1),
        u,
        v,
        f_u,
        f_v,
        c_u,
        c_v,
        np.zeros(n),
        status,
        *out,
        s,
        redo,
    )
    assert 0.0 < redo.mean() < 0.01


def test_compiled_atan2_within_two_ulp_of_the_true_angle(rng):
    """The kernels' inlined atan2 (boresight._formulas_nb.atan2) against 40-digit mpmath on 25 000 random pairs
    (five scales, all quadrants, 1e-300…1e300, near-axis): ≤ 2 units in the last place (measured 1.79; the C
    library's is 0.51) and equal to the C library's result for 93 % of them; exact on the axes and signed
    zeros; NaN for non-finite input."""
    import math

    import mpmath
    import numba

    from boresight._formulas_nb import atan2

    @numba.njit
    def many(y, x, out):
        for i in range(y.shape[0]):
            out[i] = atan2(y[i], x[i])

    n = 5000
    pairs = np.concatenate(
        [
            rng.normal(size=(n, 2)),
            rng.uniform(-1, 1, (n, 2)),
            np.c_[rng.normal(size=n) * 1e-6, rng.normal(size=n)],
            np.c_[rng.normal(size=n), rng.normal(size=n) * 1e-9],
            10 ** rng.uniform(-300, 300, (n, 2)) * np.sign(rng.normal(size=(n, 2))),
        ]
    )
    y, x = pairs[:, 0].copy(), pairs[:, 1].copy()
    out = np.empty(len(y))
    many(y, x, out)
    with mpmath.workdps(40):
        worst = 0.0
        for yi, xi, oi in zip(y, x, out):
            true = mpmath.atan2(mpmath.mpf(yi), mpmath.mpf(xi))
            worst = max(worst, float(abs(mpmath.mpf(oi) - true)) / math.ulp(float(true)))
    assert worst <= 2.0
    libm = np.array([math.atan2(a, b) for a, b in zip(y, x)])
    assert np.mean(out == libm) > 0.9
    special = [0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 5e-324]
    ys, xs = np.array([(a, b) for a in special for b in special]).T.copy()
    out = np.empty(len(ys))
    many(ys, xs, out)
    for a, b, o in zip(ys, xs, out):
        assert o == math.atan2(a, b) and math.copysign(1, o) == math.copysign(1, math.atan2(a, b))
    bad = np.array([np.inf, -np.inf, np.nan])
    out = np.empty(3)
    many(bad, np.ones(3), out)
    assert np.isnan(out).all()
    many(np.ones(3), bad, out)
    assert np.isnan(out).all()


def test_serial_and_parallel_builds_agree_bit_for_bit(rng, monkeypatch):
    """Jobs below PARALLEL_MIN_ROWS run each kernel's serial build (no threads; compiled only when used): the same
    public calls on PARALLEL_MIN_ROWS + 1000 rows give the same bits through either build — the ellipsoid with and without
    distortion, the first hit on a DEM with refraction, ground → pixel and the uncertainty (Jacobian kernel)."""
    from boresight import _numba
    from boresight.simulate.terrain import fractal_dem
    from boresight.uncertainty import predict_uncertainty

    dem = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=40.0, post_m=30.0, relief_m=1500.0, seed=2
    )
    n = _numba.PARALLEL_MIN_ROWS + 1000
    plain = full_error_sensor("az-el", distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    frames = _one_pose(-70.0, rng.uniform(0, 4095, n), rng.uniform(0, 3071, n))
    many = random_frames(rng, n, full_error_sensor("roll-pitch"))

    def run():
        out = []
        for sensor, fr in ((plain, frames), (full_error_sensor("roll-pitch"), many)):
            a = locate(sensor, fr, 300.0, refraction=None)
            out += [a.lat, a.lon, a.h, a.slant_range, a.status]
        d = locate(plain, frames, dem=dem)
        p = project(plain, frames, d.lat, d.lon, d.h, dem=dem)
        unc = predict_uncertainty(plain, frames, d.lat, d.lon, d.h, sigma_h=5.0)
        return out + [d.lat, d.lon, d.h, d.status, p.u, p.v, p.status, unc.ce90, unc.le90]

    assert n >= _numba.PARALLEL_MIN_ROWS
    threaded = run()
    monkeypatch.setattr(_numba, "PARALLEL_MIN_ROWS", 10**9)
    serial = run()
    for i, (a, b) in enumerate(zip(threaded, serial)):
        assert np.array_equal(a, b, equal_nan=True), (i, np.sum(a != b))


def test_pose_status_kernel_equals_the_numpy_checks(rng, monkeypatch):
    """row_status on ≥ CHAIN_MIN_ROWS rows runs one compiled pass: the same statuses as the numpy tests, on
    rows with NaN and infinite angles, latitudes and pitches past ±90°, heights out of range, bad focal
    lengths and NaN pixels, with broadcast (length-1) columns among them."""
    from boresight import _numba, chain

    n = _numba.PARALLEL_MIN_ROWS + 1000  # the threaded build (the serial one is the same code)
    sensor = full_error_sensor("az-el")
    fr = random_frames(rng, n, sensor)

    def spoil(a, values):
        a = np.array(a, dtype=float)
        idx = rng.choice(a.shape[0], len(values) * 40)
        a[idx] = np.repeat(values, 40)
        return a

    gim = np.array(fr.gimbal)
    gim[rng.choice(n, 50), rng.integers(0, 3, 50)] = np.nan
    frames = Frames(
        spoil(fr.lat, [np.nan, np.inf, 1.6, -1.6]),
        spoil(fr.lon, [np.nan, -np.inf]),
        spoil(fr.h, [np.nan, -2e4, 2e7]),
        spoil(fr.yaw, [np.nan]),
        spoil(fr.pitch, [1.58, -np.inf]),
        np.array([0.01]),  # broadcast
        gim,
        spoil(fr.u, [np.nan]),
        fr.v,
        spoil(rng.uniform(8000, 16000, n), [np.nan, 0.0, -5.0, np.inf]),
        None,
    )
    for pixels in (True, False):
        compiled = chain.row_status(frames, check_pixels=pixels)
        monkeypatch.setattr(chain, "CHAIN_MIN_ROWS", 10**9)
        reference = chain.row_status(frames, check_pixels=pixels)
        monkeypatch.undo()
        assert np.array_equal(compiled, reference)
        assert 0.01 < np.mean(compiled == st.INVALID_INPUT) < 0.5


def test_compiled_sincos_within_two_ulp(rng):
    """The kernels' sincos (boresight._formulas_nb.sincos) against 40-digit mpmath on 33 000 angles (±4 rad,
    ±1e5, up to its 8.2e5 rad bound, tiny, multiples of π/2, signed zero): ≤ 2 units in the last place (measured
    1.95) and equal to the C library's sine and cosine together for 74 % of them (> 0.6 asserted)."""
    import math

    import mpmath
    import numba

    from boresight._formulas_nb import SINCOS_MAX, sincos

    @numba.njit
    def many(x, s, c):
        for i in range(x.shape[0]):
            s[i], c[i] = sincos(x[i])

    xs = np.concatenate(
        [
            rng.uniform(-4, 4, 20000),
            rng.uniform(-1e5, 1e5, 5000),
            rng.uniform(-SINCOS_MAX, SINCOS_MAX, 5000),
            rng.normal(size=3000) * 1e-8,
            np.arange(-200, 200) * (np.pi / 2),
            [0.0, -0.0, 5e-324, 1e-300],
        ]
    )
    s, c = np.empty_like(xs), np.empty_like(xs)
    many(xs, s, c)
    worst = 0.0
    with mpmath.workdps(40):
        for x, a, b in zip(xs, s, c):
            for got, true in ((a, mpmath.sin(mpmath.mpf(x))), (b, mpmath.cos(mpmath.mpf(x)))):
                if true != 0:
                    worst = max(worst, float(abs(mpmath.mpf(got) - true)) / math.ulp(float(true)))
    assert worst <= 2.0
    same = np.mean([(a == math.sin(x)) and (b == math.cos(x)) for x, a, b in zip(xs, s, c)])
    assert same > 0.6
    assert math.copysign(1.0, s[-3]) == -1.0 and c[-3] == 1.0  # sin(−0) = −0


def test_chain_kernel_far_angles_and_rows_first_layout(rng):
    """Rows with an angle beyond the compiled sine's range (≥ 8.2e5 rad) are computed by numpy, the others by
    the kernel; rows_first=True is the same numbers as (9, K) and (3, K)."""
    from boresight._numba import CHAIN_MIN_ROWS
    from boresight.chain import ecef_from_det, ecef_from_det_and_centre, projection_centre_ecef

    sensor = full_error_sensor("az-el")
    fr = random_frames(rng, CHAIN_MIN_ROWS + 10, sensor)
    yaw = np.array(fr.yaw)
    yaw[[3, 99]] = [
        1e6,
        -3e7,
    ]  # the second beyond the three-part reduction's exact range (≈ 1.6e6 rad)
    frames = Frames(fr.lat, fr.lon, fr.h, yaw, fr.pitch, fr.roll, fr.gimbal, fr.u, fr.v, None, None)
    rot, centre = ecef_from_det_and_centre(sensor, frames)
    ref_rot, ref_centre = ecef_from_det(sensor, frames), projection_centre_ecef(sensor, frames)
    assert np.abs(rot - ref_rot).max() < 2e-15
    assert np.abs(centre - ref_centre).max() < 1e-8
    r, c = ecef_from_det_and_centre(sensor, frames, rows_first=True)
    assert np.array_equal(r, rot.reshape(-1, 9).T) and np.array_equal(c, centre.T)


def test_in_threads_covers_every_row_once_in_parts_and_after_a_fork(monkeypatch):
    """boresight._numba.in_threads: a large job's rows in contiguous parts (four a thread), every row once, on the
    pool's threads; a small job in one call, on this thread; a forked child (a Dask or multiprocessing worker) gets
    threads of its own, not its parent's."""
    import os
    import threading

    from boresight import _numba

    _numba.load()
    monkeypatch.setattr(_numba._module, "get_num_threads", lambda: 3)
    n = 4 * _numba.PARALLEL_MIN_ROWS + 7
    seen = np.zeros(n, dtype=int)
    calls = []

    def call(lo, hi):
        seen[lo:hi] += 1
        calls.append((lo, hi, threading.get_ident()))

    _numba.in_threads(n, call)
    assert np.all(seen == 1)
    cuts = [n * i // 12 for i in range(13)]
    assert sorted(c[:2] for c in calls) == list(zip(cuts[:-1], cuts[1:]))
    assert threading.get_ident() not in {c[2] for c in calls}
    calls.clear()
    _numba.in_threads(100, call)
    assert calls == [(0, 100, threading.get_ident())]
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: the parent's pool's threads are not here
        seen[:] = 0
        _numba.in_threads(n, call)
        os.write(write, b"1" if np.all(seen == 1) else b"0")
        os._exit(0)
    os.close(write)
    assert os.read(read, 1) == b"1"
    os.waitpid(pid, 0)
