"""GCP observations CSV (docs/model.md §13): the frames columns plus the GCP's known position, read whole."""

from __future__ import annotations

import numpy as np
import pandas as pd

from boresight.errors import FileFormatError, InputError
from boresight.io.csv_blocks import DEFAULT_CHUNK_ROWS
from boresight.io.frames_csv import (
    Field,
    check_header,
    frames_from_table,
    height_column,
    numeric_column,
    pose_header,
    table_chunks,
)
from boresight.sensor import SensorModel

__all__ = ["read_observations_csv", "GCP_LAT", "GCP_LON", "GCP_H", "GCP_H_MSL"]


GCP_LAT = Field("gcp_lat_deg", -90, 90)
GCP_LON = Field("gcp_lon_deg", -180, 360)
GCP_H = Field("gcp_h_m", -12_000, 10_000_000)
GCP_H_MSL = Field("gcp_h_msl_m", -12_000, 10_000_000)
#: registration's per-row σ (docs/register.md), optional
SIGMA_PX = Field("sigma_px", 0, 1_000)
GCP_SIGMA_H = Field("gcp_sigma_horizontal_m", 0, 100_000)
GCP_SIGMA_V = Field("gcp_sigma_vertical_m", 0, 100_000)
WEIGHT_COLUMNS = ("sigma_px", "gcp_sigma_horizontal_m", "gcp_sigma_vertical_m", "pose_group")


def read_observations_csv(
    source, sensor: SensorModel, name: str | None = None, geoid=None, poses=None
):
    """Read a GCP observations CSV whole (frames columns + ``gcp_lat_deg, gcp_lon_deg, gcp_h_m``).

    With *poses* (:class:`boresight.io.trajectory_csv.TrajectoryPoses`) each row's pose is the POS
    trajectory at its ``time`` + time offset, and the observations carry the times and the trajectory (for
    ``--free time_offset``).

    Returns
    -------
    observations : boresight.calibrate.Observations
        The rows without errors.
    errors : list of RowError
        One per bad value; those rows are left out of *observations*.
    table : pandas.DataFrame
        The text table (all rows).
    """
    from boresight.calibrate.observations import Observations

    label = name or str(getattr(source, "name", source))
    required, heights = pose_header(sensor, True, poses)
    tables = []

    def header_ok(names):
        check_header(names, required, label, heights)
        check_header(names, [GCP_LAT, GCP_LON], label, (GCP_H, GCP_H_MSL))
        if poses is not None:
            poses.check_header(names, label)

    for table, first in table_chunks(source, DEFAULT_CHUNK_ROWS, label, header_ok):
        tables.append(table)
    if not sum(len(t) for t in tables):
        raise FileFormatError(f"{label}: no observations")
    invalid_utf8 = any(t.attrs.get("invalid_utf8") for t in tables)
    table = pd.concat(tables, ignore_index=True)
    table.attrs["invalid_utf8"] = invalid_utf8
    pre: list = []
    times = None
    if poses is not None:
        table, pre, times = poses.fill(table, 1, sensor, label)
        table.attrs["invalid_utf8"] = invalid_utf8
    frames, errors = frames_from_table(table, sensor, 1, geoid=geoid, extra_errors=pre)
    gcp = [numeric_column(table, f, 1, errors) for f in (GCP_LAT, GCP_LON)]
    gcp.append(height_column(table, GCP_H, GCP_H_MSL, gcp[0], gcp[1], 1, errors, geoid))
    weights = _weights(table, errors)
    errors.sort(key=lambda e: e.row)
    bad = np.zeros(len(table), dtype=bool)
    for e in errors:
        bad[e.row - 1] = True
    keep = np.flatnonzero(~bad)
    ids = table["gcp_id"].to_numpy(dtype=object)[keep] if "gcp_id" in table.columns else None
    if keep.size == 0:
        raise InputError(f"{label}: no usable observation (every row has an error)")
    obs = Observations(
        frames.take(keep),
        np.radians(gcp[0][keep]),
        np.radians(gcp[1][keep]),
        gcp[2][keep],
        keep + 1,
        ids,
        None if times is None else times[keep],
        None if poses is None else poses.trajectory,
        1.0 if poses is None else poses.max_gap_s,
        None if weights is None else _group_sizes(weights, keep),
    )
    return obs, errors, table


def _weights(table, errors):
    """The per-row σ columns (any of :data:`WEIGHT_COLUMNS`), or None where the file has none."""
    if not any(c in table.columns for c in WEIGHT_COLUMNS):
        return None
    cols = []
    for f in (SIGMA_PX, GCP_SIGMA_H, GCP_SIGMA_V):
        cols.append(numeric_column(table, f, 1, errors, required=False))
    group = table["pose_group"].astype(str).to_numpy() if "pose_group" in table.columns else None
    return cols, group


def _group_sizes(weights, keep):
    """The :class:`~boresight.calibrate.observations.ObservationWeights` of the rows kept (``pose_group``
    labels → group numbers; an empty label: a row of its own)."""
    from boresight.calibrate.observations import ObservationWeights

    (s_px, s_h, s_v), labels = weights
    group = np.full(keep.size, -1, dtype=np.int64)
    if labels is not None:
        g = labels[keep]
        named = ~np.isin(g, ("", "nan", "None"))
        _, inverse = np.unique(g, return_inverse=True)
        group = np.where(named, inverse, -1)
    return ObservationWeights(s_px[keep], s_h[keep], s_v[keep], group)
