"""Orthorectify frames into Cloud-Optimized GeoTIFFs: the job behind ``boresight ortho`` — one COG per frame
(:func:`ortho_task`, a pure function of the job and one frame, so it may run on any worker) or a mosaic of all
(:func:`ortho_mosaic`).  Errors of one frame are returned with it; the others still run.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path

import numpy as np

from boresight.errors import InputError, OptionError

__all__ = [
    "OrthoJob",
    "ortho_job",
    "frame_table",
    "frame_sources",
    "probe_source",
    "load_source",
    "output_names",
    "ortho_task",
    "ortho_frame",
    "ortho_mosaic",
    "cog_tags",
]


def frame_table(source, sensor, label: str):
    """(table, Frames, row errors) of a whole frames table (a path or a text stream; one row = one frame)."""
    import pandas as pd

    from boresight.io.frames_csv import read_frames_csv
    from boresight.sensor import concat_frames

    tables, frames, errors = [], [], []
    for table, f, errs, _ in read_frames_csv(source, sensor, need_pixel=False, name=label):
        tables.append(table)
        frames.append(f)
        errors.extend(errs)
    if not tables:
        raise InputError(f"{label}: no frames")
    return pd.concat(tables, ignore_index=True), concat_frames(frames), errors


def _pose_tag(frame) -> str:
    d = np.degrees
    g = d(frame.gimbal[0])
    return (
        f"lat_deg={d(frame.lat[0]):.9f} lon_deg={d(frame.lon[0]):.9f} h_m={frame.h[0]:.3f} "
        f"yaw_deg={d(frame.yaw[0]):.6f} pitch_deg={d(frame.pitch[0]):.6f} "
        f"roll_deg={d(frame.roll[0]):.6f} gimbal_deg={g[0]:.6f},{g[1]:.6f},{g[2]:.6f}"
    )


def _redact(source) -> str:
    from boresight.io.remote import redact

    return redact(source)


def cog_tags(sensor_path, dem, dem_paths, height_m, resampling, atm, extra=None):
    from boresight import __version__
    from boresight.io.remote import redact
    from boresight.orthorectify import STATUS_NAMES

    surface = (
        f"DEM {', '.join(map(redact, dem_paths))} (heights {dem.datum} → ellipsoidal)"
        if dem is not None
        else f"constant ellipsoidal height {height_m} m"
    )
    tags = {
        "BORESIGHT_VERSION": __version__,
        "SENSOR": redact(sensor_path),
        "SURFACE": surface,
        "METHOD": (
            "true ortho: output pixel centre → ground (PROJ) → exact ground→pixel inverse (docs/model.md §7) → "
            f"{resampling} resampling; occlusion by the first-hit march of the chord through the DEM"
            if dem is not None
            else f"ortho on a constant height: exact ground→pixel inverse, {resampling} resampling"
        ),
        "REFRACTION": "none"
        if atm is None
        else f"US-76, {atm.surface_pressure_hpa} hPa, {atm.surface_temperature_k} K at MSL",
        "STATUS_CODES": ", ".join(f"{k}={v}" for k, v in STATUS_NAMES.items()),
    }
    tags.update(extra or {})
    return tags


def _resolve(path, base: Path) -> Path:
    p = Path(str(path))
    return p if p.is_absolute() else base / p


def output_names(table, sources) -> list[str]:
    """A COG name per row: its frame_id, else the image's stem or frame_N, made safe and unique."""
    if "frame_id" in table.columns:
        stems = [str(x) for x in table["frame_id"]]
    else:
        stems = [
            Path(str(src)).stem if kind == "image" else f"frame_{src}" for kind, src in sources
        ]
    seen: dict[str, int] = {}
    names = []
    for k, s in enumerate(stems):
        s = "".join(c if c.isalnum() or c in "-_." else "_" for c in s) or f"row_{k + 1}"
        if s in seen:
            s = f"{s}_row{k + 1}"
        seen[s] = k
        names.append(f"{s}.tif")
    return names


def load_source(source, video_path):
    """(image, band names) of a row's image source: ("image", path), ("video", frame index) or ("bad", why)."""
    from boresight.io.images import read_image, read_video_frame

    kind, src = source
    if kind == "bad":
        raise InputError(src)
    if kind == "video":
        return read_video_frame(video_path, src)
    return read_image(src)


