"""GCP observations: one frame's measurements, the pixel of a GCP in it, and the GCP's coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight.errors import InputError
from boresight.sensor import Frames

__all__ = ["Observations"]


@dataclass(frozen=True)
class Observations:
    """K GCP observations (MODEL.md §9, §13).

    Attributes
    ----------
    frames : Frames
        K rows: pose, gimbal angles and the measured pixel (u, v) of the GCP.
    gcp_lat, gcp_lon : ndarray, shape (K,)
        GCP geodetic coordinates, rad.
    gcp_h : ndarray, shape (K,)
        GCP ellipsoidal height, m.
    rows : ndarray of int, shape (K,)
        Row numbers in the source file (for messages); 1…K when built in memory.
    gcp_id : ndarray of object or None
    """

    frames: Frames
    gcp_lat: np.ndarray
    gcp_lon: np.ndarray
    gcp_h: np.ndarray
    rows: np.ndarray | None = None
    gcp_id: np.ndarray | None = None

    def __post_init__(self):
        k = len(self.frames)
        for name in ("gcp_lat", "gcp_lon", "gcp_h"):
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if arr.shape[0] == 1 and k > 1:
                arr = np.full(k, arr[0])
            if arr.shape != (k,):
                raise InputError(f"expected `{name}` of shape ({k},), got {arr.shape}")
            object.__setattr__(self, name, arr)
        if self.rows is None:
            object.__setattr__(self, "rows", np.arange(1, k + 1))
        bad = ~(np.isfinite(self.gcp_lat) & np.isfinite(self.gcp_lon) & np.isfinite(self.gcp_h))
        for name in ("lat", "lon", "h", "yaw", "pitch", "roll", "u", "v"):
            bad |= ~np.isfinite(np.broadcast_to(getattr(self.frames, name), (k,)))
        bad |= ~np.all(np.isfinite(np.broadcast_to(self.frames.gimbal, (k, 3))), axis=1)
        if np.any(bad):
            rows = ", ".join(str(r) for r in np.asarray(self.rows)[bad][:10])
            raise InputError(
                f"observation rows {rows}: missing or non-finite values (pixel, pose or GCP); "
                "every observation needs all of them"
            )

    @property
    def n(self) -> int:
        return len(self.frames)

    def apparent(self, sensor, atmosphere) -> Observations:
        """The same observations with each GCP moved to where a straight line of sight would see it.

        Refraction bends the path from the GCP to the camera; the camera measures the apparent direction.
        Moving each GCP to ``S + |T − S|·apparent_direction`` (S the measured projection centre) makes the
        straight-ray estimators consistent with refracted data (MODEL.md §6.3: no constant bias can absorb
        refraction).
        """
        from boresight.chain import projection_centre_ecef
        from boresight.geodesy import ecef2geodetic, geodetic2ecef
        from boresight.refraction import apparent_los

        centre = np.broadcast_to(projection_centre_ecef(sensor, self.frames), (self.n, 3))
        target = geodetic2ecef(self.gcp_lat, self.gcp_lon, self.gcp_h)
        rel = target - centre
        dist = np.linalg.norm(rel, axis=-1, keepdims=True)
        moved = centre + apparent_los(atmosphere, centre, rel, self.gcp_h) * dist
        lat, lon, h = ecef2geodetic(moved)
        return Observations(self.frames, lat, lon, h, self.rows, self.gcp_id)

    def take(self, index) -> Observations:
        return Observations(
            self.frames.take(index),
            self.gcp_lat[index],
            self.gcp_lon[index],
            self.gcp_h[index],
            np.asarray(self.rows)[index],
            None if self.gcp_id is None else self.gcp_id[index],
        )
