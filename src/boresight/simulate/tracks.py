"""A tracking scene (issue 46, docs/track.md): a long-range platform watching several vehicles.

A straight, level pass at 10 km, 40 km from the scene; the gimbal keeps the scene's centre in view.
Vehicles drive at constant velocity on the ground (a surface of constant height); each frame sees them
through a pointing error of its own (an attitude error drawn per frame, shared by all its detections),
pixel noise, misses (detection probability < 1) and false detections (Poisson, uniform over the frame).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import pandas as pd

__all__ = ["TrackScene", "track_scene", "score_tracks"]

GROUND_H_M = 300.0


@dataclass(frozen=True)
class TrackScene:
    """The scene's sensor (its ``[noise]`` what the simulation draws), the detections table (a frames CSV
    with one row per detection: pose, gimbal, ``u_px``/``v_px``, ``time``; ``truth_id`` is the vehicle or
    ``clutter``, for scoring only), and each vehicle's truth (``truth(t)`` → (E, N) positions in the scene's
    tangent plane, m; velocities)."""

    sensor: object
    detections: pd.DataFrame
    start_en: np.ndarray  # (V, 2), m about the centre
    velocity_en: np.ndarray  # (V, 2), m/s
    centre: tuple  # (lat, lon, h) rad, rad, m
    times: np.ndarray

    def truth_en(self, t) -> np.ndarray:
        """(V, 2) positions at time *t* (s since the Unix epoch)."""
        return self.start_en + self.velocity_en * (float(t) - self.times[0])


def track_scene(seed: int = 1, n_vehicles: int = 6, duration_s: float = 60.0, rate_hz: float = 2.0,
                attitude_sigma_deg: float = 0.003, pixel_sigma: float = 0.7, p_detect: float = 0.9,
                clutter_per_frame: float = 2.0, t0: float = 1.8e9) -> TrackScene:  # fmt: skip
    from boresight.camera import Camera
    from boresight.geodesy import ecef2geodetic, ecef_from_enu, geodetic2ecef
    from boresight.geolocate import project
    from boresight.sensor import Frames, Noise, SensorModel
    from boresight.simulate.oblique import point_gimbal
    from boresight.simulate.runs import frame_columns, iso_times

    rng = np.random.default_rng(seed)
    att = math.radians(attitude_sigma_deg)
    sensor = SensorModel(
        Camera.from_focal_mm(1280, 720, 1280 * 0.005 / 2 / math.tan(math.radians(2.0)), 5.0),
        noise=Noise(position_m=(0.0, 0.0, 0.0), attitude_rad=(att, att, att), gimbal_rad=(0.0, 0.0),
                    pixel_px=pixel_sigma),
    )  # fmt: skip
    lat_c, lon_c = math.radians(34.2), math.radians(108.3)
    centre = (lat_c, lon_c, GROUND_H_M)
    o = np.asarray(geodetic2ecef(lat_c, lon_c, GROUND_H_M)).reshape(3)
    enu = np.asarray(ecef_from_enu(lat_c, lon_c)).reshape(3, 3)
    times = t0 + np.arange(0.0, duration_s, 1.0 / rate_hz)
    # the platform: due south of the centre, flying east at 150 m/s, 10 km up
    ground = math.sqrt(40_000.0**2 - 9_700.0**2)
    start = o + enu @ np.array([-0.5 * 150.0 * duration_s, -ground, 0.0])
    east = enu @ np.array([1.0, 0.0, 0.0])
    dt = times - times[0]
    pos = start[None, :] + 150.0 * dt[:, None] * east[None, :]
    la, lo, _ = ecef2geodetic(pos)
    hh = np.full(times.size, 10_000.0)
    yaw = np.full(times.size, math.pi / 2)
    zero = np.zeros(times.size)
    aim = np.repeat(o[None, :], times.size, axis=0)
    gimbal = point_gimbal(sensor, la, lo, hh, yaw, zero, zero, aim)
    start_en = rng.uniform(-600.0, 600.0, (n_vehicles, 2))
    speed = rng.uniform(5.0, 20.0, n_vehicles)
    heading = rng.uniform(0.0, 2 * math.pi, n_vehicles)
    vel = np.stack([speed * np.sin(heading), speed * np.cos(heading)], axis=1)
    rows = []
    cu, cv = sensor.camera.centre_px
    w, h = sensor.camera.width_px, sensor.camera.height_px
    for k, t in enumerate(times):
        err = rng.normal(0.0, att, 3)  # this frame's pointing error: every detection of it
        true_pose = Frames(la[[k]], lo[[k]], hh[[k]], yaw[[k]] + err[0], zero[[k]] + err[1], zero[[k]] + err[2],
                           gimbal[[k]], np.array([cu]), np.array([cv]))  # fmt: skip
        en = start_en + vel * (t - times[0])
        p = o[None, :] + np.column_stack([en, np.zeros(n_vehicles)]) @ enu.T
        vl, vo, vh = ecef2geodetic(p)
        px = project(sensor, true_pose.take(np.zeros(n_vehicles, dtype=int)), vl, vo, vh)
        u = px.u + rng.normal(0.0, pixel_sigma, n_vehicles)
        v = px.v + rng.normal(0.0, pixel_sigma, n_vehicles)
        seen = (px.status == 0) & (rng.uniform(size=n_vehicles) < p_detect)
        seen &= (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        for j in np.flatnonzero(seen):
            rows.append((k, u[j], v[j], f"V{j + 1}"))
        for _ in range(rng.poisson(clutter_per_frame)):
            rows.append((k, rng.uniform(0, w - 1), rng.uniform(0, h - 1), "clutter"))
    kk = np.array([r[0] for r in rows])
    f = Frames(
        la, lo, hh, yaw, zero, zero, gimbal, np.full(times.size, cu), np.full(times.size, cv)
    )
    cols = frame_columns(f.take(kk))
    cols["u_px"] = np.round([r[1] for r in rows], 4)
    cols["v_px"] = np.round([r[2] for r in rows], 4)
    table = pd.DataFrame(
        {"time": iso_times(times[kk]), "frame": kk, **cols, "truth_id": [r[3] for r in rows]}
    )
    return TrackScene(sensor, table, start_en, vel, centre, times)


def _seconds(times) -> np.ndarray:
    """ISO 8601 UTC times → seconds since the Unix epoch."""
    t = pd.to_datetime(pd.Series(times), utc=True)
    return ((t - pd.Timestamp(0, tz="UTC")).dt.total_seconds()).to_numpy()


def _en_of(scene: TrackScene, lat_deg, lon_deg, h):
    from boresight.geodesy import ecef_from_enu, geodetic2ecef

    lat_c, lon_c, h_c = scene.centre
    o = np.asarray(geodetic2ecef(lat_c, lon_c, h_c)).reshape(3)
    enu = np.asarray(ecef_from_enu(lat_c, lon_c)).reshape(3, 3)
    d = (
        np.asarray(
            geodetic2ecef(np.radians(lat_deg), np.radians(lon_deg), np.asarray(h, float))
        ).reshape(-1, 3)
        - o
    )
    return (d @ enu)[:, :2]


def score_tracks(
    scene: TrackScene, tracks: pd.DataFrame, located: pd.DataFrame | None = None, match_m=60.0
) -> dict:
    """The figures of docs/track.md: per vehicle its coverage by one track, the tracks' position RMS (and the
    single detections', from *located*), speed and course errors, false tracks, identity switches."""
    t_s = _seconds(tracks["time"])
    live = tracks[tracks["status"].isin(["confirmed", "coasting"])].copy()
    live_t = t_s[live.index.to_numpy()]
    en = _en_of(
        scene, live["lat_deg"].to_numpy(), live["lon_deg"].to_numpy(), live["h_m"].to_numpy()
    )
    truth = np.stack([scene.truth_en(t) for t in live_t])  # (R, V, 2)
    d = np.linalg.norm(truth - en[:, None, :], axis=2)
    nearest = np.argmin(d, axis=1)
    near_m = d[np.arange(len(d)), nearest]
    live["vehicle"] = np.where(near_m < match_m, nearest, -1)
    live["err_m"] = near_m
    owner = {}
    for tid, g in live.groupby("track_id"):
        votes = g["vehicle"].value_counts()
        owner[tid] = (
            int(votes.index[0]) if votes.index[0] >= 0 and votes.iloc[0] >= 0.5 * len(g) else -1
        )
    live["owner"] = live["track_id"].map(owner)
    ok = (live["owner"] == live["vehicle"]) & (live["owner"] >= 0)
    upd = ok & (live["status"] == "confirmed")
    v_true = scene.velocity_en[live.loc[upd, "owner"].to_numpy()]
    ve, vn = live.loc[upd, "vel_east_mps"].to_numpy(), live.loc[upd, "vel_north_mps"].to_numpy()
    speed_err = np.hypot(ve, vn) - np.hypot(v_true[:, 0], v_true[:, 1])
    course_err = np.degrees(
        np.angle(np.exp(1j * (np.arctan2(ve, vn) - np.arctan2(v_true[:, 0], v_true[:, 1]))))
    )
    per_vehicle, switches = [], 0
    frames_seen = (
        scene.detections[scene.detections["truth_id"] != "clutter"]
        .groupby("truth_id")["frame"]
        .agg(["min", "max"])
    )
    for j in range(len(scene.start_en)):
        mine = live[ok & (live["owner"] == j)]
        ids = mine.sort_values("time")["track_id"].to_numpy()
        switches += int(np.sum(ids[1:] != ids[:-1])) if ids.size else 0
        span = frames_seen.loc[f"V{j + 1}"] if f"V{j + 1}" in frames_seen.index else None
        n_frames = 0 if span is None else int(span["max"] - span["min"] + 1)
        best = mine["track_id"].value_counts().iloc[0] if len(mine) else 0
        per_vehicle.append(best / max(n_frames, 1))
    out = {
        "vehicles": len(scene.start_en),
        "coverage_by_one_track": per_vehicle,
        "track_rms_m": float(np.sqrt(np.mean(live.loc[upd, "err_m"] ** 2)))
        if upd.any()
        else math.nan,
        "speed_rms_mps": float(np.sqrt(np.mean(speed_err**2))) if speed_err.size else math.nan,
        "course_rms_deg": float(np.sqrt(np.mean(course_err**2))) if course_err.size else math.nan,
        "false_tracks": sum(1 for v in owner.values() if v < 0),
        "tracks": len(owner),
        "id_switches": switches,
    }
    if located is not None:
        lt = _seconds(located["time"])
        real = located["truth_id"].to_numpy() != "clutter"
        den = _en_of(scene, located["lat_deg"].to_numpy()[real], located["lon_deg"].to_numpy()[real],
                     located["h_m"].to_numpy()[real])  # fmt: skip
        idx = np.array([int(x[1:]) - 1 for x in located["truth_id"].to_numpy()[real]])
        tr = np.stack([scene.truth_en(t)[i] for t, i in zip(lt[real], idx)])
        out["single_rms_m"] = float(np.sqrt(np.mean(np.sum((den - tr) ** 2, axis=1))))
    return out


