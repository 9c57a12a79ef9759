"""The POS-latency scenario (issue 15, ``boresight simulate latency``): an orbit 40 km from a GCP field, the
airframe rolling ±1° at 0.25 Hz, the gimbal holding the line of sight on the GCPs, and a POS whose samples are
stamped late.

The pose that held at an image is the POS trajectory at the image's time + ``time_offset_s``; a POS stamped
80 ms late (its sample of the pose at τ carries the stamp τ + 0.08 s) is therefore corrected by
``time_offset_s = +0.08``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight.calibrate.observations import Observations
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geolocate import project
from boresight.refraction import STANDARD
from boresight.sensor import Frames, Noise, SensorModel
from boresight.simulate.oblique import demo_camera, point_gimbal
from boresight.trajectory import Trajectory

__all__ = ["LatencyScenario", "latency_scenario", "ROLL_AMPLITUDE_DEG", "ROLL_FREQUENCY_HZ"]

ROLL_AMPLITUDE_DEG = 1.0
ROLL_FREQUENCY_HZ = 0.25
CENTRE = (34.0, 108.0, 1000.0)  # the GCP field (deg, deg, m ellipsoidal)


@dataclass
class LatencyScenario:
    sensor_true: SensorModel
    sensor_nominal: SensorModel
    observations: Observations  # poses from the trajectory at the images' times (offset 0)
    trajectory: Trajectory  # as the POS recorded it: stamped late, with its noise
    image_times: np.ndarray  # s since the epoch
    true_offset_s: float
    refraction: object = None


def _pose(
    tau, radius_m, speed_m_s, altitude_m, t0, path="orbit", roll_amplitude_deg=ROLL_AMPLITUDE_DEG
):
    """True antenna position and attitude at times tau (s since the epoch): a clockwise orbit around the GCP
    field, or a straight eastbound leg *radius_m* north of it (wings level but for the roll oscillation)."""
    lat_c, lon_c, _ = (math.radians(CENTRE[0]), math.radians(CENTRE[1]), CENTRE[2])
    if path == "straight":
        theta = np.full(np.shape(tau), math.pi / 2)
        north = np.full(np.shape(tau), radius_m)
        east = speed_m_s * (tau - t0) - 20_000.0
    else:
        theta = speed_m_s / radius_m * (tau - t0)
        north, east = radius_m * np.cos(theta), radius_m * np.sin(theta)
    c = geodetic2ecef(np.array([lat_c]), np.array([lon_c]), np.array([altitude_m]))[0]
    e = ecef_from_ned(lat_c, lon_c)
    p = c + (e @ np.stack([north, east, np.zeros_like(north)]))[..., :].T
    lat, lon, _ = ecef2geodetic(p)
    h = np.full_like(lat, altitude_m)
    if path == "straight":
        heading = np.full_like(lat, math.pi / 2)
        bank = 0.0
    else:
        heading = np.mod(np.arctan2(np.cos(theta), -np.sin(theta)), 2 * np.pi)
        bank = math.atan(speed_m_s**2 / (9.81 * radius_m))
    phase = 2 * np.pi * ROLL_FREQUENCY_HZ * (tau - t0)
    roll = bank + math.radians(roll_amplitude_deg) * np.sin(phase)
    pitch = np.full_like(lat, math.radians(2.0))
    return lat, lon, h, heading, pitch, roll


def latency_scenario(
    n_images: int = 300,
    seed: int = 1,
    offset_s: float = 0.08,
    range_km: float = 40.0,
    pos_rate_hz: float = 50.0,
    image_interval_s: float = 2.0,
    n_gcps: int = 8,
    refraction=STANDARD,
    path: str = "orbit",
    roll_amplitude_deg: float = ROLL_AMPLITUDE_DEG,
) -> LatencyScenario:
    """Simulate the scenario: images every *image_interval_s* of one of *n_gcps* GCPs near the orbit's centre;
    the pixels are where the GCPs appear through *refraction* (US-76 by default, as the CLI assumes)."""
    rng = np.random.default_rng(seed)
    # a navigation-grade INS: 0.0005° of short-term attitude noise per sample (the 0.005°-class figures of
    # lesser units are mostly slowly varying error, which acts as an attitude bias)
    noise = Noise(
        position_m=(0.05, 0.05, 0.1),
        attitude_rad=tuple(math.radians(x) for x in (0.0005, 0.0005, 0.0005)),
        gimbal_rad=tuple(math.radians(x) for x in (0.002, 0.002)),
        pixel_px=0.5,
    )
    nominal = SensorModel(demo_camera(), "roll-pitch", noise=noise)
    true = nominal.with_values(time_offset=[offset_s])
    t0 = 1_700_000_000.0
    speed, altitude = 120.0, 6000.0
    # images at random times (so at every phase of the roll and of the POS sampling), a 5 s margin of
    # trajectory on both sides
    t_img = t0 + 5.0 + image_interval_s * (np.arange(n_images) + rng.uniform(0, 1, n_images))
    tau = t0 + np.arange(0.0, 10.0 + image_interval_s * n_images, 1 / pos_rate_hz)
    shape = dict(path=path, roll_amplitude_deg=roll_amplitude_deg)
    lat, lon, h, yaw, pitch, roll = _pose(tau, range_km * 1000.0, speed, altitude, t0, **shape)
    # what the POS recorded: its noise on every sample, stamped offset_s late
    sd = np.array(noise.attitude_rad)
    att = np.stack([yaw, pitch, roll], axis=1) + rng.normal(0, 1, (tau.size, 3)) * sd
    ned_noise = rng.normal(0, 1, (tau.size, 3)) * np.array(noise.position_m)
    ecef = geodetic2ecef(lat, lon, h) + np.einsum("nij,nj->ni", ecef_from_ned(lat, lon), ned_noise)
    traj = Trajectory(tau + offset_s, ecef, att, name="pos.csv")
    # the images: true pose, the gimbal holding the GCP, gimbal and pixel noise
    lat_c, lon_c, h_c = CENTRE
    g_n = rng.uniform(-2000, 2000, n_gcps)
    g_e = rng.uniform(-2000, 2000, n_gcps)
    c = geodetic2ecef(np.radians([lat_c]), np.radians([lon_c]), np.array([h_c]))[0]
    gcp_ecef = (
        c
        + (
            ecef_from_ned(math.radians(lat_c), math.radians(lon_c))
            @ np.stack([g_n, g_e, np.zeros(n_gcps)])
        ).T
    )
    g_lat, g_lon, _ = ecef2geodetic(gcp_ecef)
    g_h = h_c + rng.uniform(-200, 400, n_gcps)
    gcp_ecef = geodetic2ecef(g_lat, g_lon, g_h)
    which = rng.integers(0, n_gcps, n_images)
    p_lat, p_lon, p_h, p_yaw, p_pitch, p_roll = _pose(
        t_img, range_km * 1000.0, speed, altitude, t0, **shape
    )
    gimbal_true = point_gimbal(true, p_lat, p_lon, p_h, p_yaw, p_pitch, p_roll, gcp_ecef[which])
    f_true = Frames(p_lat, p_lon, p_h, p_yaw, p_pitch, p_roll, gimbal_true, 0.0, 0.0)
    px = project(true, f_true, g_lat[which], g_lon[which], g_h[which], refraction=refraction)
    # the encoders read the true angles with their noise
    gimbal = gimbal_true.copy()
    gimbal[:, :2] += rng.normal(0, 1, (n_images, 2)) * np.array(noise.gimbal_rad)
    u = px.u + rng.normal(0, noise.pixel_px, n_images)
    v = px.v + rng.normal(0, noise.pixel_px, n_images)
    from boresight.trajectory import frames_from_trajectory

    frames = Frames(p_lat, p_lon, p_h, p_yaw, p_pitch, p_roll, gimbal, u, v)
    frames, _ = frames_from_trajectory(frames, t_img, traj, 0.0, 1.0)
    obs = Observations(
        frames,
        g_lat[which],
        g_lon[which],
        g_h[which],
        times=t_img,
        trajectory=traj,
        max_gap_s=1.0,
        gcp_id=np.array([f"G{k + 1}" for k in which], dtype=object),
    )
    return LatencyScenario(true, nominal, obs, traj, t_img, offset_s, refraction)
