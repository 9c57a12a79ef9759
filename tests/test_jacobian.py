"""The analytic projection Jacobian against central finite differences of project() (manif's habit)."""

from __future__ import annotations

import numpy as np
import pytest

from _factories import random_frames
from boresight.geolocate import locate, project
from boresight.jacobian import MEASUREMENTS, projection_jacobian
from boresight.parameters import PARAMETERS
from boresight.sensor import Frames
from conftest import full_error_sensor

ALL = [p.name for p in PARAMETERS]
# central differences with these steps are good to ~1e-6 relative; a wrong term is off by O(1)
STEP = {"principal_point": 1e-3, "focal_scale": 1e-7, "lever_arm": 1e-3}
STEP_ANGLE = 1e-7


def _setup(rng, gimbal_type, n=300):
    sensor = full_error_sensor(gimbal_type)
    frames = random_frames(rng, 4 * n, sensor, max_gimbal_deg=70.0)
    loc = locate(sensor, frames, rng.uniform(0, 2000, len(frames)), refraction=None)
    keep = np.flatnonzero(loc.ok & (loc.slant_range > 3000))[:n]
    return sensor, frames.take(keep), loc.lat[keep], loc.lon[keep], loc.h[keep]


@pytest.mark.parametrize("gimbal_type", ["roll-pitch", "az-el"])
def test_parameter_jacobian_matches_finite_differences(rng, gimbal_type):
    sensor, frames, lat, lon, h = _setup(rng, gimbal_type)
    jac = projection_jacobian(sensor, frames, lat, lon, h, ALL, engine="numpy")
    base = project(sensor, frames, lat, lon, h, refraction=None)
    assert np.abs(jac.u - base.u).max() < 1e-9 and np.abs(jac.v - base.v).max() < 1e-9
    for j, (name, i) in enumerate(jac.names):
        step = STEP.get(name, STEP_ANGLE)
        vals = {}
        for sign in (+1, -1):
            value = np.array(sensor.value(name), dtype=float)
            value[i] += sign * step
            p = project(sensor.with_values(**{name: value}), frames, lat, lon, h, refraction=None)
            vals[sign] = np.stack([p.u, p.v], axis=1)
        fd = (vals[1] - vals[-1]) / (2 * step)
        scale = np.abs(fd).max() + 1e-3
        assert np.abs(jac.d_params[:, :, j] - fd).max() < 1e-5 * scale + 1e-6, (name, i)


@pytest.mark.parametrize("gimbal_type", ["roll-pitch", "az-el"])
def test_measurement_jacobian_matches_finite_differences(rng, gimbal_type):
    from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef

    sensor, frames, lat, lon, h = _setup(rng, gimbal_type)
    jac = projection_jacobian(sensor, frames, lat, lon, h, [], engine="numpy")
    for j, name in enumerate(MEASUREMENTS):
        vals = {}
        for sign in (+1, -1):
            f = frames
            if j < 3:
                att = [frames.yaw.copy(), frames.pitch.copy(), frames.roll.copy()]
                att[j] += sign * STEP_ANGLE
                f = Frames(f.lat, f.lon, f.h, *att, f.gimbal, f.u, f.v)
            elif j < 5:
                gim = frames.gimbal.copy()
                gim[:, j - 3] += sign * STEP_ANGLE
                f = Frames(f.lat, f.lon, f.h, f.yaw, f.pitch, f.roll, gim, f.u, f.v)
            else:
                d_ned = np.zeros(3)
                d_ned[j - 5] = sign * 1e-3
                x = geodetic2ecef(f.lat, f.lon, f.h) + ecef_from_ned(f.lat, f.lon) @ d_ned
                la, lo, hh = ecef2geodetic(x)
                f = Frames(la, lo, hh, f.yaw, f.pitch, f.roll, f.gimbal, f.u, f.v)
            p = project(sensor, f, lat, lon, h, refraction=None)
            vals[sign] = np.stack([p.u, p.v], axis=1)
        step = STEP_ANGLE if j < 5 else 1e-3
        fd = (vals[1] - vals[-1]) / (2 * step)
        scale = np.abs(fd).max() + 1e-3
        # position: the NED axes at the moved antenna turn by 1e-3 m / R — negligible (1e-10 rel)
        assert np.abs(jac.d_meas[:, :, j] - fd).max() < 1e-5 * scale + 1e-6, name


@pytest.mark.parametrize("gimbal_type", ["roll-pitch", "az-el"])
def test_compiled_jacobian_matches_numpy_reference(rng, gimbal_type):
    sensor, frames, lat, lon, h = _setup(rng, gimbal_type)
    ref = projection_jacobian(sensor, frames, lat, lon, h, ALL, engine="numpy")
    fast = projection_jacobian(sensor, frames, lat, lon, h, ALL, engine="numba")
    assert fast.names == ref.names
    assert np.abs(fast.u - ref.u).max() < 1e-8 and np.abs(fast.v - ref.v).max() < 1e-8
    scale = np.abs(ref.d_params).max(axis=(0, 1))
    assert np.all(np.abs(fast.d_params - ref.d_params).max(axis=(0, 1)) <= 1e-9 * scale + 1e-12)
    assert np.abs(fast.depth - ref.depth).max() < 1e-6
    scale = np.abs(ref.d_meas).max(axis=(0, 1))
    assert np.all(np.abs(fast.d_meas - ref.d_meas).max(axis=(0, 1)) <= 1e-9 * scale + 1e-12)
