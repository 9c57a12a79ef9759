"""Building blocks of the simulated long-range oblique scenarios: the reconnaissance camera, gimbal pointing."""

from __future__ import annotations

import numpy as np

from boresight.camera import Camera
from boresight.chain import ned_from_body
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.rotation import ypr
from boresight.sensor import SensorModel

__all__ = ["demo_camera", "point_gimbal"]


def demo_camera() -> Camera:
    """A long-focal-length reconnaissance camera: 4096 × 4096, 7.5 µm pixels, 1.0 m focal length."""
    return Camera.from_focal_mm(4096, 4096, 1000.0, 7.5)


def point_gimbal(
    sensor_known: SensorModel, lat, lon, h, yaw, pitch, roll, target_ecef
) -> np.ndarray:
    """Roll-pitch gimbal angles (α, β) that point the LOS at a target, using the *known* model.

    With ``housing_from_gimbal = Rx(α)·Ry(β)`` the LOS +Z_G is
    ``(sin β, −sin α cos β, cos α cos β)`` in the housing frame, so
    β = asin(d_x), α = atan2(−d_y, d_z).  Returns shape (N, 3) with ρ = 0.
    """
    centre = geodetic2ecef(lat, lon, h)
    d_ned = (np.swapaxes(ecef_from_ned(lat, lon), -1, -2) @ (target_ecef - centre)[..., None])[
        ..., 0
    ]
    ned_from_housing = ned_from_body(sensor_known, yaw, pitch, roll) @ ypr(
        *sensor_known.value("boresight")
    )
    d_h = (np.swapaxes(ned_from_housing, -1, -2) @ d_ned[..., None])[..., 0]
    d_h /= np.linalg.norm(d_h, axis=-1, keepdims=True)
    beta = np.arcsin(np.clip(d_h[:, 0], -1, 1))
    alpha = np.arctan2(-d_h[:, 1], d_h[:, 2])
    return np.stack([alpha, beta, np.zeros_like(alpha)], axis=1)
