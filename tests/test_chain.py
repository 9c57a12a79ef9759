"""Convention pins for the rotation chain (docs/model.md §1–5): one unit vector through each link."""

from __future__ import annotations

import numpy as np
import pytest

from boresight import status as st
from boresight.camera import Camera
from boresight.chain import pixel2det, pixel2ray, projection_centre_ecef
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.sensor import Frames, SensorModel

TOL = 1e-12  # rad: every pin below is exact up to rounding
C_U, C_V = 2047.5, 1535.5


def los_ned(
    sensor, yaw=0.0, pitch=0.0, roll=0.0, gimbal=(0.0, 0.0, 0.0), u=C_U, v=C_V, lat=34.0, lon=108.0
):
    frames = Frames.from_degrees(lat, lon, 9000.0, yaw, pitch, roll, list(gimbal), u, v)
    centre, los, status = pixel2ray(sensor, frames)
    assert status[0] == st.OK
    return ecef_from_ned(np.radians(lat), np.radians(lon)).T @ los[0]


def s30():
    return np.sin(np.radians(30)), np.cos(np.radians(30))


@pytest.fixture
def rp():
    return SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "roll-pitch")


@pytest.fixture
def azel():
    return SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "az-el")


def test_roll_pitch_zero_gimbal_looks_straight_down(rp):
    assert np.abs(los_ned(rp) - [0, 0, 1]).max() < TOL


def test_alpha_positive_looks_left_wing(rp):
    s, c = s30()
    assert np.abs(los_ned(rp, gimbal=(30, 0, 0)) - [0, -s, c]).max() < TOL  # heading north: west
    assert (
        np.abs(los_ned(rp, yaw=90, gimbal=(30, 0, 0)) - [s, 0, c]).max() < TOL
    )  # heading east: north


def test_beta_positive_looks_forward(rp):
    s, c = s30()
    assert np.abs(los_ned(rp, gimbal=(0, 30, 0)) - [s, 0, c]).max() < TOL


def test_roll_right_wing_down_turns_nadir_camera_left(rp):
    s, c = s30()
    assert np.abs(los_ned(rp, roll=30) - [0, -s, c]).max() < TOL
    assert np.abs(los_ned(rp, pitch=30) - [s, 0, c]).max() < TOL  # nose up: the belly looks forward


def test_roll_pitch_image_right_is_body_forward(rp):
    # MODEL §2: at zero gimbal, X_S (image right) = X_B: a pixel right of centre lands ahead (north)
    d = los_ned(rp, u=C_U + 1000)
    assert d[0] > 0 and abs(d[1]) < TOL
    d = los_ned(rp, v=C_V + 1000)  # image down = Y_S = right wing (east)
    assert d[1] > 0 and abs(d[0]) < TOL


def test_az_el_pins(azel):
    s45 = np.sqrt(0.5)
    assert (
        np.abs(los_ned(azel, gimbal=(90, -45, 0)) - [0, s45, s45]).max() < TOL
    )  # right of the nose, 45° down
    assert np.abs(los_ned(azel) - [1, 0, 0]).max() < TOL  # zero: along the nose
    # pixel right of centre lands right of the LOS; pixel below lands below it
    d = los_ned(azel, gimbal=(0, -45, 0), u=C_U + 1000)
    assert d[1] > 0
    d0, d1 = los_ned(azel, gimbal=(0, -45, 0)), los_ned(azel, gimbal=(0, -45, 0), v=C_V + 1000)
    assert d1[2] > d0[2]


def test_az_el_sensor_roll_turns_image(azel):
    # ρ = 90° about the LOS: image right now points down
    d = los_ned(azel, gimbal=(0, 0, 90), u=C_U + 1000)
    assert d[2] > 0 and abs(d[1]) < TOL


def test_absolute_camera_attitude():
    cam = SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "absolute")
    assert np.abs(los_ned(cam, pitch=-90) - [0, 0, 1]).max() < TOL  # drone nadir shot
    s, c = s30()
    assert np.abs(los_ned(cam, yaw=90, pitch=-30) - [0, c, s]).max() < TOL  # east, 30° down
    assert los_ned(cam, u=C_U + 1000)[1] > 0  # image right = east when facing north
    # same chain: absolute == az-el with the platform level and the gimbal carrying the angles
    azel = SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "az-el")
    for u, v in ((100.0, 200.0), (4000.0, 3000.0)):
        a = los_ned(cam, yaw=40, pitch=-20, roll=5, u=u, v=v)
        b = los_ned(azel, gimbal=(40, -20, 5), u=u, v=v)
        assert np.abs(a - b).max() < TOL


