"""Frames / observations CSV (docs/model.md §13): streamed in chunks, validated per row.

Every column is read as text, so the columns a user added pass through to
the output byte for byte.  The required columns are checked once, at the
header: a missing or misspelt column, or a unit this reader does not know
(``yaw_rad``, ``h_ft``), is an :class:`~boresight.errors.InputError` naming the
file and the column.  A bad *value* only invalidates its row: it becomes a
:class:`RowError` ("row N: field=value: what was expected") and the row's
measurements are NaN, which the chain turns into status ``invalid_input``.

Rows are numbered from 1 for the first data row (the header is row 0).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
import difflib
import math
from typing import TYPE_CHECKING

import numpy as np

from boresight.errors import InputError
from boresight.io.columns import column_array, column_numpy
from boresight.io.csv_blocks import DEFAULT_CHUNK_ROWS, RowError, read_csv_chunks, text_errors
from boresight.sensor import Frames, SensorModel

# pandas and Arrow are imported where text cells are parsed (boresight.io.plain_csv: a small plain file is
# read without them)
if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "RowError",
    "Field",
    "frame_fields",
    "check_header",
    "read_csv_chunks",
    "read_frames_csv",
    "frames_from_table",
    "numeric_column",
    "height_column",
    "klv_rows",
    "text_errors",
    "DEFAULT_CHUNK_ROWS",
]

#: units this reader understands, by suffix; anything else after a known
#: base name (``yaw_rad``) is reported as an unknown unit
_KNOWN_UNITS = {"deg", "m", "px", "msl_m"}


@dataclass(frozen=True)
class Field:
    """A numeric column with its legal closed range (file units)."""

    name: str
    lo: float = -math.inf
    hi: float = math.inf
    positive: bool = False

    @property
    def base(self) -> str:
        for unit in sorted(_KNOWN_UNITS, key=len, reverse=True):
            if self.name.endswith("_" + unit):
                return self.name[: -len(unit) - 1]
        return self.name

    def expected(self) -> str:
        if self.positive:
            return "expected a positive number"
        if math.isinf(self.lo) and math.isinf(self.hi):
            return "expected a finite number"
        return f"expected a number in [{self.lo:g}, {self.hi:g}]"


LAT = Field("lat_deg", -90, 90)
LON = Field("lon_deg", -180, 360)
H = Field("h_m", -12_000, 10_000_000)
H_MSL = Field("h_msl_m", -12_000, 10_000_000)
YAW = Field("yaw_deg", -360, 360)
PITCH = Field("pitch_deg", -90, 90)
ROLL = Field("roll_deg", -180, 180)
CAM_YAW = Field("cam_yaw_deg", -360, 360)
CAM_PITCH = Field("cam_pitch_deg", -90, 90)
CAM_ROLL = Field("cam_roll_deg", -180, 180)
ALPHA = Field("alpha_deg", -180, 180)
BETA = Field("beta_deg", -180, 180)
AZ = Field("az_deg", -360, 360)
EL = Field("el_deg", -180, 180)
SROLL = Field("sroll_deg", -360, 360)  # ST 0601 tag 20 is 0…360°
HFOV = Field("hfov_deg", 1e-9, 179.999)
VFOV = Field("vfov_deg", 1e-9, 179.999)
F_U = Field("f_u_px", positive=True)
F_V = Field("f_v_px", positive=True)


def frame_fields(sensor: SensorModel, need_pixel: bool = True) -> tuple[list[Field], list[Field]]:
    """(required, optional) numeric fields of a frames file for this sensor's gimbal type."""
    if sensor.gimbal_type == "absolute":
        attitude = [CAM_YAW, CAM_PITCH, CAM_ROLL]
        gimbal: list[Field] = []
        optional: list[Field] = []
    elif sensor.gimbal_type == "az-el":
        attitude = [YAW, PITCH, ROLL]
        gimbal = [AZ, EL]
        optional = [SROLL]
    else:
        attitude = [YAW, PITCH, ROLL]
        gimbal = [ALPHA, BETA]
        optional = []
    # pixels: anywhere within ten image sizes of the image (extrapolated rays are legitimate; 1e300 is not)
    w, h = sensor.camera.width_px, sensor.camera.height_px
    pixel = [Field("u_px", -10.0 * w, 11.0 * w), Field("v_px", -10.0 * h, 11.0 * h)]
    required = [LAT, LON] + attitude + gimbal + (pixel if need_pixel else [])
    return required, optional + [HFOV, VFOV, F_U, F_V]


