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


def _sigmas(arrays: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(ce, le) a row: the 1σ errors of its CE90/LE90 (:data:`COT_UNKNOWN` where a value is missing, not a
    number or not finite)."""
    out = []
    for name, per_sigma in (("ce90_m", CE90_PER_SIGMA), ("le90_m", LE90_PER_SIGMA)):
        values = arrays.get(name)
        if values is None:
            out.append(np.full(n, COT_UNKNOWN))
            continue
        try:
            x = np.asarray(values, dtype=float)
        except (TypeError, ValueError):  # a cell float() refuses (pd.NA, text): that one unknown
            x = np.array([np.nan if (v := _f(c)) is None else v for c in values])
        with np.errstate(invalid="ignore"):
            out.append(np.where(np.isfinite(x), x / per_sigma, COT_UNKNOWN))
    return out[0], out[1]


@functools.lru_cache(maxsize=4096)
def _target_text(name: str, tid: str) -> tuple[str, str]:
    """(the head of a VMTI target's event before its time stamps, its tail after the point): what every
    event of that target repeats, built once."""
    head = f'<event version="2.0" uid={_attr(f"{name}-vmti-{tid}")} type="a-u-G" how="m-g" '
    tail = f"<detail><contact callsign={_attr(name + ' target ' + tid)}/></detail></event>"
    return head, tail


def packet_events(
    table,
    name: str = "boresight",
    stale_s: float = 5.0,
    height_error_unknown: bool = False,
    now: dt.datetime | None = None,
) -> list[str]:
    """The CoT events of one packet's located rows — a frame, or its columns as arrays (name → one value a
    row: :attr:`~boresight.live.locator.LocatedPacket.columns`) — rows whose ``klv_status`` or ``status`` is
    not ok give none; no time stamp, no events.  *height_error_unknown*: the rows were located with σ_h
    unknown (taken as 0), so every ``ce``/``le`` is CoT's "unknown" (9999999), as the file writer gives it.
    *now*: stamp the events with this instant instead of the packet's time (``--event-time now``: a rehearsal or
    a replay of an old flight, whose events TAK would otherwise show as long stale)."""
    # only what the events read, as plain arrays (to_dict of the whole table costs ~5 ms a packet); read by
    # row index, no per-row records (a packet's 25 dictionaries cost more than its events' text)
    if isinstance(table, pd.DataFrame):
        arrays = {c: column_numpy(table, c, object) for c in COLUMNS if c in table.columns}
        n = len(table)
        numbers = arrays
    else:
        arrays = {c: np.asarray(table[c], dtype=object) for c in COLUMNS if c in table}
        n = next((len(a) for a in arrays.values() if a.ndim), 0)
        numbers = table  # the located columns as they came (floats: no round trip through objects)
    klv_status = arrays.get("klv_status")
    rows = [] if klv_status is None else [i for i in range(n) if klv_status[i] == "ok"]
    platform_only = not rows
    if platform_only:
        # no pointing (an EG 0104 set without its frame centre, a turret angle missing): where the platform is,
        # when its position is known, is still news
        rows = [0] if n else []
        if not rows:
            return []

    def get(column: str, i: int):
        values = arrays.get(column)
        return None if values is None else values[i]

    first = rows[0]
    if platform_only:
        lat0, lon0 = _f(get("lat_deg", first)), _f(get("lon_deg", first))
        if lat0 is None or lon0 is None or not (-90 <= lat0 <= 90 and -180 <= lon0 <= 360):
            return []
    try:  # the packet's UTC (iso_utc writes the offset; one without is UTC too)
        when = now if now is not None else dt.datetime.fromisoformat(str(get("time", first)))
    except ValueError:
        return []
    when = when.replace(tzinfo=dt.UTC) if when.tzinfo is None else when.astimezone(dt.UTC)
    when, stale = _t(when), _t(when + dt.timedelta(seconds=stale_s))  # the same for every event
    status = arrays.get("status")
    ok = [] if status is None else [i for i in rows if status[i] == "ok"]
    by_point = {
        get("point", i): i for i in rows
    }  # the last row of a name, as a mapping of them gives
    ce, le = _sigmas(numbers, n)
    if height_error_unknown:  # σ_h not known (taken as 0): CoT's "unknown", never a perfect height
        ce, le = np.full(n, COT_UNKNOWN), np.full(n, COT_UNKNOWN)
    events = []
    lat, lon, h = (_f(get(c, first)) for c in ("lat_deg", "lon_deg", "h_m"))
    platform = f"{name}-platform"
    if lat is not None and lon is not None:
        centre = by_point.get("centre")
        slant = None if centre is None else get("slant_range_m", centre)
        sensor = (
            ""  # no pointing known: no sensor cone claimed
            if platform_only
            else f'<sensor azimuth="{(_f(get("az_deg", first)) or 0.0) % 360:.3f}" '
            f'fov="{_f(get("hfov_deg", first)) or 0.0:.4f}" '
            f'vfov="{_f(get("vfov_deg", first)) or 0.0:.4f}" '
            f'range="{_f(slant) or 0.0:.1f}" model="boresight"/>'
        )
        track = f'<track course="{(_f(get("yaw_deg", first)) or 0.0) % 360:.3f}" speed="0"/>'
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
    if platform_only:
        return events
    spi = by_point.get("centre")
    if spi is not None and get("status", spi) == "ok":
        link = f'<link uid={_attr(platform)} type="a-f-A-M-F-Q" relation="p-p"/>'
        events.append(
            _event(
                f"{name}-spi",
                "b-m-p-s-p-i",
                when,
                stale,
                arrays["target_lat_deg"][spi],
                arrays["target_lon_deg"][spi],
                arrays["target_h_m"][spi],
                ce[spi],
                le[spi],
                f"<contact callsign={_attr(name + ' SPI')}/>{link}",
            )  # fmt: skip
        )
    corners = [by_point.get(c) for c in CORNERS]
    if all(c is not None and get("status", c) == "ok" for c in corners):
        t_lat, t_lon, t_h = (arrays[c] for c in ("target_lat_deg", "target_lon_deg", "target_h_m"))
        links = "".join(
            f'<link point="{t_lat[c]:.9f},{t_lon[c]:.9f},{t_h[c]:.3f}"/>'
            for c in corners + [corners[0]]
        )
        from boresight.io.antimeridian import near

        mid_lat = sum(t_lat[c] for c in corners) / 4
        # the corners' mean longitude taken within 180° of the first: a footprint on ±180° stays there
        lons = near([t_lon[c] for c in corners], t_lon[corners[0]])
        mid_lon = float((lons.mean() + 180.0) % 360.0 - 180.0)
        mid_h = sum(t_h[c] for c in corners) / 4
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
    targets = arrays.get("vmti_target_id")
    found = []  # (row, target id as its uid writes it)
    for i in ok if targets is not None else ():
        target = targets[i]
        if target is None or (isinstance(target, float) and math.isnan(target)):
            continue
        found.append((i, str(int(target)) if isinstance(target, float) else str(target)))
    if found:
        # Python lists: an element of a list formats faster than one taken out of an array (the same text)
        t_lat, t_lon, t_h = (
            arrays[c].tolist() for c in ("target_lat_deg", "target_lon_deg", "target_h_m")
        )
        ce_l, le_l = ce.tolist(), le.tolist()
        stamps = f'time="{when}" start="{when}" stale="{stale}">'
        for i, tid in found:
            head, tail = _target_text(name, tid)
            events.append(
                f'{head}{stamps}<point lat="{t_lat[i]:.9f}" lon="{t_lon[i]:.9f}" hae="{t_h[i]:.3f}" '
                f'ce="{ce_l[i]:.1f}" le="{le_l[i]:.1f}"/>{tail}'
            )
    return events