def test_parameter_pins(rp):
    # attitude bias and boresight yaw both add to the heading in level flight
    s, c = s30()
    looked = los_ned(rp.with_values_deg(attitude_bias=[90, 0, 0]), gimbal=(30, 0, 0))
    assert np.abs(looked - [s, 0, c]).max() < TOL
    looked = los_ned(rp.with_values_deg(boresight=[90, 0, 0]), gimbal=(30, 0, 0))
    assert np.abs(looked - [s, 0, c]).max() < TOL
    # gimbal offset α₀ and misalignment δα are the same rotation for a roll-pitch gimbal
    assert np.abs(los_ned(rp.with_values_deg(gimbal_offset=[30, 0])) - [0, -s, c]).max() < TOL
    assert np.abs(los_ned(rp.with_values_deg(gimbal_misalignment=[30, 0])) - [0, -s, c]).max() < TOL
    # δβ = Ry applied before the barrel: differs from β₀ once α ≠ 0
    a = los_ned(rp.with_values_deg(gimbal_misalignment=[0, 1]), gimbal=(40, 0, 0))
    b = los_ned(rp.with_values_deg(gimbal_offset=[0, 1]), gimbal=(40, 0, 0))
    assert np.abs(a - b).max() > 1e-3


def test_encoder_scale_doubles_mirror_angle():
    mirror = SensorModel(
        Camera(4096, 3072, 20000.0, 20000.0), "roll-pitch", encoder_scale=(1.0, 2.0)
    )
    s, c = s30()
    assert np.abs(los_ned(mirror, gimbal=(0, 15, 0)) - [s, 0, c]).max() < TOL


def test_principal_point_and_focal_scale(rp):
    sensor = rp.with_values_deg(principal_point=[10.0, -4.0], focal_scale=[1000.0])
    frames = Frames.from_degrees(
        0, 0, 1000, 0, 0, 0, [0, 0], [C_U + 10.0, C_U + 10.0 + 20.02], [C_V - 4.0, C_V - 4.0]
    )
    d, ok = pixel2det(sensor, frames)
    assert np.abs(d[0] - [0, 0, 1]).max() < 1e-15  # the shifted principal point is the axis
    assert abs(d[1, 0] - 20.02 / (20000.0 * 1.001)) < 1e-15  # f → f (1 + 1000 ppm)


def test_detector_mount_mirror_flips_image():
    plain = SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "roll-pitch")
    mirrored = SensorModel(Camera(4096, 3072, 20000.0, 20000.0, mount_mirror="x"), "roll-pitch")
    a = los_ned(plain, u=C_U + 1000)
    b = los_ned(mirrored, u=C_U - 1000)
    assert np.abs(a - b).max() < TOL


def test_lever_arm(rp):
    # eq. 7: antenna h′ above the camera, level flight: centre height h_A − h′; a forward arm moves it north
    for lever, expected_ned in (([0, 0, 1.5], [0, 0, 1.5]), ([2.0, 0, 0], [2.0, 0, 0])):
        sensor = rp.with_values_deg(lever_arm=lever)
        frames = Frames.from_degrees(34.0, 108.0, 9000.0, 0, 0, 0, [0, 0], C_U, C_V)
        centre = projection_centre_ecef(sensor, frames)[0]
        antenna = geodetic2ecef(np.radians(34.0), np.radians(108.0), 9000.0)
        ned = ecef_from_ned(np.radians(34.0), np.radians(108.0)).T @ (centre - antenna)
        assert np.abs(ned - expected_ned).max() < 1e-9
    # heading east: the forward arm points east
    sensor = rp.with_values_deg(lever_arm=[2.0, 0, 0])
    frames = Frames.from_degrees(34.0, 108.0, 9000.0, 90, 0, 0, [0, 0], C_U, C_V)
    ned = ecef_from_ned(np.radians(34.0), np.radians(108.0)).T @ (
        projection_centre_ecef(sensor, frames)[0]
        - geodetic2ecef(np.radians(34.0), np.radians(108.0), 9000.0)
    )
    assert np.abs(ned - [0, 2.0, 0]).max() < 1e-9


@pytest.mark.slow
def test_bad_rows_get_status_not_exception(rp):
    frames = Frames.from_degrees(
        [34, 95, 34, 34],
        108,
        9000,
        [0, 0, np.nan, 0],
        0,
        0,
        [[0, 0]] * 4,
        [C_U, C_U, C_U, np.inf],
        C_V,
    )
    centre, los, status = pixel2ray(rp, frames)
    assert status.tolist() == [st.OK, st.INVALID_INPUT, st.INVALID_INPUT, st.INVALID_INPUT]
    assert np.all(np.isfinite(centre)) and np.all(np.isfinite(los))