#: what people call these columns (lower case), for the "misspelt?" hint
_SYNONYMS = {
    "lat_deg": ("latitude", "lat", "latitude_deg", "sensor_lat_deg"),
    "lon_deg": ("longitude", "lon", "lng", "long", "longitude_deg", "sensor_lon_deg"),
    "h_m": ("height", "alt", "altitude", "elevation", "h", "hae", "alt_m", "height_m"),
    "yaw_deg": ("yaw", "heading", "heading_deg"),
    "pitch_deg": ("pitch",),
    "roll_deg": ("roll",),
    "u_px": ("u", "x", "col", "column", "x_px"),
    "v_px": ("v", "y", "row", "y_px"),
}


def _edits(a: str, b: str) -> int:
    """Levenshtein distance (insertions, deletions, substitutions)."""
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def closest_column(name: str, columns) -> str | None:
    """The column a user probably meant by *name*: the same name in another case (``Yaw_Deg``), a usual
    synonym (``latitude`` → ``lat_deg``), or one within two edits or a close match, compared in lower case.

    >>> closest_column("yaw_deg", ["Yaw_Deg", "x"]), closest_column("lat_deg", ["latitude"])
    ('Yaw_Deg', 'latitude')
    """
    cols = [str(c) for c in columns]
    low = {c.lower(): c for c in cols}
    if name.lower() in low:
        return low[name.lower()]
    for syn in _SYNONYMS.get(name, ()):
        if syn in low:
            return low[syn]
    near = [c for c in cols if _edits(name.lower(), c.lower()) <= 2]
    if near:
        return min(near, key=lambda c: _edits(name.lower(), c.lower()))
    close = difflib.get_close_matches(name.lower(), list(low), n=1, cutoff=0.75)
    return low[close[0]] if close else None


def check_header(
    columns, required: list[Field], source: str, height_alternatives=(H, H_MSL)
) -> None:
    """Raise :class:`InputError` for a missing, misspelt or unknown-unit column."""
    cols = list(columns)
    present = set(cols)
    need = list(required)
    if height_alternatives:
        # ellipsoidal heights, or orthometric (MSL) ones that a geoid converts (h = H + N)
        if not (
            height_alternatives[0].name not in present and height_alternatives[1].name in present
        ):
            need.append(height_alternatives[0])
    for f in need:
        if f.name in present:
            continue
        for col in cols:
            unit = col[len(f.base) + 1 :] if col.startswith(f.base + "_") else None
            if unit and unit not in _KNOWN_UNITS:
                raise InputError(
                    f"{source}: column {col!r}: unit {unit!r} is not known here; expected column {f.name!r}"
                )
        # another gimbal's angles, not a misspelling: said as such
        gimbals = {
            "alpha_deg": ("roll-pitch", ("az_deg", "el_deg"), "az-el"),
            "beta_deg": ("roll-pitch", ("az_deg", "el_deg"), "az-el"),
            "az_deg": ("az-el", ("alpha_deg", "beta_deg"), "roll-pitch"),
            "el_deg": ("az-el", ("alpha_deg", "beta_deg"), "roll-pitch"),
        }
        if f.name in gimbals and all(c in present for c in gimbals[f.name][1]):
            mine, theirs, kind = gimbals[f.name]
            raise InputError(
                f"{source}: the sensor's gimbal is {mine} (columns {f.name!r} …) but these frames carry "
                f"{kind} angles ({', '.join(theirs)}): give a sensor file of the frames' gimbal (`[gimbal] "
                f'type = "{kind}"`; `boresight klv --sensor-out` writes one for KLV frames)'
            )
        close = closest_column(f.name, cols)
        hint = f" (found {close!r}: misspelt?)" if close else ""
        raise InputError(
            f"{source}: missing required column {f.name!r}{hint}; columns found: {', '.join(cols) or '(none)'}"
        )


