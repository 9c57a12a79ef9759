"""Located-targets and projected-points CSV writers (docs/model.md §13).

The input columns come first, as text, untouched; the computed columns
follow.  Numbers are rounded to what they mean physically — latitude and
longitude to 1e-10° (≈ 0.01 mm), lengths to 0.1 mm, pixels to 1e-6 px — and
a value that does not exist (the row's status is not ``ok``) is an empty
cell, never a number.
"""

from __future__ import annotations

import sys
from typing import IO, TYPE_CHECKING

import numpy as np

from boresight import status as st

# imported where a table is built or written: computed_columns needs numpy only
if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

__all__ = [
    "LOCATED_COLUMNS",
    "PROJECTED_COLUMNS",
    "append_columns",
    "computed_columns",
    "with_columns",
    "write_table",
]

LOCATED_COLUMNS = ("target_lat_deg", "target_lon_deg", "target_h_m", "slant_range_m", "status")
PROJECTED_COLUMNS = ("u_px", "v_px", "slant_range_m", "status")

_DECIMALS = {"_deg": 10, "_m": 4, "_px": 6}


def append_columns(
    table: pd.DataFrame,
    columns: dict[str, np.ndarray],
    status_codes: np.ndarray,
    keep_when_not_ok: tuple[str, ...] = (),
    after: dict | None = None,
) -> tuple[pd.DataFrame, list[str]]:
    """Return *table* with computed columns added (or replacing same-named ones), and the names replaced.

    Values of rows whose status is not ``ok`` become empty cells, except for
    the columns named in *keep_when_not_ok* (e.g. pixel positions of points
    outside the image), which keep any finite value.  *after*: columns set as they are (a value for every row,
    or one per row) after ``status``, in the same concatenation.
    """
    replaced = [name for name in columns if name in table.columns]
    return with_columns(
        table, computed_columns(columns, status_codes, keep_when_not_ok, after)
    ), replaced


def computed_columns(
    columns: dict[str, np.ndarray],
    status_codes: np.ndarray,
    keep_when_not_ok: tuple[str, ...] = (),
    after: dict | None = None,
) -> dict:
    """The columns :func:`append_columns` adds, as arrays (``status`` as names; *after*'s as given)."""
    ok = status_codes == st.OK
    new = dict.fromkeys(columns)
    # the columns of one rounding (and one length) stacked and rounded in one pass: the same numbers, element by
    # element, as column by column, for a few numpy calls in all (a live packet has a dozen columns of 25 rows)
    groups: dict = {}
    for name, values in columns.items():
        values = np.asarray(values, dtype=float)
        decimals = next((d for suffix, d in _DECIMALS.items() if name.endswith(suffix)), None)
        groups.setdefault((decimals, values.shape), []).append((name, values))
    for (decimals, _), members in groups.items():
        names = [name for name, _ in members]
        values = np.stack([v for _, v in members]) if len(members) > 1 else members[0][1][None]
        keep = np.array([name in keep_when_not_ok for name in names])
        mask = np.isfinite(values) & (keep[:, None] | ok)
        if decimals is not None:
            values = np.round(values, decimals) + 0.0  # + 0.0: no "-0.0" in files
        for name, row in zip(names, np.where(mask, values, np.nan)):
            new[name] = row
    new["status"] = st.names(status_codes)
    new.update(after or {})
    return new


def with_columns(table: pd.DataFrame, new: dict) -> pd.DataFrame:
    """*table* with the columns *new* (:func:`computed_columns`): same-named ones replaced where they stand,
    the others appended in order, in one concatenation (not one by one)."""
    import pandas as pd

    new = dict(new)
    in_place = [name for name in new if name in table.columns]
    out = table.copy() if in_place else table
    for name in in_place:
        out[name] = new.pop(name)
    return pd.concat([out, pd.DataFrame(new, index=table.index)], axis=1)