def test_absolute_lever_arm_is_in_the_camera_attitude_frame():
    """Issue 10 item 7, the convention chosen and documented (docs/conventions.md, docs/model-notes.md): with
    gimbal type ``absolute`` the rows carry only the camera's attitude, so the lever arm (antenna → projection
    centre) is expressed in the camera attitude frame (X = optical axis, Y = image right, Z = image down) and
    turns with it.  The error against a lever arm fixed in the airframe is ≤ 2·|lever arm| (≤ 0.4 m for a
    drone's 0.2 m); a sensor whose lever arm matters should give airframe attitude + gimbal angles instead."""
    cam = SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "absolute").with_values_deg(
        lever_arm=[1.0, 0.0, 0.0]
    )
    lat, lon = np.radians(34.0), np.radians(108.0)
    antenna = geodetic2ecef(lat, lon, 500.0)
    to_ned = ecef_from_ned(lat, lon).T

    def offset_ned(yaw, pitch, roll):
        f = Frames.from_degrees(34.0, 108.0, 500.0, yaw, pitch, roll, [0.0, 0.0, 0.0], 0.0, 0.0)
        return to_ned @ (projection_centre_ecef(cam, f)[0] - antenna)

    assert np.abs(offset_ned(0, 0, 0) - [1, 0, 0]).max() < 1e-9  # looking north: 1 m north
    assert np.abs(offset_ned(90, 0, 0) - [0, 1, 0]).max() < 1e-9  # looking east: 1 m east
    assert (
        np.abs(offset_ned(0, -90, 0) - [0, 0, 1]).max() < 1e-9
    )  # nadir shot: 1 m down, along the LOS


def test_packed_sensor_constants_are_kept_per_sensor():
    """pack_sensor computes a sensor's constants once while it lives; another sensor (or one made in the
    place of a dead one, whose id may be reused) gets its own."""
    from boresight.chain import _pack_sensor, pack_sensor
    from boresight.simulate.oblique import demo_camera

    a = SensorModel(camera=demo_camera(), gimbal_type="az-el")
    assert pack_sensor(a) is pack_sensor(a)
    np.testing.assert_array_equal(pack_sensor(a), _pack_sensor(a))
    ids = set()
    for k in range(200):  # dead sensors' ids reused, the cache cleared past 64 entries
        b = a.with_values(boresight=np.array([1e-3 * k, 0.0, 0.0]))
        np.testing.assert_array_equal(pack_sensor(b), _pack_sensor(b))
        ids.add(id(b))
        del (
            b
        )  # freed here, by its count (a gc.collect() a turn took 0.2 s in the whole suite's heap)
    assert len(ids) < 200  # some id was reused
    assert pack_sensor(a) is not None and np.array_equal(pack_sensor(a), _pack_sensor(a))


def test_frames_take_gives_what_checked_frames_of_the_rows_give():
    """``Frames.take`` builds its rows without checking them again: the same arrays, shapes and length as the
    checked constructor, for masks and index arrays, with broadcast (1,) rows, a zoom and an empty take."""
    from _factories import random_frames
    from boresight.sensor import _FRAME_FIELDS

    rng = np.random.default_rng(16)
    sensor = SensorModel(Camera(1000, 800, 1200.0, 1200.0), "az-el")
    full = random_frames(rng, 40, sensor)
    mixed = Frames(full.lat[:1], full.lon, full.h[:1], full.yaw, full.pitch[:1], full.roll,
                   full.gimbal[:1], full.u, full.v, np.full(40, 1500.0), None)  # fmt: skip
    for frames in (full, mixed):
        for index in (rng.random(40) < 0.5, rng.integers(0, 40, 75), np.array([7]), np.arange(40)):
            got = frames.take(index)
            picked = [
                None if a is None else (a[index] if a.shape[0] == 40 else a)
                for a in (getattr(frames, k) for k in _FRAME_FIELDS)
            ]
            want = Frames(*picked)
            assert len(got) == len(want)
            for k in _FRAME_FIELDS:
                a, b = getattr(got, k), getattr(want, k)
                assert (a is None and b is None) or (a.shape == b.shape and np.array_equal(a, b))
        with pytest.raises(Exception):
            mixed.take(np.array([], dtype=np.int64))  # no rows of mixed shapes: refused, as before


def test_sensor_constants_belong_to_their_sensor():
    """The rotation chain's per-sensor constants (kept while a sensor lives) are each sensor's own: sensors made
    one after another — an id may be reused once the first is gone — give the chain computed afresh."""
    from boresight.chain import ecef_from_det, sensor_constant
    from boresight.rotation import ypr
    from conftest import full_error_sensor

    rng = np.random.default_rng(5)
    frames = Frames.from_degrees(34.0, 108.0, 9000.0, 10, 2, -3, [20.0, -30.0], 100.0, 200.0)
    for k in range(20):
        sensor = full_error_sensor().with_values_deg(boresight=list(rng.uniform(-1, 1, 3)))
        got = ecef_from_det(sensor, frames)
        kept = sensor_constant(sensor, "boresight", lambda s: None)
        assert np.array_equal(kept, ypr(*sensor.value("boresight")))
        assert np.array_equal(
            ecef_from_det(sensor, frames), got
        )  # a second call reads what was kept
        del sensor
    a = full_error_sensor()
    assert sensor_constant(a, "boresight", lambda s: "a's") == "a's"
    b = a.with_values_deg(boresight=[1.0, 2.0, 3.0])  # a copy: its own constants, never a's
    assert sensor_constant(b, "boresight", lambda s: "b's") == "b's"
    assert sensor_constant(a, "boresight", lambda s: "again") == "a's"
