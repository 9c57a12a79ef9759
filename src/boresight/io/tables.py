"""Row tables in and out by extension: CSV (streamed text), Parquet (a file, a directory of parts or a glob) and
GeoParquet 1.1 (a WKB ``Point Z`` geometry column, ``geo`` metadata with the bbox and a per-row ``bbox`` covering
column), written atomically (issue 14, docs/scaling.md).

CSV cells stay text end to end (the input columns are passed through untouched); Parquet columns keep their
Arrow types, so numbers are not re-parsed.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
import glob
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from boresight.errors import InputError
from boresight.io.remote import is_url

# pandas is imported where a frame is read or written (what a format is, is answered without it)
if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "is_parquet",
    "read_chunks",
    "count_rows",
    "TableSink",
    "open_sink",
    "PARQUET_EXTENSIONS",
    "parquet_parts",
    "parquet_columns",
    "read_part",
]

PARQUET_EXTENSIONS = (".parquet", ".pq", ".geoparquet")


def is_parquet(path) -> bool:
    """A Parquet source: a .parquet file, a glob of them, or a directory holding them (local or a URL)."""
    if path in (None, "-"):
        return False
    from boresight.io.remote import url_path

    p = url_path(path)  # a presigned https URL's query is not part of its name, nor a glob
    if p.lower().endswith(PARQUET_EXTENSIONS):
        return True
    if is_url(p):
        web = p.split("://", 1)[0].lower() in ("http", "https")
        return p.endswith("/") or (not web and any(c in p.split("://", 1)[1] for c in "*?["))
    if any(c in p for c in "*?[") and glob.glob(p):
        return all(x.lower().endswith(PARQUET_EXTENSIONS) for x in glob.glob(p))
    return Path(p).is_dir() and any(f.lower().endswith(PARQUET_EXTENSIONS) for f in os.listdir(p))


def parquet_file(f):
    """``pyarrow.parquet.ParquetFile`` of a local path or a URL (read by byte ranges: a worker fetches only
    the row groups it reads)."""
    import pyarrow.parquet as pq

    if is_url(f):
        from boresight.io.remote import open_input

        return pq.ParquetFile(open_input(str(f)))
    return pq.ParquetFile(f)


def _parquet_files(path) -> list[str]:
    p = str(path)
    if is_url(p):
        from boresight.io.remote import listing, url_path

        files = (
            listing(p, PARQUET_EXTENSIONS)
            if not url_path(p).lower().endswith(PARQUET_EXTENSIONS)
            else [p]
        )
        if not files:
            raise InputError(f"{path}: no Parquet files")
        return files
    if any(c in p for c in "*?["):
        files = sorted(glob.glob(p))
    elif Path(p).is_dir():
        files = sorted(
            str(Path(p) / f) for f in os.listdir(p) if f.lower().endswith(PARQUET_EXTENSIONS)
        )
    else:
        files = [p]
    if not files:
        raise InputError(f"{path}: no Parquet files")
    return files


def count_rows(path) -> int | None:
    """Rows of a Parquet source from its metadata (None for CSV)."""
    if not is_parquet(path):
        return None
    return int(sum(parquet_file(f).metadata.num_rows for f in _parquet_files(path)))


def read_chunks(
    path, chunk_rows: int, label: str, on_header=None
) -> Iterator[tuple[pd.DataFrame, int]]:
    """(table, number of its first row) chunks of ≤ *chunk_rows* rows from a CSV or Parquet source; rows
    are numbered from 1 across all parts, in file order (parts sorted by name)."""
    if not is_parquet(path):
        import sys

        from boresight.io.csv_blocks import read_csv_chunks

        source = sys.stdin if path in (None, "-") else path
        if is_url(path):
            from boresight.io.remote import open_input

            with open_input(str(path)) as f:
                yield from read_csv_chunks(f, chunk_rows, label, on_header=on_header)
            return
        yield from read_csv_chunks(source, chunk_rows, label, on_header=on_header)
        return
    first = 1
    for f, pf, names in _parquet_sources(path, on_header):
        for batch in pf.iter_batches(batch_size=chunk_rows, columns=list(names)):
            table = batch.to_pandas()
            yield table, first
            first += len(table)


@dataclass(frozen=True)
class ParquetRange:
    """One chunk of a Parquet source as :func:`read_chunks` cuts it (≤ chunk_rows consecutive rows of one
    file, across its row groups), named by where its rows lie: a worker reads it itself (:meth:`read`)
    instead of receiving it, and gets the very table the serial reader makes."""

    pieces: tuple  # ((file, row group, first row in it, rows), ...)
    columns: tuple

    def read(self) -> pd.DataFrame:
        import pyarrow as pa

        parts = []
        for f, rg, offset, n in self.pieces:
            t = parquet_file(f).read_row_group(rg, columns=list(self.columns))
            parts.append(t.slice(offset, n))
        return pa.concat_tables(parts).to_pandas()


def _parquet_sources(path, on_header=None):
    """(file, ParquetFile, its columns but a GeoParquet geometry and bbox) of every file of a Parquet source, in
    order; *on_header* is called with the first file's columns before anything is read."""
    import pyarrow as pa

    checked = False
    for f in _parquet_files(path):
        try:
            pf = parquet_file(f)
        except (OSError, pa.ArrowInvalid) as exc:
            raise InputError(f"{f}: not a Parquet file ({exc})") from None
        names = tuple(n for n in pf.schema_arrow.names if n not in ("geometry", "bbox"))
        if not checked and on_header is not None:
            on_header(list(names))
            checked = True
        yield f, pf, names


