"""The workbench's state and what its page asks: a frames table, its pictures, and the jobs that answer a click.

A :class:`Workbench` is built from a source — a video (any container ``boresight klv`` reads: the frames are
``klv --at frames`` rows, one per video frame), a raw KLV file (one row per packet, ``klv`` rows; the frame
pane is blank unless ``stills`` names an image per packet), or a frames table (CSV/Parquet, images from its
``image`` column) — and a sensor and a surface as ``boresight locate`` takes them.

Every answer goes through the library's own jobs with the rows the CLI would read: the frames become the very
text table ``boresight locate`` reads from the CSV ``boresight klv`` writes (written and read back through the
same writer and reader), a click is that frame's row with ``u_px``/``v_px`` set, located by
:func:`~boresight.pipeline.locate.locate_chunk` with uncertainty and MGRS; a map click is projected by
:func:`~boresight.pipeline.project.project_chunk` (with the DEM: occlusion); several looks are triangulated
through :func:`~boresight.pipeline.calibration.read_looks`; GCP picks are calibrated through
:func:`~boresight.pipeline.calibration.read_observations` and
:func:`~boresight.pipeline.calibration.calibrate_observations`, and the sensor file saved is what ``boresight
calibrate`` writes from the same observations.  So the page shows the command line's numbers to the last
digit (``tests/test_view.py`` compares them).

No HTTP here: :mod:`boresight.view.server` is the thin adapter.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
import tempfile
import threading

import numpy as np
import pandas as pd

from boresight.errors import InputError, OptionError
from boresight.pipeline.locate import UNCERTAINTY_COLUMNS

__all__ = ["Workbench", "EXPORT_FORMATS", "PICK_COLUMNS"]

#: what the page can export its points as
EXPORT_FORMATS = ("csv", "geojson", "kml", "cot", "gpkg")
#: the sphere of Web Mercator (EPSG:3857), m
_R_MERC = 6378137.0
#: what a pick's located row keeps of its frame's row
PICK_KEYS = ("pick_id", "frame_id", "frame_index", "pts_s", "time", "u_px", "v_px")
#: the columns a picked point keeps in an export (those present)
PICK_COLUMNS = (
    *PICK_KEYS,
    "target_lat_deg",
    "target_lon_deg",
    "target_h_m",
    "target_h_msl_m",
    "slant_range_m",
    *UNCERTAINTY_COLUMNS,
    "mgrs",
    "status",
    "refraction",
)
_LOCATED = set(PICK_COLUMNS) - set(PICK_KEYS)


def _finite(x):
    """A JSON-safe number (None for NaN/inf/missing)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _text_table(tables) -> pd.DataFrame:
    """DataFrames (as ``klv`` yields them) → the text table ``locate`` reads from the CSV ``klv`` writes."""
    from boresight.io.tables import read_chunks
    from boresight.pipeline.klv import write_rows

    with tempfile.TemporaryDirectory(prefix="boresight-view-") as d:
        path = os.path.join(d, "frames.csv")
        with open(path, "w", encoding="utf-8", newline="") as f:
            header = True
            for t in tables:
                write_rows(t, f, header)
                header = False
        if header:
            return pd.DataFrame()
        parts = [t for t, _ in read_chunks(path, 1 << 62, "frames")]
    return pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]


