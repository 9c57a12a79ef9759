"""Video layers — platform track, frame-centre track, frame footprints, located targets — as GeoPackage or GeoJSON.

The layer set of ArcGIS's "Video Metadata To Feature Class", built with shapely geometries and written by
pyogrio (GDAL): no hand-written SQL or WKB.  Coordinates are WGS-84 longitude, latitude and ellipsoidal
height (GeoPackage: EPSG:4979, 3-D geographic; GeoJSON: RFC 7946's WGS-84 with the height as the third
coordinate).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from boresight import status as st
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.io.antimeridian import continuous, split

__all__ = ["frame_layers", "write_layers", "footprint_rays", "corner_rings", "LAYERS"]

LAYERS = ("platform_track", "frame_center_track", "footprints", "targets")


def _read_frames(path, sensor):
    from boresight.io.frames_csv import klv_rows, read_frames_csv

    tables, frames_list, gaps = [], [], []
    for table, frames, _, first in read_frames_csv(
        str(path), sensor, need_pixel=False, name=str(path)
    ):
        tables.append(table)
        frames_list.append(frames)
        gaps.append(klv_rows(table, first)[0])
    table = pd.concat(tables, ignore_index=True)
    from boresight.sensor import concat_frames

    return table, concat_frames(frames_list), np.concatenate(gaps)


def footprint_rays(sensor, frames, dem=None, height=None, refraction=REFRACTION, h_msl=None):
    """(centre, [4 corners]) :class:`~boresight.geolocate.Located` of each frame's image centre and corner
    pixels (outer pixel edges, ST 0601's order: upper-left, upper-right, lower-right, lower-left), on the DEM
    (first hit), else on the ellipsoidal *height* (scalar or per frame), else on the MSL height *h_msl*
    (N taken where each ray lands), else on h = 0."""
    refraction = atmosphere(refraction)
    from dataclasses import replace

    from boresight.geolocate import locate, locate_dem, locate_msl

    n = len(frames)
    w, h = sensor.camera.width_px, sensor.camera.height_px
    pixels = [
        ((w - 1) / 2.0, (h - 1) / 2.0),
        (-0.5, -0.5),
        (w - 0.5, -0.5),
        (w - 0.5, h - 0.5),
        (-0.5, h - 0.5),
    ]
    out = []
    for u, v in pixels:
        f = replace(frames, u=np.full(n, u), v=np.full(n, v))
        if dem is not None:
            out.append(locate_dem(sensor, f, dem, refraction=refraction))
        elif height is None and h_msl is not None:
            out.append(locate_msl(sensor, f, h_msl, refraction=refraction))
        else:
            out.append(locate(sensor, f, 0.0 if height is None else height, refraction=refraction))
    return out[0], out[1:]


def corner_rings(corners):
    """(rings (k, 5, 3) lon/lat/h, closed and counter-clockwise, mask (n,) of frames with all four corners)."""
    all_ok = np.all([c.ok for c in corners], axis=0)
    ring = np.stack([np.column_stack([c.lon_deg, c.lat_deg, c.h]) for c in corners], axis=1)[all_ok]
    if ring.size:
        # continuous longitudes: a ring across ±180° is a few hundred metres wide, not 359.98°
        ring[..., 0] = continuous(ring[..., 0], axis=1)
        # RFC 7946 / OGC: exterior rings counter-clockwise (positive shoelace area in lon/lat)
        x, y = ring[..., 0], ring[..., 1]
        area = np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
        ring = np.where((area < 0)[:, None, None], ring[:, ::-1], ring)
        ring = np.concatenate([ring, ring[:, :1]], axis=1)
    return ring, all_ok


def frame_layers(
    frames_path, sensor, dem=None, height_m=None, refraction=REFRACTION, targets_path=None
) -> dict:
    """{layer name: {"geometry": shapely array, "fields": {name: array}}} for the frames file's frames.

    Geometries across the antimeridian are split there (MultiPolygon / MultiLineString, RFC 7946 §3.1.9);
    ``"plane"`` holds the same geometries unsplit, in continuous longitudes (to draw on a map).

    One frame per ``frame_id`` (its first row; rows without a frame_id are frames each).  Corner rays go
    through the image's outer pixel edges (−0.5 … W − 0.5), in ST 0601's order (upper-left, upper-right,
    lower-right, lower-left); a footprint is written only where all four corners are located.
    """
    refraction = atmosphere(refraction)
    import shapely

    table, frames, gap = _read_frames(frames_path, sensor)
    if "frame_id" in table.columns:
        _, first = np.unique(table["frame_id"].to_numpy(dtype=object), return_index=True)
        keep = np.sort(first)
    else:
        keep = np.arange(len(table))
    keep = keep[
        ~gap[keep]
        & np.isfinite(frames.lat[keep] if np.ndim(frames.lat) else np.full(keep.size, frames.lat))
    ]
    if keep.size == 0:
        raise InputError(f"{frames_path}: no frame with a pose")
    sub = frames.take(keep)
    rows = table.iloc[keep].reset_index(drop=True)
    n = keep.size
    h_msl = None
    if dem is None and height_m is None and "klv_frame_center_h_msl_m" in rows.columns:
        # MSL frame-centre elevation: H + N at each corner's own ground point
        h_msl = np.nan_to_num(
            pd.to_numeric(rows["klv_frame_center_h_msl_m"], errors="coerce").to_numpy(float)
        )
    centre, corners = footprint_rays(sensor, sub, dem, height_m, refraction, h_msl=h_msl)

    def text(col):
        return (
            rows[col].astype(str).to_numpy(dtype=object)
            if col in rows.columns
            else np.full(n, "", dtype=object)
        )

    fid = (
        text("frame_id")
        if "frame_id" in rows.columns
        else np.arange(1, n + 1).astype(str).astype(object)
    )
    lat_s, lon_s = (
        np.degrees(np.broadcast_to(sub.lat, (n,))),
        np.degrees(np.broadcast_to(sub.lon, (n,))),
    )
    h_s = np.broadcast_to(sub.h, (n,))
    layers: dict = {}
    track = np.column_stack([continuous(lon_s), lat_s, h_s])
    plane_track = [shapely.linestrings(track)] if n >= 2 else []
    layers["platform_track"] = {
        "geometry": np.array([split(g) for g in plane_track], dtype=object),
        "plane": plane_track,
        "fields": {"frames": np.array([n] if n >= 2 else [], dtype=np.int64)},
    }
    ok_c = centre.ok
    ctrack = np.column_stack(
        [continuous(centre.lon_deg[ok_c]), centre.lat_deg[ok_c], centre.h[ok_c]]
    )
    plane_ctrack = [shapely.linestrings(ctrack)] if ok_c.sum() >= 2 else []
    layers["frame_center_track"] = {
        "geometry": np.array([split(g) for g in plane_ctrack], dtype=object),
        "plane": plane_ctrack,
        "fields": {
            "frames": np.array([int(ok_c.sum())] if ok_c.sum() >= 2 else [], dtype=np.int64)
        },
    }
    # our frame centre against the encoder's (tags 23/24), as locate and live compare them: fields and a word
    from boresight.pipeline.locate import consistency_columns, consistency_warning

    cons = consistency_columns(rows.assign(point="centre"), centre)
    if cons:
        text_ = consistency_warning(pd.DataFrame(cons), str(frames_path))
        if text_:
            import warnings

            from boresight.errors import BoresightWarning

            warnings.warn(text_, BoresightWarning, stacklevel=2)
    ring, all_ok = corner_rings(corners)
    plane_polys = list(shapely.polygons(ring)) if ring.size else []
    layers["footprints"] = {
        "geometry": np.array([split(g) for g in plane_polys], dtype=object),
        "plane": plane_polys,
        "fields": {
            "frame_id": fid[all_ok],
            "time": text("time")[all_ok],
            "pts_s": pd.to_numeric(rows["pts_s"], errors="coerce").to_numpy(float)[all_ok]
            if "pts_s" in rows
            else np.full(int(all_ok.sum()), np.nan),
            "centre_lat_deg": np.where(ok_c, centre.lat_deg, np.nan)[all_ok],
            "centre_lon_deg": np.where(ok_c, centre.lon_deg, np.nan)[all_ok],
            "slant_range_m": np.where(ok_c, centre.slant_range, np.nan)[all_ok],
            **{k: v[all_ok] for k, v in cons.items()},
        },
    }
    layers["targets"] = (
        _targets_layer(targets_path)
        if targets_path
        else {
            "geometry": np.array([], dtype=object),
            "fields": {"status": np.array([], dtype=object)},
        }
    )
    return layers


def _targets_layer(path) -> dict:
    import shapely

    from boresight.io.remote import is_url, open_binary

    t = pd.read_csv(open_binary(path) if is_url(path) else path, dtype=str, keep_default_na=False)
    for col in ("target_lat_deg", "target_lon_deg", "target_h_m", "status"):
        if col not in t.columns:
            raise InputError(
                f"{path}: not a located targets file (boresight locate output): no {col} column"
            )
    ok = (t["status"] == st.NAMES[st.OK]).to_numpy()
    num = {
        c: pd.to_numeric(t[c], errors="coerce").to_numpy(float)
        for c in ("target_lat_deg", "target_lon_deg", "target_h_m")
    }
    pts = shapely.points(
        num["target_lon_deg"][ok], num["target_lat_deg"][ok], num["target_h_m"][ok]
    )
    fields = {}
    for c in (
        "frame_id",
        "point",
        "time",
        "track_id",
        "frame_index",
        "pts_s",
        "mgrs",
        "vmti_target_id",
    ):
        if c in t.columns:
            fields[c] = t[c].to_numpy(dtype=object)[ok]
    for c in ("ce90_m", "le90_m", "cep_m", "slant_range_m"):
        fields[c] = (
            pd.to_numeric(t[c], errors="coerce").to_numpy(float)[ok]
            if c in t.columns
            else np.full(int(ok.sum()), np.nan)
        )
    return {"geometry": np.asarray(pts, dtype=object), "fields": fields}


def _as_multi(g):
    import shapely

    kind = shapely.get_type_id(g)
    if kind == 1:
        return shapely.multilinestrings([g])
    if kind == 3:
        return shapely.multipolygons([g])
    return g


def write_layers(layers: dict, path) -> None:
    """Write the layers: a GeoPackage (one layer each, EPSG:4979) or one GeoJSON FeatureCollection (a
    ``layer`` property per feature), atomically."""
    from pyogrio.raw import write
    import shapely

    from boresight.io.atomic import atomic_path
    from boresight.io.remote import is_url

    path = str(path) if is_url(path) else Path(path)  # a URL: written here, uploaded whole
    suffix = Path(str(path)).suffix.lower()
    if suffix not in (".gpkg", ".geojson", ".json"):
        raise InputError(f"{path}: expected a .gpkg or .geojson output")
    with atomic_path(path) as tmp:
        tmp.unlink()
        target = tmp.with_suffix(suffix)
        try:
            if suffix == ".gpkg":
                for name in LAYERS:
                    layer = layers[name]
                    geom = (
                        shapely.to_wkb(layer["geometry"], output_dimension=3, flavor="iso")
                        if len(layer["geometry"])
                        else np.array([], dtype=object)
                    )
                    fields = list(layer["fields"])
                    gtype = {
                        "platform_track": "LineString Z",
                        "frame_center_track": "LineString Z",
                        "footprints": "Polygon Z",
                        "targets": "Point Z",
                    }[name]
                    if any(shapely.get_type_id(g) in (5, 6) for g in layer["geometry"]):
                        # a geometry split at the antimeridian: the layer's are all Multi
                        gtype = "Multi" + gtype
                        geom = shapely.to_wkb(
                            [_as_multi(g) for g in layer["geometry"]],
                            output_dimension=3,
                            flavor="iso",
                        )
                    write(
                        str(target),
                        geom,
                        [np.asarray(layer["fields"][f]) for f in fields],
                        fields,
                        layer=name,
                        driver="GPKG",
                        geometry_type=gtype,
                        crs="EPSG:4979",
                        append=name != LAYERS[0],
                    )
            else:
                geoms, names, fids = [], [], []
                for name in LAYERS:
                    layer = layers[name]
                    geoms.extend(layer["geometry"])
                    names.extend([name] * len(layer["geometry"]))
                    fid = layer["fields"].get(
                        "frame_id", np.full(len(layer["geometry"]), "", dtype=object)
                    )
                    fids.extend(list(fid))
                wkb = shapely.to_wkb(
                    np.array(geoms, dtype=object), output_dimension=3, flavor="iso"
                )
                write(
                    str(target),
                    wkb,
                    [np.array(names, dtype=object), np.array(fids, dtype=object)],
                    ["layer", "frame_id"],
                    driver="GeoJSON",
                    geometry_type="Unknown",
                    crs="EPSG:4326",
                    layer_options={"RFC7946": "YES"},
                )
            target.replace(tmp)
        finally:
            if target.exists():
                target.unlink()
