"""A self-contained interactive HTML map report: one file, Leaflet inside, no network request.

Leaflet 1.9.4 (BSD-2-Clause; ``boresight/data/leaflet/LICENSE-leaflet.txt``, its text also embedded in every
report) is vendored into the file, so the report opens offline on an air-gapped laptop.  A basemap is
optional (``tiles``, an XYZ URL template); without one the map draws a graticule, Leaflet's scale bar and,
when a DEM is given, a hillshade of it as an image overlay.  Each layer is switchable, listed in a legend,
and every feature shows its row's columns on click.

For tests (and anyone scripting a browser) the page records what happened on ``<body>``:
``data-features`` (features drawn, per layer in ``data-layer-counts``), ``data-errors`` (JavaScript errors)
and ``data-requests`` (resources the page fetched: 0).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
import html
from importlib import resources
import io
import json

import numpy as np

from boresight.io.antimeridian import near

__all__ = [
    "Layer",
    "write_html_report",
    "ellipse_ring",
    "points_layer",
    "lines_layer",
    "polygons_layer",
    "ce90_colour",
    "hillshade",
    "hillshade_png",
]

#: the 90 % ellipse of a 2-D Gaussian is the 1σ ellipse scaled by sqrt(−2 ln 0.1)
K90 = float(np.sqrt(-2.0 * np.log(0.1)))


@dataclass
class Layer:
    """One switchable layer: a GeoJSON FeatureCollection and how to draw it."""

    name: str
    features: list
    colour: str = "#1f77b4"
    kind: str = "line"  # line, polygon, point
    visible: bool = True
    legend: str = ""
    radius: float = 4.0
    options: dict = field(default_factory=dict)


def _clean(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v if isinstance(v, (str, int, bool)) or v is None else str(v)


def _feature(geom_type, coords, props, colour=None):
    p = {k: _clean(v) for k, v in (props or {}).items()}
    if colour:
        p["_colour"] = colour
    return {
        "type": "Feature",
        "geometry": {"type": geom_type, "coordinates": coords},
        "properties": p,
    }


def points_layer(name, lon, lat, props=None, colours=None, **kw) -> Layer:
    """Points at (lon, lat) in degrees; *props* a list of dicts (the popups); *colours* per point."""
    feats = []
    for k, (x, y) in enumerate(zip(lon, lat)):
        if np.isfinite(x) and np.isfinite(y):
            feats.append(
                _feature(
                    "Point",
                    [round(float(x), 8), round(float(y), 8)],
                    props[k] if props else {},
                    colours[k] if colours is not None else None,
                )
            )
    return Layer(name, feats, kind="point", **kw)


def lines_layer(name, lines, props=None, colours=None, **kw) -> Layer:
    """LineStrings from lists of (lon, lat)."""
    feats = [
        _feature(
            "LineString",
            [[round(float(x), 8), round(float(y), 8)] for x, y in line],
            props[k] if props else {},
            colours[k] if colours is not None else None,
        )
        for k, line in enumerate(lines)
        if len(line) >= 2
    ]
    return Layer(name, feats, kind="line", **kw)


def polygons_layer(name, rings, props=None, colours=None, **kw) -> Layer:
    """Polygons from closed lists of (lon, lat)."""
    feats = [
        _feature(
            "Polygon",
            [[[round(float(x), 8), round(float(y), 8)] for x, y in ring]],
            props[k] if props else {},
            colours[k] if colours is not None else None,
        )
        for k, ring in enumerate(rings)
        if len(ring) >= 4
    ]
    return Layer(name, feats, kind="polygon", **kw)


def ellipse_ring(lat_deg, lon_deg, major_m, minor_m, azimuth_deg, scale=K90, n=48):
    """The ring (lon, lat) of an error ellipse: 1σ semi-axes × *scale* (default: the 90 % ellipse), the major
    axis *azimuth_deg* clockwise from north, on the local tangent plane (ellipsoid radii)."""
    from boresight.geodesy.ellipsoid import E2, A

    t = np.linspace(0.0, 2 * np.pi, n + 1)
    a, b, az = major_m * scale, minor_m * scale, np.radians(azimuth_deg)
    x, y = a * np.cos(t), b * np.sin(t)  # along / across the major axis
    north = x * np.cos(az) - y * np.sin(az)
    east = x * np.sin(az) + y * np.cos(az)
    phi = np.radians(lat_deg)
    w = np.sqrt(1 - E2 * np.sin(phi) ** 2)
    m_r, n_r = A * (1 - E2) / w**3, A / w
    return list(
        zip(lon_deg + np.degrees(east / (n_r * np.cos(phi))), lat_deg + np.degrees(north / m_r))
    )


def ce90_colour(values):
    """Colours (green → yellow → red) for CE90 values, on the range they span; and the legend text."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    lo, hi = (float(np.nanmin(v)), float(np.nanmax(v))) if ok.any() else (0.0, 1.0)
    f = np.clip((v - lo) / (hi - lo if hi > lo else 1.0), 0, 1)
    cols = [_ramp(x) if np.isfinite(x) else "#888888" for x in f]
    return cols, (lo, hi)


