"""GCP observations: one frame's measurements, the pixel of a GCP in it, and the GCP's coordinates."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from boresight.errors import InputError
from boresight.sensor import Frames

__all__ = ["Observations", "ObservationWeights"]


@dataclass(frozen=True)
class ObservationWeights:
    """Per-row σ of GCP observations (arrays of shape (K,); NaN = not given for that row).

    Attributes
    ----------
    sigma_px : ndarray
        The pixel measurement's own 1σ per axis (px), in place of the sensor's ``[noise].pixel_px``.
    gcp_sigma_horizontal_m, gcp_sigma_vertical_m : ndarray
        1σ of the GCP's position: per horizontal axis, and vertical (m); mapped into the image through
        the projection's Jacobian and added to the row's covariance.
    group : ndarray of int
        Rows with the same group number ≥ 0 share one pose (``pose_group``: one frame's pseudo-GCPs): their
        attitude, gimbal and position noise is one draw, which the estimate's covariance carries
        (:func:`boresight.calibrate.nonlinear.shared_pose_covariance`); −1: a row of its own.
    """

    sigma_px: np.ndarray
    gcp_sigma_horizontal_m: np.ndarray
    gcp_sigma_vertical_m: np.ndarray
    group: np.ndarray

    @property
    def group_size(self) -> np.ndarray:
        """How many rows share each row's pose (1 for a row of its own)."""
        g = np.asarray(self.group)
        _, inverse, counts = np.unique(g, return_inverse=True, return_counts=True)
        return np.where(g >= 0, counts[inverse], 1)

    def take(self, index) -> ObservationWeights:
        return ObservationWeights(*(np.asarray(a)[index] for a in (
            self.sigma_px, self.gcp_sigma_horizontal_m, self.gcp_sigma_vertical_m, self.group)))  # fmt: skip


@dataclass(frozen=True)
class Observations:
    """K GCP observations (docs/model.md §9, §13).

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
    times : ndarray, shape (K,), or None
        Image times, s since the Unix epoch (with a trajectory).
    trajectory : boresight.trajectory.Trajectory or None
        The POS trajectory the frames' poses come from (at ``times`` + the sensor's time offset): needed to
        estimate ``time_offset``.
    max_gap_s : float
        Largest trajectory sample spacing a pose is interpolated across.
    weights : ObservationWeights or None
        Per-row σ (a match's pixel σ, the GCP's ground σ, rows sharing one pose): registration's
        pseudo-GCPs carry them (docs/register.md); None: every row is weighted by the sensor's ``[noise]``.
    """

    frames: Frames
    gcp_lat: np.ndarray
    gcp_lon: np.ndarray
    gcp_h: np.ndarray
    rows: np.ndarray | None = None
    gcp_id: np.ndarray | None = None
    times: np.ndarray | None = None
    trajectory: object | None = None
    max_gap_s: float = 1.0
    weights: ObservationWeights | None = None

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
        straight-ray estimators consistent with refracted data (docs/model.md §6.3: no constant bias can absorb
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
        return replace(self, gcp_lat=lat, gcp_lon=lon, gcp_h=h)

    def take(self, index) -> Observations:
        return Observations(
            self.frames.take(index),
            self.gcp_lat[index],
            self.gcp_lon[index],
            self.gcp_h[index],
            np.asarray(self.rows)[index],
            None if self.gcp_id is None else self.gcp_id[index],
            None if self.times is None else np.asarray(self.times)[index],
            self.trajectory,
            self.max_gap_s,
            None if self.weights is None else self.weights.take(index),
        )

    def at_time_offset(self, time_offset_s: float):
        """(frames with the poses of the trajectory at times + *time_offset_s*, the trajectory pose with its
        rates).  Raises InputError where a row falls outside the trajectory or across a gap."""
        from boresight.trajectory import frames_from_trajectory

        frames, pose = frames_from_trajectory(
            self.frames, self.times, self.trajectory, time_offset_s, self.max_gap_s
        )
        if not np.all(pose.ok):
            rows = ", ".join(str(r) for r in np.asarray(self.rows)[~pose.ok][:5])
            raise InputError(
                f"with time_offset = {time_offset_s:+.6g} s, observation rows {rows} fall outside the "
                "trajectory or across a gap: use a trajectory that covers the images with some margin"
            )
        return frames, pose