class Workbench:
    """What ``boresight view`` shows and computes (see the module docstring).

    *surface*: a :class:`~boresight.pipeline.surface.Surface` (``surface_from``); *sensor*: a
    :class:`~boresight.sensor.SensorModel` or None (derived from the KLV and the video's size, as ``klv
    --sensor-out``); *refraction* as :class:`~boresight.pipeline.locate.LocateJob`; *trajectory*: a POS
    trajectory path for the GCP mode's ``time_offset``.
    """

    def __init__(
        self,
        source,
        surface,
        *,
        sensor=None,
        refraction="standard",
        stills=None,
        trajectory=None,
        label=None,
        cache_mb: float | None = None,
        reference=None,
    ):
        from boresight.pipeline.locate import LocateJob

        self.source = str(source)
        self.label = label or self.source
        self.lock = threading.Lock()
        self.pictures = None
        self.vmti = pd.DataFrame()
        kind = self._kind()
        self.cache_mb = cache_mb
        if kind == "table":
            self._from_table(sensor, stills)
        else:
            self._from_klv(kind, sensor, stills)
        if self.sensor is None:
            raise OptionError("a frames table needs --sensor SENSOR.toml", "--sensor")
        self.surface = surface
        self.refraction = refraction
        self.trajectory = trajectory
        self.job = LocateJob(
            self.sensor,
            surface,
            refraction,
            with_uncertainty=True,
            with_mgrs=True,
            label=self.label,
        )
        self.corner_job = LocateJob(self.sensor, surface, refraction, label=self.label)
        self.width = int(self.sensor.camera.width_px)
        self.height = int(self.sensor.camera.height_px)
        if "frame_index" in self.frames.columns and kind == "video":
            idx = pd.to_numeric(self.frames["frame_index"], errors="coerce").to_numpy()
        else:
            idx = np.arange(len(self.frames), dtype=float)
        self.frame_numbers = idx
        self.n_frames = max(
            len(self.pictures) if self.pictures is not None else 0, len(self.frames)
        )
        self.rows_by_frame = {int(k): i for i, k in enumerate(idx) if np.isfinite(k)}
        self._track = None
        self._ref_lon = None
        #: a :class:`~boresight.register.Reference` for "register this frame" (``view --reference``), or None
        self.reference = reference

    # -- building -------------------------------------------------------------------------------------------

    def _kind(self) -> str:
        from boresight.io.remote import is_url
        from boresight.io.tables import is_parquet

        if is_parquet(self.source) or self.source.lower().endswith((".csv", ".txt")):
            return "table"
        if not is_url(self.source) and not os.path.isfile(self.source):
            raise InputError(f"{self.source}: no such file")
        from boresight.io.video import detect

        return "video" if detect(self.source) == "container" else "klv"

    def _from_table(self, sensor, stills):
        from boresight.io.tables import read_chunks
        from boresight.pipeline.ortho import frame_sources

        parts = [t for t, _ in read_chunks(self.source, 1 << 62, self.label)]
        if not parts:
            raise InputError(f"{self.source}: no rows")
        self.frames = pd.concat(parts, ignore_index=True)
        self.sensor = sensor
        if stills is not None:
            self.pictures = _stills(stills, len(self.frames))
        elif "image" in self.frames.columns:
            from boresight.view.frames import StillFrames

            sources, _ = frame_sources(self.frames, self.source)
            self.pictures = StillFrames(sources)

    def _from_klv(self, kind, sensor, stills):
        from boresight.pipeline.klv import KlvConversion, KlvOptions

        at = "frames" if kind == "video" else "packets"
        self.no_klv = None
        conv = None
        try:
            conv = KlvConversion(self.source, KlvOptions(at=at))
            self.problems = list(conv.problems)
            self.frames = _text_table(conv.tables())
        except (
            InputError
        ) as exc:  # no KLV stream, no usable packet: the frames are shown all the same
            if kind != "video":
                raise
            self.problems, self.frames, self.no_klv = [str(exc)], pd.DataFrame(), str(exc)
        if self.frames.empty and kind != "video":
            raise InputError(f"{self.source}: no KLV packet gave a frame")
        self.sensor = sensor
        if self.sensor is None and conv is not None:
            try:
                self.sensor = conv.sensor()
            except (
                InputError
            ) as exc:  # no field of view anywhere: a picture's size is all that is known
                self.no_klv = self.no_klv or str(exc)
        if self.sensor is None and kind == "video":
            from boresight.klv.frames import sensor_for_klv
            from boresight.view.frames import VideoFrames

            # only the picture's size is used while no frame has a pose (nothing is located)
            probe = VideoFrames(self.source)
            self.sensor = sensor_for_klv(probe.width, probe.height, 1.0)
            probe.close()
        try:
            vm = KlvConversion(self.source, KlvOptions(at=at, points="vmti"))
            self.vmti = _text_table(vm.tables())
        except (InputError, OptionError):
            self.vmti = pd.DataFrame()
        if kind == "video":
            from boresight.view.frames import CACHE_MB, VideoFrames

            self.pictures = VideoFrames(self.source, cache_mb=self.cache_mb or CACHE_MB)
        elif stills is not None:
            self.pictures = _stills(stills, len(self.frames))

    # -- rows -----------------------------------------------------------------------------------------------

    def row(self, frame: int) -> tuple[pd.DataFrame, int]:
        """(the frames-table row of *frame* as a one-row text table, its 1-based row number in the table)."""
        if (
            not self.rows_by_frame or not self._any_pose()
        ):  # nothing to locate: why, not a row of gaps
            raise InputError(self.no_pose_reason())
        i = self.rows_by_frame.get(int(frame))
        if i is None:
            raise InputError(f"frame {frame}: no frames-table row (frames 0…{self.n_frames - 1})")
        return self.frames.iloc[[i]].reset_index(drop=True), i + 1

    def _rows_at(self, frame: int, pixels) -> tuple[pd.DataFrame, int]:
        row, number = self.row(frame)
        t = row.loc[np.zeros(len(pixels), dtype=int)].reset_index(drop=True)
        t["u_px"] = [repr(float(u)) for u, _ in pixels]
        t["v_px"] = [repr(float(v)) for _, v in pixels]
        return t, number

    # -- what the page asks ---------------------------------------------------------------------------------

    def meta(self) -> dict:
        """The source, the sensor's image size, the frame count, the platform track and the DEM's extent."""
        from boresight.io.remote import url_path

        if self._track is None:
            empty = pd.Series([], dtype=float)
            lat = pd.to_numeric(self.frames.get("lat_deg", empty), errors="coerce")
            lon = pd.to_numeric(self.frames.get("lon_deg", empty), errors="coerce")
            ok = np.isfinite(lat) & np.isfinite(lon)
            step = max(1, int(ok.sum()) // 2000)
            from boresight.io.antimeridian import continuous

            track_lon = continuous(lon[ok].to_numpy()[::step])  # drawn across ±180° without a jump
            self._track = [
                [float(a), float(b)] for a, b in zip(lat[ok].to_numpy()[::step], track_lon)
            ]
            if self._track:
                self._ref_lon = self._track[0][1]
        dem = self.surface.dem
        return {
            "source": os.path.basename(url_path(self.source)),
            "width": self.width,
            "height": self.height,
            "n_frames": int(self.n_frames),
            "frames_with_pose": len(self.rows_by_frame),
            "has_pictures": self.pictures is not None,
            "track": self._track,
            "surface": self.surface.kind,
            "dem_bounds": _dem_bounds(dem) if dem is not None else None,
            "refraction": self.job.atmosphere.label if self.job.atmosphere is not None else "none",
            "parameters": list(_parameter_names()),
            "default_free": "boresight",
            "has_trajectory": self.trajectory is not None,
            "looks_at": self._looks_at(),
            "can_track": not self.vmti.empty and _has_stonesoup(),
            "can_register": self.reference is not None
            and dem is not None
            and self.pictures is not None,
            # what the page says up front: CE90/LE90 on default noise figures, σ_h taken as 0, nothing to locate
            "notices": self.notices(),
        }

    def _any_pose(self) -> bool:
        status = self.frames.get("klv_status")
        return status is None or bool((status.astype(str) == "ok").any())

    def no_pose_reason(self) -> str:
        """Why no frame can be located, in one line (no KLV, every packet invalid and which field, no PTS)."""
        if getattr(self, "no_klv", None):
            return f"nothing can be located: {self.no_klv}"
        if self.frames.empty:
            return "nothing can be located: no frame has a pose"
        status = self.frames.get("klv_status", pd.Series([], dtype=object)).astype(str)
        problem = self.frames.get("klv_problem", pd.Series([""] * len(status))).astype(str)
        if (status == "klv_gap").all():
            return self._gap_reason(problem.iloc[0] if len(problem) else "")
        common = problem[status != "ok"].replace("", pd.NA).dropna()
        why = common.mode().iloc[0] if len(common) else "every frame's pose is invalid"
        return f"nothing can be located: every frame's KLV is unusable ({why})"

    def _gap_reason(self, gap: str) -> str:
        """Why every frame is klv_gap: the packets themselves (every one unusable, and for which field; none
        with a PTS), read again packet by packet."""
        from boresight.pipeline.klv import KlvConversion, KlvOptions

        try:
            packets = _text_table(KlvConversion(self.source, KlvOptions(at="packets")).tables())
        except InputError as exc:
            return f"nothing can be located: {exc}"
        status = packets.get("klv_status", pd.Series([], dtype=object)).astype(str)
        problems = packets.get("klv_problem", pd.Series([""] * len(status))).astype(str)
        if len(status) and not (status == "ok").any():
            common = problems.replace("", pd.NA).dropna()
            why = common.mode().iloc[0] if len(common) else "no pose"
            return f"nothing can be located: every KLV packet is unusable ({why}) — klv_gap on every frame"
        pts = pd.to_numeric(packets.get("pts_s", pd.Series([], dtype=float)), errors="coerce")
        if len(pts) and not pts.notna().any():
            return (
                "nothing can be located: the KLV packets carry no PTS, so they cannot be placed on the video's "
                "clock (klv_gap on every frame)"
            )
        return f"nothing can be located: no frame has a KLV packet close enough (klv_gap) — {gap}"

    def notices(self) -> list[str]:
        """What the page shows in its banner before any click: why nothing can be located (no frame has a pose),
        and what the numbers rest on (default noise figures, σ_h unknown) — as the command line says it."""
        from boresight.pipeline.locate import DEFAULT_NOISE, EXACT_HEIGHT

        out = []
        if not self.rows_by_frame or not self._any_pose():
            out.append(self.no_pose_reason())
        if self.sensor.noise.source == "defaults":
            out.append(DEFAULT_NOISE)
        if not self.surface.height_sigma_known:
            out.append(EXACT_HEIGHT.replace("for some rows", "here"))
        return out

    def _looks_at(self):
        """[[south, west], [north, east]] of the KLV's frame centres (what the map first shows besides the
        track), or None."""
        f = self.frames
        if not {"klv_frame_center_lat_deg", "klv_frame_center_lon_deg"} <= set(f.columns):
            return None
        lat = pd.to_numeric(f["klv_frame_center_lat_deg"], errors="coerce").to_numpy()
        lon = pd.to_numeric(f["klv_frame_center_lon_deg"], errors="coerce").to_numpy()
        ok = np.isfinite(lat) & np.isfinite(lon)
        if not ok.any():
            return None
        lon = np.array([self.map_lon(x) for x in lon[ok]])
        return [[float(lat[ok].min()), float(lon.min())], [float(lat[ok].max()), float(lon.max())]]

    def map_lon(self, lon):
        """*lon* (deg) as the map draws it: moved by whole turns to within 180° of the track's first point, so a
        flight, its footprints and its points across the antimeridian are drawn together (the read-out and every
        file keep the −180…180° value)."""
        if lon is None:
            return None
        if self._ref_lon is None:
            if self._track is None:
                self.meta()
            if self._ref_lon is None:
                self._ref_lon = float(lon)
        if abs(lon - self._ref_lon) <= 180.0:
            return float(lon)  # as it is (no rounding from the shift)
        from boresight.io.antimeridian import near

        return float(near(lon, self._ref_lon))

    def frame_jpeg(self, frame: int) -> bytes:
        """Frame *frame* as JPEG; a source without pictures gives a blank frame of the sensor's size (clicks
        on it locate all the same)."""
        if self.pictures is None:
            if not 0 <= frame < self.n_frames:
                raise InputError(f"frame {frame}: there are frames 0…{self.n_frames - 1}")
            if not hasattr(self, "_blank"):
                from boresight.view.frames import jpeg

                self._blank = jpeg(np.full((self.height, self.width, 3), 48, dtype=np.uint8))
            return self._blank
        return self.pictures.jpeg(int(frame))

    def frame_info(self, frame: int) -> dict:
        """The frame's pose, its footprint (ours, located, and the KLV's corners), centres and VMTI points."""
        from boresight.pipeline.locate import locate_chunk

        row, number = self.row(frame)
        w, h = self.width, self.height
        e_u, e_v = w - 0.5, h - 0.5
        pixels = [
            ((w - 1) / 2.0, (h - 1) / 2.0),
            (-0.5, -0.5),
            (e_u, -0.5),
            (e_u, e_v),
            (-0.5, e_v),
        ]
        t, _ = self._rows_at(frame, pixels)
        out = locate_chunk(self.corner_job, t, number)
        res = out.table
        lat = pd.to_numeric(res["target_lat_deg"], errors="coerce").to_numpy()
        lon = pd.to_numeric(res["target_lon_deg"], errors="coerce").to_numpy()
        status = res["status"].tolist()
        r = row.iloc[0]

        def num(col):
            return _finite(r[col]) if col in row.columns else None

        klv_corners = []
        for k in range(1, 5):
            a, b = num(f"klv_corner{k}_lat_deg"), num(f"klv_corner{k}_lon_deg")
            if a is not None and b is not None:
                klv_corners.append([a, b])
        near = self.map_lon
        klv_corners = [[a, near(b)] for a, b in klv_corners]
        info = {
            "frame": int(frame),
            "frame_id": str(r.get("frame_id", "")),
            "time": str(r.get("time", "")),
            "pts_s": num("pts_s"),
            "platform": [num("lat_deg"), near(num("lon_deg")), num("h_m")],
            "centre": {"lat": _finite(lat[0]), "lon": near(_finite(lon[0])), "status": status[0]},
            "footprint": [[_finite(a), near(_finite(b))] for a, b in zip(lat[1:], lon[1:])],
            "footprint_status": status[1:],
            "klv_centre": [num("klv_frame_center_lat_deg"), near(num("klv_frame_center_lon_deg"))],
            "klv_footprint": klv_corners if len(klv_corners) == 4 else None,
            "klv_status": str(r.get("klv_status", "")),
            "vmti": self._vmti(frame),
        }
        return info

    def _vmti_frames(self) -> np.ndarray:
        """The frame of each VMTI row: its frame_index, else the frame whose PTS is nearest its own (within
        half a frame), else its row's packet number (a raw KLV file: frames are packets)."""
        if not hasattr(self, "_vmti_frame"):
            v = self.vmti
            if "frame_index" in v.columns:
                f = pd.to_numeric(v["frame_index"], errors="coerce").to_numpy()
            elif "pts_s" in v.columns and "pts_s" in self.frames.columns:
                pts = pd.to_numeric(self.frames["pts_s"], errors="coerce").to_numpy()
                order = np.argsort(pts)
                ps, fs = pts[order], self.frame_numbers[order]
                t = pd.to_numeric(v["pts_s"], errors="coerce").to_numpy()
                k = np.clip(np.searchsorted(ps, t), 1, max(len(ps) - 1, 1))
                k = np.where(
                    np.abs(ps[k - 1] - t) <= np.abs(ps[np.minimum(k, len(ps) - 1)] - t), k - 1, k
                )
                k = np.minimum(k, len(ps) - 1)
                half = 0.5 * float(np.nanmedian(np.diff(ps))) if len(ps) > 1 else np.inf
                f = np.where(np.abs(ps[k] - t) <= half + 1e-9, fs[k], np.nan)
            else:
                ids = self.frames.get("frame_id")
                by_id = {x: i for i, x in enumerate(ids)} if ids is not None else {}
                f = np.array([by_id.get(x, np.nan) for x in v.get("frame_id", [])], dtype=float)
            self._vmti_frame = f
        return self._vmti_frame

    def _vmti(self, frame: int) -> list:
        """The VMTI detections of *frame*, located as ``klv --points vmti`` + ``locate`` locates them."""
        if self.vmti.empty:
            return []
        from boresight.pipeline.locate import locate_chunk

        sel = self.vmti[self._vmti_frames() == frame]
        if sel.empty:
            return []
        res = locate_chunk(self.corner_job, sel.reset_index(drop=True)).table
        out = []
        for _, x in res.iterrows():
            out.append(
                {
                    "id": str(x.get("vmti_target_id", "")),
                    "u": _finite(x.get("u_px")),
                    "v": _finite(x.get("v_px")),
                    "lat": _finite(x.get("target_lat_deg")),
                    "lon": self.map_lon(_finite(x.get("target_lon_deg"))),
                    "status": str(x.get("status", "")),
                }
            )
        return out

    def locate(self, frame: int, u: float, v: float) -> dict:
        """Pixel (u, v) of *frame* → the located point: the ``boresight locate --uncertainty --mgrs`` row of
        that frame's row with u_px/v_px set, as a dict, with its 90 % ellipse ring."""
        from boresight.pipeline.locate import locate_chunk
        from boresight.report.html import ellipse_ring

        _check_pixel(u, v)
        t, number = self._rows_at(frame, [(u, v)])
        out = locate_chunk(self.job, t, number)
        if out.errors:
            raise InputError("; ".join(str(e) for e in out.errors))
        x = out.table.iloc[0]
        got = {"frame": int(frame), "u_px": float(u), "v_px": float(v)}
        for c in PICK_COLUMNS:
            if c in _LOCATED and c in out.table.columns:
                val = x[c]
                got[c] = val if isinstance(val, str) else _finite(val)
        for c in ("frame_id", "time", "pts_s", "frame_index"):
            if c in out.table.columns:
                got[c] = str(x[c])
        got["status"] = str(x["status"])
        if (
            got["status"] != "ok"
        ):  # why, in the stream's own words (klv_problem), where the pose says it
            reason = str(x.get("klv_problem", "") or "")
            got["reason"] = "" if reason in ("nan", "None") else reason
        ring = None
        if got["status"] == "ok" and got.get("ellipse_major_m") is not None:
            ring = [
                [float(b), float(a)]
                for a, b in ellipse_ring(
                    got["target_lat_deg"],
                    self.map_lon(got["target_lon_deg"]),
                    got["ellipse_major_m"],
                    got["ellipse_minor_m"],
                    got["ellipse_azimuth_deg"],
                )
            ]
        got["ellipse90"] = (
            ring  # [lat, lon] pairs, drawn near the track (across ±180° without a jump)
        )
        got["map_lon_deg"] = self.map_lon(got.get("target_lon_deg"))
        got["exact_height"] = bool(out.exact_zero)
        if out.exact_zero and not self.surface.height_sigma_known:
            from boresight.pipeline.locate import EXACT_HEIGHT_COT

            got["warning"] = (
                EXACT_HEIGHT_COT  # the page shows it, as `locate --uncertainty` says it
            )
        return got

    def ground_height(self, lat: float, lon: float, frame: int | None = None) -> float:
        """The ellipsoidal height of the surface at (lat, lon) in degrees: the DEM's (converted to the
        ellipsoid there), the constant ``--height``, or with ``--height-from`` the column's value in *frame*'s
        row (an ``…_msl_m`` column converted with EGM96 at the point, as ``locate`` converts it)."""
        s = self.surface
        if s.dem is not None:
            from boresight import status as st

            h, code = s.dem.height(np.radians([lat]), np.radians([lon]))
            if int(code[0]) != st.OK:
                raise InputError(
                    f"({lat:.7f}, {lon:.7f}): outside the DEM or in a void: give its height"
                )
            return float(h[0])
        if s.height_m is not None:
            return float(s.height_m)
        if frame is None:
            raise InputError(f"--height-from {s.height_column}: give the point's height")
        row, _ = self.row(frame)
        value = _finite(row[s.height_column].iloc[0]) if s.height_column in row.columns else None
        if value is None:
            raise InputError(f"frame {frame}: no {s.height_column} value: give the point's height")
        if s.height_column.endswith("_msl_m"):
            from boresight.geodesy.geoid import egm96

            value += float(egm96().undulation(np.radians([lat]), np.radians([lon]))[0])
        return value

    def project(self, frame: int, lat: float, lon: float, h: float | None = None) -> dict:
        """Ground point → where it falls in *frame* (``boresight project`` of the point against that frame's
        row; with a DEM, whether the terrain hides it)."""
        from boresight.io.frames_csv import frames_from_table
        from boresight.pipeline.project import ProjectJob, project_chunk

        if not (-90 <= lat <= 90 and -180 <= lon <= 360):
            raise InputError(f"lat={lat!r}, lon={lon!r}: expected degrees")
        h = self.ground_height(lat, lon, frame) if h is None else float(h)
        row, number = self.row(frame)
        frames, errors = frames_from_table(row, self.sensor, number, False, None, [])
        if errors:
            raise InputError("; ".join(str(e) for e in errors))
        job = ProjectJob(
            self.sensor,
            self.job.atmosphere,
            self.surface.dem,
            np.array(["F"], dtype=object),
            "frame_id",
            frames,
            self.label,
            "map click",
        )
        pts = pd.DataFrame(
            {"frame_id": ["F"], "target_lat_deg": [repr(float(lat))], "target_lon_deg": [repr(float(lon))],
             "target_h_m": [repr(h)]}
        )  # fmt: skip
        res, errs = project_chunk(job, pts, 1)
        if errs:
            raise InputError("; ".join(str(e) for e in errs))
        x = res.iloc[0]
        return {
            "frame": int(frame),
            "lat": float(lat),
            "lon": float(lon),
            "h_m": h,
            "u_px": _finite(x["u_px"]),
            "v_px": _finite(x["v_px"]),
            "slant_range_m": _finite(x["slant_range_m"]),
            "status": str(x["status"]),
        }

    def distance(self, a: dict, b: dict) -> dict:
        """The distance between two located points (geodesic on the ellipsoid, and 3-D) and its 1σ from their
        error ellipses and LE90s, taken as independent (two points of one frame share its pose errors, which
        partly cancel in a difference: then the σ is an upper bound)."""
        from pyproj import Geod

        from boresight.io.products import LE90_PER_SIGMA

        for p in (a, b):
            if p.get("status") != "ok":
                raise InputError("both points must be located (status ok)")
        geod = Geod(ellps="WGS84")
        az, _, dist = geod.inv(
            a["target_lon_deg"], a["target_lat_deg"], b["target_lon_deg"], b["target_lat_deg"]
        )
        var = 0.0
        for p in (a, b):
            if p.get("ellipse_major_m") is None:
                var = math.nan
                break
            phi = math.radians(az - p["ellipse_azimuth_deg"])
            var += (p["ellipse_major_m"] * math.cos(phi)) ** 2 + (
                p["ellipse_minor_m"] * math.sin(phi)
            ) ** 2
        dh = b["target_h_m"] - a["target_h_m"]
        d3 = math.hypot(dist, dh)
        var_h = sum(
            (p["le90_m"] / LE90_PER_SIGMA) ** 2 for p in (a, b) if p.get("le90_m") is not None
        )
        sigma3 = (
            math.sqrt((dist / d3) ** 2 * var + (dh / d3) ** 2 * var_h) if d3 > 0 else math.sqrt(var)
        )
        return {
            "distance_m": dist,
            "distance_sigma_m": _finite(math.sqrt(var)),
            "distance_3d_m": d3,
            "distance_3d_sigma_m": _finite(sigma3),
            "azimuth_deg": az % 360.0,
            "dh_m": dh,
        }

    def _table_of(self, picks: list, extra) -> str:
        """CSV text of frames rows with the picks' pixels and *extra* columns (what the CLI would read)."""
        from boresight.io.targets_csv import write_table

        rows = []
        for p in picks:
            t, _ = self._rows_at(int(p["frame"]), [(float(p["u"]), float(p["v"]))])
            for k, v in extra(p).items():
                t[k] = v
            rows.append(t)
        buf = io.StringIO()
        write_table(pd.concat(rows, ignore_index=True), buf, True)
        return buf.getvalue()

    def looks_csv(self, looks: list) -> str:
        """The looks table ``boresight triangulate`` reads for these clicks (one target_id)."""
        return self._table_of(looks, lambda p: {"target_id": str(p.get("target_id", "T1"))})

    def triangulate(self, looks: list) -> dict:
        """Several clicks on one target (≥ 2 frames) → ``boresight triangulate --uncertainty``'s row (the looks
        alone: no DEM, no height prior)."""
        from boresight.pipeline.calibration import read_looks, triangulation_table
        from boresight.triangulate import triangulate

        if len(looks) < 2:
            raise InputError("triangulation needs at least two looks")
        text = self.looks_csv(looks)
        target, frames, errors = read_looks(io.StringIO(text), self.sensor, "looks")
        if errors:
            raise InputError("; ".join(str(e) for e in errors))
        # the looks alone, no surface: ``boresight triangulate --uncertainty`` with its defaults
        ids, tri = triangulate(self.sensor, frames, target, refraction=self.job.atmosphere, loss="huber",
                               f_scale=2.0, min_angle_deg=1.0)  # fmt: skip
        out = triangulation_table(ids, tri, True, "target_id", self.job.atmosphere).iloc[0]
        got = {k: (v if isinstance(v, str) else _finite(v)) for k, v in out.items()}
        got["csv"] = text
        return got

    def observations_csv(self, gcps: list) -> str:
        """The GCP observations file ``boresight calibrate --gcps`` reads for these picks."""

        def extra(p):
            cols = {
                "gcp_id": str(p.get("gcp_id") or f"G{p.get('n', '')}"),
                "gcp_lat_deg": repr(float(p["lat"])),
                "gcp_lon_deg": repr(float(p["lon"])),
            }
            for key in ("sigma_px", "gcp_sigma_horizontal_m", "gcp_sigma_vertical_m"):
                if _finite(p.get(key)) is not None:  # a pseudo-GCP's own σ (register this frame)
                    cols[key] = repr(float(p[key]))
            if p.get("pose_group") is not None:
                cols["pose_group"] = str(p["pose_group"])
            if p.get("h_msl") is not None:
                cols["gcp_h_msl_m"] = repr(float(p["h_msl"]))
            else:
                cols["gcp_h_m"] = repr(
                    float(p["h"])
                    if p.get("h") is not None
                    else self.ground_height(p["lat"], p["lon"])
                )
            return cols

        for p in gcps:
            for k in ("lat", "lon"):
                if _finite(p.get(k)) is None:
                    raise InputError(
                        f"GCP {p.get('gcp_id', '?')}: {k}={p.get(k)!r}: expected degrees"
                    )
        return self._table_of(gcps, extra)

    def calibrate(
        self, gcps: list, free: str, method: str = "nonlinear", loss: str = "linear"
    ) -> dict:
        """GCP picks → ``boresight calibrate`` (the same observations file, the same estimator): residuals
        before and after, the parameters with σ, and the sensor TOML it writes."""
        from boresight.io.sensor_toml import write_sensor
        from boresight.pipeline.calibration import calibrate_observations, format_report
        from boresight.pipeline.inputs import read_observations, trajectory_poses

        text = self.observations_csv(gcps)
        poses, perr = trajectory_poses(self.sensor, self.trajectory)
        obs, errors = read_observations(self.sensor, io.StringIO(text), "gcps", poses)
        errors = list(perr) + list(errors)
        if errors:
            raise InputError("; ".join(str(e) for e in errors))
        cal = calibrate_observations(
            self.sensor, obs, free=free, method=method, loss=loss, refraction=self.job.atmosphere
        )
        res = cal.result
        if res.undetermined():  # as `boresight calibrate`: said, never a sensor file with them
            raise InputError(
                f"{', '.join(res.undetermined())}: not determined by these GCPs (their 1σ is infinite); free "
                "fewer parameters, or pick GCPs in frames at other headings and tilts"
            )
        with tempfile.TemporaryDirectory(prefix="boresight-view-") as d:
            path = Path(d) / "calibrated.toml"
            write_sensor(cal.sensor, path)
            toml = path.read_text(encoding="utf-8")
        est, sig, _ = res.file_units()
        before = _residuals(self.sensor, obs, self.job.atmosphere)
        after = [[_finite(a), _finite(b)] for a, b in np.asarray(res.fit.residual_px)]
        return {
            "report": format_report(res, 0),
            "parameters": [
                {"name": lab, "estimate": float(e), "sigma": float(s)}
                for lab, e, s in zip(res.labels(), est, sig)
            ],
            "rms_px": float(res.fit.rms_px),
            "residuals_before_px": before,
            "residuals_after_px": after,
            "warnings": list(res.warnings),
            "sensor_toml": toml,
            "observations_csv": text,
        }

    def tracks(self) -> dict:
        """The video's VMTI detections through ``boresight track`` (its defaults; computed once): each track's
        positions, and its last row (id, time, speed, course, CE90) for the map."""
        if getattr(self, "_tracks", None) is None:
            from boresight.pipeline.track import track_table

            if self.vmti.empty:
                raise InputError("this source has no VMTI detections to track")
            table, _, _ = track_table(self.sensor, self.vmti.reset_index(drop=True), self.surface,
                                      self.job.atmosphere, label=self.label)  # fmt: skip
            live = table[table["status"].isin(["confirmed", "coasting"])]
            out = []
            for tid, g in live.groupby("track_id", sort=True):
                last = g.iloc[-1]
                out.append({
                    "id": str(tid),
                    "points": [[float(a), self.map_lon(float(b))] for a, b in zip(g["lat_deg"], g["lon_deg"])],
                    "time": str(last["time"]), "speed_mps": float(last["speed_mps"]),
                    "course_deg": float(last["course_deg"]), "ce90_m": float(last["ce90_m"]),
                    "n_detections": int(last["n_detections"]),
                })  # fmt: skip
            self._tracks = {"tracks": out}
        return self._tracks

    def register(self, frame: int) -> dict:
        """ "Register this frame" (docs/register.md): the frame matched to its predicted view of the reference
        over the DEM through the sensor, exactly as ``boresight register`` does it; the predicted view (PNG),
        each pseudo-GCP ready for the GCP table, and their residuals before and after a boresight fit on them."""
        import base64

        from boresight.io.frames_csv import frames_from_table
        from boresight.register import register_frames
        from boresight.register.match import to_8bit

        if self.reference is None:
            raise OptionError("start the workbench with --reference ORTHO (and a --dem) to register frames",
                              "--reference")  # fmt: skip
        dem = self.surface.dem
        if dem is None:
            raise OptionError("registering a frame needs the reference DEM: --dem DEM", "--dem")
        if self.pictures is None:
            raise InputError("this source has no pictures to register")
        table, number = self.row(frame)
        frames, errors = frames_from_table(table, self.sensor, number, need_pixel=False)
        if errors:
            raise InputError("; ".join(str(e) for e in errors))
        rgb = self.pictures.rgb(int(frame))
        image = np.asarray(rgb, dtype=np.float64).mean(axis=2)
        sigma = self.surface.height_sigma_m
        if sigma is None:
            sigma = float(getattr(dem, "sigma_h", 0.0))
            if sigma == 0:
                raise OptionError("the DEM's height error is not known from its format: start the workbench "
                                  "with its 1σ (it is each pseudo-GCP's vertical σ)", "--height-sigma-m")  # fmt: skip
        reg = register_frames(self.sensor, frames, [image], self.reference, dem, table=None,
                              refraction=self.job.atmosphere, keep_views=True, dem_sigma_m=sigma)  # fmt: skip
        view, rep = reg.views[0], reg.report.iloc[0]
        from boresight.view.frames import png

        out = {
            "frame": int(frame),
            "status": str(rep["status"]),
            "reason": str(rep["reason"]),
            "n_inliers": int(rep["n_inliers"]),
            "n_tiles_tried": int(rep["n_tiles_tried"]),
            "chi2_dof": _finite(rep["chi2_dof"]),
            "predicted_png": "data:image/png;base64,"
            + base64.b64encode(png(to_8bit(view.image, view.ground))).decode("ascii"),
            "gcps": [],
        }
        obs = reg.observations
        if not len(obs):
            return out
        import io as _io

        from boresight.calibrate import estimate_nonlinear
        from boresight.io.observations_csv import read_observations_csv

        o, _, _ = read_observations_csv(_io.StringIO(obs.to_csv(index=False)), self.sensor)
        before = _residuals(self.sensor, o, self.job.atmosphere)
        after, estimate = [[None, None]] * o.n, None
        if o.n >= 3:
            cal = estimate_nonlinear(self.sensor, o, ["boresight"], refraction=self.job.atmosphere)
            after = [[_finite(a), _finite(b)] for a, b in np.asarray(cal.fit.residual_px)]
            est, sig, _ = cal.file_units()
            estimate = {
                "boresight_deg": [float(x) for x in est],
                "sigma_deg": [float(x) for x in sig],
            }
        out["boresight"] = estimate
        for k, r in enumerate(obs.itertuples(index=False)):
            out["gcps"].append({
                "gcp_id": f"R{frame}-{k}", "frame": int(frame), "u": float(r.u_px), "v": float(r.v_px),
                "lat": float(r.gcp_lat_deg), "lon": float(r.gcp_lon_deg), "h": float(r.gcp_h_m),
                "sigma_px": float(r.sigma_px), "gcp_sigma_horizontal_m": float(r.gcp_sigma_horizontal_m),
                "gcp_sigma_vertical_m": float(r.gcp_sigma_vertical_m), "pose_group": f"F{frame}",
                "pred_u": float(r.pred_u_px), "pred_v": float(r.pred_v_px),
                "before": before[k], "after": after[k],
            })  # fmt: skip
        return out

    def export(self, picks: list, fmt: str) -> tuple[bytes, str]:
        """The located picks as a file: (bytes, media type)."""
        from boresight.io.products import to_cot, to_geojson, to_kml

        if fmt not in EXPORT_FORMATS:
            raise InputError(f"format {fmt!r}: expected one of {', '.join(EXPORT_FORMATS)}")
        if not picks:
            raise InputError("no points to export")
        table = self.picks_table(picks)
        if fmt == "csv":
            from boresight.io.targets_csv import write_table

            buf = io.StringIO()
            write_table(table, buf, True)
            return buf.getvalue().encode(), "text/csv"
        if fmt == "geojson":
            return to_geojson(table).encode(), "application/geo+json"
        if fmt == "kml":
            return to_kml(table).encode(), "application/vnd.google-earth.kml+xml"
        if fmt == "cot":
            unknown = not self.surface.height_sigma_known
            return to_cot(table, height_error_unknown=unknown).encode(), "application/xml"
        from boresight.live.outputs import LiveLog

        with tempfile.TemporaryDirectory(prefix="boresight-view-") as d:
            path = Path(d) / "points.gpkg"
            log = LiveLog(path)
            log.append(table)
            log.close()
            return path.read_bytes(), "application/geopackage+sqlite3"

    def picks_table(self, picks: list) -> pd.DataFrame:
        """The picks located again (``locate`` of their frames' rows with their pixels) as one table."""
        from boresight.pipeline.locate import locate_chunk

        parts = []
        for n, p in enumerate(picks, 1):
            t, number = self._rows_at(int(p["frame"]), [(float(p["u"]), float(p["v"]))])
            res = locate_chunk(self.job, t, number).table
            res.insert(0, "pick_id", str(p.get("id", n)))
            parts.append(res)
        table = pd.concat(parts, ignore_index=True)
        return table[[c for c in PICK_COLUMNS if c in table.columns]]

    def frame_ortho(self, frame: int, most_px: int = 1_500_000) -> tuple[bytes, list]:
        """(PNG, [[south, west], [north, east]]) of the frame orthorectified — :func:`boresight.orthorectify.ortho`
        with this surface and refraction (occlusion: hidden ground transparent), on a Web Mercator grid (what
        Leaflet stretches an image overlay on), at the image centre's ground sample distance, coarsened to at
        most *most_px* pixels."""
        from boresight.io.frames_csv import frames_from_table
        from boresight.orthorectify import default_grid, ortho

        if self.pictures is None:
            raise InputError("this source has no pictures to orthorectify")
        row, number = self.row(frame)
        frames, errors = frames_from_table(row, self.sensor, number, False, None, [])
        if errors:
            raise InputError("; ".join(str(e) for e in errors))
        rgb = self.pictures.rgb(int(frame))
        image = np.moveaxis(rgb, -1, 0) if rgb.ndim == 3 else rgb
        s = self.surface
        surf = dict(dem=s.dem, height=s.height_m if s.dem is None else None)
        if surf["dem"] is None and surf["height"] is None:
            raise InputError("--height-from: the ortho needs a DEM or a constant --height")
        atm = self.job.atmosphere
        # Web Mercator with its central meridian at the frame: the same projection up to a shift in x, so Leaflet
        # stretches it linearly between its bounds, and a frame across ±180° is one grid (not one round the Earth)
        lon0 = self.map_lon(
            self.frame_info(frame)["centre"]["lon"] or float(np.degrees(frames.lon[0]))
        )
        crs = (f"+proj=merc +a={_R_MERC} +b={_R_MERC} +lat_ts=0 +lon_0={lon0!r} +x_0=0 +y_0=0 +k=1 +units=m "
               "+nadgrids=@null +no_defs")  # fmt: skip
        grid = default_grid(self.sensor, frames, crs=crs, refraction=atm, **surf)
        n = grid.width * grid.height
        if n > most_px:
            res = max(abs(x) for x in grid.ground_resolution) * float(np.sqrt(n / most_px)) * 1.01
            grid = default_grid(
                self.sensor, frames, crs=crs, refraction=atm, resolution_m=res, **surf
            )
        o = ortho(self.sensor, frames, image, grid=grid, refraction=atm, **surf)
        data = np.moveaxis(o.data, 0, -1)
        if data.shape[2] == 1:
            data = np.repeat(data, 3, axis=2)
        alpha = np.where(o.status == 1, 255, 0).astype(np.uint8)
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.dstack([data[..., :3].astype(np.uint8), alpha]), "RGBA").save(
            buf, format="PNG"
        )
        t = grid.transform
        xs = np.array([t.c, t.c + t.a * grid.width])
        ys = np.array([t.f, t.f + t.e * grid.height])
        lons = lon0 + np.degrees(xs / _R_MERC)  # continuous: may pass 180°
        lats = np.degrees(2 * np.arctan(np.exp(ys / _R_MERC)) - np.pi / 2)
        return buf.getvalue(), [
            [float(lats.min()), float(lons.min())],
            [float(lats.max()), float(lons.max())],
        ]

    def hillshade(self) -> tuple[bytes, list] | None:
        """(PNG, [[south, west], [north, east]]) of the DEM around what the frames look at, or None."""
        if self.surface.dem is None:
            return None
        with self.lock:
            if not hasattr(self, "_hillshade"):
                from boresight.pipeline.locate import report_dem
                from boresight.report.html import hillshade_png

                dem = report_dem(self.surface.dem, centres_table(self))
                self._hillshade = hillshade_png(dem) if dem is not None else None
            return self._hillshade

    def close(self):
        if self.pictures is not None:
            self.pictures.close()