def _ramp(f: float) -> str:
    r = int(255 * min(1.0, 2 * f))
    g = int(255 * min(1.0, 2 * (1 - f)))
    return f"#{r:02x}{g:02x}30"


def hillshade(dem):
    """(PNG data URL, [[south, west], [north, east]]) of :func:`hillshade_png`."""
    png, bounds = hillshade_png(dem)
    return "data:image/png;base64," + base64.b64encode(png).decode(), bounds


def hillshade_png(dem):
    """(PNG bytes, [[south, west], [north, east]]) of a hillshade of the DEM (sun from the north-west),
    registered for Leaflet: its bounds are the outer cells' *edges*, and its rows are resampled to rows
    evenly spaced in Web Mercator y — ``L.imageOverlay`` stretches an image linearly between its bounds in
    the map's projection, so rows evenly spaced in latitude would sit up to ≈ 170 m off mid-tile at 34° N
    (≈ 430 m at 60° N) on a 1° tile (tests/test_review2.py measures a known post)."""
    from PIL import Image

    h = np.asarray(dem.h, dtype=float)
    step = max(1, int(np.ceil(max(h.shape) / 1024)))
    h = h[::step, ::step]
    fill = np.where(np.isfinite(h), h, np.nanmean(h))
    lat_mid = dem.lat0 + 0.5 * (dem.h.shape[0] - 1) * dem.dlat
    dy = dem.dlat * 6.36e6 * step
    dx = dem.dlon * 6.39e6 * np.cos(lat_mid) * step
    gy, gx = np.gradient(fill, dy, dx)  # rows go north
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, -gy)
    az, alt = np.radians(315.0), np.radians(45.0)
    shade = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    img = np.clip(255 * shade, 0, 255).astype(np.uint8)[::-1]  # north up
    alpha = np.where(np.isfinite(h[::-1]), 170, 0).astype(np.uint8)
    # the posts held (row 0 south), their cells' edges, and rows evenly spaced in Mercator y
    lat0, lon0 = (
        dem.whole_grid[0] + dem.whole_grid[4] * dem.dlat,
        dem.whole_grid[1] + dem.whole_grid[5] * dem.dlon,
    )
    d_lat, d_lon = dem.dlat * step, dem.dlon * step
    south, north = lat0 - d_lat / 2, lat0 + (h.shape[0] - 1) * d_lat + d_lat / 2
    west, east = lon0 - d_lon / 2, lon0 + (h.shape[1] - 1) * d_lon + d_lon / 2
    merc = lambda la: np.log(np.tan(np.pi / 4 + la / 2))  # noqa: E731
    n_out = h.shape[0]
    y = merc(north) - (np.arange(n_out) + 0.5) * (merc(north) - merc(south)) / n_out
    lat_rows = 2 * np.arctan(np.exp(y)) - np.pi / 2
    src = np.clip(np.floor((north - lat_rows) / d_lat).astype(int), 0, h.shape[0] - 1)
    img, alpha = img[src], alpha[src]
    buf = io.BytesIO()
    Image.fromarray(np.dstack([img, img, img, alpha]), "RGBA").save(
        buf, format="PNG", optimize=True
    )
    d = np.degrees
    return buf.getvalue(), [[float(d(south)), float(d(west))], [float(d(north)), float(d(east))]]