def ortho_job(
    sensor,
    *,
    dem=None,
    height_m: float | None = None,
    refraction=None,
    resolution_m: float | None = None,
    crs: str = "utm",
    max_range_m: float | None = None,
    resampling: str = "bilinear",
    nodata: float | None = None,
    block_px: int = 1024,
    occlusion: str = "sampled",
    video_path: str | None = None,
    sensor_label: str = "sensor",
    dem_label=(),
) -> OrthoJob:
    """An :class:`OrthoJob`, its options checked (:class:`~boresight.errors.OptionError` naming the option):
    exactly one of *dem* (opened) or *height_m*; *refraction* an Atmosphere or None; *dem_label* the DEM
    paths, for the COG's tags."""
    if (height_m is None) == (dem is None):
        raise OptionError("give exactly one of --dem DEM or --height H_M")
    if height_m is not None and not (math.isfinite(height_m) and -12_000 <= height_m <= 10_000):
        raise OptionError(
            f"{height_m!r}: expected an ellipsoidal height in [-12000, 10000] m", "--height"
        )
    for name, value in (("--resolution-m", resolution_m), ("--max-range-m", max_range_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise OptionError(f"{value!r}: expected a positive number of metres", name)
    tags_common = dict(
        sensor_path=sensor_label,
        dem=dem,
        dem_paths=dem_label,
        height_m=height_m,
        resampling=resampling,
        atm=refraction,
    )
    kwargs = dict(dem=dem, height=height_m, refraction=refraction)
    return OrthoJob(
        sensor,
        resolution_m,
        crs,
        max_range_m,
        resampling,
        nodata,
        (block_px, occlusion),
        kwargs,
        tags_common,
        video_path,
    )


def frame_sources(table, frames_path, image_path=None, video_path=None, frame_index=None):
    """(each row's image source, whether it is a single frame): ``("image", path)`` (an 'image' column,
    relative to the frames file), ``("video", frame index)`` or ``("bad", why)``."""
    if image_path is not None and video_path is not None:
        raise OptionError("give --image or --video, not both")
    if frame_index is not None and video_path is None:
        raise OptionError("--frame-index needs --video")
    base = Path(os.path.dirname(os.path.abspath(frames_path)))
    single = image_path is not None or (video_path is not None and frame_index is not None)
    if single:
        if len(table) != 1:
            raise InputError(
                f"{frames_path}: {len(table)} rows; with --image or --frame-index give one frame "
                "(or an 'image' / 'frame_index' column for many)"
            )
        return [("image", image_path) if image_path is not None else ("video", frame_index)], True
    if "image" in table.columns:
        return [("image", _resolve(p, base)) for p in table["image"].astype(str)], False
    if video_path is not None and "frame_index" in table.columns:
        sources = []
        for fi in table["frame_index"]:
            try:
                sources.append(("video", int(fi)))
            except (TypeError, ValueError):
                sources.append(("bad", f"frame_index={fi!r}: expected an integer"))
        return sources, False
    raise InputError(
        "no image: give --image IMG (or --video V --frame-index N) for a one-row frames file, or "
        f"an 'image' column in {frames_path} (a 'frame_index' column with --video)"
    )


def probe_source(sensor, source, video_path=None) -> None:
    """Check a row's image source without reading its pixels (the mosaic loads them when needed)."""
    from boresight.io.images import probe_image
    from boresight.io.video import video_frame_times

    kind, src = source
    if kind == "bad":
        raise InputError(src)
    if kind == "video":
        n = video_frame_times(video_path).size
        if not 0 <= src < n:
            raise InputError(f"frame_index={src}: the video has frames 0…{n - 1}")
        return
    bands, rows, cols, _ = probe_image(src)
    cam = sensor.camera
    if (rows, cols) != (cam.height_px, cam.width_px):
        raise InputError(
            f"image {src}: {cols} × {rows} px, but the sensor's camera is "
            f"{cam.width_px} × {cam.height_px} px (width_px × height_px)"
        )


@dataclass(frozen=True)
class OrthoJob:
    """What every frame of a run needs (sent to Dask workers once per job); made by :func:`ortho_job`."""

    sensor: object
    resolution_m: float | None
    crs: str
    max_range_m: float | None
    resampling: str
    nodata: float | None
    blocking: tuple
    kwargs: dict
    tags_common: dict
    video_path: str | None

    def block_options(self, nodata) -> dict:
        """The keyword arguments of ``ortho_blocks``/``mosaic_blocks`` this job gives, with *nodata*."""
        return dict(
            resampling=self.resampling,
            max_range_m=self.max_range_m,
            nodata=nodata,
            block=self.blocking[0],
            occlusion=self.blocking[1],
            **self.kwargs,
        )


def ortho_task(job: OrthoJob, frame, source, target, k):
    """One frame → its COG: (row index, error message or None, summary line)."""
    try:
        image, band_names = load_source(source, job.video_path)
        from boresight.io.remote import is_url

        out = target if is_url(target) else Path(target)
        summary = ortho_frame(job, frame, image, band_names, out, str(source[1]))
        return k, None, summary
    except InputError as exc:
        return k, str(exc), None


def ortho_frame(job, frame, image, band_names, target, source) -> str:
    """One frame → its COG at *target*; returns the line to print."""
    from boresight.orthorectify import (
        check_image,
        declared_nodata,
        default_grid,
        default_nodata,
        ortho_blocks,
        write_cog,
    )

    image = check_image(job.sensor, image)
    grid = default_grid(
        job.sensor,
        frame,
        resolution_m=job.resolution_m,
        crs=job.crs,
        max_range_m=job.max_range_m,
        **job.kwargs,
    )
    nd = default_nodata(image.dtype) if job.nodata is None else job.nodata
    blocks = ortho_blocks(job.sensor, frame, image, grid, with_gsd=False, **job.block_options(nd))
    tags = cog_tags(**job.tags_common, extra={"POSE": _pose_tag(frame), "IMAGE": _redact(source)})
    write_cog(
        target,
        blocks,
        grid,
        image.shape[0],
        image.dtype,
        declared_nodata(image.dtype, job.nodata),
        tags,
        band_names,
    )
    return f"{target}: {grid.width} × {grid.height} px at {_ground_px(grid)}, {grid.crs}"


def _ground_px(grid) -> str:
    return f"{grid.ground_resolution[0]:.3g} m"


def ortho_mosaic(job, frames, rows, sources, mosaic_path, frames_path) -> tuple[str, list[str]]:
    """The frames of *rows* (indices into *frames* and *sources*) into one COG at *mosaic_path*: per pixel the
    frame that sees the ground best.  Returns (the summary line, the messages of the rows left out).
    Raises :class:`~boresight.errors.InputError` when no frame reaches the ground."""
    from boresight.orthorectify import (
        declared_nodata,
        default_nodata,
        default_resolution,
        footprint,
        grid_for,
        mosaic_blocks,
        utm_crs,
        write_cog,
    )

    errors: list[str] = []
    items, item_rows, lats, lons, resolutions = [], [], [], [], []
    first_names = None
    for k in rows:
        frame = frames.take(np.array([k]))
        try:
            probe_source(job.sensor, sources[k], job.video_path)
            u, v, lat, lon = footprint(job.sensor, frame, max_range_m=job.max_range_m, **job.kwargs)
            if lat.size == 0:
                raise InputError("no part of the image reaches the ground")
            if job.resolution_m is None:
                resolutions.append(default_resolution(job.sensor, frame, u, v, **job.kwargs))
        except InputError as exc:
            errors.append(f"{frames_path}: row {k + 1}: {exc}")
            continue

        def loader(k=k):
            nonlocal first_names
            image, names = load_source(sources[k], job.video_path)
            first_names = first_names or names
            return image

        items.append((frame, loader))
        item_rows.append(k + 1)
        lats.append(np.degrees(lat))
        lons.append(np.degrees(lon))
    if not items:
        raise InputError("mosaic: no frame reaches the ground")
    lat_d, lon_d = np.concatenate(lats), np.concatenate(lons)
    lon_d = lon_d[0] + np.mod(lon_d - lon_d[0] + 180.0, 360.0) - 180.0
    crs = job.crs
    if crs in (None, "utm"):
        crs = utm_crs(float(np.median(lat_d)), float(np.median(lon_d)))
    grid = grid_for(lat_d, lon_d, crs, job.resolution_m or min(resolutions), job.kwargs["dem"])
    first = items[0][1]()
    items[0] = (items[0][0], first)
    nd = default_nodata(first.dtype) if job.nodata is None else job.nodata
    row_of = np.array([0] + item_rows)
    dtype = np.promote_types(first.dtype, np.min_scalar_type(int(row_of.max())))

    def blocks():
        for b in mosaic_blocks(job.sensor, items, grid, **job.block_options(nd)):
            b.source = row_of[b.source]
            yield b

    tags = cog_tags(
        **job.tags_common,
        extra={"FRAMES": _redact(frames_path), "MOSAIC": "smallest ground sample distance wins"},
    )
    write_cog(
        mosaic_path,
        blocks(),
        grid,
        first.shape[0],
        dtype,
        declared_nodata(dtype, job.nodata),
        tags,
        first_names or (),
        extra=("status", "source"),
    )
    summary = (
        f"{mosaic_path}: {len(items)} frames, {grid.width} × {grid.height} px at "
        f"{_ground_px(grid)}, {grid.crs}"
    )
    return summary, errors
