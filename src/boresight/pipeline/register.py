"""The jobs behind ``boresight render`` and ``boresight register``: frames from a frames CSV (an ``image``
column) or a video's KLV, sampled (``--every``, ``--frames-at``), each frame's image loaded when it is used."""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path

import numpy as np

from boresight.errors import InputError, OptionError

__all__ = ["FrameSet", "frame_set", "select_rows", "gray", "frame_names", "write_image"]


@dataclass
class FrameSet:
    """The frames a command works on.

    Attributes
    ----------
    table : pandas.DataFrame
        Their rows (one per frame), in order.
    frames : Frames
        The same rows, parsed.
    sources : list
        Each row's image source (:func:`boresight.pipeline.ortho.frame_sources`), or None (render: no image).
    video_path : str or None
    errors : list
        Rows left out, with why (:class:`~boresight.io.frames_csv.RowError` or text).
    """

    table: object
    frames: object
    sources: list | None
    video_path: str | None
    errors: list

    def image(self, k: int) -> np.ndarray:
        from boresight.pipeline.ortho import load_source

        data, _ = load_source(self.sources[k], self.video_path)
        return data


def select_rows(n: int, every: int | None, frames_at, index=None) -> np.ndarray:
    """Rows kept by ``--every N`` (rows 0, N, 2N, …) and ``--frames-at I,J,…`` (the rows whose *index* — a
    video's frame_index, else the 0-based row number — is listed)."""
    keep = np.arange(n)
    if frames_at:
        idx = np.arange(n) if index is None else np.asarray(index)
        wanted = np.asarray(frames_at, dtype=np.int64)
        missing = sorted(set(wanted.tolist()) - set(np.asarray(idx, dtype=np.int64).tolist()))
        if missing:
            shown = ", ".join(str(m) for m in missing[:5])
            raise OptionError(f"frame {shown} not among the frames (0…{n - 1})", "--frames-at")
        keep = np.flatnonzero(np.isin(np.asarray(idx, dtype=np.int64), wanted))
    if every:
        keep = keep[::every]
    return keep


def parse_frames_at(text: str | None) -> list[int] | None:
    """``"0,10,20"`` → [0, 10, 20] (``--frames-at``)."""
    if not text:
        return None
    out = []
    for part in text.split(","):
        try:
            out.append(int(part))
        except ValueError:
            raise OptionError(
                f"{part!r}: expected comma-separated frame numbers", "--frames-at"
            ) from None
    return out


def frame_set(
    sensor, frames_path=None, video_path=None, every=None, frames_at=None, need_images=True
) -> FrameSet:
    """The frames of a frames CSV (its ``image`` column, or ``frame_index`` with *video_path*) or of a video's
    KLV (one row per video frame), sampled by *every* / *frames_at*."""
    from boresight.pipeline.ortho import frame_sources, frame_table
    from boresight.sensor import concat_frames

    if frames_path is None and video_path is None:
        raise OptionError("give --frames FRAMES.csv or --video VIDEO")
    errors: list = []
    if frames_path is not None:
        table, frames, errors = frame_table(frames_path, sensor, str(frames_path))
        sources = None
        if need_images:
            sources, _ = frame_sources(table, frames_path, None, video_path, None)
        index = table["frame_index"].to_numpy() if "frame_index" in table.columns else None
    else:
        from boresight.io.frames_csv import check_header, frames_from_table, pose_header
        from boresight.pipeline.klv import video_frames

        table = video_frames(video_path, points="centre", at="frames")
        if not len(table):
            raise InputError(f"{video_path}: no video frame has KLV to take its pose from")
        required, heights = pose_header(sensor, False, None)
        check_header(list(table.columns), required, str(video_path), heights)
        frames, errors = frames_from_table(table, sensor, 1, need_pixel=False)
        index = table["frame_index"].to_numpy()
        sources = [("video", int(i)) for i in index]
    bad = {e.row - 1 for e in errors}
    keep = [k for k in select_rows(len(table), every, frames_at, index) if k not in bad]
    if not keep:
        raise InputError("no frame left to work on (every selected row has an error)")
    keep = np.asarray(keep)
    table = table.iloc[keep].reset_index(drop=True)
    frames = concat_frames([frames.take(keep)])
    sources = None if sources is None else [sources[k] for k in keep]
    return FrameSet(table, frames, sources, video_path, errors)


def gray(image: np.ndarray, band: int | None = None) -> np.ndarray:
    """One band of an image (bands, rows, cols) as float64 — *band* (1-based), else the mean of the bands."""
    a = np.asarray(image, dtype=np.float64)
    if a.ndim == 2:
        return a
    if band is not None:
        if not 1 <= band <= a.shape[0]:
            raise OptionError(f"band {band}: the image has bands 1…{a.shape[0]}", "--image-band")
        return a[band - 1]
    return a.mean(axis=0)


def frame_names(table) -> list[str]:
    """A file stem per frame: its frame_id, else frame_<row>, made safe and unique."""
    from boresight.pipeline.ortho import output_names

    return [n[:-4] for n in output_names(table, [("video", k) for k in range(len(table))])]


def write_image(path, data: np.ndarray, dtype: str = "float32") -> None:
    """One image file (no georeferencing: a camera frame), written atomically: ``.png`` (8 or 16 bit) or
    ``.tif`` (any *dtype*).  Values are clipped and rounded to an integer *dtype*'s range."""
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    from boresight.io.atomic import atomic_path

    a = np.asarray(data)
    if a.ndim == 2:
        a = a[None]
    if np.dtype(dtype).kind in "ui":
        info = np.iinfo(dtype)
        a = np.clip(np.rint(np.nan_to_num(a)), info.min, info.max)
    a = a.astype(dtype)
    driver = "PNG" if str(path).lower().endswith(".png") else "GTiff"
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        profile = dict(
            driver=driver, width=a.shape[2], height=a.shape[1], count=a.shape[0], dtype=dtype
        )
        if driver == "GTiff":
            profile["compress"] = "deflate"
        with rasterio.open(tmp, "w", **profile) as dst:
            dst.write(a)


def relative_to(path, base) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve())