def _graticule(bounds) -> Layer:
    (s, w), (n, e) = bounds
    span = max(n - s, e - w, 1e-6)
    step = min(
        (
            x
            for x in (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10)
            if span / x <= 12
        ),
        default=10,
    )
    lines = []
    for lat in np.arange(np.floor(s / step) * step, n + step, step):
        lines.append([(w - step, lat), (e + step, lat)])
    for lon in np.arange(np.floor(w / step) * step, e + step, step):
        lines.append([(lon, s - step), (lon, n + step)])
    props = [{"graticule": f"{step:g}°"}] * len(lines)
    return lines_layer(
        "graticule",
        lines,
        props,
        colour="#999999",
        legend=f"graticule, {step:g}°",
        options={"weight": 0.6, "dashArray": "2 4", "interactive": False},
    )


def _positions(layers):
    """Every [lon, lat, …] position of the layers' features (the lists themselves: changes stay)."""

    def walk(c):
        if isinstance(c[0], (int, float)):
            yield c
        else:
            for q in c:
                yield from walk(q)

    for layer in layers:
        for f in layer.features:
            yield from walk(f["geometry"]["coordinates"])


def _continuous_longitudes(layers):
    """Every feature's longitudes moved by whole turns to within 180° of the first one's (in place): a map
    across the antimeridian draws its footprints, tracks and points side by side, not 360° apart.  Returns
    the reference longitude (None without features)."""
    ref = None
    for c in _positions(layers):
        ref = float(c[0]) if ref is None else ref
        c[0] = round(float(near(c[0], ref)), 8)
    return ref


def _bounds(layers):
    pos = list(_positions(layers))
    if not pos:
        return [[-1.0, -1.0], [1.0, 1.0]]
    xs, ys = [c[0] for c in pos], [c[1] for c in pos]
    return [[min(ys), min(xs)], [max(ys), max(xs)]]


def _asset(name: str) -> str:
    return (resources.files("boresight") / "data" / "leaflet" / name).read_text(encoding="utf-8")


