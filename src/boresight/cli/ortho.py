"""``boresight ortho``: frames → occlusion-aware orthorectified Cloud-Optimized GeoTIFFs (docs/ortho.md)."""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path

import click
import numpy as np

from boresight.cli._common import (
    EXIT_ROW_ERRORS,
    atmosphere_from,
    dem_memory_option,
    dem_options,
    existing_input,
    fail_on_input_errors,
    input_source,
    refraction_options,
    sensor_option,
)
from boresight.cli._parallel import open_client, ordered_map, progress, scheduler_options
from boresight.errors import InputError


def _frame_rows(frames_path, sensor):
    """(table, Frames, row errors) of the whole frames CSV (one row = one frame)."""
    import pandas as pd

    from boresight.io.frames_csv import read_frames_csv
    from boresight.sensor import concat_frames

    tables, frames, errors = [], [], []
    for table, f, errs, _ in read_frames_csv(
        input_source(frames_path), sensor, need_pixel=False, name=frames_path
    ):
        tables.append(table)
        frames.append(f)
        errors.extend(errs)
    if not tables:
        raise InputError(f"{frames_path}: no frames")
    return pd.concat(tables, ignore_index=True), concat_frames(frames), errors


def _pose_tag(frame) -> str:
    d = np.degrees
    g = d(frame.gimbal[0])
    return (
        f"lat_deg={d(frame.lat[0]):.9f} lon_deg={d(frame.lon[0]):.9f} h_m={frame.h[0]:.3f} "
        f"yaw_deg={d(frame.yaw[0]):.6f} pitch_deg={d(frame.pitch[0]):.6f} "
        f"roll_deg={d(frame.roll[0]):.6f} gimbal_deg={g[0]:.6f},{g[1]:.6f},{g[2]:.6f}"
    )