def _residuals(sensor, obs, atm) -> list:
    """Each observation's pixel residual (measured − projected of its GCP), px, under *sensor*."""
    from boresight.geolocate import project

    p = project(sensor, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, refraction=atm)
    du, dv = obs.frames.u - p.u, obs.frames.v - p.v
    return [[_finite(a), _finite(b)] for a, b in zip(du, dv)]


def _has_stonesoup() -> bool:
    from importlib.util import find_spec

    return find_spec("stonesoup") is not None


def _parameter_names():
    from boresight.parameters import BY_NAME

    return BY_NAME.keys()


def _check_pixel(u, v):
    for name, x in (("u", u), ("v", v)):
        if not (isinstance(x, (int, float)) and math.isfinite(x) and abs(x) < 1e7):
            raise InputError(f"{name}={x!r}: expected a pixel coordinate")


def _stills(pattern, n_rows):
    """``--stills``: a directory (its images sorted by name) or a glob, one image per row."""
    import glob

    from boresight.view.frames import StillFrames

    p = str(pattern)
    files = sorted(
        str(f) for f in Path(p).iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff")
    ) if os.path.isdir(p) else sorted(glob.glob(p))  # fmt: skip
    if not files:
        raise OptionError(f"{p}: no images (.png, .jpg, .tif)", "--stills")
    if len(files) != n_rows:
        raise OptionError(f"{p}: {len(files)} images for {n_rows} frames-table rows", "--stills")
    return StillFrames([("image", f) for f in files])


def _dem_bounds(dem):
    s, n, w, e = (float(np.degrees(x)) for x in dem.bounds)
    return [[s, w], [n, e]]


def centres_table(wb: Workbench, most: int = 200) -> pd.DataFrame:
    """Ground points the frames look at (the KLV's frame centres, or ours of up to *most* frames), as
    target_lat_deg / target_lon_deg columns — what the hillshade is cut around."""
    f = wb.frames
    if {"klv_frame_center_lat_deg", "klv_frame_center_lon_deg"} <= set(f.columns):
        lat = pd.to_numeric(f["klv_frame_center_lat_deg"], errors="coerce")
        lon = pd.to_numeric(f["klv_frame_center_lon_deg"], errors="coerce")
        if np.isfinite(lat).any():
            return pd.DataFrame({"target_lat_deg": lat, "target_lon_deg": lon})
    frames = sorted(wb.rows_by_frame)[:: max(1, len(wb.rows_by_frame) // most)]
    got = [wb.frame_info(k)["centre"] for k in frames]
    return pd.DataFrame(
        {"target_lat_deg": [g["lat"] for g in got], "target_lon_deg": [g["lon"] for g in got]}
    )
