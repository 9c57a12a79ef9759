"""POS trajectories: platform pose as a function of time, for the POS-to-camera time offset (issue 15).

The pose that held at an image's exposure is the POS trajectory evaluated at ``time + time_offset_s``
(``[pos].time_offset_s`` of the sensor file, registry parameter ``time_offset``); gimbal angles and pixels
belong to the image.  Between two trajectory samples the antenna position is interpolated linearly in ECEF
and the attitude by spherical linear interpolation on the rotation group (never angle by angle, so yaw
crosses 360° without a jump).  A time outside the trajectory, or between samples more than ``max_gap_s``
apart, gets no pose: it is a row error, never an extrapolation.

The interpolant's time derivatives — the antenna velocity (north, east, down) and the rates of yaw, pitch and
roll — are exact for it (constant body rates along a slerp segment, mapped to Euler-angle rates), and give the
time offset's Jacobian: ∂(u, v)/∂Δt = ∂(u, v)/∂(ψ, θ, φ)·(ψ̇, θ̇, φ̇) + ∂(u, v)/∂(n, e, d)·v (tests/test_time_offset.py
checks it against finite differences).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight.errors import InputError

__all__ = [
    "Trajectory",
    "TrajectoryPose",
    "bracket",
    "parse_times",
    "frames_from_trajectory",
    "DEFAULT_MAX_GAP_S",
]

#: default largest spacing of trajectory samples a pose is interpolated across, s
DEFAULT_MAX_GAP_S = 1.0


def bracket(t_samples: np.ndarray, t_query: np.ndarray, max_gap_s: float):
    """Bracketing samples of each query time: (j0, j1, weight, usable); the weight is in [0, 1] where usable.

    *t_samples* sorted ascending, unique.  Not usable: outside [first, last] sample, NaN, or between samples
    more than *max_gap_s* apart.  A query equal to a sample uses that sample alone."""
    tq = np.asarray(t_query, dtype=float)
    n = t_samples.size
    if n == 0:
        z = np.zeros(tq.shape, dtype=int)
        return z, z, np.zeros(tq.shape), np.zeros(tq.shape, dtype=bool)
    j1 = np.clip(np.searchsorted(t_samples, tq, side="left"), 0, n - 1)
    exact = t_samples[j1] == tq
    j0 = np.where(exact, j1, np.clip(j1 - 1, 0, n - 1))
    with np.errstate(invalid="ignore"):
        inside = (tq >= t_samples[0]) & (tq <= t_samples[-1])
    span = t_samples[j1] - t_samples[j0]
    usable = inside & (span <= max_gap_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(span > 0, (tq - t_samples[j0]) / np.where(span > 0, span, 1.0), 0.0)
    return j0, j1, np.nan_to_num(w), usable


def parse_times(values, name: str = "time"):
    """ISO 8601 times → (seconds since the Unix epoch as float64, bad mask, any naive).

    A time with an offset is converted to UTC; a naive one is taken as UTC (the caller says so once)."""
    import pandas as pd

    s = pd.Series(values, dtype=object).astype(str).str.strip()
    naive = ~s.str.contains(r"(?:Z|[+-]\d\d:?\d\d)$", regex=True, na=False)
    t = pd.to_datetime(s, utc=True, errors="coerce", format="ISO8601")
    bad = t.isna().to_numpy()
    ns = t.to_numpy(dtype="datetime64[ns]").astype("int64")
    secs = np.where(bad, np.nan, ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9)
    return secs.astype(float), bad, bool(np.any(naive & ~bad))


@dataclass(frozen=True)
class TrajectoryPose:
    """Poses interpolated at query times (internal units) and their time derivatives.

    Attributes
    ----------
    lat, lon, h : ndarray
        Antenna position (rad, rad, m ellipsoidal); NaN where not ``ok``.
    yaw, pitch, roll : ndarray
        Attitude (rad); yaw in [0, 2π).
    vel_ned : ndarray, shape (N, 3)
        d(north, east, down)/dt of the antenna, m/s.
    euler_rates : ndarray, shape (N, 3)
        d(yaw, pitch, roll)/dt, rad/s.
    ok : ndarray of bool
        False outside the trajectory or across a gap.
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    vel_ned: np.ndarray
    euler_rates: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """A POS trajectory: sample times (s since the Unix epoch, ascending, unique), antenna ECEF positions and
    attitudes (yaw, pitch, roll of the IMU body in NED, rad)."""

    t: np.ndarray
    ecef: np.ndarray
    ypr: np.ndarray
    name: str = "trajectory"

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"{self.name}: a trajectory needs at least 2 samples, got {t.size}")
        if not np.all(np.diff(t) > 0):
            raise InputError(f"{self.name}: sample times must be strictly increasing")

    @classmethod
    def from_degrees(
        cls, t, lat_deg, lon_deg, h_m, yaw_deg, pitch_deg, roll_deg, name="trajectory"
    ):
        from boresight.geodesy import geodetic2ecef

        r = np.radians
        ecef = geodetic2ecef(
            r(np.asarray(lat_deg, float)), r(np.asarray(lon_deg, float)), np.asarray(h_m, float)
        )
        ypr = r(np.stack([np.asarray(x, float) for x in (yaw_deg, pitch_deg, roll_deg)], axis=-1))
        return cls(np.asarray(t, float), ecef, ypr, name)

    @property
    def span(self) -> tuple[float, float]:
        return float(self.t[0]), float(self.t[-1])

    def at(self, t_query, max_gap_s: float = DEFAULT_MAX_GAP_S) -> TrajectoryPose:
        """The pose and its rates at *t_query* (s since the epoch)."""
        from scipy.spatial.transform import Rotation

        from boresight.geodesy import ecef2geodetic
        from boresight.geodesy.conversions import ecef_from_ned

        tq = np.atleast_1d(np.asarray(t_query, dtype=float))
        j0, j1, w, ok = bracket(self.t, tq, max_gap_s)
        dt = self.t[j1] - self.t[j0]
        seg = np.where(dt > 0, dt, 1.0)
        e0, e1 = self.ecef[j0], self.ecef[j1]
        pos = e0 + w[:, None] * (e1 - e0)
        lat, lon, h = ecef2geodetic(pos)
        vel_ecef = np.where((dt > 0)[:, None], (e1 - e0) / seg[:, None], 0.0)
        vel_ned = np.einsum("nji,nj->ni", ecef_from_ned(lat, lon), vel_ecef)
        r0 = Rotation.from_euler("ZYX", self.ypr[j0])
        r1 = Rotation.from_euler("ZYX", self.ypr[j1])
        rel = (r0.inv() * r1).as_rotvec()
        mid = r0 * Rotation.from_rotvec(rel * w[:, None])
        ypr = mid.as_euler("ZYX")
        yaw = np.mod(ypr[:, 0], 2 * np.pi)
        pitch, roll = ypr[:, 1], ypr[:, 2]
        # body rates constant along the segment (R' = R·[ω]×) → ZYX Euler-angle rates
        p, q, rr = (np.where(dt > 0, rel[:, k] / seg, 0.0) for k in range(3))
        sr, cr = np.sin(roll), np.cos(roll)
        cp = np.cos(pitch)
        with np.errstate(divide="ignore", invalid="ignore"):
            yaw_dot = (sr * q + cr * rr) / cp
            pitch_dot = cr * q - sr * rr
            roll_dot = p + (sr * q + cr * rr) * np.tan(pitch)
        rates = np.stack([yaw_dot, pitch_dot, roll_dot], axis=-1)
        nan = np.where(ok, 0.0, np.nan)
        return TrajectoryPose(
            lat + nan,
            lon + nan,
            h + nan,
            yaw + nan,
            pitch + nan,
            roll + nan,
            vel_ned + nan[:, None],
            rates + nan[:, None],
            ok,
        )

    def reasons(self, t_query, max_gap_s: float = DEFAULT_MAX_GAP_S) -> np.ndarray:
        """Why each query time has no pose ('' where it has one)."""
        tq = np.atleast_1d(np.asarray(t_query, dtype=float))
        _, _, _, ok = bracket(self.t, tq, max_gap_s)
        lo, hi = self.span
        with np.errstate(invalid="ignore"):
            outside = ~((tq >= lo) & (tq <= hi))
        out = np.full(tq.shape, "", dtype=object)
        out[~ok] = f"between trajectory samples more than --max-gap-s {max_gap_s:g} s apart"
        out[outside] = "outside the trajectory's time span (no extrapolation)"
        out[np.isnan(tq)] = "no time"
        return out


def frames_from_trajectory(
    frames, times, trajectory: Trajectory, time_offset_s: float, max_gap_s: float
):
    """*frames* with their pose replaced by the trajectory's at *times* + *time_offset_s* (gimbal angles,
    pixels and zoom kept); returns (frames, :class:`TrajectoryPose`)."""
    from dataclasses import replace

    pose = trajectory.at(np.asarray(times, dtype=float) + time_offset_s, max_gap_s)
    out = replace(
        frames, lat=pose.lat, lon=pose.lon, h=pose.h, yaw=pose.yaw, pitch=pose.pitch, roll=pose.roll
    )
    return out, pose