def _tags(sensor_path, dem, dem_paths, height_m, resampling, atm, extra=None):
    from boresight import __version__
    from boresight.orthorectify import STATUS_NAMES

    surface = (
        f"DEM {', '.join(map(str, dem_paths))} (heights {dem.datum} → ellipsoidal)"
        if dem is not None
        else f"constant ellipsoidal height {height_m} m"
    )
    tags = {
        "BORESIGHT_VERSION": __version__,
        "SENSOR": str(sensor_path),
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


@click.command("ortho")
@sensor_option()
@click.option(
    "--frames",
    "frames_path",
    callback=existing_input,
    required=True,
    help="Frames CSV: pose and gimbal columns (no u_px/v_px); one row per frame. An 'image' column "
    "(paths relative to the CSV) orthorectifies every row; with --video, a 'frame_index' column does.",
)
@click.option(
    "--image", "image_path", default=None, help="The frame's image (anything rasterio reads)."
)
@click.option("--video", "video_path", default=None, help="Take the image from this video (PyAV).")
@click.option(
    "--frame-index",
    type=click.IntRange(min=0),
    default=None,
    help="With --video: the frame (0-based).",
)
@dem_options(help="Terrain (heights and occlusion); repeat for a mosaic of tiles.")
@dem_memory_option
@click.option(
    "--height", "height_m", type=float, default=None, help="Or: a constant ellipsoidal height, m."
)
@click.option(
    "--resolution-m",
    type=float,
    default=None,
    help="Output pixel size, m. Default: the ground sample distance at the image centre.",
)
@click.option(
    "--crs",
    default="utm",
    show_default=True,
    help="Output CRS (EPSG:…, WKT, PROJ string); utm: the WGS 84 UTM zone of the footprint.",
)
@click.option(
    "--resampling",
    type=click.Choice(["nearest", "bilinear", "cubic"]),
    default="bilinear",
    show_default=True,
)
@click.option(
    "--max-range-m",
    type=float,
    default=None,
    help="Ground farther from the camera is left out (status beyond_range); clips the default grid.",
)
@click.option(
    "--nodata",
    type=float,
    default=None,
    help="A value declared no-data. Default: NaN for float images; integer images declare none (black is "
    "data): empty pixels are 0 and masked by the COG's mask, the status band's 'visible'.",
)
@click.option(
    "--occlusion",
    type=click.Choice(["sampled", "exact"]),
    default="sampled",
    show_default=True,
    help="exact: march every pixel's line of sight; sampled: every other row and column, the rest filled "
    "where their cell agrees (errors only next to a visibility boundary; ≈ 2× faster).",
)
@click.option(
    "--block-px",
    type=click.IntRange(min=64, max=8192),
    default=1024,
    show_default=True,
    help="Processing block, output pixels a side (bounds memory).",
)
@refraction_options
@click.option(
    "-o",
    "--output",
    "output_path",
    default=None,
    help="Output COG (one frame), or directory (one COG per row of a frames file with images).",
)
@scheduler_options
@click.option(
    "--mosaic",
    "mosaic_path",
    default=None,
    help="Write all frames into this one COG: per pixel the frame that sees the ground best.",
)
def command(
    sensor_path,
    frames_path,
    image_path,
    video_path,
    frame_index,
    dem_paths,
    dem_datum,
    dem_memory_mb,
    height_m,
    resolution_m,
    crs,
    resampling,
    max_range_m,
    nodata,
    occlusion,
    block_px,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    output_path,
    scheduler,
    scheduler_file,
    workers,
    quiet,
    mosaic_path,
):
    """Orthorectify frames: every output pixel's ground point → the exact inverse model → the image.

    Writes a Cloud-Optimized GeoTIFF per frame (DEFLATE, tiled, overviews) whose bands are the image's
    bands in order, then a status band: 1 visible, 2 occluded by terrain, 3 outside the image,
    4 beyond --max-range-m or the horizon, 5 no terrain (DEM void or edge).  Pixels other than visible
    hold --nodata.  A mosaic adds a band 'source': the 1-based frames row whose pixel was taken.
    """
    from boresight.io import read_sensor
    from boresight.terrain import open_dem

    n_errors = 0
    with fail_on_input_errors():
        if (height_m is None) == (not dem_paths):
            raise click.UsageError("give exactly one of --dem DEM or --height H_M")
        if height_m is not None and not (math.isfinite(height_m) and -12_000 <= height_m <= 10_000):
            raise click.BadParameter(
                f"{height_m!r}: expected an ellipsoidal height in [-12000, 10000] m",
                param_hint="--height",
            )
        for name, value in (("--resolution-m", resolution_m), ("--max-range-m", max_range_m)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise click.BadParameter(
                    f"{value!r}: expected a positive number of metres", param_hint=name
                )
        if image_path is not None and video_path is not None:
            raise click.UsageError("give --image or --video, not both")
        if frame_index is not None and video_path is None:
            raise click.UsageError("--frame-index needs --video")
        if output_path is None and mosaic_path is None:
            raise click.UsageError(
                "give -o OUTPUT (a .tif, or a directory for many frames) or --mosaic"
            )
        sensor = read_sensor(sensor_path)
        atm = atmosphere_from(refraction, surface_pressure_hpa, surface_temperature_k)
        dem = (
            open_dem(list(dem_paths), datum=dem_datum, memory_mb=dem_memory_mb)
            if dem_paths
            else None
        )
        table, frames, errors = _frame_rows(frames_path, sensor)
        bad_rows = set()
        for e in errors:
            click.echo(f"ERROR: {frames_path}: {e}", err=True)
            bad_rows.add(e.row - 1)
        n_errors += len(errors)
        base = Path(os.path.dirname(os.path.abspath(frames_path)))
        single = image_path is not None or (video_path is not None and frame_index is not None)
        if single:
            if len(table) != 1:
                raise InputError(
                    f"{frames_path}: {len(table)} rows; with --image or --frame-index give one frame "
                    "(or an 'image' / 'frame_index' column for many)"
                )
            sources = [("image", image_path) if image_path is not None else ("video", frame_index)]
        elif "image" in table.columns:
            sources = [("image", _resolve(p, base)) for p in table["image"].astype(str)]
        elif video_path is not None and "frame_index" in table.columns:
            sources = []
            for k, fi in enumerate(table["frame_index"]):
                try:
                    sources.append(("video", int(fi)))
                except (TypeError, ValueError):
                    sources.append(("bad", f"frame_index={fi!r}: expected an integer"))
        else:
            raise InputError(
                "no image: give --image IMG (or --video V --frame-index N) for a one-row frames file, or "
                f"an 'image' column in {frames_path} (a 'frame_index' column with --video)"
            )
        rows = [k for k in range(len(table)) if k not in bad_rows]
        kwargs = dict(dem=dem, height=height_m, refraction=atm)

        def load(k):
            return _load_source(sources[k], video_path)

        def probe(k):
            """Check a row's image without reading its pixels (the mosaic loads them when needed)."""
            from boresight.io.images import probe_image
            from boresight.io.video import video_frame_times

            kind, src = sources[k]
            if kind == "bad":
                raise InputError(src)
            if kind == "video":
                n = video_frame_times(video_path).size
                if not 0 <= src < n:
                    raise InputError(f"frame_index={src}: the video has frames 0…{n - 1}")
                return
            bands, rows_, cols, _ = probe_image(src)
            cam = sensor.camera
            if (rows_, cols) != (cam.height_px, cam.width_px):
                raise InputError(
                    f"image {src}: {cols} × {rows_} px, but the sensor's camera is "
                    f"{cam.width_px} × {cam.height_px} px (width_px × height_px)"
                )

        tags_common = dict(
            sensor_path=sensor_path,
            dem=dem,
            dem_paths=dem_paths,
            height_m=height_m,
            resampling=resampling,
            atm=atm,
        )
        job = _OrthoJob(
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
        if mosaic_path is not None:
            n_errors += _mosaic(job, frames, rows, load, probe, mosaic_path, frames_path)
        if output_path is not None:
            many = not single and (len(table) > 1 or Path(output_path).is_dir())
            if many:
                Path(output_path).mkdir(parents=True, exist_ok=True)
            elif scheduler != "serial" or scheduler_file is not None:
                raise click.UsageError("--scheduler orthorectifies many frames: give -o DIRECTORY")
            names = _output_names(table, sources) if many else None
            items = [
                (
                    frames.take(np.array([k])),
                    sources[k],
                    str(Path(output_path) / names[k] if many else Path(output_path)),
                    k,
                )
                for k in rows
            ]
            with (
                open_client(scheduler, scheduler_file, workers) as client,
                progress(quiet, len(items), unit="frames") as tick,
            ):
                for k, error, summary in ordered_map(client, _ortho_task, job, items):
                    tick(1)
                    if error is None:
                        click.echo(summary, err=True)
                    elif not many:
                        raise InputError(error)
                    else:
                        click.echo(f"ERROR: {frames_path}: row {k + 1}: {error}", err=True)
                        n_errors += 1
    if n_errors:
        raise SystemExit(EXIT_ROW_ERRORS)


def _output_names(table, sources) -> list[str]:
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


def _load_source(source, video_path):
    """(image, band names) of a row's image source: ("image", path), ("video", frame index) or ("bad", why)."""
    from boresight.io.images import read_image, read_video_frame

    kind, src = source
    if kind == "bad":
        raise InputError(src)
    if kind == "video":
        return read_video_frame(video_path, src)
    return read_image(src)


@dataclass(frozen=True)
class _OrthoJob:
    """What every frame of a run needs (sent to Dask workers once per job)."""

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


def _ortho_task(job: _OrthoJob, frame, source, target, k):
    """One frame → its COG: (row index, error message or None, summary line)."""
    try:
        image, band_names = _load_source(source, job.video_path)
        summary = _one(job, frame, image, band_names, Path(target), str(source[1]))
        return k, None, summary
    except InputError as exc:
        return k, str(exc), None


def _one(job, frame, image, band_names, target, source) -> str:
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
    blocks = ortho_blocks(
        job.sensor,
        frame,
        image,
        grid,
        resampling=job.resampling,
        max_range_m=job.max_range_m,
        nodata=nd,
        block=job.blocking[0],
        occlusion=job.blocking[1],
        with_gsd=False,
        **job.kwargs,
    )
    tags = _tags(**job.tags_common, extra={"POSE": _pose_tag(frame), "IMAGE": source})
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


def _mosaic(job, frames, rows, load, probe, mosaic_path, frames_path) -> int:
    """All rows' frames into one COG; returns the number of rows reported bad."""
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

    n_errors = 0
    items, item_rows, lats, lons, resolutions = [], [], [], [], []
    first_names = None
    for k in rows:
        frame = frames.take(np.array([k]))
        try:
            probe(k)
            u, v, lat, lon = footprint(job.sensor, frame, max_range_m=job.max_range_m, **job.kwargs)
            if lat.size == 0:
                raise InputError("no part of the image reaches the ground")
            if job.resolution_m is None:
                resolutions.append(default_resolution(job.sensor, frame, u, v, **job.kwargs))
        except InputError as exc:
            click.echo(f"ERROR: {frames_path}: row {k + 1}: {exc}", err=True)
            n_errors += 1
            continue

        def loader(k=k):
            nonlocal first_names
            image, names = load(k)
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
        for b in mosaic_blocks(
            job.sensor,
            items,
            grid,
            resampling=job.resampling,
            max_range_m=job.max_range_m,
            nodata=nd,
            block=job.blocking[0],
            occlusion=job.blocking[1],
            **job.kwargs,
        ):
            b.source = row_of[b.source]
            yield b

    tags = _tags(
        **job.tags_common,
        extra={"FRAMES": str(frames_path), "MOSAIC": "smallest ground sample distance wins"},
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
    click.echo(
        f"{mosaic_path}: {len(items)} frames, {grid.width} × {grid.height} px at "
        f"{_ground_px(grid)}, {grid.crs}",
        err=True,
    )
    return n_errors
