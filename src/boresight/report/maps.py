"""The map reports: the flight-test replica (``demo``), located targets (``locate --format html``, ``report``)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from boresight.report.html import (
    ce90_colour,
    ellipse_ring,
    lines_layer,
    points_layer,
    polygons_layer,
    write_html_report,
)

__all__ = ["flight_test_report", "located_report", "target_layers", "checkpoints_report"]


def _num(table, col):
    return (
        pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)
        if col in table.columns
        else None
    )


def target_layers(table: pd.DataFrame) -> list:
    """Located targets (``ok`` rows of a located table) and, with ``--uncertainty`` columns, their 90 % error
    ellipses coloured by CE90; the popup shows the row's columns."""
    ok = (
        (table["status"] == "ok").to_numpy()
        if "status" in table.columns
        else np.ones(len(table), bool)
    )
    t = table[ok].reset_index(drop=True)
    lat, lon = _num(t, "target_lat_deg"), _num(t, "target_lon_deg")
    props = t.astype(str).to_dict("records")
    ce90 = _num(t, "ce90_m")
    layers = []
    if ce90 is not None and np.isfinite(ce90).any():
        cols, (lo, hi) = ce90_colour(ce90)
        maj, mnr, az = (
            _num(t, c) for c in ("ellipse_major_m", "ellipse_minor_m", "ellipse_azimuth_deg")
        )
        rings = [
            ellipse_ring(la, lo_, a, b, z)
            for la, lo_, a, b, z in zip(lat, lon, maj, mnr, az)
            if np.isfinite(a) and np.isfinite(b)
        ]
        layers.append(
            polygons_layer(
                "error ellipses (90 %)",
                rings,
                props,
                cols,
                colour="#d62728",
                legend=f"90 % error ellipses, CE90 {lo:.1f}–{hi:.1f} m (green → red)",
            )
        )
        layers.append(
            points_layer(
                "located targets",
                lon,
                lat,
                props,
                cols,
                colour="#d62728",
                legend="located targets (colour: CE90)",
                radius=3.5,
            )
        )
    else:
        layers.append(
            points_layer(
                "located targets",
                lon,
                lat,
                props,
                colour="#d62728",
                legend="located targets",
                radius=3.5,
            )
        )
    return layers


def track_layers(tracks: pd.DataFrame) -> list:
    """A ``boresight track`` table as two layers: each track's line through its confirmed and coasting
    positions (its id, times, detections and mean speed in the popup), and its last position, labelled with its
    id, speed and course."""
    live = tracks[tracks["status"].astype(str).isin(["confirmed", "coasting", "deleted"])]
    lines, props, last_lon, last_lat, last_props = [], [], [], [], []
    for tid, g in live.groupby("track_id", sort=True):
        from boresight.io.antimeridian import continuous

        lat, lon = (
            _num(g, "lat_deg"),
            continuous(_num(g, "lon_deg")),
        )  # drawn across ±180° without a jump
        lines.append(list(zip(lon, lat)))
        speed = _num(g, "speed_mps")
        props.append({"track_id": tid, "first": g["time"].iloc[0], "last": g["time"].iloc[-1],
                      "detections": g["n_detections"].iloc[-1], "mean_speed_mps": round(float(np.nanmean(speed)), 2)})  # fmt: skip
        last_lon.append(lon[-1])
        last_lat.append(lat[-1])
        last_props.append({"track_id": tid, "time": g["time"].iloc[-1], "status": g["status"].iloc[-1],
                           "speed_mps": speed[-1], "course_deg": _num(g, "course_deg")[-1],
                           "ce90_m": _num(g, "ce90_m")[-1], "label": tid})  # fmt: skip
    return [
        lines_layer("tracks", lines, props, colour="#d62728", legend="tracks (boresight track)"),
        points_layer(
            "track heads",
            last_lon,
            last_lat,
            last_props,
            colour="#d62728",
            radius=5,
            legend="each track's last position, labelled with its id",
        ),  # fmt: skip
    ]


