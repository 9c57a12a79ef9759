"""Value objects: the sensor model (fixed per installation) and frames (per-image measurements).

Both are immutable.  Internal units: radians, metres, pixels.  Conversion
from files (degrees, mm, µm, ppm) happens in :mod:`boresight.io`, and the
convenience constructors that take degrees say so in their names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
import math

import numpy as np

from boresight.camera import Camera
from boresight.errors import InputError, shape_error
from boresight.parameters import BY_NAME, PARAMETERS, parameter

__all__ = ["GIMBAL_TYPES", "Camera", "Noise", "SensorModel", "Frames"]

#: Gimbal conventions (docs/model.md §2).  ``absolute``: the frames carry the
#: camera's own yaw/pitch/roll in NED (drone metadata); it is the az-el chain
#: with the gimbal at zero, so the camera's X axis is its line of sight.
GIMBAL_TYPES = ("roll-pitch", "az-el", "absolute")


@dataclass(frozen=True)
class Noise:
    """1σ measurement noise (docs/model.md §8), internal units (m, rad, px)."""

    position_m: tuple[float, float, float] = (0.1, 0.1, 0.2)
    attitude_rad: tuple[float, float, float] = tuple(math.radians(x) for x in (0.008, 0.005, 0.005))
    gimbal_rad: tuple[float, float] = (math.radians(0.002), math.radians(0.002))
    pixel_px: float = 0.5
    #: where the figures come from: "stated" (a sensor file's own [noise], a caller's) or "defaults"
    #: (boresight's figures, nobody's measurement: a sensor derived from KLV, a file without [noise]) — every
    #: CE90/LE90 then rests on numbers nobody chose, and the front-ends say so
    source: str = "stated"


def _zeros_for_all() -> dict[str, np.ndarray]:
    return {p.name: np.zeros(p.size) for p in PARAMETERS}


@dataclass(frozen=True)
class SensorModel:
    """Everything fixed for one installation: camera, gimbal type, error parameters, noise.

    Attributes
    ----------
    camera : Camera
    gimbal_type : str
        ``roll-pitch``, ``az-el`` or ``absolute`` (docs/model.md §2).
    encoder_scale : tuple of 2 floats
        Per-axis encoder scale in ``angle = scale·raw + offset`` (2 for a scan mirror).
    values : mapping of str to ndarray
        Error-parameter values, internal units, one entry per registry name
        (:mod:`boresight.parameters`); missing names are zero.
    noise : Noise
    calibration : mapping or None
        The ``[calibration]`` record of an estimate, if this model came from one.
    """

    camera: Camera
    gimbal_type: str = "roll-pitch"
    encoder_scale: tuple[float, float] = (1.0, 1.0)
    values: Mapping[str, np.ndarray] = field(default_factory=_zeros_for_all)
    noise: Noise = field(default_factory=Noise)
    calibration: Mapping | None = None

    def __post_init__(self):
        if self.gimbal_type not in GIMBAL_TYPES:
            raise InputError(
                f"gimbal.type={self.gimbal_type!r}: expected one of {', '.join(GIMBAL_TYPES)}"
            )
        full = _zeros_for_all()
        for name, value in dict(self.values).items():
            p = parameter(name)
            arr = np.array(value, dtype=float).reshape(-1)
            if arr.shape != (p.size,):
                raise InputError(f"{p.table}.{p.key}={list(arr)!r}: expected {p.size} numbers")
            if not np.all(np.isfinite(arr)):
                raise InputError(f"{p.table}.{p.key}={list(arr)!r}: expected finite numbers")
            arr.setflags(write=False)
            full[name] = arr
        for arr in full.values():
            arr.setflags(write=False)
        object.__setattr__(self, "values", full)

    def value(self, name: str) -> np.ndarray:
        """Internal-unit value of one registry parameter."""
        return self.values[parameter(name).name]

    def with_values(self, **updates) -> SensorModel:
        """A copy with some parameter values replaced (internal units)."""
        merged = dict(self.values)
        for name, value in updates.items():
            merged[parameter(name).name] = value
        return replace(self, values=merged)

    def with_values_deg(self, **updates) -> SensorModel:
        """A copy with some parameter values replaced, given in file units (deg, px, m, ppm)."""
        return self.with_values(
            **{k: np.asarray(v, float) * BY_NAME[k].to_internal for k, v in updates.items()}
        )


def _as_1d(name: str, value, n: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise shape_error(name, "(N,)", arr.shape)
    if n is not None and arr.shape[0] not in (1, n):
        raise shape_error(name, f"({n},) or (1,)", arr.shape)
    return arr


_FRAME_FIELDS = ("lat", "lon", "h", "yaw", "pitch", "roll", "gimbal", "u", "v", "f_u", "f_v")


def _row_count(frames) -> int:
    """The number of rows of a :class:`Frames`' arrays (the longest; the others have one row)."""
    sizes = [
        np.size(getattr(frames, k)) for k in ("lat", "lon", "h", "yaw", "pitch", "roll", "u", "v")
    ]
    g = np.asarray(frames.gimbal)
    sizes.append(g.shape[0] if g.ndim == 2 else 1)
    return max(sizes)


