"""Cursor-on-Target events of a located packet: the platform (with its ``<sensor>``), the sensor point of
interest (``b-m-p-s-p-i``, linked to the platform), the footprint (a drawing shape) and each VMTI target (a uid
stable per VMTI target id).

``time``/``start`` are the packet's time stamp (the batch ``time`` column, UTC), ``stale`` *stale_s* later;
lat/lon with 9 decimals (≈ 0.1 mm; PyTAK's 4 decimals are up to 11 m), ``hae`` ellipsoidal, ``ce``/``le`` the
1σ errors from CE90/LE90 as the file writer (``boresight.io.products.to_cot``) gives them.
"""

from __future__ import annotations

import datetime as dt
import functools
import math
from xml.sax.saxutils import quoteattr

import numpy as np
import pandas as pd

from boresight.io.columns import column_numpy
from boresight.io.products import CE90_PER_SIGMA, COT_UNKNOWN, LE90_PER_SIGMA

__all__ = ["packet_events", "CORNERS"]

CORNERS = ("upper_left", "upper_right", "lower_right", "lower_left")

#: the columns the events are built from
COLUMNS = (
    "klv_status",
    "status",
    "time",
    "point",
    "lat_deg",
    "lon_deg",
    "h_m",
    "yaw_deg",
    "az_deg",
    "hfov_deg",
    "vfov_deg",
    "slant_range_m",
    "target_lat_deg",
    "target_lon_deg",
    "target_h_m",
    "ce90_m",
    "le90_m",
    "vmti_target_id",
)


@functools.lru_cache(maxsize=4096)
def _attr(text: str) -> str:
    """``quoteattr`` of the few texts a stream's events repeat (uids, types, callsigns), each escaped once."""
    return quoteattr(text)