def located_report(
    table: pd.DataFrame,
    path,
    title: str = "boresight locate",
    tiles=None,
    dem=None,
    frame_layers: dict | None = None,
    tracks: pd.DataFrame | None = None,
) -> dict:
    """A map of a located table (``boresight locate`` output), with the platform positions of its rows and,
    when given, the footprint layers of :func:`boresight.io.layers.frame_layers`."""
    layers = []
    if frame_layers:
        import shapely

        for name, colour in (
            ("footprints", "#9467bd"),
            ("platform_track", "#1f77b4"),
            ("frame_center_track", "#ff7f0e"),
        ):
            layer = frame_layers.get(name, {})
            geoms = layer.get("plane", layer.get("geometry", []))
            if not len(geoms):
                continue
            coords = [np.asarray(shapely.get_coordinates(g))[:, :2] for g in geoms]
            fields = frame_layers[name]["fields"]
            props = [{k: v[i] for k, v in fields.items()} for i in range(len(geoms))]
            maker = polygons_layer if name == "footprints" else lines_layer
            layers.append(maker(name.replace("_", " "), coords, props, colour=colour))
    elif {"lat_deg", "lon_deg"} <= set(table.columns):
        lat, lon = _num(table, "lat_deg"), _num(table, "lon_deg")
        lon = np.where(lon > 180, lon - 360, lon)
        layers.append(
            points_layer(
                "platform positions",
                lon,
                lat,
                None,
                colour="#1f77b4",
                radius=2.5,
                legend="platform positions (the rows' POS)",
            )
        )
    layers += target_layers(table)
    if tracks is not None and len(tracks):
        layers += track_layers(tracks)
    counts = (
        pd.Series(table["status"]).value_counts().to_dict() if "status" in table.columns else {}
    )
    summary = pd.DataFrame([{"status": k, "rows": v} for k, v in counts.items()])
    return write_html_report(
        path,
        title,
        layers,
        tables=[("Rows by status", summary)],
        dem=dem,
        tiles=tiles,
        target_layer="located targets",
    )


def flight_test_report(
    ft, rows, cals, path, table: pd.DataFrame, calibration_text: str = "", extra_tables=()
) -> dict:
    """The demo's map: check images' platform positions and footprints on the true DEM, check points coloured
    by this project's error, the located check points with their predicted 90 % error ellipses, GCPs with
    their residual vectors before and after calibration, the DEM's hillshade; the Fig.-6 table beside it."""
    from boresight.geodesy.ellipsoid import E2, A
    from boresight.geolocate import locate_dem
    from boresight.io.layers import corner_rings, footprint_rays
    from boresight.refraction import STANDARD
    from boresight.terrain.dem import dem_slope
    from boresight.uncertainty import predict_uncertainty

    d = np.degrees
    checks = ft.checks
    lat_c, lon_c = d(ft.check_lat), d(ft.check_lon)
    ours = rows[4]
    horiz, en = ours[2], ours[3]
    # located positions = truth + the east/north error (m) on the local radii
    w = np.sqrt(1 - E2 * np.sin(ft.check_lat) ** 2)
    lat_l = lat_c + d(en[:, 1] / (A * (1 - E2) / w**3))
    lon_l = lon_c + d(en[:, 0] / (A / w * np.cos(ft.check_lat)))
    layers = []
    _, corners = footprint_rays(ft.sensor_true, checks, dem=ft.dem, refraction=STANDARD)
    ring, all_ok = corner_rings(corners)
    idx = np.flatnonzero(all_ok)
    layers.append(
        polygons_layer(
            "check-image footprints",
            [r[:, :2] for r in ring],
            [{"check": int(i)} for i in idx],
            colour="#9467bd",
            visible=False,
            legend="check-image footprints (first hit on the DEM)",
            options={"weight": 1, "fillOpacity": 0.04},
        )
    )
    layers.append(
        points_layer(
            "platform positions",
            d(checks.lon),
            d(checks.lat),
            [
                {"check": k, "h_m": float(h)}
                for k, h in enumerate(np.broadcast_to(checks.h, lat_c.shape))
            ],
            colour="#1f77b4",
            radius=2.5,
            legend="aircraft at the check images",
        )
    )
    err_cols, (lo, hi) = ce90_colour(horiz)
    layers.append(
        points_layer(
            "check points",
            lon_c,
            lat_c,
            [{"check": k, "horizontal_error_m": e} for k, e in enumerate(horiz)],
            err_cols,
            colour="#2ca02c",
            radius=6,
            legend=f"check points (rings), error {lo:.1f}–{hi:.1f} m "
            "(this project's pipeline; green → red)",
            options={"fillOpacity": 0.0, "weight": 1.5},
        )
    )
    ok = np.isfinite(horiz)
    cal = cals["ours"]
    h_l = np.broadcast_to(ft.check_h, lat_c.shape)
    slope = dem_slope(ft.dem, np.radians(lat_l[ok]), np.radians(lon_l[ok]))
    u = predict_uncertainty(
        cal.sensor,
        checks.take(np.flatnonzero(ok)),
        np.radians(lat_l[ok]),
        np.radians(lon_l[ok]),
        h_l[ok],
        slope=np.nan_to_num(slope),
        sigma_h=ft.dem.sigma_h,
    )
    tab = pd.DataFrame(
        {
            "status": np.where(ok, "ok", "not located"),
            "target_lat_deg": lat_l,
            "target_lon_deg": lon_l,
            "horizontal_error_m": horiz,
        }
    )
    for name, values in (
        ("ce90_m", u.ce90),
        ("le90_m", u.le90),
        ("ellipse_major_m", u.major),
        ("ellipse_minor_m", u.minor),
        ("ellipse_azimuth_deg", u.azimuth_deg),
    ):
        col = np.full(len(tab), np.nan)
        col[ok] = values
        tab[name] = col
    layers += target_layers(tab)
    # GCPs: where the pose + pixel of each GCP image lands, before (nominal sensor) and after calibration
    g = ft.gcps
    gl, gn = d(g.gcp_lat), d(g.gcp_lon)
    layers.append(
        points_layer(
            "GCPs",
            gn,
            gl,
            [{"gcp": k} for k in range(gl.size)],
            colour="#000000",
            radius=4,
            legend="GCPs (true positions)",
        )
    )
    for label, sensor, colour in (
        ("residuals before calibration", ft.sensor_nominal, "#8c564b"),
        ("residuals after calibration", cal.sensor, "#17becf"),
    ):
        loc = locate_dem(sensor, g.frames, ft.dem, refraction=STANDARD)
        good = loc.ok
        lines = [
            [(a, b), (c, e)]
            for a, b, c, e in zip(gn[good], gl[good], loc.lon_deg[good], loc.lat_deg[good])
        ]
        from boresight.accuracy import position_errors

        err, _ = position_errors(g.gcp_lat, g.gcp_lon, g.gcp_h, loc.lat, loc.lon, loc.h)
        props = [
            {"gcp": int(k), "error_m": float(e)} for k, e in zip(np.flatnonzero(good), err[good])
        ]
        layers.append(
            lines_layer(
                label,
                lines,
                props,
                colour=colour,
                legend=f"{label} (true scale, median {np.median(err[good]):.1f} m)",
            )
        )
    notes = [calibration_text] if calibration_text else []
    return write_html_report(
        path,
        "boresight demo: the flight-test replica",
        layers,
        tables=[("Horizontal error of the check points (m)", table), *extra_tables],
        notes=notes,
        dem=ft.dem,
        target_layer="located targets",
    )


