"""Test data factories shared by several test modules (imported as `from _factories import …`)."""

from __future__ import annotations

import numpy as np

from boresight.sensor import Frames


def random_frames(rng, n, sensor, max_att_deg=30.0, max_gimbal_deg=85.0):
    cam = sensor.camera
    lat = rng.uniform(-70, 70, n)
    lon = rng.uniform(-180, 180, n)
    h = rng.uniform(3000, 15000, n)
    yaw = rng.uniform(-180, 180, n)
    pitch = rng.uniform(-max_att_deg, max_att_deg, n)
    roll = rng.uniform(-max_att_deg, max_att_deg, n)
    if sensor.gimbal_type == "roll-pitch":
        g = np.c_[
            rng.uniform(-max_gimbal_deg, max_gimbal_deg, n),
            rng.uniform(-max_gimbal_deg, max_gimbal_deg, n) / 3,
        ]
    else:
        g = np.c_[
            rng.uniform(-180, 180, n), rng.uniform(-max_gimbal_deg, -5, n), rng.uniform(-10, 10, n)
        ]
    u = rng.uniform(-0.5, cam.width_px - 0.5, n)
    v = rng.uniform(-0.5, cam.height_px - 0.5, n)
    return Frames.from_degrees(lat, lon, h, yaw, pitch, roll, g, u, v)
