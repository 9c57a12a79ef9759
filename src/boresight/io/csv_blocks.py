"""Streaming a CSV file or stream in blocks of rows, every cell as text (docs/model.md §13).

The reader under the frames, observations and points readers: blocks cut at line ends outside quotes,
plain blocks parsed by Apache Arrow (faster: docs/performance.md), the others by pandas, the result pandas' either way; a
header checked before any row; bytes that are not UTF-8 kept visible (U+FFFD) and their rows reported as
:class:`RowError` s by :func:`text_errors`.  Rows are numbered from 1 for the first data row (the header is
row 0).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
import functools
import io
import re
from typing import TYPE_CHECKING

import numpy as np

from boresight.defaults import CHUNK_ROWS
from boresight.errors import FileFormatError

# pandas and Arrow are imported where a block is parsed: RowError and the header's reading stay light (a
# one-row `locate` never imports pandas: boresight.io.plain_csv)
if TYPE_CHECKING:
    import pandas as pd

__all__ = ["RowError", "read_csv_chunks", "text_errors", "INVALID_TEXT", "DEFAULT_CHUNK_ROWS"]

DEFAULT_CHUNK_ROWS = CHUNK_ROWS  # boresight.defaults: one default for Python and the command line


@dataclass(frozen=True)
class RowError:
    """One malformed value: printed as ``row N: field=value: expected``."""

    row: int
    field: str
    value: str
    expected: str

    def __str__(self) -> str:
        return f"row {self.row}: {self.field}={self.value!r}: {self.expected}"


def read_csv_chunks(
    source, chunk_rows: int = DEFAULT_CHUNK_ROWS, name: str | None = None, on_header=None
) -> Iterator[tuple[pd.DataFrame, int]]:
    """Yield (text table, number of its first row) chunks of ≤ *chunk_rows* rows of a CSV file or stream.

    *on_header* is called with the column names before any row is read, so that a header problem is
    reported as such (not as rows with the wrong number of fields).

    Every cell is kept as text, with pandas' reading rules (``skipinitialspace``, blank lines skipped, a
    short row's missing cells empty).  The file is cut into blocks of rows at line ends outside quotes;
    a plain block (no quote character, no space after a comma, the header's field count on every row)
    is parsed by Apache Arrow's CSV parser — faster — and any other block by pandas, so the result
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
        if not block.isascii():  # the common case costs one C-level scan, not a decode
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
    import pyarrow as pa
    import pyarrow.csv as pacsv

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
    out = table.to_pandas(types_mapper=_string_types().get)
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
    try:  # a quote opened in the header and not closed on its line: pandas would read on into the rows
        next(csv.reader([text.rstrip("\r\n")], skipinitialspace=True, strict=True))
    except csv.Error as exc:
        if "end of data" in str(exc):
            raise FileFormatError(
                f"{label}: malformed CSV header: a quoted column name is not closed on the header line"
            ) from None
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
    import pandas as pd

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
    import pandas as pd

    try:
        return pd.StringDtype(
            "pyarrow", na_value=np.nan
        )  # pandas ≥ 3: what read_csv(dtype=str) gives
    except TypeError:
        return pd.StringDtype("pyarrow")


@functools.cache
def _string_types() -> dict:
    """Arrow's string types → pandas' dtype for them (made on first use: pandas is imported then)."""
    import pyarrow as pa

    return {pa.string(): _string_dtype(), pa.large_string(): _string_dtype()}
