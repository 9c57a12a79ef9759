"""One column of a frame as an array, without the Series ``table[name]`` builds.

``table[name]`` costs 15–45 µs a call in pandas 3 (a Series with its copy-on-write references, its index); a
live packet reads some fifty columns of a 25-row frame — a millisecond or two of a packet's ten.  These read
the frame's own array instead (pandas' ``DataFrame._get_column_array``, falling back to ``table[name]`` where
it is absent or the name is not unique), and give what ``table[name].to_numpy(dtype)`` gives (tested).  The
array may be the frame's own: read it, never write to it.

A live packet's rows need not be a frame at all: :class:`ColumnTable` holds them as named arrays, with what the
locating reads of a table (its ``columns``, ``len``, ``attrs``, each column's array) — building the frame of
those 25 rows cost 1.3 ms of a packet's ten.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ColumnTable", "column_array", "column_numpy"]


class ColumnTable:
    """Rows as named numpy arrays of one length, each the array a frame of them would hold (text as object
    arrays): read where a function reads a frame's ``columns``, ``len``, ``attrs`` and columns
    (:func:`column_array`); ``table[name]`` gives the column as a Series (what an error message reads of a bad
    cell), :meth:`frame` the whole as a DataFrame.  Never written to."""

    __slots__ = ("_arrays", "columns", "attrs", "_rows")

    def __init__(self, arrays: dict, rows: int):
        self._arrays = arrays
        self.columns = tuple(arrays)
        self.attrs: dict = {}
        self._rows = rows

    def __len__(self) -> int:
        return self._rows

    def __getitem__(self, name) -> pd.Series:
        import pandas as pd

        return pd.Series(self._arrays[name], name=name)

    def array(self, name) -> np.ndarray:
        return self._arrays[name]

    def frame(self) -> pd.DataFrame:
        import pandas as pd

        return pd.DataFrame(self._arrays, index=range(self._rows))


def column_array(table: pd.DataFrame, name):
    """The values of column *name* as the frame holds them: a numpy array or a pandas extension array."""
    if isinstance(table, ColumnTable):
        return table.array(name)
    get = getattr(table, "_get_column_array", None)
    if get is not None:
        at = table.columns.get_loc(name)
        if isinstance(at, (int, np.integer)):
            return get(int(at))
    import pandas as pd

    x = table[name]
    return (
        x.array if isinstance(x, pd.Series) else x.to_numpy()
    )  # a name twice: both columns, as a frame's


def column_numpy(table: pd.DataFrame, name, dtype=None) -> np.ndarray:
    """``table[name].to_numpy(dtype=dtype)`` (missing values of a float column read as NaN)."""
    a = column_array(table, name)
    if isinstance(a, np.ndarray):
        return a if dtype is None or a.dtype == np.dtype(dtype) else a.astype(dtype)
    if dtype is not None and np.dtype(dtype).kind == "f":
        return a.to_numpy(dtype=dtype, na_value=np.nan)
    return a.to_numpy(dtype=dtype)
