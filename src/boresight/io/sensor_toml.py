"""Sensor file (TOML) reader and writer (docs/model.md §13).

Units are in the key names; the error parameters' keys come from the
registry (:mod:`boresight.parameters`).  Unknown tables or keys are errors
(a misspelt key must not silently become a default), with a suggestion.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
import tomllib
from typing import Any

import numpy as np
import tomli_w

from boresight.camera import Camera
from boresight.errors import FileFormatError, InputError
from boresight.parameters import PARAMETERS
from boresight.sensor import Noise, SensorModel

__all__ = ["read_sensor", "write_sensor", "sensor_from_dict", "sensor_to_dict"]

_DEG = math.pi / 180.0

_PARAM_KEYS = {(p.table, p.key): p for p in PARAMETERS}
_KEYS: dict[str, set[str]] = {
    "camera": {
        "width_px",
        "height_px",
        "pixel_pitch_um",
        "focal_length_mm",
        "focal_length_px",
        "principal_point_px",
        "distortion",
        "detector_mount",
    },
    "gimbal": {"type", "encoder_scale"},
    "pos": set(),
    "noise": {"position_m", "attitude_deg", "gimbal_deg", "pixel_px", "source"},
    "calibration": None,  # free-form record written by the estimator
}
for _table, _key in _PARAM_KEYS:
    _KEYS[_table].add(_key)
_REQUIRED_TABLES = ("camera",)


class _Where:
    """Names the file and key in every complaint."""

    def __init__(self, source: str):
        self.source = source

    def error(self, key: str, value: Any, expected: str) -> InputError:
        return InputError(f"{self.source}: {key}={value!r}: {expected}")


def _suggest(name: str, options) -> str:
    close = difflib.get_close_matches(name, sorted(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _numbers(where: _Where, key: str, value: Any, n: int, limit: float = 1e12) -> np.ndarray:
    if isinstance(value, (int, float)) and n == 1:
        value = [value]
    if not (
        isinstance(value, list)
        and len(value) == n
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    ):
        raise where.error(key, value, f"expected a list of {n} numbers")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise where.error(key, value, "expected finite numbers")
    if np.any(np.abs(arr) > limit):
        raise where.error(key, value, f"expected magnitudes ≤ {limit:g} (a unit mix-up?)")
    return arr


def _positive(where: _Where, key: str, value: Any, limit: float = 1e9) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not (math.isfinite(value) and value > 0)
    ):
        raise where.error(key, value, "expected a positive number")
    if value > limit:
        raise where.error(key, value, f"expected a positive number ≤ {limit:g} (a unit mix-up?)")
    return float(value)


def sensor_from_dict(doc: dict, source: str = "sensor") -> SensorModel:
    """Build a :class:`SensorModel` from a parsed sensor document (file units).

    Raises
    ------
    InputError
        Naming the source, the key and the value, for any unknown table or
        key, missing required key, wrong type or out-of-range value.
    """
    where = _Where(source)
    for table, body in doc.items():
        if table not in _KEYS:
            raise where.error(
                f"[{table}]",
                "…",
                f"unknown table; expected one of {', '.join('[' + t + ']' for t in _KEYS)}{_suggest(table, _KEYS)}",
            )
        if not isinstance(body, dict):
            raise where.error(table, body, "expected a table")
        allowed = _KEYS[table]
        if allowed is not None:
            for key in body:
                if key not in allowed:
                    raise where.error(
                        f"{table}.{key}",
                        body[key],
                        f"unknown key; expected one of {', '.join(sorted(allowed))}{_suggest(key, allowed)}",
                    )
    for table in _REQUIRED_TABLES:
        if table not in doc:
            raise where.error(f"[{table}]", None, "missing required table")

    cam = doc["camera"]
    for key in ("width_px", "height_px"):
        if key not in cam:
            raise where.error(f"camera.{key}", None, "missing required key")
        if (
            isinstance(cam[key], bool)
            or not isinstance(cam[key], int)
            or not 0 < cam[key] <= 1_000_000
        ):
            raise where.error(f"camera.{key}", cam[key], "expected a positive integer ≤ 1000000")
    dist = cam.get("distortion", {})
    if not isinstance(dist, dict):
        raise where.error("camera.distortion", dist, "expected a table { k1, k2, k3, p1, p2 }")
    for key in dist:
        if key not in ("k1", "k2", "k3", "p1", "p2"):
            raise where.error(
                f"camera.distortion.{key}",
                dist[key],
                "unknown coefficient; expected k1, k2, k3, p1, p2",
            )
    coeffs = tuple(
        float(_numbers(where, f"camera.distortion.{k}", dist.get(k, 0.0), 1, limit=1e4)[0])
        for k in ("k1", "k2", "k3", "p1", "p2")
    )
    mount = cam.get("detector_mount", {})
    if not isinstance(mount, dict) or any(k not in ("rotation_deg", "mirror") for k in mount):
        raise where.error(
            "camera.detector_mount",
            mount,
            'expected { rotation_deg = 0|90|180|270, mirror = "none"|"x"|"y" }',
        )
    rotation = mount.get("rotation_deg", 0)
    if rotation not in (0, 90, 180, 270) or isinstance(rotation, bool):
        raise where.error(
            "camera.detector_mount.rotation_deg", rotation, "expected 0, 90, 180 or 270"
        )
    mirror = mount.get("mirror", "none")
    if mirror not in ("none", "x", "y"):
        raise where.error("camera.detector_mount.mirror", mirror, 'expected "none", "x" or "y"')
    common = dict(distortion=coeffs, mount_rotation_deg=int(rotation), mount_mirror=mirror)
    if "focal_length_px" in cam:
        if "focal_length_mm" in cam:
            raise where.error(
                "camera.focal_length_px",
                cam["focal_length_px"],
                "give focal_length_px or focal_length_mm, not both",
            )
        f = cam["focal_length_px"]
        f_uv = _numbers(
            where, "camera.focal_length_px", [f, f] if isinstance(f, (int, float)) else f, 2
        )
        for x in f_uv:
            _positive(where, "camera.focal_length_px", x)
        camera = Camera(
            cam["width_px"],
            cam["height_px"],
            float(f_uv[0]),
            float(f_uv[1]),
            pixel_pitch_um=_positive(where, "camera.pixel_pitch_um", cam["pixel_pitch_um"])
            if "pixel_pitch_um" in cam
            else None,
            **common,
        )
    elif "focal_length_mm" in cam:
        if "pixel_pitch_um" not in cam:
            raise where.error(
                "camera.pixel_pitch_um", None, "missing: focal_length_mm needs pixel_pitch_um"
            )
        camera = Camera.from_focal_mm(
            cam["width_px"],
            cam["height_px"],
            _positive(where, "camera.focal_length_mm", cam["focal_length_mm"]),
            _positive(where, "camera.pixel_pitch_um", cam["pixel_pitch_um"]),
            **common,
        )
    else:
        raise where.error(
            "camera.focal_length_mm",
            None,
            "missing: give focal_length_mm (with pixel_pitch_um) or focal_length_px",
        )

    gim = doc.get("gimbal", {})
    gimbal_type = gim.get("type", "roll-pitch")
    if gimbal_type not in ("roll-pitch", "az-el", "absolute"):
        raise where.error(
            "gimbal.type", gimbal_type, 'expected "roll-pitch", "az-el" or "absolute"'
        )
    scale = _numbers(
        where, "gimbal.encoder_scale", gim.get("encoder_scale", [1.0, 1.0]), 2, limit=1e3
    )
    if np.any(np.abs(scale) < 1e-3):
        raise where.error(
            "gimbal.encoder_scale", list(scale), "expected non-zero scales (|scale| ≥ 0.001)"
        )

    values = {}
    for p in PARAMETERS:
        body = doc.get(p.table, {})
        if p.key in body:
            values[p.name] = (
                _numbers(where, f"{p.table}.{p.key}", body[p.key], p.size, p.limit) * p.to_internal
            )
    if "principal_point_px" in cam:
        # a drone/OpenCV calibration gives the principal point itself (c_x, c_y), same pixel convention
        if "principal_point_offset_px" in cam:
            raise where.error(
                "camera.principal_point_px",
                cam["principal_point_px"],
                "give principal_point_px or principal_point_offset_px, not both",
            )
        c = _numbers(where, "camera.principal_point_px", cam["principal_point_px"], 2)
        values["principal_point"] = c - np.array(camera.centre_px)

    nz = doc.get("noise", {})
    noise_defaults = Noise()
    pos_noise = _numbers(
        where, "noise.position_m", nz.get("position_m", list(noise_defaults.position_m)), 3, 1e5
    )
    att_noise = _numbers(
        where,
        "noise.attitude_deg",
        nz.get("attitude_deg", [math.degrees(x) for x in noise_defaults.attitude_rad]),
        3,
        90.0,
    )
    gim_noise = _numbers(
        where,
        "noise.gimbal_deg",
        nz.get("gimbal_deg", [math.degrees(x) for x in noise_defaults.gimbal_rad]),
        2,
        90.0,
    )
    pix_noise = _numbers(
        where, "noise.pixel_px", nz.get("pixel_px", noise_defaults.pixel_px), 1, 1e5
    )
    for key, arr in (
        ("noise.position_m", pos_noise),
        ("noise.attitude_deg", att_noise),
        ("noise.gimbal_deg", gim_noise),
        ("noise.pixel_px", pix_noise),
    ):
        if np.any(arr < 0):
            raise where.error(key, arr.tolist(), "expected non-negative 1σ values")
    source = nz.get("source", "stated") if nz else "defaults"
    if source not in ("stated", "defaults"):
        raise where.error("noise.source", source, 'expected "stated" or "defaults"')
    noise = Noise(
        tuple(pos_noise),
        tuple(att_noise * _DEG),
        tuple(gim_noise * _DEG),
        float(pix_noise[0]),
        source,
    )
    return SensorModel(
        camera,
        gimbal_type,
        (float(scale[0]), float(scale[1])),
        values,
        noise,
        doc.get("calibration"),
    )


def read_sensor(path) -> SensorModel:
    """Read a sensor TOML file.

    Raises
    ------
    FileFormatError
        The file is empty or not TOML.
    InputError
        A key or value is wrong (message names file, key and value).
    OSError
        The file cannot be read.
    """
    from boresight.io.remote import is_url, read_bytes

    path = path if is_url(path) else Path(path)
    raw = read_bytes(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise FileFormatError(
            f"{path}: not UTF-8 text (line {line}, byte {exc.start}: {raw[exc.start : exc.start + 1]!r}); "
            f"a sensor TOML file must be UTF-8"
        ) from None
    if not text.strip():
        raise FileFormatError(
            f"{path}: file is empty: expected a sensor TOML file with a [camera] table"
        )
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{path}: not a valid TOML file: {exc}") from None
    return sensor_from_dict(doc, source=str(path))


def _clean(x: float) -> float:
    # 12 significant digits: file values are degrees, px, m, ppm — far below any physical tolerance
    return float(f"{x:.12g}")


def sensor_to_dict(sensor: SensorModel) -> dict:
    """The sensor model as a TOML-ready document in file units (inverse of :func:`sensor_from_dict`)."""
    cam = sensor.camera
    camera: dict[str, Any] = {"width_px": int(cam.width_px), "height_px": int(cam.height_px)}
    if (
        cam.focal_length_mm is not None
        and cam.pixel_pitch_um is not None
        and cam.f_u_px == cam.f_v_px
    ):
        camera["pixel_pitch_um"] = cam.pixel_pitch_um
        camera["focal_length_mm"] = cam.focal_length_mm
    else:
        if cam.pixel_pitch_um is not None:
            camera["pixel_pitch_um"] = cam.pixel_pitch_um
        camera["focal_length_px"] = [cam.f_u_px, cam.f_v_px]
    if any(cam.distortion):
        camera["distortion"] = dict(zip(("k1", "k2", "k3", "p1", "p2"), cam.distortion))
    if cam.mount_rotation_deg or cam.mount_mirror != "none":
        camera["detector_mount"] = {
            "rotation_deg": cam.mount_rotation_deg,
            "mirror": cam.mount_mirror,
        }
    doc: dict[str, Any] = {"camera": camera, "gimbal": {"type": sensor.gimbal_type}, "pos": {}}
    if sensor.encoder_scale != (1.0, 1.0):
        doc["gimbal"]["encoder_scale"] = list(sensor.encoder_scale)
    for p in PARAMETERS:
        if p.name == "time_offset":
            if (
                sensor.value(p.name)[0] != 0.0
            ):  # written only where set: files without it stay as they were
                doc[p.table][p.key] = _clean(float(sensor.value(p.name)[0]))
            continue
        doc[p.table][p.key] = [_clean(x / p.to_internal) for x in sensor.value(p.name)]
    n = sensor.noise
    doc["noise"] = {
        "position_m": [_clean(x) for x in n.position_m],
        "attitude_deg": [_clean(math.degrees(x)) for x in n.attitude_rad],
        "gimbal_deg": [_clean(math.degrees(x)) for x in n.gimbal_rad],
        "pixel_px": _clean(n.pixel_px),
    }
    if n.source == "defaults":  # files of stated figures stay as they were
        doc["noise"]["source"] = "defaults"
    if sensor.calibration:
        doc["calibration"] = dict(sensor.calibration)
    return doc


def _inline_short_arrays(text: str, width: int = 100) -> str:
    """``key = [\n    1.0,\n    2.0,\n]`` → ``key = [1.0, 2.0]`` where the items are plain values and the line
    fits in *width* columns: how a person writes ``lever_arm_m = [0.4, 0.2, -1.5]``.  Arrays of arrays (the
    calibration covariance) keep one inner array per line."""
    import re

    item = r"[^\[\]\n]+"
    pattern = re.compile(
        rf"^(?P<indent>[ ]*)(?P<head>(?:\S.*= )?)\[\n(?P<items>(?:[ ]+{item},\n)+)(?P=indent)\](?P<tail>,?)$",
        re.M,
    )

    def join(m):
        values = [x.strip().rstrip(",") for x in m.group("items").splitlines()]
        line = f"{m.group('indent')}{m.group('head')}[{', '.join(values)}]{m.group('tail')}"
        return line if len(line) <= width else m.group(0)

    return pattern.sub(join, text)


def write_sensor(sensor: SensorModel, path) -> None:
    """Write a sensor TOML file that :func:`read_sensor` reads back to the same model."""
    if not isinstance(sensor, SensorModel):
        if isinstance(path, SensorModel):
            raise TypeError("write_sensor(sensor, path): the sensor comes first, then the path")
        raise TypeError(f"write_sensor: sensor={sensor!r} is not a SensorModel")
    header = "# boresight sensor file (docs/model.md §13). Angles in degrees, lengths in metres, pixels in px.\n"
    if sensor.noise.source == "defaults":
        header += (
            '# [noise] holds boresight\'s default figures, not measured for this camera (source = "defaults"):\n'
            "# every CE90/LE90 located with this file rests on them. Put your system's 1σ figures there and\n"
            "# remove the source line.\n"
        )
    from boresight.io.atomic import write_text_atomic

    write_text_atomic(path, header + _inline_short_arrays(tomli_w.dumps(sensor_to_dict(sensor))))
