"""A small plain CSV file read and written without pandas or Arrow (issue 45 goal 4: a one-row ``locate`` in
≤ 0.6 s, of which pandas' and Arrow's imports alone took 0.35 s).

*Plain* is what :mod:`boresight.io.csv_blocks` hands to Arrow's parser, and narrower: UTF-8 text (no byte order
mark, no U+FFFD), no quote character, no carriage return, no space after a comma or at a line's start, no blank
line, a header of distinct non-empty names and every row with the header's number of fields.  For such a file
the full reader's table holds each cell's text as it stands between the commas, and its writer
(:func:`boresight.io.targets_csv.write_table`) writes those cells back unchanged — so a row's input columns
are its line as read.  :func:`read_plain` gives None for any file that is not plain, and the caller reads it
the full way; the numbers a plain reading parses are only those of the strict form
``[+-]digits[.digits][e[+-]digits]`` (Python's ``float`` and Arrow's parser, both correctly rounded, agree on
it to the bit), an empty cell being NaN (not given) — any other text is left to the full reader too.

:func:`number_text` writes a float as Arrow's cast to text does (the shortest round-trip digits; fixed notation
for decimal exponents −6…9, else ``d.ddde±x``): the same bytes as the full writer (tested over 10⁶ values in
tests/test_plain_csv.py).
"""

from __future__ import annotations

from dataclasses import dataclass
import io
import math
import re

import numpy as np

__all__ = ["PlainTable", "read_plain", "number_text", "csv_field", "PLAIN_MAX_BYTES"]

#: the largest file read the plain way (a few thousand rows): a larger one is the full reader's, in chunks
PLAIN_MAX_BYTES = 1 << 20

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")


@dataclass(frozen=True)
class PlainTable:
    """A plain CSV file's header names and its data lines (each without its line end)."""

    names: list
    lines: list

    def __len__(self) -> int:
        return len(self.lines)

    def numbers(self, names) -> dict | None:
        """The columns *names* (those present) as float arrays, NaN for an empty cell; None when a cell is not a
        number of the strict form (the full reader decides what it is)."""
        index = {name: k for k, name in enumerate(self.names)}
        wanted = [(name, index[name]) for name in names if name in index]
        cols: dict = {name: [] for name, _ in wanted}
        match = _NUMBER.match
        for line in self.lines:
            cells = line.split(",")
            for name, k in wanted:
                cell = cells[k]
                if cell:
                    if match(cell) is None:
                        return None
                    cols[name].append(float(cell))
                else:
                    cols[name].append(math.nan)
        return {name: np.array(v, dtype=float) for name, v in cols.items()}


def read_plain(data: bytes) -> PlainTable | None:
    """*data* (a whole CSV file) as a :class:`PlainTable`, or None when it is not plain (see the module)."""
    if (
        len(data) > PLAIN_MAX_BYTES
        or b'"' in data
        or b"\r" in data
        or b", " in data
        or b"\n " in data
        or data.startswith((b" ", b"\xef\xbb\xbf"))
    ):
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if "\ufffd" in text:
        return None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the last line's end
    if not lines:
        return None
    names = lines[0].split(",")
    if any(not n or n != n.strip() for n in names) or len(set(names)) != len(names):
        return None
    rows = lines[1:]
    fields = len(names) - 1
    for line in rows:
        if line.count(",") != fields or not line.strip():
            return None
    return PlainTable(names, rows)


def number_text(x: float) -> str:
    """*x* as Arrow's cast of a float64 to text writes it ("" for NaN): ``1500``, ``34.1677135511``,
    ``0.0000010034``, ``6e-9``, ``1.2e+10``."""
    if x != x:
        return ""
    if x == 0:
        return "-0" if math.copysign(1.0, x) < 0 else "0"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    s = repr(float(x))
    sign = ""
    if s[0] == "-":
        sign, s = "-", s[1:]
    mantissa, _, exp = s.partition("e")
    whole, _, frac = mantissa.partition(".")
    all_digits = whole + frac
    digits = all_digits.lstrip("0")
    # the value is 0.d₁d₂… × 10^n
    n = len(whole) + (int(exp) if exp else 0) - (len(all_digits) - len(digits))
    digits = digits.rstrip("0")
    k, e = len(digits), n - 1
    if -6 <= e < 10:
        if n >= k:
            out = digits + "0" * (n - k)
        elif n > 0:
            out = digits[:n] + "." + digits[n:]
        else:
            out = "0." + "0" * (-n) + digits
    else:
        out = (
            digits[0]
            + ("." + digits[1:] if k > 1 else "")
            + ("e+" if e > 0 else "e-")
            + str(abs(e))
        )
    return sign + out


def csv_field(text: str) -> str:
    """A text cell as the full writer writes it: quoted (its quotes doubled) when it holds a comma, a quote or a
    line break."""
    if any(ch in text for ch in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def read_head(stream, limit: int = PLAIN_MAX_BYTES):
    """(all of a binary *stream* when it holds ≤ *limit* bytes, else None; a stream that gives every byte of it
    from the start): what was read for a plain reading is not lost to the full one."""
    head = stream.read(limit + 1)
    if len(head) <= limit:
        return head, io.BytesIO(head)
    return None, io.BufferedReader(_Joined(head, stream))


class _Joined(io.RawIOBase):
    """The bytes already read, then the rest of the stream (a raw stream for :class:`io.BufferedReader`)."""

    def __init__(self, head: bytes, rest):
        super().__init__()
        self._head, self._rest = memoryview(head), rest

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        if len(self._head):
            n = min(len(b), len(self._head))
            b[:n] = self._head[:n]
            self._head = self._head[n:]
            return n
        data = self._rest.read(len(b))
        b[: len(data)] = data
        return len(data)
