"""MISB ST 0601 packets → frames (MODEL.md §13, az-el gimbal) and a sensor file that ``locate`` accepts.

Mapping (ST 0601 → boresight):

- sensor position: tags 13/14; height: tag 75 (ellipsoid) when present, else tag 15 (MSL) + N (EGM96);
- platform attitude: heading 5, pitch 90 (full range) or 6, roll 91 or 7 → ``yaw_deg, pitch_deg, roll_deg``;
- sensor relative azimuth 18, elevation 19, roll 20 → ``az_deg, el_deg, sroll_deg``
  (housing_from_gimbal = Rz(az)·Ry(el)·Rx(ρ), LOS = +X: MODEL.md §2);
- HFOV 16, VFOV 17 → per-row ``hfov_deg, vfov_deg`` (zoom);
- ``u_px, v_px`` = the image centre, so that ``locate`` gives the frame centre; with ``points="all"`` four
  more rows per packet at the image corners (upper-left, upper-right, lower-right, lower-left, the order of
  ST 0601's corner tags), the pixel edges (−0.5 … W − 0.5).

The packet's own frame centre (23/24/25), corners (82–89, else 23/24 + offsets 26–33), slant range (21),
target error estimates (45/46) and time (2) pass through with a ``klv_`` prefix.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import pandas as pd

from boresight.geodesy.geoid import egm96
from boresight.sensor import Camera, SensorModel

__all__ = ["frames_from_packets", "sensor_for_klv", "CORNER_NAMES"]

CORNER_NAMES = ("upper_left", "upper_right", "lower_right", "lower_left")


def _get(values: dict, *names):
    for n in names:
        v = values.get(n)
        if v is not None:
            return v
    return np.nan


def frames_from_packets(packets, width_px: int, height_px: int, points: str = "centre", geoid=None) -> pd.DataFrame:
    """A frames table (text-ready DataFrame) from decoded packets (see the module docstring)."""
    geoid = geoid or egm96()
    rows = []
    for k, p in enumerate(packets):
        v = p.values
        lat, lon = _get(v, "sensor_lat_deg"), _get(v, "sensor_lon_deg")
        if v.get("sensor_ellipsoid_height_m") is not None:
            h, h_source = v["sensor_ellipsoid_height_m"], "tag75_hae"
        else:
            h_msl = _get(v, "sensor_true_alt_m_msl")
            h = float(geoid.ellipsoidal(np.radians(lat), np.radians(lon), h_msl)) if np.isfinite(h_msl) else np.nan
            h_source = "tag15_msl+egm96"
        fc_lat, fc_lon = _get(v, "frame_center_lat_deg"), _get(v, "frame_center_lon_deg")
        row = {
            "frame_id": f"P{k:05d}",
            "time": (dt.datetime.fromtimestamp(v["precision_time_us"] / 1e6, dt.timezone.utc).isoformat(timespec="microseconds")
                     if v.get("precision_time_us") is not None else ""),
            "lat_deg": lat, "lon_deg": lon, "h_m": h,
            "yaw_deg": _get(v, "platform_heading_deg"),
            "pitch_deg": _get(v, "platform_pitch_full_deg", "platform_pitch_deg"),
            "roll_deg": _get(v, "platform_roll_full_deg", "platform_roll_deg"),
            "az_deg": _get(v, "sensor_rel_az_deg"), "el_deg": _get(v, "sensor_rel_el_deg"),
            "sroll_deg": _get(v, "sensor_rel_roll_deg"),
            "hfov_deg": _get(v, "sensor_hfov_deg"), "vfov_deg": _get(v, "sensor_vfov_deg"),
            "klv_offset": p.offset, "klv_checksum_ok": p.checksum_ok, "klv_h_source": h_source,
            "klv_slant_range_m": _get(v, "slant_range_m"),
            "klv_frame_center_lat_deg": fc_lat, "klv_frame_center_lon_deg": fc_lon,
            "klv_frame_center_h_msl_m": _get(v, "frame_center_elev_m_msl"),
            "klv_frame_center_h_m": _get(v, "frame_center_hae_m"),
            "klv_target_ce90_m": _get(v, "target_ce90_m"), "klv_target_le90_m": _get(v, "target_le90_m"),
        }
        for c in range(1, 5):
            full_lat, full_lon = v.get(f"corner{c}_lat_deg"), v.get(f"corner{c}_lon_deg")
            if full_lat is not None and full_lon is not None:
                row[f"klv_corner{c}_lat_deg"], row[f"klv_corner{c}_lon_deg"] = full_lat, full_lon
            else:
                row[f"klv_corner{c}_lat_deg"] = fc_lat + _get(v, f"corner{c}_dlat_deg")
                row[f"klv_corner{c}_lon_deg"] = fc_lon + _get(v, f"corner{c}_dlon_deg")
        pixels = [("centre", (width_px - 1) / 2.0, (height_px - 1) / 2.0)]
        if points == "all":
            e_u, e_v = width_px - 0.5, height_px - 0.5
            pixels += list(zip(CORNER_NAMES, (-0.5, e_u, e_u, -0.5), (-0.5, -0.5, e_v, e_v)))
        for name, u, vv in pixels:
            rows.append({**row, "point": name, "u_px": u, "v_px": vv})
    cols = ["frame_id", "point", "time", "lat_deg", "lon_deg", "h_m", "yaw_deg", "pitch_deg", "roll_deg", "az_deg",
            "el_deg", "sroll_deg", "hfov_deg", "vfov_deg", "u_px", "v_px"]
    table = pd.DataFrame(rows)
    if table.empty:
        return pd.DataFrame(columns=cols)
    return table[cols + [c for c in table.columns if c not in cols]]


def sensor_for_klv(width_px: int, height_px: int, hfov_deg: float | None) -> SensorModel:
    """An az-el sensor with no installation errors; the focal length from the first HFOV (per-row zoom overrides it)."""
    hfov = hfov_deg if hfov_deg and np.isfinite(hfov_deg) and hfov_deg > 0 else 10.0
    f = (width_px / 2.0) / np.tan(np.radians(hfov) / 2.0)
    return SensorModel(Camera(int(width_px), int(height_px), float(f), float(f)), "az-el")