def parquet_ranges(path, chunk_rows: int, on_header=None) -> Iterator[tuple[ParquetRange, int]]:
    """(:class:`ParquetRange`, number of its first row) for every chunk :func:`read_chunks` would read."""
    first = 1
    for f, pf, names in _parquet_sources(path, on_header):
        md = pf.metadata
        pieces, have = [], 0
        for rg in range(md.num_row_groups):
            rows, offset = md.row_group(rg).num_rows, 0
            while offset < rows:
                take = min(rows - offset, chunk_rows - have)
                pieces.append((f, rg, offset, take))
                have += take
                offset += take
                if have == chunk_rows:
                    yield ParquetRange(tuple(pieces), names), first
                    first += have
                    pieces, have = [], 0
        if have:
            yield ParquetRange(tuple(pieces), names), first
            first += have


def as_table(chunk) -> pd.DataFrame:
    """A chunk as a table: read where it is a :class:`ParquetRange`."""
    return chunk.read() if isinstance(chunk, ParquetRange) else chunk


def parquet_parts(path) -> list[tuple[str, int, int]]:
    """(file, row group, number of its first row) of every row group of a Parquet source, in order: the
    natural partitions of a job (a worker reads its own with :func:`read_part`)."""
    out, first = [], 1
    for f in _parquet_files(path):
        md = parquet_file(f).metadata
        for rg in range(md.num_row_groups):
            out.append((f, rg, first))
            first += md.row_group(rg).num_rows
    return out


def parquet_columns(path) -> list[str]:
    names = parquet_file(_parquet_files(path)[0]).schema_arrow.names
    return [n for n in names if n not in ("geometry", "bbox")]


def read_part(file: str, row_group: int, columns=None) -> pd.DataFrame:
    return parquet_file(file).read_row_group(row_group, columns=columns).to_pandas()


def _wkb_points(lon, lat, h=None):
    """WKB points (Point Z where *h* is given), None where a coordinate is missing."""
    import shapely

    ok = np.isfinite(lon) & np.isfinite(lat) & (np.isfinite(h) if h is not None else True)
    out = np.full(lon.shape[0], None, dtype=object)
    if np.any(ok):
        pts = (
            shapely.points(lon[ok], lat[ok], h[ok])
            if h is not None
            else shapely.points(lon[ok], lat[ok])
        )
        out[ok] = shapely.to_wkb(pts, include_srid=False, flavor="iso")
    return out