def write_html_report(
    path,
    title: str,
    layers: list,
    tables: list | None = None,
    notes: list | None = None,
    dem=None,
    tiles: str | None = None,
    target_layer: str | None = None,
) -> dict:
    """Write the report; returns {"bytes": size, "features": {layer: count}}.

    *tables*: [(caption, pandas.DataFrame or list of dicts)] shown beside the map; *notes*: paragraphs of
    text (e.g. a calibration summary, shown pre-formatted); *target_layer*: the layer whose feature count
    is ``data-features`` (default: all layers but the graticule).
    """
    from boresight.io.atomic import write_text_atomic

    ref = _continuous_longitudes(layers)
    bounds = _bounds([x for x in layers if x.features])
    overlay = None
    if dem is not None:
        url, dem_bounds = hillshade(dem)
        if ref is not None:  # the hillshade on the same side of ±180° as the features
            shift = float(near(dem_bounds[0][1], ref) - dem_bounds[0][1])
            dem_bounds = [
                [dem_bounds[0][0], dem_bounds[0][1] + shift],
                [dem_bounds[1][0], dem_bounds[1][1] + shift],
            ]
        overlay = {"url": url, "bounds": dem_bounds}
    if tiles is None:
        layers = [_graticule(bounds)] + list(layers)
    counts = {x.name: len(x.features) for x in layers}
    spec = {
        "title": title,
        "bounds": bounds,
        "tiles": tiles,
        "overlay": overlay,
        "target": target_layer,
        "layers": [
            {
                "name": x.name,
                "kind": x.kind,
                "colour": x.colour,
                "visible": x.visible,
                "legend": x.legend or x.name,
                "radius": x.radius,
                "options": x.options,
                "data": {"type": "FeatureCollection", "features": x.features},
            }
            for x in layers
        ],
    }
    css = _asset("leaflet.css")
    css = css.replace("url(images/", "url(data:,")  # no image fetch, ever
    side = []
    for caption, table in tables or []:
        rows = table.to_dict("records") if hasattr(table, "to_dict") else list(table)
        if not rows:
            continue
        cols = list(rows[0])
        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in cols)
        body = "".join(
            "<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>" for c in cols) + "</tr>"
            for r in rows
        )
        side.append(
            f"<h2>{html.escape(caption)}</h2><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        )
    for note in notes or []:
        side.append(f"<pre>{html.escape(note)}</pre>")
    licence = html.escape(_asset("LICENSE-leaflet.txt"))
    data = json.dumps(spec, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    page = _PAGE.format(
        title=html.escape(title),
        css=css,
        leaflet=_asset("leaflet.js").replace("</script", "<\\/script"),
        side="\n".join(side),
        data=data,
        licence=licence,
        app=_APP,
    )
    write_text_atomic(path, page)
    return {"bytes": len(page.encode("utf-8")), "features": counts}


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return "" if v is None else str(v)


_APP = r"""
(function () {
  var body = document.body;
  body.dataset.errors = "0";
  window.addEventListener("error", function () { body.dataset.errors = String(+body.dataset.errors + 1); });
  var spec = JSON.parse(document.getElementById("report-data").textContent);
  var map = L.map("map", {preferCanvas: false, zoomSnap: 0.25});
  if (spec.tiles) { L.tileLayer(spec.tiles, {maxZoom: 19}).addTo(map); }
  var overlays = {}, counts = {}, total = 0;
  if (spec.overlay) {
    var hs = L.imageOverlay(spec.overlay.url, spec.overlay.bounds, {opacity: 0.8});
    hs.addTo(map); overlays["DEM hillshade"] = hs;
  }
  function popup(p) {
    var rows = [];
    for (var k in p) { if (k.charAt(0) !== "_") { rows.push("<tr><th>" + k + "</th><td>" + p[k] + "</td></tr>"); } }
    return "<table class='pop'>" + rows.join("") + "</table>";
  }
  spec.layers.forEach(function (ly) {
    var style = function (f) {
      var c = (f.properties && f.properties._colour) || ly.colour;
      var s = {color: c, weight: 2, opacity: 0.9, fillColor: c, fillOpacity: ly.kind === "polygon" ? 0.15 : 0.8};
      for (var k in ly.options) { s[k] = ly.options[k]; }
      return s;
    };
    var n = 0;
    var layer = L.geoJSON(ly.data, {
      style: style,
      pointToLayer: function (f, latlng) { var s = style(f); s.radius = ly.radius; return L.circleMarker(latlng, s); },
      onEachFeature: function (f, l) { n += 1; if (ly.options.interactive !== false) { l.bindPopup(popup(f.properties)); }
        if (f.properties.label) { l.bindTooltip(String(f.properties.label), { permanent: true, direction: "right", className: "label" }); } }
    });
    counts[ly.name] = n;
    if (spec.target === null ? ly.name !== "graticule" : ly.name === spec.target) { total += n; }
    if (ly.visible) { layer.addTo(map); }
    overlays["<span class='swatch' style='background:" + ly.colour + "'></span>" + ly.legend + " (" + n + ")"] = layer;
  });
  L.control.layers(null, overlays, {collapsed: false}).addTo(map);
  L.control.scale({imperial: false}).addTo(map);
  map.fitBounds(spec.bounds, {padding: [20, 20]});
  body.dataset.features = String(total);
  body.dataset.layerCounts = JSON.stringify(counts);
  var done = function () {
    var entries = (window.performance && performance.getEntriesByType) ? performance.getEntriesByType("resource") : [];
    body.dataset.requests = String(entries.filter(function (e) { return e.name.indexOf("data:") !== 0; }).length);
    body.dataset.ready = "1";
  };
  setTimeout(done, 300);
})();
"""

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8"/>
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"/>
<title>{title}</title>
<style>
{css}
html, body {{ margin: 0; height: 100%; font: 13px/1.35 sans-serif; }}
#wrap {{ display: flex; height: 100%; }}
#map {{ flex: 3; height: 100%; background: #f4f4f0; }}
#side {{ flex: 2; overflow: auto; padding: 0 14px; border-left: 1px solid #ccc; }}
#side table {{ border-collapse: collapse; margin-bottom: 12px; }}
#side td, #side th {{ border: 1px solid #ddd; padding: 2px 6px; text-align: right; }}
#side th:first-child, #side td:first-child {{ text-align: left; }}
pre {{ white-space: pre-wrap; font-size: 11px; }}
.swatch {{ display: inline-block; width: 10px; height: 10px; margin-right: 4px; border: 1px solid #555; }}
table.pop th {{ text-align: left; padding-right: 6px; }}
</style>
</head>
<body>
<div id="wrap"><div id="map"></div><div id="side"><h1>{title}</h1>
{side}
<details><summary>Leaflet licence</summary><pre>{licence}</pre></details>
</div></div>
<script>
{leaflet}
</script>
<script type="application/json" id="report-data">{data}</script>
<script>
{app}
</script>
</body>
</html>
"""
