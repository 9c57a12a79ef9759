"""The job behind ``boresight track``: detections (a frames CSV with one row per detection, or a video's VMTI)
located with their covariance, then the tracker (:mod:`boresight.track`)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from boresight.errors import InputError

__all__ = ["locate_detections", "track_table", "DETECTION_COLUMNS"]

#: the located detections table ``track --detections-out`` writes
DETECTION_COLUMNS = ("row", "time", "lat_deg", "lon_deg", "h_m", "status", "cov_ee_m2", "cov_en_m2", "cov_nn_m2",
                     "bias_cov_ee_m2", "bias_cov_en_m2", "bias_cov_nn_m2")  # fmt: skip


def _times(table, label) -> np.ndarray:
    from boresight.trajectory import parse_times

    if "time" not in table.columns:
        raise InputError(
            f"{label}: tracking needs a 'time' column (ISO 8601) on every detection row"
        )
    t, bad, _ = parse_times(table["time"])
    return t, bad


def locate_detections(
    sensor, table: pd.DataFrame, surface, refraction="standard", label="detections"
):
    """Locate every detection row and split its east/north covariance into the frame-by-frame part (the
    sensor's ``[noise]``: pixel, attitude, gimbal, position) and the part that does not average away (the
    calibration's covariance, the surface's height error).  Returns (Detections, the located table, row
    errors)."""
    from boresight.io.frames_csv import frames_from_table
    from boresight.status import names as status_names
    from boresight.terrain.dem import dem_slope
    from boresight.track import Detections
    from boresight.uncertainty import calibration_covariance, predict_uncertainty

    t, bad_t = _times(table, label)
    frames, errors = frames_from_table(table, sensor, 1)
    from boresight.io.frames_csv import RowError

    for k in np.flatnonzero(bad_t):
        errors.append(RowError(int(k) + 1, "time", table["time"].iloc[k], "an ISO 8601 time"))
    cam = sensor.camera
    outside = ~((frames.u >= -0.5) & (frames.u <= cam.width_px - 0.5) & (frames.v >= -0.5)
                & (frames.v <= cam.height_px - 0.5))  # fmt: skip
    for k in np.flatnonzero(outside & np.isfinite(frames.u) & np.isfinite(frames.v)):
        errors.append(RowError(int(k) + 1, "u_px", f"{frames.u[k]:g}, v_px {frames.v[k]:g}",
                               f"a pixel of the sensor's {cam.width_px} × {cam.height_px} image (is the "
                               "sensor file the size the detections are numbered in?)"))  # fmt: skip
    loc = surface.locate(sensor, frames, table, 1, errors, refraction, label)
    sigma_all = surface.height_sigma(table, 1, errors)
    bad = np.zeros(len(table), dtype=bool)
    for e in errors:
        bad[e.row - 1] = True
    keep = np.flatnonzero(~bad)
    f = frames.take(keep)
    dem = surface.dem
    loc = type(loc)(*(a[keep] for a in (loc.lat, loc.lon, loc.h, loc.slant_range, loc.status)))
    sigma_h = sigma_all[keep]
    ok = loc.ok
    idx = np.flatnonzero(ok)
    sub = f.take(idx)
    slope = dem_slope(dem, loc.lat[idx], loc.lon[idx]) if dem is not None else None
    white = predict_uncertainty(
        sensor, sub, loc.lat[idx], loc.lon[idx], loc.h[idx], slope=slope, sigma_h=0.0
    )
    cov, free = calibration_covariance(sensor)
    full = predict_uncertainty(sensor, sub, loc.lat[idx], loc.lon[idx], loc.h[idx], slope=slope,
                               sigma_h=sigma_h[idx], param_cov=cov, param_free=free)  # fmt: skip
    bias = full.cov_en - white.cov_en
    rows = keep[idx]
    order = np.argsort(t[rows], kind="stable")
    rows, idx = rows[order], idx[order]
    hint = None
    for c in ("track_id", "vmti_target_id", "target_id"):
        if c in table.columns:
            hint = table[c].astype(str).to_numpy()[rows]
            break
    det = Detections(t[rows], loc.lat[idx], loc.lon[idx], loc.h[idx], white.cov_en[order], bias[order],
                     rows + 1, hint)  # fmt: skip
    located = pd.DataFrame({
        "row": keep + 1, "time": table["time"].to_numpy()[keep],
        "lat_deg": np.degrees(loc.lat), "lon_deg": np.degrees(loc.lon), "h_m": loc.h,
        "status": status_names(loc.status),
    })  # fmt: skip
    for name, a in (("cov", white.cov_en), ("bias_cov", bias)):
        for key, (i, j) in (("ee", (0, 0)), ("en", (0, 1)), ("nn", (1, 1))):
            col = np.full(len(keep), np.nan)
            col[idx] = a[:, i, j] if a.size else []
            located[f"{name}_{key}_m2"] = col
    extra = [
        c for c in table.columns if c in ("truth_id", "frame_id", "track_id", "vmti_target_id")
    ]
    for c in extra:
        located[c] = table[c].to_numpy()[keep]
    return det, located, errors


def track_table(sensor, table, surface, refraction="standard", options=None, label="detections"):
    """(tracks, located detections, row errors) of a detections table."""
    from boresight.track import TrackOptions, run_tracker

    det, located, errors = locate_detections(sensor, table, surface, refraction, label)
    tracks = run_tracker(det, options or TrackOptions())
    return tracks, located, errors
