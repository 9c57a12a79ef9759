"""One column of a frame as an array, without the Series ``table[name]`` builds.

``table[name]`` costs 15–45 µs a call in pandas 3 (a Series with its copy-on-write references, its index); a
live packet reads some fifty columns of a 25-row frame — a millisecond or two of a packet's ten.  These read
the frame's own array instead (pandas' ``DataFrame._get_column_array``, falling back to ``table[name]`` where
it is absent or the name is not unique), and give what ``table[name].to_numpy(dtype)`` gives (tested).  The
array may be the frame's own: read it, never write to it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["column_array", "column_numpy"]


def column_array(table: pd.DataFrame, name):
    """The values of column *name* as the frame holds them: a numpy array or a pandas extension array."""
    get = getattr(table, "_get_column_array", None)
    if get is not None:
        at = table.columns.get_loc(name)
        if isinstance(at, (int, np.integer)):
            return get(int(at))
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