def checkpoints_report(
    path, title: str, obs, located: dict, tables=None, notes=None, dem=None
) -> dict:
    """A map of known points (check points or GCPs) and where the frames' pixels put them.

    *located*: {label: Located} — e.g. {"before calibration": …, "after calibration": …} — each drawn as a
    layer of error vectors (true point → located point, true scale), the true points coloured by the last
    label's horizontal error, and the aircraft positions of the frames.
    """
    from boresight.accuracy import position_errors

    d = np.degrees
    gl, gn = d(obs.gcp_lat), d(obs.gcp_lon)
    f = obs.frames
    n = gl.size
    layers = [
        points_layer(
            "platform positions",
            d(np.broadcast_to(f.lon, (n,))),
            d(np.broadcast_to(f.lat, (n,))),
            None,
            colour="#1f77b4",
            radius=2.5,
            legend="aircraft at the images",
        )
    ]
    palette = ("#8c564b", "#17becf", "#e377c2", "#bcbd22")
    last_err = np.full(n, np.nan)
    for k, (label, loc) in enumerate(located.items()):
        err, _ = position_errors(obs.gcp_lat, obs.gcp_lon, obs.gcp_h, loc.lat, loc.lon, loc.h)
        err = np.where(loc.ok, err, np.nan)
        good = np.flatnonzero(loc.ok)
        lines = [[(gn[i], gl[i]), (loc.lon_deg[i], loc.lat_deg[i])] for i in good]
        props = [
            {"row": int(obs.rows[i]) if obs.rows is not None else int(i), "error_m": float(err[i])}
            for i in good
        ]
        med = float(np.nanmedian(err)) if good.size else float("nan")
        layers.append(
            lines_layer(
                f"errors {label}",
                lines,
                props,
                colour=palette[k % len(palette)],
                legend=f"errors {label} (true scale, median {med:.1f} m)",
            )
        )
        layers.append(
            points_layer(
                f"located {label}",
                loc.lon_deg[good],
                loc.lat_deg[good],
                props,
                colour=palette[k % len(palette)],
                radius=2.5,
                visible=False,
            )
        )
        last_err = err
    cols, (lo, hi) = ce90_colour(last_err)
    layers.append(
        points_layer(
            "known points",
            gn,
            gl,
            [
                {
                    "row": int(obs.rows[i]) if obs.rows is not None else int(i),
                    "gcp_id": str(obs.gcp_id[i]) if obs.gcp_id is not None else "",
                    "error_m": float(last_err[i]),
                }
                for i in range(n)
            ],
            cols,
            colour="#000000",
            radius=5,
            legend=f"known points, error {lo:.1f}–{hi:.1f} m (green → red)",
            options={"fillOpacity": 0.0, "weight": 1.5},
        )
    )
    return write_html_report(
        path, title, layers, tables=tables, notes=notes, dem=dem, target_layer="known points"
    )