def _crs_projjson(epsg: int = 4979):
    from pyproj import CRS

    return json.loads(CRS.from_epsg(epsg).to_json())


class TableSink:
    """Writes result tables to CSV (a text stream), Parquet or GeoParquet, one chunk at a time; the file
    appears under its name only when the ``with`` block completes (temporary file + rename).

    *background*: each chunk is encoded and written by one thread of its own, in order, while the caller
    computes the next (Arrow's encoders release the GIL); at most two chunks wait.  An error in a write is
    raised by the next :meth:`write` or at the end of the block, and the file is not left behind.
    """

    def __init__(
        self,
        path,
        fmt: str,
        geometry=("target_lon_deg", "target_lat_deg", "target_h_m"),
        background: bool = False,
    ):
        self.path = path
        self.fmt = fmt
        self.geometry = geometry
        self._pool = None
        self._pending: list = []
        if background:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(1, thread_name_prefix="boresight-sink")
        self._writer = None
        self._tmp = None
        self._stream = None
        self._ctx = None
        self._header = True
        self._bbox = [np.inf, np.inf, -np.inf, -np.inf]
        self._schema = None
        self._has_z = True

    def __enter__(self):
        self._remote = None
        if is_url(
            self.path
        ):  # written here whole, then uploaded (the object appears when complete)
            from boresight.io.remote import staged_output

            self._remote = staged_output(str(self.path))
            self._url, self.path = self.path, self._remote.__enter__()
        if self.fmt == "csv":
            import contextlib
            import sys

            from boresight.io.atomic import atomic_open

            self._ctx = (
                contextlib.nullcontext(sys.stdout)
                if self.path in (None, "-")
                else atomic_open(self.path, "w", encoding="utf-8", newline="")
            )
            self._stream = self._ctx.__enter__()
        else:
            import tempfile

            target = Path(self.path)
            fd, tmp = tempfile.mkstemp(
                prefix=f".{target.name}.partial-", dir=target.parent if str(target.parent) else "."
            )
            os.close(fd)
            self._tmp = tmp
        return self

    def write(self, table: pd.DataFrame) -> None:
        if self._pool is None:
            self._write(table)
            return
        while len(self._pending) >= 2:
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write, table))

    def _drain(self):
        """Wait for every queued write; the first error is raised once all have finished."""
        error = None
        for f in self._pending:
            try:
                f.result()
            except BaseException as exc:  # noqa: BLE001 - re-raised below
                error = error or exc
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown()
        if error is not None:
            raise error

    def _write(self, table: pd.DataFrame) -> None:
        if self.fmt == "csv":
            from boresight.io.targets_csv import write_table

            write_table(table, self._stream, self._header)
            self._header = False
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        at = pa.Table.from_pandas(table, preserve_index=False)
        if self.fmt == "geoparquet":
            missing = [c for c in self.geometry[:2] if c not in table.columns]
            if missing:
                raise InputError(
                    f"GeoParquet: no {', '.join(missing)} column to make the geometry from"
                )

            import pandas as pd

            def col(c):
                return pd.to_numeric(table[c], errors="coerce").to_numpy(dtype=float)

            lon, lat = col(self.geometry[0]), col(self.geometry[1])
            self._has_z = self.geometry[2] in table.columns
            h = col(self.geometry[2]) if self._has_z else None
            wkb = _wkb_points(lon, lat, h)
            ok = np.isfinite(lon) & np.isfinite(lat)
            if np.any(ok):
                self._bbox = [
                    min(self._bbox[0], float(lon[ok].min())),
                    min(self._bbox[1], float(lat[ok].min())),
                    max(self._bbox[2], float(lon[ok].max())),
                    max(self._bbox[3], float(lat[ok].max())),
                ]
            at = at.append_column("geometry", pa.array(wkb, type=pa.binary()))
            bbox = pa.StructArray.from_arrays(
                [pa.array(np.where(ok, v, np.nan), mask=~ok) for v in (lon, lat, lon, lat)],
                names=["xmin", "ymin", "xmax", "ymax"],
            )
            at = at.append_column("bbox", bbox)
        if self._writer is None:
            self._schema = at.schema.remove_metadata()
            # GeoParquet: no serialized Arrow schema, so that readers take the footer's key-value metadata,
            # where the "geo" entry (with the bbox known only at the end) is added on close
            strings = [
                f.name
                for f in at.schema
                if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)
            ]
            self._writer = pq.ParquetWriter(
                self._tmp,
                at.schema.remove_metadata(),
                compression="snappy",
                use_dictionary=strings,  # repeated labels (status, refraction, ids) encode fast; floats do not
                store_schema=self.fmt != "geoparquet",
            )
        else:
            at = at.cast(self._schema)
        self._writer.write_table(at.replace_schema_metadata(None))

    def _geo_metadata(self) -> dict:
        bbox = self._bbox if np.isfinite(self._bbox[0]) else []
        return {
            "version": "1.1.0",
            "primary_column": "geometry",
            "columns": {
                "geometry": {
                    "encoding": "WKB",
                    "geometry_types": ["Point Z" if self._has_z else "Point"],
                    "crs": _crs_projjson() if self._has_z else _crs_projjson(4326),
                    "bbox": bbox,
                    "covering": {
                        "bbox": {
                            "xmin": ["bbox", "xmin"],
                            "ymin": ["bbox", "ymin"],
                            "xmax": ["bbox", "xmax"],
                            "ymax": ["bbox", "ymax"],
                        }
                    },
                }
            },
        }

    def __exit__(self, exc_type, exc, tb):
        try:
            self._drain()
        except BaseException as error:
            if exc_type is None:
                self._finish(type(error), error, error.__traceback__)
                raise
        return self._finish(exc_type, exc, tb)

    def _finish(self, exc_type, exc, tb):
        try:
            self._finish_local(exc_type, exc, tb)
        finally:
            if self._remote is not None:
                remote, self._remote, self.path = self._remote, None, self._url
                if exc_type is None:
                    remote.__exit__(None, None, None)  # the upload
                else:
                    remote.__exit__(exc_type, exc, tb)  # nothing uploaded
        return False

    def _finish_local(self, exc_type, exc, tb):
        if self.fmt == "csv":
            return self._ctx.__exit__(exc_type, exc, tb)
        try:
            if exc_type is None:
                if self._writer is None:  # no rows: an empty file with no columns
                    import pyarrow as pa
                    import pyarrow.parquet as pq

                    self._writer = pq.ParquetWriter(self._tmp, pa.schema([]))
                if self.fmt == "geoparquet":
                    self._writer.add_key_value_metadata({"geo": json.dumps(self._geo_metadata())})
                self._writer.close()
                os.replace(self._tmp, self.path)
                self._tmp = None
            elif self._writer is not None:
                self._writer.close()
        finally:
            if self._tmp is not None and os.path.exists(self._tmp):
                os.unlink(self._tmp)
        return False


def sink_format(path, fmt: str) -> str:
    """The output format: csv unless the path says Parquet (.parquet/.pq: Parquet; .geoparquet, or
    ``--format geoparquet``: GeoParquet)."""
    if fmt in ("parquet", "geoparquet"):
        return fmt
    if path not in (None, "-"):
        p = str(path).lower()
        if p.endswith(".geoparquet"):
            return "geoparquet"
        if p.endswith((".parquet", ".pq")):
            return "parquet"
    return "csv"


def open_sink(path, fmt: str = "csv", **kwargs) -> TableSink:
    """A :class:`TableSink` for *path* in the format :func:`sink_format` picks (keywords: ``geometry``,
    ``background``)."""
    return TableSink(path, sink_format(path, fmt), **kwargs)