def write_table(table: pd.DataFrame, out: IO[str] | None, header: bool) -> None:
    """Append *table* to an open text stream (stdout when None) as CSV.

    Minimal quoting (a field with a comma, a double quote or a line break is quoted, its quotes doubled),
    empty cells for NaN and None, floats in their shortest round-trip form without a trailing ".0".  Built
    column-wise with Apache Arrow compute kernels: several times faster than ``DataFrame.to_csv``
    (docs/performance.md).
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    stream = out if out is not None else sys.stdout
    if header:
        stream.write(",".join(_quoted_name(str(c)) for c in table.columns) + "\n")
    if len(table) == 0:
        return
    line = pc.binary_join_element_wise(*(_csv_text(table[c]) for c in table.columns), ",")
    lines = pc.binary_join_element_wise(line, "\n", "")  # separator "": line + "\n"
    if isinstance(lines, pa.ChunkedArray):
        lines = lines.combine_chunks()
    width = np.int64 if pa.types.is_large_string(lines.type) else np.int32
    offsets = np.frombuffer(lines.buffers()[1], dtype=width)[
        lines.offset : lines.offset + len(lines) + 1
    ]
    data = memoryview(lines.buffers()[2])[int(offsets[0]) : int(offsets[-1])]
    binary = getattr(stream, "buffer", None)
    if (
        binary is not None
        and (getattr(stream, "encoding", "") or "").lower().replace("-", "") == "utf8"
    ):
        stream.flush()  # text already written (the header) goes first
        binary.write(data)
    else:
        stream.write(bytes(data).decode("utf-8"))


_NEEDS_QUOTES = r'[,"\r\n]'


def _quoted_name(name: str) -> str:
    return '"' + name.replace('"', '""') + '"' if any(ch in name for ch in ',"\r\n') else name


def _csv_text(column: pd.Series) -> pa.Array:
    """One column as CSV field text (an Arrow string array, no nulls)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    values = column.to_numpy() if column.dtype.kind in "fiub" else None
    if values is not None and values.dtype.kind == "f":
        text = pc.cast(pa.array(values, from_pandas=True), pa.string())  # NaN → null → empty cell
    elif values is not None:
        text = pc.cast(pa.array(values), pa.string())
    else:
        try:
            text = pa.array(column, type=pa.string(), from_pandas=True)
        except (
            pa.ArrowTypeError,
            pa.ArrowInvalid,
        ):  # objects that are not text (numbers, flags): as str()
            text = pa.array([None if _missing(x) else str(x) for x in column], type=pa.string())
        needs = pc.match_substring_regex(text, _NEEDS_QUOTES)
        if pc.any(needs).as_py():
            quoted = pc.binary_join_element_wise(
                '"', pc.replace_substring(text, '"', '""'), '"', ""
            )
            text = pc.if_else(needs, quoted, text)
    return pc.fill_null(text, "")


def _missing(x) -> bool:
    """None, NaN, pandas' NA or NaT: an empty cell."""
    import pandas as pd

    return x is None or x is pd.NA or x is pd.NaT or (isinstance(x, float) and x != x)


def pair_points_with_frames(
    table, ids, id_column: str, first_row: int, frames_label: str, errors: list
):
    """Which frame each ground point is projected into: (point row per output row, frame index per output row
    (−1: unknown frame_id, a row error appended), the output table).

    A point with a ``frame_id`` goes into that frame only; a point without one into every frame (one output
    row per point and frame, with the frame's *id_column* added).
    """
    import numpy as np

    from boresight.errors import InputError
    from boresight.io.csv_blocks import RowError

    n = len(table)
    if "frame_id" in table.columns:
        if id_column != "frame_id":
            raise InputError(f"points carry frame_id but {frames_label} has no frame_id column")
        index_of = {fid: i for i, fid in enumerate(ids)}
        which = np.array([index_of.get(fid, -1) for fid in table["frame_id"]], dtype=np.int64)
        for i in np.flatnonzero(which < 0):
            errors.append(
                RowError(
                    first_row + int(i),
                    "frame_id",
                    table["frame_id"].iat[i],
                    f"a frame_id of {frames_label}",
                )
            )
        return np.arange(n), which, table
    m = len(ids)
    rows = np.repeat(np.arange(n), m)
    out_table = table.iloc[rows].reset_index(drop=True)
    out_table.insert(len(out_table.columns), id_column, np.tile(ids, n))
    return rows, np.tile(np.arange(m), n), out_table
