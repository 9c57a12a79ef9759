"""A DEM too large to hold whole, read in the windows that rays reach (issue 14).

:func:`open_dem` reads a DEM whole (:func:`boresight.terrain.read_dem`) when it fits in the memory given it,
else returns a :class:`DEMFile`: the file's grid, datum and statistics, scanned once in strips of rows, and a
reader of windows.  :func:`boresight.terrain.intersect_dem` and :func:`boresight.geolocate.locate_dem` given a
DEMFile march each group of rays on the posts of the window those rays can reach, in the whole grid's
coordinates (:attr:`DEM.whole_grid`), so that every hit is the whole DEM's to the last bit
(tests/test_dem_windows.py).  A ray that reaches past its window (none did over the shared DTED tile's grazing
rays) is run again on a window twice as large.

Windows start and end on the 128-cell blocks of the first-hit pyramid (or at the grid's edge), so that their
pyramid's block maxima are the whole DEM's.  A DEMFile is a few numbers and a path: it is what goes to the
workers of a ``--scheduler``, each of which reads its own windows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from boresight.defaults import DEM_MEMORY_MB
from boresight.errors import InputError
from boresight.terrain.dem import (
    DEM,
    HEIGHT_UNITS,
    MEAN_BLOCK_ROWS,
    PLAUSIBLE_HEIGHT_M,
    DEMWindow,
    blocked_sums,
    datum_of,
    grid_lon,
    grid_of,
    height_scale,
    is_wgs84_geographic,
    mean_of_sums,
    read_dem,
    to_metres,
    warn_implausible,
)

__all__ = ["DEMFile", "open_dem", "BYTES_PER_POST", "DEFAULT_DEM_MEMORY_MB"]

#: Memory a DEM held whole costs per post at its peak, while read: float64 heights, the float32 cell maxima and
#: the pyramid, and the temporaries of the datum conversion (measured: 3.6 GB for 64 M posts,
#: benchmarks/bench_scaling.py --dem-only).
BYTES_PER_POST = 48
#: The DEM a command holds whole, MB (``--dem-memory-mb``; boresight.defaults); a larger one is read in windows.
DEFAULT_DEM_MEMORY_MB = DEM_MEMORY_MB
_ALIGN = 128  # the coarsest first-hit pyramid block (boresight.terrain._first_hit_kernel.BLOCKS[0])
_MARGIN_CELLS = 3
_GROUP_CELLS = 1024  # rays are grouped by the tile of this many cells their reach is centred in
_TILE = 512  # posts a side of the tiles windows are assembled from (and cached)


def open_dem(paths, datum=None, sigma_h=None, memory_mb: float | None = DEFAULT_DEM_MEMORY_MB):
    """The DEM whole (:class:`DEM`) if it needs at most *memory_mb* (None: always), else a :class:`DEMFile`.

    Reading in windows needs one raster (a GDAL VRT of many tiles is one) on a WGS-84 geographic grid; a
    larger DEM of several files or in another CRS is refused with what to do.
    """
    from boresight.io.remote import raster_name

    paths = [raster_name(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if memory_mb is None or len(paths) == 0:
        return read_dem(paths, datum=datum, sigma_h=sigma_h)
    posts = 0
    import rasterio

    for p in paths:
        try:
            with rasterio.open(p) as src:
                posts += src.width * src.height
        except (rasterio.errors.RasterioIOError, OSError):
            return read_dem(paths, datum=datum, sigma_h=sigma_h)  # read_dem says what is wrong
    if posts * BYTES_PER_POST <= memory_mb * 1e6:
        return read_dem(paths, datum=datum, sigma_h=sigma_h)
    if len(paths) > 1:
        raise InputError(
            f"DEM of {len(paths)} files, {posts:,} posts: more than --dem-memory-mb {memory_mb:g} holds "
            f"whole ({posts * BYTES_PER_POST / 1e6:,.0f} MB), and windows are read from one raster: "
            f"make one VRT of the tiles (gdalbuildvrt dem.vrt TILES…) and give it"
        )
    return DEMFile(paths[0], datum=datum, sigma_h=sigma_h, memory_mb=memory_mb)


@dataclass(frozen=True)
class _Grid:
    rows: int
    cols: int
    lat0_deg: float
    lon0_deg: float
    dlat_deg: float
    dlon_deg: float
    flip: bool


class DEMFile:
    """A DEM raster read in windows: its grid, vertical datum and whole-DEM statistics (scanned once).

    Attributes: ``name``, ``datum``, ``sigma_h``, ``envelope``, ``h_mean``, ``rows``, ``cols``, ``dlat``,
    ``dlon`` (rad), ``bounds`` (rad), ``memory_mb`` (the largest window read for one group of rays, unless
    one ray's reach alone is larger; half of it caches tiles).  :meth:`reach` bounds what rays can reach,
    :meth:`groups` and :meth:`march` run them on windows, :meth:`cells_window` and :meth:`window` read posts,
    :meth:`around` and :meth:`height` the posts around points.
    """

    def __init__(self, path, datum=None, sigma_h=None, memory_mb: float = DEFAULT_DEM_MEMORY_MB):
        import rasterio

        from boresight.geodesy.geoid import geoid_for_datum
        from boresight.io.remote import raster_exists, raster_name

        path = raster_name(path)  # (a worker re-opening a /vsis3/ name gets GDAL's S3 settings too)
        if not raster_exists(path):
            raise InputError(f"DEM file {str(path)!r} not found")
        if sigma_h is not None and not (np.isfinite(sigma_h) and sigma_h >= 0):
            raise InputError(f"DEM sigma_h={sigma_h!r}: expected a non-negative number of metres")
        self.path = str(path)
        self.name = str(path)
        self.memory_mb = float(memory_mb)
        with rasterio.open(path) as src:
            if src.crs is None or not is_wgs84_geographic(src.crs):
                raise InputError(
                    f"{path}: a DEM read in windows must be on a WGS-84 geographic grid, not {src.crs}: "
                    f"warp it once (gdalwarp -t_srs EPSG:4326 -r bilinear) or give a larger --dem-memory-mb"
                )
            if src.transform.b != 0 or src.transform.d != 0:
                raise InputError(f"{path}: rotated rasters are not supported")
            self._scale, self._offset, unit = height_scale(src, path)
            self.datum = datum_of(src, datum, str(path))
            self.sigma_h = float(
                sigma_h
                if sigma_h is not None
                else (8.0 if src.driver in ("DTED", "SRTMHGT") else 0.0)
            )
            lat0, lon0, dlat, dlon, flip = grid_of(src.transform, src.height)
            self._grid = _Grid(src.height, src.width, lat0, lon0, dlat, dlon, flip)
            stats = src.tags(1) if self.path.startswith("/vsi") else {}
        self._geoid = geoid_for_datum(self.datum)
        if HEIGHT_UNITS.get(unit.lower(), 1.0) != 1.0:
            import warnings

            from boresight.errors import BoresightWarning

            warnings.warn(
                f"{self.name}: heights in {unit!r} converted to metres (× {HEIGHT_UNITS[unit.lower()]:.7g})",
                BoresightWarning,
                stacklevel=2,
            )
        if not self._from_statistics(stats):
            self._scan()

    # --- the whole grid --------------------------------------------------------------------------------
    @property
    def rows(self) -> int:
        return self._grid.rows

    @property
    def cols(self) -> int:
        return self._grid.cols

    @property
    def dlat(self) -> float:
        return float(np.radians(self._grid.dlat_deg))

    @property
    def dlon(self) -> float:
        return float(np.radians(self._grid.dlon_deg))

    @property
    def lat0(self) -> float:
        return float(np.radians(self._grid.lat0_deg))

    @property
    def lon0(self) -> float:
        return float(np.radians(self._grid.lon0_deg))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (
            self.lat0,
            self.lat0 + (self.rows - 1) * self.dlat,
            self.lon0,
            self.lon0 + (self.cols - 1) * self.dlon,
        )

    def __repr__(self):
        return f"DEMFile({self.name!r}, {self.rows} × {self.cols} posts, datum={self.datum!r})"

    # --- reading -----------------------------------------------------------------------------------------
    def _read(self, r0: int, r1: int, c0: int, c1: int):
        """Heights (m ellipsoidal, row 0 south) of whole-grid posts [r0, r1) × [c0, c1), and (count, example)
        of the implausible posts made voids: the values :func:`read_dem` gives those posts."""
        import rasterio
        from rasterio.windows import Window

        from boresight.io.remote import raster_name

        g = self._grid
        file_r0 = g.rows - r1 if g.flip else r0
        with rasterio.open(raster_name(self.path)) as src:
            raw = src.read(1, window=Window(c0, file_r0, c1 - c0, r1 - r0), masked=True)
        data, implausible = to_metres(raw.astype(float).filled(np.nan), self._scale, self._offset)
        if g.flip:
            data = data[::-1]
        h = np.array(data, dtype=float)
        if self._geoid is not None:
            lat = np.radians(g.lat0_deg + g.dlat_deg * np.arange(g.rows))[r0:r1]
            lon = np.radians(g.lon0_deg + g.dlon_deg * np.arange(g.cols))[c0:c1]
            h = h + self._geoid.undulation(lat[:, None], lon[None, :])
        return h, implausible

    def _from_statistics(self, tags: dict) -> bool:
        """A DEM in object storage that states exact statistics (``STATISTICS_MINIMUM/MAXIMUM/MEAN``, as
        ``gdalinfo -stats`` writes them; not ``STATISTICS_APPROXIMATE=YES``) is not scanned: its envelope is
        those bounds in metres plus the geoid's range over the grid (from a 65 × 65 lattice, widened by 2 m
        and 1e-4 of the lattice spacing), its mean the stated mean plus the lattice's mean N.  Statistics
        outside :data:`~boresight.terrain.dem.PLAUSIBLE_HEIGHT_M` (a no-data value counted as a height) are not
        trusted: the DEM is scanned.  The envelope
        only bounds where rays may meet the terrain (wider is slower, never wrong); the mean is the first-hit
        search's starting height.  Returns whether it applied."""
        keys = ("STATISTICS_MINIMUM", "STATISTICS_MAXIMUM", "STATISTICS_MEAN")
        if (
            not all(k in tags for k in keys)
            or str(tags.get("STATISTICS_APPROXIMATE", "")).upper() == "YES"
        ):
            return False
        try:
            lo, hi, mean = (float(tags[k]) * self._scale + self._offset for k in keys)
        except ValueError:
            return False
        if not all(np.isfinite([lo, hi, mean])) or not (lo <= mean <= hi):
            return False
        if lo < PLAUSIBLE_HEIGHT_M[0] or hi > PLAUSIBLE_HEIGHT_M[1]:
            return False  # a no-data value counted as a height: the scan finds and says it
        g = self._grid
        if self._geoid is not None:
            lat = np.radians(g.lat0_deg + g.dlat_deg * np.linspace(0, g.rows - 1, 65))
            lon = np.radians(g.lon0_deg + g.dlon_deg * np.linspace(0, g.cols - 1, 65))
            n = self._geoid.undulation(lat[:, None], lon[None, :])
            spacing = 6.4e6 * max(abs(float(lat[1] - lat[0])), abs(float(lon[1] - lon[0])))
            pad = 2.0 + 1e-4 * spacing
            lo, hi = lo + float(np.nanmin(n)) - pad, hi + float(np.nanmax(n)) + pad
            mean += float(np.nanmean(n))
        self.envelope = (lo, hi)
        self.h_mean = mean
        return True

    def _scan(self):
        """The whole DEM's envelope and mean, in strips of :data:`MEAN_BLOCK_ROWS` rows (bounded memory)."""
        lo, hi = np.inf, -np.inf
        sums = []
        bad, example = 0, 0.0
        for r0 in range(0, self.rows, MEAN_BLOCK_ROWS):
            h, (count, ex) = self._read(r0, min(r0 + MEAN_BLOCK_ROWS, self.rows), 0, self.cols)
            if count and not bad:
                example = ex
            bad += count
            if np.isfinite(h).any():
                lo = min(lo, float(np.nanmin(h)))
                hi = max(hi, float(np.nanmax(h)))
            sums += blocked_sums(h, r0)
        if bad:
            warn_implausible(self.name, bad, example)
        if not np.isfinite(lo):
            raise InputError(
                f"{self.name}: no valid height in the DEM (every post is void or no-data)"
            )
        self.envelope = (lo, hi)
        self.h_mean = mean_of_sums(sums)

    def _tile(self, ti: int, tj: int) -> np.ndarray:
        """Heights of tile (ti, tj) of :data:`_TILE` × :data:`_TILE` posts, from the cache of recently used
        tiles (least recently used dropped beyond half of :attr:`memory_mb`) or read."""
        import threading

        key = (ti, tj)
        if self.__dict__.get("_tiles") is None:
            from collections import OrderedDict

            self._tiles, self._tiles_lock, self._tile_bytes = OrderedDict(), threading.Lock(), 0
        with self._tiles_lock:
            h = self._tiles.get(key)
            if h is not None:
                self._tiles.move_to_end(key)
                return h
        r0, c0 = ti * _TILE, tj * _TILE
        h, _ = self._read(r0, min(r0 + _TILE, self.rows), c0, min(c0 + _TILE, self.cols))
        with self._tiles_lock:
            if key not in self._tiles:
                self._tiles[key] = h
                self._tile_bytes += h.nbytes
            while self._tile_bytes > 0.5 * self.memory_mb * 1e6 and len(self._tiles) > 1:
                _, old = self._tiles.popitem(last=False)
                self._tile_bytes -= old.nbytes
        return h

    def __getstate__(self):
        state = dict(self.__dict__)
        for k in ("_tiles", "_tiles_lock", "_tile_bytes"):  # the cache stays where it was filled
            state.pop(k, None)
        return state

    def window(self, r0: int, r1: int, c0: int, c1: int) -> DEM:
        """The DEM of whole-grid posts [r0, r1) × [c0, c1) (≥ 2 × 2), in the whole grid's coordinates:
        assembled from the cached tiles it overlaps (each post's value is the one :func:`read_dem` gives it,
        however it was read)."""
        g = self._grid
        h = np.empty((r1 - r0, c1 - c0))
        for ti in range(r0 // _TILE, (r1 - 1) // _TILE + 1):
            for tj in range(c0 // _TILE, (c1 - 1) // _TILE + 1):
                t = self._tile(ti, tj)
                a0, a1 = max(r0, ti * _TILE), min(r1, ti * _TILE + t.shape[0])
                b0, b1 = max(c0, tj * _TILE), min(c1, tj * _TILE + t.shape[1])
                h[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0] = t[
                    a0 - ti * _TILE : a1 - ti * _TILE, b0 - tj * _TILE : b1 - tj * _TILE
                ]
        lat = np.radians(g.lat0_deg + g.dlat_deg * np.arange(g.rows))[r0]
        lon = np.radians(g.lon0_deg + g.dlon_deg * np.arange(g.cols))[c0]
        return DEM(
            h,
            float(lat),
            float(lon),
            self.dlat,
            self.dlon,
            self.datum,
            self.name,
            self.sigma_h,
            DEMWindow(r0, c0, g.rows, g.cols, self.lat0, self.lon0, *self.envelope, self.h_mean),
        )

    def read(self) -> DEM:
        """The whole DEM (what :func:`read_dem` gives)."""
        return read_dem(self.path, datum=self.datum, sigma_h=self.sigma_h)

    def cells_window(self, i_lo, i_hi, j_lo, j_hi) -> DEM:
        """The window holding cells [i_lo, i_hi] × [j_lo, j_hi] (whole-grid indices, clipped to the grid), its
        edges on the 128-cell pyramid blocks."""
        n_cells, m_cells = self.rows - 1, self.cols - 1
        i_lo = int(np.clip(i_lo, 0, n_cells - 1)) // _ALIGN * _ALIGN
        j_lo = int(np.clip(j_lo, 0, m_cells - 1)) // _ALIGN * _ALIGN
        i_hi = min(-(-(int(np.clip(i_hi, 0, n_cells - 1)) + 1) // _ALIGN) * _ALIGN, n_cells)
        j_hi = min(-(-(int(np.clip(j_hi, 0, m_cells - 1)) + 1) // _ALIGN) * _ALIGN, m_cells)
        return self.window(i_lo, i_hi + 1, j_lo, j_hi + 1)

    def _fractional(self, lat, lon):
        fi = (lat - self.lat0) / self.dlat
        fj = grid_lon(lon, self.lon0, (self.cols - 1) * self.dlon) / self.dlon
        return fi, fj

    def height(self, lat, lon, engine: str = "auto"):
        """:meth:`DEM.height` at (lat, lon) rad, on the window around the points (the whole DEM's values)."""
        lat, lon = np.broadcast_arrays(np.asarray(lat, dtype=float), np.asarray(lon, dtype=float))
        return self.around(lat, lon).height(lat, lon, engine=engine)

    def around(self, lat, lon) -> DEM:
        """The window holding points (rad) and their neighbours one post away (for slopes)."""
        ok = np.isfinite(lat) & np.isfinite(lon)
        if not ok.any():
            return self.cells_window(0, 0, 0, 0)
        fi, fj = self._fractional(np.asarray(lat)[ok], np.asarray(lon)[ok])
        m = _MARGIN_CELLS
        return self.cells_window(
            np.floor(fi.min()) - m,
            np.ceil(fi.max()) + m,
            np.floor(fj.min()) - m,
            np.ceil(fj.max()) + m,
        )

    def reach(self, origin, los) -> np.ndarray:
        """Per ray, the cells (i_lo, i_hi, j_lo, j_hi) of the whole grid that its march may visit: from where it
        enters the shell above the highest post to where it leaves the shell below the lowest (or rises out
        of the top one), sampled at 7 points and widened by a margin; NaN for a ray that never enters.

        Latitudes are taken at the envelope's middle height (≤ 2.5e-6 rad off for 9 km of relief, within
        the 3-cell margin of a 1″ grid); a ray that goes past its box is run again on a larger one.
        """
        from boresight.geodesy.conversions import lat_lon_near

        h_min, h_max = self.envelope
        origin = np.asarray(origin, dtype=float)
        los = np.asarray(los, dtype=float)
        t1, t2 = _shell_roots(origin, los, h_max + 2.0)
        b1, _ = _shell_roots(origin, los, h_min - 2.0)
        inside_top = _inside(origin, h_max + 2.0)
        t_in = np.where(inside_top, 0.0, t1)
        t_out = np.where(np.isfinite(b1) & (b1 > 0), b1, t2)
        t_out = np.minimum(t_out, t_in + 2.0e6)
        enters = np.isfinite(t_in) & np.isfinite(t_out) & (t_out >= 0)
        t_in = np.maximum(np.where(enters, t_in, 0.0), 0.0)
        t_out = np.where(enters, t_out, 0.0)
        s = np.linspace(0.0, 1.0, 7)
        t = t_in[:, None] + (t_out - t_in)[:, None] * s[None, :]
        x = origin[:, 0:1] + t * los[:, 0:1]
        y = origin[:, 1:2] + t * los[:, 1:2]
        z = origin[:, 2:3] + t * los[:, 2:3]
        fi, fj = self._fractional(*lat_lon_near(x, y, z, 0.5 * (h_min + h_max)))
        lo_i, hi_i, lo_j, hi_j = fi.min(axis=1), fi.max(axis=1), fj.min(axis=1), fj.max(axis=1)
        m = _MARGIN_CELLS + 2e-3 * (hi_i - lo_i + hi_j - lo_j)
        box = np.stack(
            [np.floor(lo_i - m), np.ceil(hi_i + m), np.floor(lo_j - m), np.ceil(hi_j + m)], axis=1
        )
        # the part of the box on the grid (rays that never cross it need none); the grid's last pyramid
        # blocks reach past its last cells, and the march reads them there
        n_cells, m_cells = self.rows - 1, self.cols - 1
        n_pad, m_pad = (-(-c // _ALIGN) * _ALIGN for c in (n_cells, m_cells))
        on = (box[:, 1] >= 0) & (box[:, 0] < n_pad) & (box[:, 3] >= 0) & (box[:, 2] < m_pad)
        box[:, 0:2] = np.clip(box[:, 0:2], 0, n_cells - 1)
        box[:, 2:4] = np.clip(box[:, 2:4], 0, m_cells - 1)
        box[~(enters & on)] = np.nan
        return box

    def march(self, box: np.ndarray, out, run) -> None:
        """Run each group of rays on its window: ``run(rows, window)`` → the :class:`Hit` of those rows, with
        status ``WINDOW_MISS`` (or :class:`~boresight.terrain.dem.WindowMiss` raised) for a ray that went past
        its window — that ray is run again on a window twice as large.  *box*: :meth:`reach` (NaN rows are not
        run, except that rays with a box that reaches no post of the grid — finite rows of *todo* — are run on
        the smallest window, which they never touch); *out*: the Hit of all rays, written in place."""
        from boresight.terrain._first_hit_kernel import WINDOW_MISS
        from boresight.terrain.dem import WindowMiss

        todo = list(self.groups(box[0]))
        rest = np.flatnonzero(box[1] & ~np.isfinite(box[0][:, 0]))
        if rest.size:
            todo.append((rest, (0.0, 0.0, 0.0, 0.0)))
        while todo:
            rows, (i0, i1, j0, j1) = todo.pop()
            window = self.cells_window(i0, i1, j0, j1)
            try:
                got = run(rows, window)
                miss = got.status == WINDOW_MISS
            except WindowMiss:
                got, miss = None, np.ones(rows.size, dtype=bool)
            if got is not None:
                for a, b in zip(out, got):
                    a[rows[~miss]] = b[~miss]
            if miss.any():
                if window.h.shape == (self.rows, self.cols):  # cannot happen: it holds every cell
                    raise RuntimeError("first-hit march left the whole DEM grid")
                di, dj = max(i1 - i0, 64), max(j1 - j0, 64)
                todo.append((rows[miss], (i0 - di, i1 + di, j0 - dj, j1 + dj)))

    def groups(self, box: np.ndarray):
        """Rays → groups with one window each: one group when the union of the boxes fits in
        :attr:`memory_mb` and is at most 2048 cells square, else by the 1024-cell tile each box is centred in
        (smaller windows: less to assemble and to build a pyramid over, for rays that need none of the rest).  Yields (ray indices,
        (i_lo, i_hi, j_lo, j_hi))."""
        memory_mb = self.memory_mb
        rays = np.flatnonzero(np.isfinite(box[:, 0]))
        if rays.size == 0:
            return
        b = box[rays]
        union = (b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max())
        posts = (union[1] - union[0] + 2) * (union[3] - union[2] + 2)
        if posts * BYTES_PER_POST <= memory_mb * 1e6 and posts <= (2 * _GROUP_CELLS) ** 2:
            yield rays, union
            return
        key = np.floor(0.5 * (b[:, 0] + b[:, 1]) / _GROUP_CELLS) * 1e6 + np.floor(
            0.5 * (b[:, 2] + b[:, 3]) / _GROUP_CELLS
        )
        order = np.argsort(key, kind="stable")
        keys, starts = np.unique(key[order], return_index=True)
        for k in range(keys.size):
            sel = order[starts[k] : starts[k + 1] if k + 1 < keys.size else order.size]
            g = b[sel]
            yield np.sort(rays[sel]), (g[:, 0].min(), g[:, 1].max(), g[:, 2].min(), g[:, 3].max())


def _inside(origin, h):
    from boresight.geodesy.ellipsoid import A, B

    a2, b2 = (A + h) ** 2, (B + h) ** 2
    return (origin[:, 0] ** 2 + origin[:, 1] ** 2) / a2 + origin[:, 2] ** 2 / b2 <= 1.0


def _shell_roots(origin, los, h):
    """Both distances along each ray to the ellipsoid scaled to (a + h, b + h) (within 1.4e-6·h of height h);
    NaN where the ray misses it."""
    from boresight.geodesy.ellipsoid import A, B
    from boresight.terrain.height_surface import ray_ellipsoid_roots

    return ray_ellipsoid_roots(origin, los, A + h, B + h)
