"""Located-targets and projected-points CSV writers (MODEL.md §13).

The input columns come first, as text, untouched; the computed columns
follow.  Numbers are rounded to what they mean physically — latitude and
longitude to 1e-10° (≈ 0.01 mm), lengths to 0.1 mm, pixels to 1e-6 px — and
a value that does not exist (the row's status is not ``ok``) is an empty
cell, never a number.
"""

from __future__ import annotations

import sys
from typing import IO

import numpy as np
import pandas as pd

from boresight import status as st

__all__ = ["LOCATED_COLUMNS", "PROJECTED_COLUMNS", "append_columns", "write_table"]

LOCATED_COLUMNS = ("target_lat_deg", "target_lon_deg", "target_h_m", "slant_range_m", "status")
PROJECTED_COLUMNS = ("u_px", "v_px", "slant_range_m", "status")

_DECIMALS = {"_deg": 10, "_m": 4, "_px": 6}


def _rounded(name: str, values: np.ndarray) -> np.ndarray:
    for suffix, decimals in _DECIMALS.items():
        if name.endswith(suffix):
            return np.round(values, decimals) + 0.0     # + 0.0: no "-0.0" in files
    return values


def append_columns(table: pd.DataFrame, columns: dict[str, np.ndarray], status_codes: np.ndarray,
                   keep_when_not_ok: tuple[str, ...] = ()) -> tuple[pd.DataFrame, list[str]]:
    """Return *table* with computed columns added (or replacing same-named ones), and the names replaced.

    Values of rows whose status is not ``ok`` become empty cells, except for
    the columns named in *keep_when_not_ok* (e.g. pixel positions of points
    outside the image), which keep any finite value.
    """
    out = table.copy()
    replaced = [name for name in columns if name in out.columns]
    ok = status_codes == st.OK
    for name, values in columns.items():
        values = np.asarray(values, dtype=float)
        mask = np.isfinite(values) if name in keep_when_not_ok else ok & np.isfinite(values)
        out[name] = np.where(mask, _rounded(name, values), np.nan)
    out["status"] = st.names(status_codes)
    return out, replaced


def write_table(table: pd.DataFrame, out: IO[str] | None, header: bool) -> None:
    """Append *table* to an open text stream (stdout when None) as CSV."""
    table.to_csv(out if out is not None else sys.stdout, index=False, header=header, na_rep="", lineterminator="\n")