def numeric_column(
    table: pd.DataFrame, f: Field, first_row: int, errors: list[RowError], required: bool = True
) -> np.ndarray:
    """Parse one text column to float, recording a :class:`RowError` for each bad cell.

    Empty cells of an optional column are NaN (not given); of a required column, an error.
    """
    n = len(table)
    if f.name not in table.columns:
        return np.full(n, np.nan)
    cells = column_array(
        table, f.name
    )  # the frame's own array (no Series: a live packet reads ~20)
    numeric = (
        cells.dtype.kind in "fiuc"  # a numpy array's kinds, answered without pandas' dtype checks
        if isinstance(cells, np.ndarray)
        else _numeric_dtype(cells.dtype)
    )
    # a copy, as to_numpy(na_value=…) gives: the frame's array is never handed on
    values = (
        np.array(column_numpy(table, f.name, float)) if numeric else _parse_floats(table[f.name])
    )
    # (an ordered comparison with NaN is False without a floating-point warning in numpy)
    if f.positive:
        bad = ~(values > 0)
    else:
        bad = ~((values >= f.lo) & (values <= f.hi))
    if bad.any():
        idx = np.flatnonzero(bad)
        raw = table[f.name].iloc[idx]
        if numeric:  # a typed (Parquet) column: a missing value is a null
            empty = raw.isna().to_numpy()
            raw = raw.astype(str)
        else:
            empty = (raw.str.strip() == "").to_numpy()  # only the few bad cells are looked at again
        if not required:
            idx, raw, empty = idx[~empty], raw[~empty], empty[~empty]
        for i, cell, is_empty in zip(idx, raw, empty):
            errors.append(
                RowError(
                    first_row + int(i), f.name, cell, "missing value" if is_empty else f.expected()
                )
            )
        values = values.copy()
        values[bad] = np.nan
    return values


def _numeric_dtype(dtype) -> bool:
    import pandas as pd

    return pd.api.types.is_numeric_dtype(dtype) and not pd.api.types.is_bool_dtype(dtype)