def _t(when: dt.datetime) -> str:
    return when.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def _f(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _event(uid, type_, when, stale, lat, lon, hae, ce, le, detail, how="m-g") -> str:
    """One event; *when* and *stale* its time stamps as written (:func:`_t`)."""
    return (
        f'<event version="2.0" uid={_attr(uid)} type={_attr(type_)} how="{how}" '
        f'time="{when}" start="{when}" stale="{stale}">'
        f'<point lat="{lat:.9f}" lon="{lon:.9f}" hae="{hae:.3f}" ce="{ce:.1f}" le="{le:.1f}"/>'
        f"<detail>{detail}</detail></event>"
    )


def _errors(rec) -> tuple[float, float]:
    ce90, le90 = _f(rec.get("ce90_m")), _f(rec.get("le90_m"))
    ce = COT_UNKNOWN if ce90 is None else ce90 / CE90_PER_SIGMA
    le = COT_UNKNOWN if le90 is None else le90 / LE90_PER_SIGMA
    return ce, le


def packet_events(table, name: str = "boresight", stale_s: float = 5.0) -> list[str]:
    """The CoT events of one packet's located rows — a frame, or its columns as arrays (name → one value a
    row: :attr:`~boresight.live.locator.LocatedPacket.columns`) — rows whose ``klv_status`` or ``status`` is
    not ok give none; no time stamp, no events."""
    # only what the events read, as plain arrays (to_dict of the whole table costs ~5 ms a packet)
    if isinstance(table, pd.DataFrame):
        arrays = {c: column_numpy(table, c, object) for c in COLUMNS if c in table.columns}
        n = len(table)
    else:
        arrays = {c: np.asarray(table[c], dtype=object) for c in COLUMNS if c in table}
        n = next((len(a) for a in arrays.values() if a.ndim), 0)
    records = [{c: a[i] for c, a in arrays.items()} for i in range(n)]
    rows = [r for r in records if r.get("klv_status") == "ok"]
    if not rows:
        return []
    try:  # the packet's UTC (iso_utc writes the offset; one without is UTC too)
        when = dt.datetime.fromisoformat(str(rows[0].get("time")))
    except ValueError:
        return []
    when = when.replace(tzinfo=dt.UTC) if when.tzinfo is None else when.astimezone(dt.UTC)
    when, stale = _t(when), _t(when + dt.timedelta(seconds=stale_s))  # the same for every event
    ok = [r for r in rows if r.get("status") == "ok"]
    by_point = {r.get("point"): r for r in rows}
    events = []
    first = rows[0]
    lat, lon, h = (_f(first.get(c)) for c in ("lat_deg", "lon_deg", "h_m"))
    platform = f"{name}-platform"
    if lat is not None and lon is not None:
        centre = by_point.get("centre", {})
        sensor = (
            f'<sensor azimuth="{(_f(first.get("az_deg")) or 0.0) % 360:.3f}" '
            f'fov="{_f(first.get("hfov_deg")) or 0.0:.4f}" vfov="{_f(first.get("vfov_deg")) or 0.0:.4f}" '
            f'range="{_f(centre.get("slant_range_m")) or 0.0:.1f}" model="boresight"/>'
        )
        track = f'<track course="{(_f(first.get("yaw_deg")) or 0.0) % 360:.3f}" speed="0"/>'
        events.append(
            _event(
                platform,
                "a-f-A-M-F-Q",
                when,
                stale,
                lat,
                lon,
                h or 0.0,
                10.0,
                10.0,
                f"<contact callsign={_attr(name)}/>{sensor}{track}",
            )  # fmt: skip
        )
    spi = by_point.get("centre")
    if spi is not None and spi.get("status") == "ok":
        ce, le = _errors(spi)
        link = f'<link uid={_attr(platform)} type="a-f-A-M-F-Q" relation="p-p"/>'
        events.append(
            _event(
                f"{name}-spi",
                "b-m-p-s-p-i",
                when,
                stale,
                spi["target_lat_deg"],
                spi["target_lon_deg"],
                spi["target_h_m"],
                ce,
                le,
                f"<contact callsign={_attr(name + ' SPI')}/>{link}",
            )  # fmt: skip
        )
    corners = [by_point.get(c) for c in CORNERS]
    if all(c is not None and c.get("status") == "ok" for c in corners):
        links = "".join(
            f'<link point="{c["target_lat_deg"]:.9f},{c["target_lon_deg"]:.9f},{c["target_h_m"]:.3f}"/>'
            for c in corners + [corners[0]]
        )
        from boresight.io.antimeridian import near

        mid_lat = sum(c["target_lat_deg"] for c in corners) / 4
        # the corners' mean longitude taken within 180° of the first: a footprint on ±180° stays there
        lons = near([c["target_lon_deg"] for c in corners], corners[0]["target_lon_deg"])
        mid_lon = float((lons.mean() + 180.0) % 360.0 - 180.0)
        mid_h = sum(c["target_h_m"] for c in corners) / 4
        events.append(
            _event(
                f"{name}-footprint",
                "u-d-f",
                when,
                stale,
                mid_lat,
                mid_lon,
                mid_h,
                COT_UNKNOWN,
                COT_UNKNOWN,
                f"<contact callsign={_attr(name + ' footprint')}/>{links}"
                '<strokeColor value="-256"/><strokeWeight value="2.0"/><fillColor value="0"/>',
                how="h-e",
            )  # fmt: skip
        )
    for r in ok:
        target = r.get("vmti_target_id")
        if target is None or (isinstance(target, float) and math.isnan(target)):
            continue
        ce, le = _errors(r)
        tid = str(int(target)) if isinstance(target, float) else str(target)
        events.append(
            _event(
                f"{name}-vmti-{tid}",
                "a-u-G",
                when,
                stale,
                r["target_lat_deg"],
                r["target_lon_deg"],
                r["target_h_m"],
                ce,
                le,
                f"<contact callsign={_attr(name + ' target ' + tid)}/>",
            )  # fmt: skip
        )
    return events
