"""Frames / observations CSV (MODEL.md §13): streamed in chunks, validated per row.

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
import io
import math
import re

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from boresight.errors import FileFormatError, InputError
from boresight.sensor import Frames, SensorModel

__all__ = [
    "RowError",
    "Field",
    "frame_fields",
    "check_header",
    "read_csv_chunks",
    "read_frames_csv",
    "read_observations_csv",
    "frames_from_table",
    "numeric_column",
    "text_errors",
    "DEFAULT_CHUNK_ROWS",
]

DEFAULT_CHUNK_ROWS = (
    100_000  # ≈ 3 KB a row while a chunk is processed: ≈ 0.3 GB, on the ≈ 0.3 GB of the libraries
)

#: units this reader understands, by suffix; anything else after a known
#: base name (``yaw_rad``) is reported as an unknown unit
_KNOWN_UNITS = {"deg", "m", "px", "msl_m"}


@dataclass(frozen=True)
class RowError:
    """One malformed value: printed as ``row N: field=value: expected``."""

    row: int
    field: str
    value: str
    expected: str

    def __str__(self) -> str:
        return f"row {self.row}: {self.field}={self.value!r}: {self.expected}"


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
        close = difflib.get_close_matches(f.name, cols, n=1, cutoff=0.75)
        hint = f" (found {close[0]!r}: misspelt?)" if close else ""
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
    text = table[f.name]
    values = _parse_floats(text)
    with np.errstate(invalid="ignore"):
        if f.positive:
            bad = ~(values > 0)
        else:
            bad = ~((values >= f.lo) & (values <= f.hi))
    if np.any(bad):
        idx = np.flatnonzero(bad)
        raw = text.iloc[idx]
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


def _parse_floats(text: pd.Series) -> np.ndarray:
    """Text cells → float64, NaN where a cell is not a number.  Arrow's correctly rounded parser when every
    cell parses (≈ 50× faster than ``pd.to_numeric``), else ``pd.to_numeric(errors="coerce")``."""
    try:
        return pc.cast(pa.array(text, type=pa.string(), from_pandas=True), pa.float64()).to_numpy(
            zero_copy_only=False
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)


def read_csv_chunks(
    source, chunk_rows: int = DEFAULT_CHUNK_ROWS, name: str | None = None, on_header=None
) -> Iterator[tuple[pd.DataFrame, int]]:
    """Yield (text table, number of its first row) chunks of ≤ *chunk_rows* rows of a CSV file or stream.

    *on_header* is called with the column names before any row is read, so that a header problem is
    reported as such (not as rows with the wrong number of fields).

    Every cell is kept as text, with pandas' reading rules (``skipinitialspace``, blank lines skipped, a
    short row's missing cells empty).  The file is cut into blocks of rows at line ends outside quotes;
    a plain block (no quote character, no space after a comma, the header's field count on every row)
    is parsed by Apache Arrow's CSV parser — ≈ 5× faster — and any other block by pandas, so the result
    is pandas' either way (tests/test_io.py).

    Raises
    ------
    FileFormatError
        Empty file (no header); malformed CSV, with the line number in the file.
    """
    label = name or str(getattr(source, "name", source))
    stream, owned = _binary_stream(source)
    try:
        header, lines_before = b"", 0
        while not header.strip():  # leading blank lines, like pandas
            header = stream.readline()
            lines_before += 1
            if not header:
                raise FileFormatError(f"{label}: file is empty: expected a CSV header row")
        if not header.endswith(b"\n"):
            header += b"\n"
        names = _header_names(header, label)
        if on_header is not None:
            on_header(names)
        first = 1
        buf = b""
        eof = False
        while not eof:
            data = stream.read(_READ_BYTES)
            eof = not data
            buf += data
            while True:
                cut = _row_cut(buf, chunk_rows, eof)
                if cut <= 0:
                    break
                block, buf = buf[:cut], buf[cut:]
                table = _parse_block(header, block, names, label, lines_before)
                lines_before += block.count(b"\n")
                if len(table):
                    yield table, first
                    first += len(table)
        if first == 1:  # a header and no rows: one empty table
            yield _parse_block_pandas(header, b"", names, label, 0), first
    finally:
        if owned:
            stream.close()


_READ_BYTES = 1 << 24


def _binary_stream(source):
    """(binary stream, whether we opened it) for a path, a text stream (its buffer) or a binary stream."""
    if isinstance(source, (str, bytes)) or hasattr(source, "__fspath__"):
        return open(source, "rb"), True
    if hasattr(source, "buffer"):
        return source.buffer, False
    if isinstance(source, io.TextIOBase):
        return io.BytesIO(source.read().encode("utf-8")), True
    return source, False


def _row_cut(buf: bytes, rows: int, eof: bool) -> int:
    """Length of the first *rows* lines of *buf* (line ends outside quotes); all of it at the end of the
    input; −1 when more input is needed."""
    arr = np.frombuffer(buf, dtype=np.uint8)
    ends = np.flatnonzero(arr == 10)
    if ends.size and b'"' in buf:
        ends = ends[np.cumsum(arr == 34)[ends] % 2 == 0]
    if ends.size >= rows:
        return int(ends[rows - 1]) + 1
    if eof:
        return len(buf)
    return -1


#: What a cell that held bytes that are not UTF-8 shows (each bad byte becomes U+FFFD); its row is an error.
INVALID_TEXT = "\ufffd"


def _parse_block(
    header: bytes, block: bytes, names: list, label: str, lines_before: int
) -> pd.DataFrame:
    try:
        block.decode("utf-8")
        invalid = False
    except UnicodeDecodeError:
        # one bad row must not stop the others: bad bytes become U+FFFD, and text_errors() names those rows
        block = block.decode("utf-8", errors="replace").encode("utf-8")
        invalid = True
    table = _parse_block_text(header, block, names, label, lines_before)
    if invalid:
        table.attrs["invalid_utf8"] = True
    return table


def text_errors(table: pd.DataFrame, first_row: int) -> list[RowError]:
    """A :class:`RowError` for each row of *table* with a cell that held bytes that are not UTF-8."""
    if not table.attrs.get("invalid_utf8"):
        return []
    errors = []
    bad_rows = np.zeros(len(table), dtype=bool)
    for col in table.columns:
        hit = table[col].astype(str).str.contains(INVALID_TEXT, regex=False).to_numpy(dtype=bool)
        for i in np.flatnonzero(hit & ~bad_rows):
            errors.append(
                RowError(
                    first_row + int(i),
                    col,
                    table[col].iat[i],
                    "UTF-8 text (the bytes shown as \ufffd are not UTF-8)",
                )
            )
        bad_rows |= hit
    return errors


def _parse_block_text(
    header: bytes, block: bytes, names: list, label: str, lines_before: int
) -> pd.DataFrame:
    plain = (
        b'"' not in block
        and b", " not in block
        and not block.startswith(b" ")
        and b"\n " not in block
        and len(set(names)) == len(names)
    )
    if plain:
        try:
            table = pacsv.read_csv(
                pa.py_buffer(block),
                read_options=pacsv.ReadOptions(column_names=names),
                convert_options=pacsv.ConvertOptions(
                    column_types={c: pa.string() for c in names},
                    null_values=[],
                    strings_can_be_null=False,
                    quoted_strings_can_be_null=False,
                ),
            )
        except pa.ArrowInvalid:
            plain = False  # a short or long row: pandas' rules and messages
    if not plain:
        return _parse_block_pandas(header, block, names, label, lines_before)
    out = table.to_pandas(types_mapper=_STRING_TYPES.get)
    out.columns = names
    return out


def _header_names(header: bytes, label: str) -> list:
    """Column names as pandas reads them (quotes, ``skipinitialspace``), stripped; a name given twice is an
    error (pandas would silently rename the second ``lat_deg.1``)."""
    import csv

    try:
        text = header.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(
            f"{label}: the header is not UTF-8 text (byte {exc.start}: "
            f"{header[exc.start : exc.start + 1]!r})"
        ) from None
    try:
        raw = next(csv.reader([text.rstrip("\r\n")], skipinitialspace=True))
    except (csv.Error, StopIteration) as exc:
        raise FileFormatError(f"{label}: malformed CSV header: {exc}") from None
    cols = [c.strip() for c in raw]
    seen: dict[str, int] = {}
    for k, c in enumerate(cols, start=1):
        if c in seen:
            raise FileFormatError(
                f"{label}: column {c!r} appears twice in the header (columns {seen[c]} and {k}): "
                f"which one holds the values is ambiguous"
            )
        seen[c] = k
    return cols


def _parse_block_pandas(
    header: bytes, block: bytes, names: list, label: str, lines_before: int
) -> pd.DataFrame:
    """pandas' reading of a block of rows, the header line fixing the field count: a row with more fields
    is an error (read as a whole file, pandas would silently turn a longer *first* row's extra fields into
    an index), a row with fewer has empty cells."""
    try:
        table = pd.read_csv(
            io.BytesIO(header + block),
            header=None,
            dtype=str,
            keep_default_na=False,
            skipinitialspace=True,
            on_bad_lines="error",
        )
    except pd.errors.ParserError as exc:
        # pandas counts the header as line 1: the file's line is lines_before + (that − 1)
        msg = re.sub(
            r"line (\d+)", lambda m: f"line {lines_before + int(m.group(1)) - 1}", str(exc)
        )
        raise FileFormatError(f"{label}: malformed CSV: {msg}") from None
    table = table.iloc[1:].reset_index(drop=True)
    table.columns = names
    return table


def _string_dtype():
    try:
        return pd.StringDtype(
            "pyarrow", na_value=np.nan
        )  # pandas ≥ 3: what read_csv(dtype=str) gives
    except TypeError:
        return pd.StringDtype("pyarrow")


_STRING_TYPES = {pa.string(): _string_dtype(), pa.large_string(): _string_dtype()}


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
    table: pd.DataFrame, sensor: SensorModel, first_row: int, need_pixel: bool = True, geoid=None
) -> tuple[Frames, list[RowError]]:
    """Text table → :class:`Frames` (internal units) and the row errors found.

    The header must already have passed :func:`check_header`.  ``h_msl_m`` heights are converted to
    ellipsoidal ones with *geoid* (default EGM96).
    """
    errors: list[RowError] = text_errors(table, first_row)
    gap, klv_errors = klv_rows(table, first_row)
    required, optional = frame_fields(sensor, need_pixel)
    val = {f.name: numeric_column(table, f, first_row, errors) for f in required}
    val["h_m"] = height_column(
        table, H, H_MSL, val["lat_deg"], val["lon_deg"], first_row, errors, geoid
    )
    opt = {f.name: numeric_column(table, f, first_row, errors, required=False) for f in optional}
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


def read_frames_csv(
    source,
    sensor: SensorModel,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    need_pixel: bool = True,
    name: str | None = None,
    geoid=None,
) -> Iterator[tuple[pd.DataFrame, Frames, list[RowError], int]]:
    """Stream a frames CSV: yields (text table, Frames, row errors, first row number) per chunk.

    Memory is bounded by *chunk_rows* (≈ 3 KB a row, measured), whatever the file size.

    Raises
    ------
    InputError
        Header problems (missing/misspelt column, unknown unit, MSL heights without a geoid).
    FileFormatError
        Empty or malformed CSV.
    """
    label = name or str(getattr(source, "name", source))
    required, _ = frame_fields(sensor, need_pixel)
    for table, first in read_csv_chunks(
        source, chunk_rows, label, on_header=lambda names: check_header(names, required, label)
    ):
        frames, errors = frames_from_table(table, sensor, first, need_pixel, geoid)
        yield table, frames, errors, first


GCP_LAT = Field("gcp_lat_deg", -90, 90)
GCP_LON = Field("gcp_lon_deg", -180, 360)
GCP_H = Field("gcp_h_m", -12_000, 10_000_000)
GCP_H_MSL = Field("gcp_h_msl_m", -12_000, 10_000_000)


def read_observations_csv(source, sensor: SensorModel, name: str | None = None, geoid=None):
    """Read a GCP observations CSV whole (frames columns + ``gcp_lat_deg, gcp_lon_deg, gcp_h_m``).

    Returns
    -------
    observations : boresight.calibrate.Observations
        The rows without errors.
    errors : list of RowError
        One per bad value; those rows are left out of *observations*.
    table : pandas.DataFrame
        The text table (all rows).
    """
    from boresight.calibrate.observations import Observations

    label = name or str(getattr(source, "name", source))
    required, _ = frame_fields(sensor, True)
    tables = []

    def header_ok(names):
        check_header(names, required, label)
        check_header(names, [GCP_LAT, GCP_LON], label, (GCP_H, GCP_H_MSL))

    for table, first in read_csv_chunks(source, DEFAULT_CHUNK_ROWS, label, on_header=header_ok):
        tables.append(table)
    if not sum(len(t) for t in tables):
        raise FileFormatError(f"{label}: no observations")
    invalid_utf8 = any(t.attrs.get("invalid_utf8") for t in tables)
    table = pd.concat(tables, ignore_index=True)
    table.attrs["invalid_utf8"] = invalid_utf8
    frames, errors = frames_from_table(table, sensor, 1, geoid=geoid)
    gcp = [numeric_column(table, f, 1, errors) for f in (GCP_LAT, GCP_LON)]
    gcp.append(height_column(table, GCP_H, GCP_H_MSL, gcp[0], gcp[1], 1, errors, geoid))
    errors.sort(key=lambda e: e.row)
    bad = np.zeros(len(table), dtype=bool)
    for e in errors:
        bad[e.row - 1] = True
    keep = np.flatnonzero(~bad)
    ids = table["gcp_id"].to_numpy(dtype=object)[keep] if "gcp_id" in table.columns else None
    if keep.size == 0:
        raise InputError(f"{label}: no usable observation (every row has an error)")
    obs = Observations(
        frames.take(keep),
        np.radians(gcp[0][keep]),
        np.radians(gcp[1][keep]),
        gcp[2][keep],
        keep + 1,
        ids,
    )
    return obs, errors, table