@dataclass(frozen=True)
class Frames:
    """Per-row measurements: POS position and attitude, gimbal angles, pixel, optional zoom.

    One row is one pixel to locate (docs/model.md §13); rows of the same image
    repeat the pose.  Arrays of shape (N,) (or (1,), broadcast against the
    others); internal units.  Values are not range-checked here: a bad row
    gets status ``invalid_input`` from the chain, it does not raise.

    Attributes
    ----------
    lat, lon, h : ndarray
        POS antenna position: geodetic latitude/longitude (rad), ellipsoidal height (m).
    yaw, pitch, roll : ndarray
        Attitude of the IMU body in NED (rad), or of the camera itself for gimbal type ``absolute``.
    gimbal : ndarray, shape (N, 3)
        (α, β, 0) for roll-pitch, (az, el, ρ) for az-el, zeros for absolute; raw
        encoder angles before the encoder map (rad).
    u, v : ndarray
        Pixel (column, row), 0-based.
    f_u, f_v : ndarray
        Per-row focal length in pixels (zoom), NaN where the sensor file's applies.
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    gimbal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    f_u: np.ndarray | None = None
    f_v: np.ndarray | None = None

    def __post_init__(self):
        n = _row_count(self)
        for name in ("lat", "lon", "h", "yaw", "pitch", "roll", "u", "v"):
            object.__setattr__(self, name, _as_1d(name, getattr(self, name), n))
        g = np.asarray(self.gimbal, dtype=float)
        if g.ndim == 1 and g.shape[0] in (2, 3):
            g = g.reshape(1, -1)
        if g.ndim != 2 or g.shape[1] not in (2, 3) or g.shape[0] not in (1, n):
            raise shape_error("gimbal", f"({n}, 3) or ({n}, 2)", g.shape)
        if g.shape[1] == 2:
            g = np.concatenate([g, np.zeros((g.shape[0], 1))], axis=1)
        object.__setattr__(self, "gimbal", g)
        for name in ("f_u", "f_v"):
            value = getattr(self, name)
            object.__setattr__(self, name, None if value is None else _as_1d(name, value, n))
        # the row count, once: every array is 1-D (N,) or (1,) now, and a shape never changes in place
        object.__setattr__(self, "_rows", _row_count(self))

    def __len__(self) -> int:
        return self._rows

    @classmethod
    def from_degrees(
        cls,
        lat_deg,
        lon_deg,
        h_m,
        yaw_deg,
        pitch_deg,
        roll_deg,
        gimbal_deg,
        u_px,
        v_px,
        f_u_px=None,
        f_v_px=None,
    ) -> Frames:
        """Build frames from degrees (files' units): the usual entry point for API users.

        ``gimbal_deg`` is (..., 2) = (α, β) for roll-pitch, (..., 3) = (az, el, ρ) for az-el,
        and zeros for absolute camera attitude.
        """
        r = np.radians
        return cls(
            r(lat_deg),
            r(lon_deg),
            h_m,
            r(yaw_deg),
            r(pitch_deg),
            r(roll_deg),
            r(np.asarray(gimbal_deg, dtype=float)),
            u_px,
            v_px,
            f_u_px,
            f_v_px,
        )

    def with_pixels(self, u, v) -> Frames:
        """The same pose(s) with other pixels (one pose broadcasts against many pixels)."""
        return replace(self, u=np.asarray(u, dtype=float), v=np.asarray(v, dtype=float))

    def take(self, index) -> Frames:
        """Rows by index (boolean mask or integer array), broadcast rows kept as they are."""
        n = len(self)

        def pick(a):
            if a is None:
                return None
            a = np.asarray(a)
            return a[index] if a.shape[0] == n and n != 1 else a

        values = [pick(getattr(self, k)) for k in _FRAME_FIELDS]
        index = np.asarray(index)
        rows = int(index.sum()) if index.dtype == bool else index.size
        if n > 1 and index.ndim == 1 and rows > 0:
            # rows of valid arrays are valid arrays: (rows,) or the (1,) kept, gimbal (rows, 3) or (1, 3)
            return Frames._checked_already(values, rows)
        return Frames(*values)

    @classmethod
    def _checked_already(cls, values, rows: int) -> Frames:
        """A Frames of arrays already in the shapes :meth:`__post_init__` gives (float, (rows,) or (1,),
        gimbal (rows, 3) or (1, 3)), without checking them again (a live packet takes rows a few times)."""
        out = object.__new__(cls)
        for k, a in zip(_FRAME_FIELDS, values):
            object.__setattr__(out, k, a)
        object.__setattr__(out, "_rows", rows)
        return out


def concat_frames(parts) -> Frames:
    """One :class:`Frames` from row-wise parts (e.g. the chunks of a streamed file), in order.

    A per-row zoom (``f_u``/``f_v``) given in some parts only is NaN — "the sensor file's" — in the others.

    >>> a = Frames.from_degrees([1.0], [2.0], [3.0], 0, 0, 0, [[0, 0, 0]], [0.0], [0.0])
    >>> b = Frames.from_degrees([4.0, 5.0], 2.0, 3.0, 0, 0, 0, [[0, 0, 0]] * 2, [1.0, 2.0], [1.0, 2.0], f_u_px=[9.0, 9.0])
    >>> c = concat_frames([a, b])
    >>> len(c), c.f_u.tolist()[1:], bool(np.isnan(c.f_u[0]))
    (3, [9.0, 9.0], True)
    """
    parts = list(parts)
    if len(parts) == 1:
        return parts[0]
    sizes = [len(p) for p in parts]

    def column(k):
        values = [getattr(p, k) for p in parts]
        if all(v is None for v in values):
            return None
        out = []
        for v, n in zip(values, sizes):
            if v is None:
                out.append(np.full(n, np.nan))
            else:
                a = np.asarray(v, dtype=float)
                out.append(
                    np.broadcast_to(a, (n,) + a.shape[1:])
                    if a.ndim and a.shape[0] != n
                    else np.broadcast_to(a, (n,) + (() if k != "gimbal" else (3,)))
                    if a.ndim == 0
                    else a
                )
        return np.concatenate(out)

    return Frames(*(column(k) for k in _FRAME_FIELDS))