def _parse_floats(text: pd.Series) -> np.ndarray:
    """Text cells → float64, NaN where a cell is not a number.  Arrow's correctly rounded parser when every
    cell parses (far faster than ``pd.to_numeric``: docs/performance.md), else ``pd.to_numeric(errors="coerce")``."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.compute as pc

    try:
        return pc.cast(pa.array(text, type=pa.string(), from_pandas=True), pa.float64()).to_numpy(
            zero_copy_only=False
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)


#: When a row gives both an ellipsoidal and an orthometric height, they must agree within this (m) through the
#: geoid: EGM96 and EGM2008 differ by up to a few metres in high mountains, blunders by tens or hundreds.
HEIGHT_AGREEMENT_M = 2.0


def height_column(
    table: pd.DataFrame,
    ellipsoidal: Field,
    orthometric: Field,
    lat_deg,
    lon_deg,
    first_row: int,
    errors: list[RowError],
    geoid=None,
) -> np.ndarray:
    """Ellipsoidal heights from the ``*_h_m`` column, or from ``*_h_msl_m`` through the geoid (h = H + N).

    N is taken at the row's own (lat, lon) — the point the height belongs to.  *geoid* defaults to the
    shipped EGM96; a point outside a regional geoid grid is a row error.  When both columns are given, the
    ellipsoidal one is used and a row where they disagree by more than :data:`HEIGHT_AGREEMENT_M` is an error.
    """
    has_h, has_msl = ellipsoidal.name in table.columns, orthometric.name in table.columns
    if not has_msl:
        return numeric_column(table, ellipsoidal, first_row, errors)
    from boresight.geodesy.geoid import egm96

    geoid = geoid or egm96()
    h_msl = numeric_column(table, orthometric, first_row, errors, required=not has_h)
    with np.errstate(invalid="ignore"):
        from_msl = geoid.ellipsoidal(np.radians(lat_deg), np.radians(lon_deg), h_msl)
    if has_h:
        h = numeric_column(table, ellipsoidal, first_row, errors)
        with np.errstate(invalid="ignore"):
            disagree = (
                np.isfinite(h) & np.isfinite(from_msl) & (np.abs(h - from_msl) > HEIGHT_AGREEMENT_M)
            )
        for i in np.flatnonzero(disagree):
            errors.append(
                RowError(
                    first_row + int(i),
                    ellipsoidal.name,
                    table[ellipsoidal.name].iat[i],
                    f"disagrees with {orthometric.name}={table[orthometric.name].iat[i]} + N "
                    f"({geoid.name}: {from_msl[i] - h_msl[i]:.2f} m) = {from_msl[i]:.2f} m by "
                    f"{abs(h[i] - from_msl[i]):.2f} m (> {HEIGHT_AGREEMENT_M:g} m)",
                )
            )
        return np.where(disagree, np.nan, h)
    off_grid = (
        np.isfinite(h_msl) & np.isfinite(lat_deg) & np.isfinite(lon_deg) & ~np.isfinite(from_msl)
    )
    for i in np.flatnonzero(off_grid):
        errors.append(
            RowError(
                first_row + int(i),
                orthometric.name,
                table[orthometric.name].iat[i],
                f"a position inside the geoid grid {geoid.name}",
            )
        )
    return from_msl


def klv_rows(table: pd.DataFrame, first_row: int):
    """(klv_gap mask, row errors) from a ``klv_status`` column (``boresight klv`` output): ``klv_gap`` rows have
    no pose by design; any other non-``ok`` status is a row error naming the ``klv_problem``."""
    n = len(table)
    if "klv_status" not in table.columns:
        return np.zeros(n, dtype=bool), []
    import pandas as pd

    cells = column_array(table, "klv_status")
    if pd.api.types.is_string_dtype(cells.dtype) and bool(
        (column_numpy(table, "klv_status", object) == "ok").all()
    ):
        return np.zeros(n, dtype=bool), []  # every pose usable (a live packet): nothing to say
    status = table["klv_status"].astype(str).str.strip().to_numpy(dtype=object)
    gap = status == "klv_gap"
    problem = (
        table["klv_problem"].astype(str).to_numpy(dtype=object)
        if "klv_problem" in table.columns
        else None
    )
    errors = []
    for i in np.flatnonzero(~gap & (status != "ok") & (status != "")):
        why = problem[i] if problem is not None and problem[i] else "a usable KLV pose"
        errors.append(RowError(first_row + int(i), "klv_status", status[i], why))
    return gap, errors


def frames_from_table(
    table: pd.DataFrame,
    sensor: SensorModel,
    first_row: int,
    need_pixel: bool = True,
    geoid=None,
    extra_errors=(),
) -> tuple[Frames, list[RowError]]:
    """Text table → :class:`Frames` (internal units) and the row errors found.

    The header must already have passed :func:`check_header`.  ``h_msl_m`` heights are converted to
    ellipsoidal ones with *geoid* (default EGM96).  *extra_errors* (found before, e.g. a row time outside
    the trajectory) make their rows invalid too.
    """
    errors: list[RowError] = text_errors(table, first_row) + list(extra_errors)
    gap, klv_errors = klv_rows(table, first_row)
    required, optional = frame_fields(sensor, need_pixel)
    val = {f.name: numeric_column(table, f, first_row, errors) for f in required}
    val["h_m"] = height_column(
        table, H, H_MSL, val["lat_deg"], val["lon_deg"], first_row, errors, geoid
    )
    opt = {f.name: numeric_column(table, f, first_row, errors, required=False) for f in optional}
    warn_if_radians(val)
    n = len(table)
    r = np.radians
    if sensor.gimbal_type == "absolute":
        yaw, pitch, roll = (val[k] for k in ("cam_yaw_deg", "cam_pitch_deg", "cam_roll_deg"))
        gimbal = np.zeros((n, 3))
    else:
        yaw, pitch, roll = (val[k] for k in ("yaw_deg", "pitch_deg", "roll_deg"))
        if sensor.gimbal_type == "az-el":
            gimbal = np.stack(
                [val["az_deg"], val["el_deg"], np.nan_to_num(opt["sroll_deg"], nan=0.0)], axis=1
            )
        else:
            gimbal = np.stack([val["alpha_deg"], val["beta_deg"], np.zeros(n)], axis=1)
    cam = sensor.camera
    f_u = opt["f_u_px"].copy()
    f_v = opt["f_v_px"].copy()
    hf = ~np.isnan(opt["hfov_deg"])
    f_u[hf] = (cam.width_px / 2.0) / np.tan(r(opt["hfov_deg"][hf]) / 2.0)
    vf = ~np.isnan(opt["vfov_deg"])
    f_v[vf] = (cam.height_px / 2.0) / np.tan(r(opt["vfov_deg"][vf]) / 2.0)
    u = val["u_px"] if need_pixel else np.zeros(n)
    v = val["v_px"] if need_pixel else np.zeros(n)
    # a KLV gap row has no pose by design (status klv_gap, not an error); a flagged KLV row is one error
    if gap.any() or klv_errors:
        flagged = gap.copy()
        flagged[[e.row - first_row for e in klv_errors]] = True
        errors = [e for e in errors if not flagged[e.row - first_row]] + klv_errors
    # a row with any bad value is invalid as a whole: NaN its position so the chain flags it
    bad_rows = gap.copy()
    for e in errors:
        bad_rows[e.row - first_row] = True
    lat = np.where(bad_rows, np.nan, r(val["lat_deg"]))
    frames = Frames(
        lat,
        r(val["lon_deg"]),
        val["h_m"],
        r(yaw),
        r(pitch),
        r(roll),
        r(gimbal),
        u,
        v,
        f_u if np.any(~np.isnan(f_u)) else None,
        f_v if np.any(~np.isnan(f_v)) else None,
    )
    errors.sort(key=lambda e: e.row)
    return frames, errors


def warn_if_radians(columns: dict) -> None:
    """One warning when every ``*_deg`` column (position, attitude, gimbal) holds values within ±2π only (a
    heading in radians runs to 2π) — radians where degrees are expected (a pose at 0.59° N, 1.88° E looking
    1.2° off nadir is possible, but not likely)."""
    deg = [np.asarray(v, dtype=float) for k, v in columns.items() if k.endswith("_deg")]
    vals = np.concatenate([d[np.isfinite(d)] for d in deg]) if deg else np.array([])
    if vals.size and np.all(np.abs(vals) <= 2 * np.pi) and np.any(np.abs(vals) > 1e-6):
        import warnings

        from boresight.errors import BoresightWarning

        warnings.warn(
            "every *_deg column ("
            + ", ".join(k for k in columns if k.endswith("_deg"))
            + ") lies within "
            "±2π: are these radians? The columns are read as degrees",
            BoresightWarning,
            stacklevel=3,
        )


def read_frames_csv(
    source,
    sensor: SensorModel,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    need_pixel: bool = True,
    name: str | None = None,
    geoid=None,
    poses=None,
) -> Iterator[tuple[pd.DataFrame, Frames, list[RowError], int]]:
    """Stream a frames CSV: yields (text table, Frames, row errors, first row number) per chunk.

    Memory is bounded by *chunk_rows* (≈ 3 KB a row, measured), whatever the file size.  *poses*
    (:class:`boresight.io.trajectory_csv.TrajectoryPoses`): each row's pose is the trajectory at its ``time``
    + time offset (the pose columns are then not needed, and ignored); the chunk's ``attrs["time_s"]`` holds
    the rows' times (s since the epoch).

    Raises
    ------
    InputError
        Header problems (missing/misspelt column, unknown unit, MSL heights without a geoid).
    FileFormatError
        Empty or malformed CSV.
    """
    label = name or str(getattr(source, "name", source))
    required, heights = pose_header(sensor, need_pixel, poses)

    def on_header(names):
        check_header(names, required, label, heights)
        if poses is not None:
            poses.check_header(names, label)

    for table, first in table_chunks(source, chunk_rows, label, on_header):
        pre: list[RowError] = []
        if poses is not None:
            attrs = dict(table.attrs)
            table, pre, times = poses.fill(table, first, sensor, label)
            table.attrs.update(attrs, time_s=times)
        frames, errors = frames_from_table(table, sensor, first, need_pixel, geoid, pre)
        yield table, frames, errors, first


def table_chunks(source, chunk_rows, label, on_header):
    """Text chunks of a CSV source (path or stream), or typed chunks of a Parquet path (boresight.io.tables)."""
    from pathlib import Path

    from boresight.io.remote import is_url
    from boresight.io.tables import is_parquet, read_chunks

    if isinstance(source, (str, Path)) and (is_parquet(source) or is_url(source)):
        return read_chunks(source, chunk_rows, label, on_header)  # (a URL: opened through fsspec)
    return read_csv_chunks(source, chunk_rows, label, on_header=on_header)


def pose_header(sensor: SensorModel, need_pixel: bool, poses=None):
    """(required fields, height alternatives) of a frames header; with a trajectory the pose comes from it."""
    required, _ = frame_fields(sensor, need_pixel)
    if poses is None:
        return required, (H, H_MSL)
    drop = {f.name for f in poses.pose_fields(sensor)}
    return [f for f in required if f.name not in drop], ()