def track_stream(
    scene: TrackScene, seed: int = 1, hfov_deg: float = 4.0, width: int = 1280, height: int = 720
):
    """The scene as a STANAG 4609 stream would carry it: one MISB ST 0601 packet a frame (pose, an az-el turret
    pointed at the centre, field of view, MISP time) with its vehicles as nested ST 0903 VMTI detections
    (whole pixels, as VMTI numbers them; false detections among them), seen through the frame's own pointing
    error.  Returns [(time s since the epoch, packet bytes)] for a test to mux beside a video."""
    from boresight.geodesy import ecef2geodetic, ecef_from_enu, ecef_from_ned, geodetic2ecef
    from boresight.geolocate import project
    from boresight.klv.frames import sensor_for_klv
    from boresight.klv.st0601 import encode_packet
    from boresight.klv.st0903 import encode_vmti
    from boresight.sensor import Frames

    rng = np.random.default_rng(seed + 1000)
    sensor = sensor_for_klv(width, height, hfov_deg)
    lat_c, lon_c, h_c = scene.centre
    o = np.asarray(geodetic2ecef(lat_c, lon_c, h_c)).reshape(3)
    enu = np.asarray(ecef_from_enu(lat_c, lon_c)).reshape(3, 3)
    times = scene.times
    t_rel = times - times[0]
    ground = math.sqrt(40_000.0**2 - 9_700.0**2)
    start = o + enu @ np.array([-0.5 * 150.0 * (times[-1] - times[0] + 1.0 / 2.0), -ground, 0.0])
    pos = start[None, :] + 150.0 * t_rel[:, None] * (enu @ np.array([1.0, 0.0, 0.0]))[None, :]
    la, lo, _ = ecef2geodetic(pos)
    hh = np.full(times.size, 10_000.0)
    att = scene.sensor.noise.attitude_rad[0]
    out = []
    for k, t in enumerate(times):
        c = np.asarray(geodetic2ecef(la[k], lo[k], hh[k])).reshape(3)
        ned = np.asarray(ecef_from_ned(la[k], lo[k])).reshape(3, 3).T @ (o - c)
        az = math.degrees(math.atan2(ned[1], ned[0])) - 90.0  # the platform heads east
        el = math.degrees(math.atan2(-ned[2], math.hypot(ned[0], ned[1])))
        err = rng.normal(0.0, att, 3)
        true = Frames(la[[k]], lo[[k]], hh[[k]], np.array([math.pi / 2 + err[0]]), np.array([err[1]]),
                      np.array([err[2]]), np.radians([[az, el, 0.0]]), np.zeros(1), np.zeros(1))  # fmt: skip
        en = scene.truth_en(t)
        p = o[None, :] + np.column_stack([en, np.zeros(len(en))]) @ enu.T
        vl, vo, vh = ecef2geodetic(p)
        px = project(sensor, true.take(np.zeros(len(en), dtype=int)), vl, vo, vh)
        dets = []
        for j in range(len(en)):
            u = px.u[j] + rng.normal(0.0, scene.sensor.noise.pixel_px)
            v = px.v[j] + rng.normal(0.0, scene.sensor.noise.pixel_px)
            if (
                px.status[j] == 0
                and 0 <= u <= width - 1
                and 0 <= v <= height - 1
                and rng.uniform() < 0.9
            ):
                dets.append((j + 1, int(round(u)) + 1, int(round(v)) + 1, None, 90))
        for q in range(rng.poisson(2.0)):
            dets.append(
                (
                    100 + q,
                    int(rng.integers(1, width + 1)),
                    int(rng.integers(1, height + 1)),
                    None,
                    40,
                )
            )
        stamp = int(round(t * 1e6)) + 37_000_000  # MISP time: UTC + 37 s (TAI − UTC since 2017)
        values = {
            "precision_time_us": stamp, "leap_seconds": -37, "platform_heading_deg": 90.0,
            "platform_pitch_deg": 0.0, "platform_roll_deg": 0.0, "sensor_lat_deg": math.degrees(la[k]),
            "sensor_lon_deg": math.degrees(lo[k]), "sensor_ellipsoid_height_m": 10_000.0,
            "sensor_hfov_deg": hfov_deg,
            "sensor_vfov_deg": 2 * math.degrees(math.atan(math.tan(math.radians(hfov_deg / 2)) * height / width)),
            "sensor_rel_az_deg": az % 360.0, "sensor_rel_el_deg": el, "sensor_rel_roll_deg": 0.0,
            "uas_ls_version": 17,
        }  # fmt: skip
        vmti = encode_vmti(dets, width, height, precision_time_us=stamp, frame_number=k)
        out.append((float(t), encode_packet(values, vmti)))
    return out


def write_stream_ts(path, packets, width: int = 160, height: int = 90, fps: int = 25) -> None:
    """An MPEG-TS of *packets* ([(time s, ST 0601 bytes)], e.g. :func:`track_stream`'s) as an asynchronous KLV
    stream at their times (relative to the first) beside a plain MPEG-2 video (PyAV), atomically."""
    from boresight.simulate.media import write_klv_ts

    t0 = packets[0][0]
    write_klv_ts(path, [(t - t0, b) for t, b in packets], width, height, fps)
