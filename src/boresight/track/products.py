"""Tracks as products: Cursor-on-Target events with ``<track course speed>`` and GeoPackage layers."""

from __future__ import annotations

import datetime as dt
from xml.sax.saxutils import quoteattr

import numpy as np
import pandas as pd

__all__ = ["tracks_cot", "write_track_layers", "LIVE_STATUSES"]

#: the rows a track's CoT event and map point come from (a deleted track's last row ends it)
LIVE_STATUSES = ("confirmed", "coasting")


def tracks_cot(
    tracks: pd.DataFrame,
    stale_s: float = 5.0,
    cot_type: str = "a-u-G",
    uid_prefix: str = "boresight-track",
    now: dt.datetime | None = None,
) -> str:
    """One CoT 2.0 event per row of a live track (:data:`LIVE_STATUSES`), one per line: a stable uid per
    track (``<uid_prefix>-<track_id>``), ``how="m-f"`` (machine, fused), ``ce`` the position's 1σ circular
    error (CE90 / 2.1460, the bias part included), ``le`` unknown (9999999: the tracker does not estimate
    heights), and ``<track course="…" speed="…"/>`` (degrees from true north, m/s).  *stale_s* after the
    row's time the event goes stale unless the next update replaces it.  *now*: stamp the events with this
    instant instead of the row's time (``live --event-time now``)."""
    from boresight.io.products import CE90_PER_SIGMA, COT_UNKNOWN

    fmt = lambda t: t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"  # noqa: E731
    lines = []
    for rec in tracks.to_dict("records"):
        if rec["status"] not in LIVE_STATUSES:
            continue
        when = now or dt.datetime.fromisoformat(str(rec["time"]).replace("Z", "+00:00")).astimezone(
            dt.UTC
        )
        ce = float(rec["ce90_m"]) / CE90_PER_SIGMA
        uid = f"{uid_prefix}-{rec['track_id']}"
        remarks = (f"track {rec['track_id']} ({rec['status']}): {rec['n_detections']} detections, CE90 "
                   f"{float(rec['ce90_m']):.1f} m, speed {float(rec['speed_mps']):.1f} ± "
                   f"{float(rec['speed_sigma_mps']):.1f} m/s")  # fmt: skip
        lines.append(
            f'<event version="2.0" uid={quoteattr(uid)} type={quoteattr(cot_type)} how="m-f" '
            f'time="{fmt(when)}" start="{fmt(when)}" stale="{fmt(when + dt.timedelta(seconds=stale_s))}">'
            f'<point lat="{float(rec["lat_deg"]):.10f}" lon="{float(rec["lon_deg"]):.10f}" '
            f'hae="{float(rec["h_m"]):.3f}" ce="{ce:.1f}" le="{COT_UNKNOWN:.1f}"/>'
            f'<detail><track course="{float(rec["course_deg"]):.2f}" speed="{float(rec["speed_mps"]):.3f}"/>'
            f"<remarks>{remarks}</remarks></detail></event>"
        )
    return "\n".join(lines) + ("\n" if lines else "")


def _as_multi(g):
    import shapely

    return g if shapely.get_type_id(g) == 5 else shapely.multilinestrings([g])


def write_track_layers(tracks: pd.DataFrame, path) -> None:
    """A GeoPackage (EPSG:4979) of two layers, atomically: ``tracks`` — one MultiLineString Z per track (cut at ±180°) through its
    confirmed and coasting positions, with its id, first and last time, detections, mean speed — and
    ``track_points`` — one Point Z per such row with the row's columns."""
    from pathlib import Path

    from pyogrio.raw import write
    import shapely

    from boresight.errors import InputError
    from boresight.io.atomic import atomic_path

    if Path(str(path)).suffix.lower() != ".gpkg":
        raise InputError(f"{path}: expected a .gpkg output")
    live = tracks[tracks["status"].isin(LIVE_STATUSES)]
    pts = shapely.points(
        live["lon_deg"].to_numpy(float),
        live["lat_deg"].to_numpy(float),
        live["h_m"].to_numpy(float),
    )
    lines, fields = (
        [],
        {
            "track_id": [],
            "first_time": [],
            "last_time": [],
            "n_detections": [],
            "mean_speed_mps": [],
        },
    )
    from boresight.io.antimeridian import continuous, split

    for tid, g in live.groupby("track_id", sort=True):
        xyz = g[["lon_deg", "lat_deg", "h_m"]].to_numpy(float).copy()
        xyz[:, 0] = continuous(
            xyz[:, 0]
        )  # a track across ±180°: cut there, not drawn round the globe
        lines.append(
            _as_multi(split(shapely.linestrings(xyz if len(xyz) > 1 else np.vstack([xyz, xyz]))))
        )
        fields["track_id"].append(str(tid))
        fields["first_time"].append(str(g["time"].iloc[0]))
        fields["last_time"].append(str(g["time"].iloc[-1]))
        fields["n_detections"].append(int(g["n_detections"].max()))
        fields["mean_speed_mps"].append(float(g["speed_mps"].mean()))
    with atomic_path(path) as tmp:
        tmp.unlink()
        target = tmp.with_suffix(".gpkg")
        wkb = lambda g: (
            shapely.to_wkb(g, output_dimension=3, flavor="iso")
            if len(g)
            else np.array([], dtype=object)
        )  # noqa: E731
        names = list(fields)
        write(str(target), wkb(np.array(lines, dtype=object)), [np.asarray(fields[f]) for f in names], names,
              layer="tracks", driver="GPKG", geometry_type="MultiLineString Z", crs="EPSG:4979")  # fmt: skip
        cols = [c for c in live.columns if c not in ("lat_deg", "lon_deg")]
        values = [
            live[c].astype(str).to_numpy() if live[c].dtype == object else live[c].to_numpy()
            for c in cols
        ]
        write(str(target), wkb(pts), values, cols, layer="track_points", driver="GPKG",
              geometry_type="Point Z", crs="EPSG:4979", append=True)  # fmt: skip
        target.replace(tmp)
