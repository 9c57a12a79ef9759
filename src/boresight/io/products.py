"""Standard products from located rows: GeoJSON (RFC 7946), KML 2.2, Cursor-on-Target events, MGRS.

Input is the located table (the CSV columns of :mod:`boresight.io.targets_csv`).  Rows whose status is
not ``ok`` are kept — GeoJSON features with a null geometry, KML placemarks without a point, no CoT event
(CoT has no way to say "no position") — so no row is lost silently.  Rows that carry a ``point`` column
with the image corners (``boresight klv --points all``) also give one footprint polygon per ``frame_id``.

Heights: GeoJSON positions carry the ellipsoidal height (RFC 7946 §4: WGS-84, height in metres; the
``height_datum`` property says so); KML ``absolute`` altitudes are above mean sea level, so KML gets
H = h − N (EGM96); CoT's ``hae`` is the ellipsoidal height.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from xml.sax.saxutils import escape, quoteattr

import numpy as np
import pandas as pd

__all__ = ["FORMATS", "to_geojson", "to_kml", "to_cot", "add_mgrs", "footprints"]

FORMATS = ("csv", "geojson", "kml", "cot")
CORNERS = ("upper_left", "upper_right", "lower_right", "lower_left")


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _clean(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def footprints(table: pd.DataFrame) -> list[dict]:
    """One polygon per frame whose four corner rows are all located: {frame_id, ring [(lon, lat), …] CCW, centre}."""
    if "point" not in table.columns or "frame_id" not in table.columns:
        return []
    out = []
    for fid, group in table.groupby("frame_id", sort=False):
        by = {p: r for p, r in zip(group["point"], group.to_dict("records"))}
        if not all(c in by and by[c].get("status") == "ok" for c in CORNERS):
            continue
        ring = [(float(by[c]["target_lon_deg"]), float(by[c]["target_lat_deg"])) for c in CORNERS]
        # RFC 7946 §3.1.6: exterior rings counter-clockwise (positive shoelace area in lon/lat)
        area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1]))
        if area < 0:
            ring = ring[::-1]
        ring.append(ring[0])
        centre = by.get("centre")
        out.append(
            {
                "frame_id": fid,
                "ring": ring,
                "centre": None
                if centre is None or centre.get("status") != "ok"
                else (float(centre["target_lon_deg"]), float(centre["target_lat_deg"])),
            }
        )
    return out


def typed_columns(table: pd.DataFrame) -> pd.DataFrame:
    """The table with its text columns as the values they hold: a column whose every non-empty value is a
    number becomes numbers (integers where all are; a value with a leading zero, "007", keeps its column
    text), True/False columns booleans, empty cells None — so that a GeoJSON reader (GeoPandas, QGIS) gets
    numbers as numbers."""
    import re

    out = table.copy()
    lead_zero = re.compile(r"^[+-]?0\d")
    for col in out.columns:
        values = out[col]
        if not (values.dtype == object or pd.api.types.is_string_dtype(values)):
            continue
        text = values.where(values.notna(), "").astype(str).str.strip()
        filled = text != ""
        if not filled.any():
            out[col] = [None] * len(out)
            continue
        if set(text[filled]) <= {"True", "False", "true", "false"}:
            out[col] = [None if not f else t.lower() == "true" for t, f in zip(text, filled)]
            continue
        num = pd.to_numeric(text[filled], errors="coerce")
        if num.notna().all() and not text[filled].str.match(lead_zero).any():
            is_int = text[filled].str.fullmatch(r"[+-]?\d+").all()
            conv = [int(t) if is_int else float(t) for t in text[filled]]
            col_values = [None] * len(out)
            for k, v in zip(np.flatnonzero(filled.to_numpy()), conv):
                col_values[k] = v
            out[col] = pd.Series(col_values, index=out.index, dtype=object)
    return out


def to_geojson(table: pd.DataFrame) -> str:
    """An RFC 7946 FeatureCollection: a Point per row (null geometry where not located) and footprint Polygons;
    properties keep their types (:func:`typed_columns`)."""
    features = []
    for rec in typed_columns(table).to_dict("records"):
        lat, lon, h = (
            _num(rec.get("target_lat_deg")),
            _num(rec.get("target_lon_deg")),
            _num(rec.get("target_h_m")),
        )
        geometry = None
        if rec.get("status") == "ok" and lat is not None and lon is not None:
            geometry = {"type": "Point", "coordinates": [lon, lat] + ([h] if h is not None else [])}
        props = {k: _clean(v) for k, v in rec.items()}
        props["height_datum"] = "WGS84 ellipsoid (m)"
        features.append({"type": "Feature", "geometry": geometry, "properties": props})
    for fp in footprints(table):
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [[list(p) for p in fp["ring"]]]},
                "properties": {"frame_id": _clean(fp["frame_id"]), "kind": "footprint"},
            }
        )
    return json.dumps({"type": "FeatureCollection", "features": features}, allow_nan=False)


def _msl(lat, lon, h):
    from boresight.geodesy.geoid import egm96

    return float(egm96().orthometric(math.radians(lat), math.radians(lon), h))


def to_kml(table: pd.DataFrame, name: str = "boresight") -> str:
    """KML 2.2: a Placemark per row (with a Point where located) and a Polygon per footprint."""
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<kml xmlns="http://www.opengis.net/kml/2.2"><Document>',
        f"<name>{escape(name)}</name>",
    ]
    for i, rec in enumerate(table.to_dict("records")):
        label = rec.get("frame_id", i)
        if "point" in rec and isinstance(rec.get("point"), str):
            label = f"{label} {rec['point']}"
        desc = "".join(f"{escape(str(k))}: {escape(str(v))}\n" for k, v in rec.items())
        parts.append(
            f"<Placemark><name>{escape(str(label))}</name><description>{escape(desc)}</description>"
        )
        lat, lon, h = (
            _num(rec.get("target_lat_deg")),
            _num(rec.get("target_lon_deg")),
            _num(rec.get("target_h_m")),
        )
        if rec.get("status") == "ok" and lat is not None and lon is not None:
            alt = _msl(lat, lon, h) if h is not None else 0.0
            parts.append(
                f"<Point><altitudeMode>absolute</altitudeMode><coordinates>{lon:.10f},{lat:.10f},{alt:.3f}"
                "</coordinates></Point>"
            )
        parts.append("</Placemark>")
    for fp in footprints(table):
        coords = " ".join(f"{lon:.10f},{lat:.10f},0" for lon, lat in fp["ring"])
        parts.append(
            f"<Placemark><name>footprint {escape(str(fp['frame_id']))}</name><Polygon>"
            "<altitudeMode>clampToGround</altitudeMode><outerBoundaryIs><LinearRing><coordinates>"
            f"{coords}</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>"
        )
    parts.append("</Document></kml>")
    return "\n".join(parts)


def _cot_time(value, now: dt.datetime):
    """(UTC time, problem) for a row's ``time`` cell: ISO 8601 with an offset is converted to UTC; without
    one it is taken as UTC (problem "naive"); empty or absent: *now*; unparseable: (None, "bad")."""
    if not isinstance(value, str) or not value.strip():
        return now, None
    try:
        when = dt.datetime.fromisoformat(
            value.strip().replace("Z", "+00:00").replace("z", "+00:00")
        )
    except ValueError:
        return None, "bad"
    if when.tzinfo is None:
        return when.replace(tzinfo=dt.UTC), "naive"
    return when.astimezone(dt.UTC), None


#: CoT's "unknown" error
COT_UNKNOWN = 9999999.0
#: CE90 / σ of a circular bivariate normal (√(−2 ln 0.1)) and LE90 / σ of a normal (z at 95 %)
CE90_PER_SIGMA = 2.1459660262893472
LE90_PER_SIGMA = 1.6448536269514722


def to_cot(
    table: pd.DataFrame,
    cot_type: str = "a-u-G",
    stale_s: float = 300.0,
    now: dt.datetime | None = None,
    errors: list | None = None,
    height_error_unknown: bool = False,
) -> str:
    """Cursor-on-Target 2.0 events, one per located row and per line.

    ``ce``/``le`` are what the CoT event schema defines them as — *1-sigma* circular and linear errors, m —
    from the uncertainty columns: ``ce = CE90 / 2.1460`` (the σ of the circular normal whose 90 % circle is
    CE90: :data:`CE90_PER_SIGMA`) and ``le = LE90 / 1.6449`` (:data:`LE90_PER_SIGMA`), the conversion MISB ST
    0805 (KLV → CoT) applies to ST 0601's CE90/LE90 target error estimates; 9999999 (CoT's "unknown") where
    the columns are absent or empty, and for every row with *height_error_unknown* (the rows were located
    with σ_h unknown, taken as 0: their LE90 holds no height error, their CE90 lacks its height term — the
    numbers would claim a perfect height).  The 90 % figures stay in the remarks.

    Event times are UTC (CoT's ``Z``): a ``time`` with a UTC offset is converted (22:50:26+02:00 →
    20:50:26Z); one without an offset is taken as UTC, with one :class:`~boresight.errors.BoresightWarning`;
    a row without a time gets *now* (the production time).  A ``time`` that is not ISO 8601 gives no event
    and a message ``row N: time='…': expected …`` appended to *errors* (rows numbered from 1).
    """
    import warnings

    from boresight.errors import BoresightWarning

    now = now or dt.datetime.now(dt.UTC)
    fmt = lambda t: t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"
    lines = []
    naive = 0
    for i, rec in enumerate(table.to_dict("records")):
        lat, lon, h = (
            _num(rec.get("target_lat_deg")),
            _num(rec.get("target_lon_deg")),
            _num(rec.get("target_h_m")),
        )
        if rec.get("status") != "ok" or lat is None or lon is None:
            continue
        when, problem = _cot_time(rec.get("time"), now)
        if problem == "bad":
            if errors is not None:
                errors.append(
                    f"row {i + 1}: time={rec.get('time')!r}: expected an ISO 8601 time "
                    f"(e.g. 2026-12-15T08:30:00.250Z); no CoT event written for this row"
                )
            continue
        naive += problem == "naive"
        ce90, le90 = _num(rec.get("ce90_m")), _num(rec.get("le90_m"))
        # absent or empty: CoT's "unknown"; 0 stays 0
        ce = COT_UNKNOWN if ce90 is None or height_error_unknown else ce90 / CE90_PER_SIGMA
        le = COT_UNKNOWN if le90 is None or height_error_unknown else le90 / LE90_PER_SIGMA
        extra = "" if ce90 is None else f", CE90 {ce90:.1f} m"
        extra += "" if le90 is None else f", LE90 {le90:.1f} m"
        uid = f"boresight-{rec.get('frame_id', i)}-{rec.get('point', i)}"
        lines.append(
            f'<event version="2.0" uid={quoteattr(str(uid))} type={quoteattr(cot_type)} how="m-g" '
            f'time="{fmt(when)}" start="{fmt(when)}" stale="{fmt(when + dt.timedelta(seconds=stale_s))}">'
            f'<point lat="{lat:.10f}" lon="{lon:.10f}" hae="{(h or 0.0):.3f}" ce="{ce:.1f}" le="{le:.1f}"/>'
            f"<detail><remarks>{escape('slant range ' + str(rec.get('slant_range_m', '')) + ' m' + extra)}"
            "</remarks></detail></event>"
        )
    if naive:
        warnings.warn(
            f"CoT: {naive} row(s) have a time without a UTC offset: taken as UTC",
            BoresightWarning,
            stacklevel=2,
        )
    return "\n".join(lines) + ("\n" if lines else "")


def add_mgrs(table: pd.DataFrame, precision: int = 5) -> pd.DataFrame:
    """Add an ``mgrs`` column (1 m precision by default) computed with the ``mgrs`` package."""
    import mgrs

    conv = mgrs.MGRS()
    values = []
    for lat, lon, status in zip(table["target_lat_deg"], table["target_lon_deg"], table["status"]):
        la, lo = _num(lat), _num(lon)
        if status != "ok" or la is None or lo is None or not (-80.0 <= la <= 84.0):
            values.append("")  # MGRS is undefined in the polar (UPS) zones here: left empty
            continue
        values.append(conv.toMGRS(la, lo, MGRSPrecision=precision))
    out = table.copy()
    out["mgrs"] = values
    return out
