"""Pixel → ground (:func:`locate`) and ground → pixel (:func:`project`), with per-row status.

Both go through :mod:`boresight.chain` (docs/model.md §5) and
:mod:`boresight.terrain` (§6); the inverse follows §7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight import status as st
from boresight._numba import for_job, read_only
from boresight.chain import (
    det2pixel,
    ecef_from_det,
    kernel_inputs,
    pixel2ray,
    projection_centre_ecef,
    row_status,
)
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.geodesy import geodetic2ecef
from boresight.geodesy.ellipsoid import A, B
from boresight.sensor import Frames, SensorModel
from boresight.terrain import intersect_height, ray_ellipsoid_roots
from boresight.terrain.height_surface import Hit

__all__ = ["Located", "Projected", "locate", "locate_msl", "locate_dem", "project"]


@dataclass(frozen=True)
class Located:
    """Ground points of located pixels (all arrays shape (N,)).

    Attributes
    ----------
    lat, lon : ndarray
        Geodetic latitude and longitude, rad; NaN where the status is not ok (a failed ray is no place).
    h : ndarray
        Ellipsoidal height, m (NaN where not ok).
    slant_range : ndarray
        Distance from the projection centre, m (NaN where not ok).
    status : ndarray of int8
        :mod:`boresight.status` codes; ``status.names(status)`` for strings.
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    slant_range: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == st.OK

    def failed_as_nan(self) -> Located:
        """This result with every non-ok row's coordinates and range NaN (in place)."""
        bad = np.flatnonzero(self.status != st.OK)  # indices, not the mask: 3–8× faster on 10⁶ rows
        if bad.size:
            for a in (self.lat, self.lon, self.h, self.slant_range):
                a[bad] = np.nan
        return self

    @property
    def lat_deg(self) -> np.ndarray:
        return np.degrees(self.lat)

    @property
    def lon_deg(self) -> np.ndarray:
        return np.degrees(self.lon)


@dataclass(frozen=True)
class Projected:
    """Image positions of ground points (all arrays shape (N,)).

    Attributes
    ----------
    u, v : ndarray
        Pixel column and row (0-based, centres at integers); NaN where the
        point is behind the camera or the row is invalid.  Points outside
        the image keep their (extrapolated) pixel numbers.
    slant_range : ndarray
        Distance projection centre → point, m.
    status : ndarray of int8
        ``ok``, ``behind_camera``, ``beyond_horizon`` (the line of sight meets
        the surface of the point's height before the point), ``outside_image``
        or ``invalid_input``.
    """

    u: np.ndarray
    v: np.ndarray
    slant_range: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == st.OK


DEM_CHUNK_ROWS = 1 << 20


def locate_dem(
    sensor: SensorModel,
    frames: Frames,
    dem,
    method: str = "first-hit",
    refraction=REFRACTION,
    surface: str = "exact",
) -> Located:
    """Locate each row's pixel on a DEM: the first crossing of the line of sight with the terrain (docs/model.md §6.2).

    Parameters
    ----------
    dem : boresight.terrain.DEM
        Terrain in ellipsoidal heights (its vertical datum already applied).
    method : {"first-hit", "iterate"}
        ``iterate`` is the common fixed-point scheme, kept for comparison only.
    refraction : boresight.refraction.Atmosphere or None
        Correct the apparent line of sight for atmospheric refraction (docs/model.md §6.3).  The deviation
        depends on the height reached, so the first hit is found along the chord for the DEM's lowest
        height (its mean height for a path that turns back above that), then again for the height hit, until
        the hit height settles (≤ 0.05 m; at most 6 passes); each later pass walks from the first pass's hit.
        Occlusion is tested along the chord: it lies within a few metres of the curved path
        (≈ 3 m of sag at 50 km slant range from 10 km).

    Returns
    -------
    Located
        Statuses add ``outside_dem`` and ``nodata`` to those of :func:`locate`.

    Examples
    --------
    >>> import numpy as np
    >>> from boresight.camera import Camera
    >>> from boresight.sensor import Frames, SensorModel
    >>> from boresight.terrain import dem_from_array
    >>> dem = dem_from_array(np.full((50, 50), 500.0), 33.9, 107.9, 0.004, 0.004)   # flat, 500 m
    >>> sensor = SensorModel(Camera.from_focal_mm(1000, 1000, 100.0, 10.0))
    >>> frames = Frames.from_degrees(34.0, 108.0, 5000.0, 0, 0, 0, [0, 0], 499.5, 499.5)
    >>> out = locate(sensor, frames, dem=dem)                # the same as locate_dem(sensor, frames, dem)
    >>> round(float(out.h[0]), 3), round(float(out.slant_range[0]), 3)
    (500.0, 4500.0)
    """
    refraction = atmosphere(refraction)
    from boresight.terrain.dem_file import DEMFile

    if isinstance(dem, DEMFile):
        return _locate_dem_windowed(sensor, frames, dem, method, refraction, surface)
    n = len(frames)
    out = Located(np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int8))
    # in chunks: ≈ 100 bytes a row of temporaries per chunk, results written in place
    for k in range(0, max(n, 1), DEM_CHUNK_ROWS):
        rows = slice(k, min(k + DEM_CHUNK_ROWS, n))
        _locate_dem_rows(
            sensor,
            frames if n <= DEM_CHUNK_ROWS else frames.take(rows),
            dem,
            method,
            refraction,
            surface,
            Hit(*(getattr(out, f)[rows] for f in ("lat", "lon", "h", "slant_range", "status"))),
        )
    return out.failed_as_nan()


def _locate_dem_windowed(sensor, frames, source, method, refraction, surface):
    """:func:`locate_dem` on a :class:`~boresight.terrain.DEMFile`: the rays of each chunk as for a DEM held
    whole, then each group of them on the window of posts it can reach (its line of sight or, with
    refraction, the chords to the DEM's lowest and highest heights, between which every chord of the passes
    lies); a ray that reaches past its window is run again on one twice as large.  Every ray goes through
    the same arithmetic as with the whole DEM, so the hits are its hits, bit for bit."""
    from boresight.refraction import refract_los, vertical_frame

    if method != "first-hit":
        raise InputError(
            f"--dem-method {method}: a DEM read in windows is marched first-hit only; give a larger "
            "--dem-memory-mb to hold it whole"
        )
    n = len(frames)
    out = Located(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.empty(n, dtype=np.int8))
    for k in range(0, max(n, 1), DEM_CHUNK_ROWS):
        chunk = slice(k, min(k + DEM_CHUNK_ROWS, n))
        centre, los, status = pixel2ray(
            sensor, frames if n <= DEM_CHUNK_ROWS else frames.take(chunk)
        )
        frame = vertical_frame(centre, los) if refraction is not None else None
        if refraction is None:
            box = source.reach(centre, los)
        else:  # the chords of the passes lie between those to the lowest and the highest post
            a, b = (
                source.reach(centre, refract_los(refraction, centre, los, h, frame=frame)[0])
                for h in source.envelope
            )
            box = np.concatenate(
                [np.fmin(a[:, 0::2], b[:, 0::2]), np.fmax(a[:, 1::2], b[:, 1::2])], axis=1
            )[:, [0, 2, 1, 3]]
        box[status != st.OK] = np.nan
        dst = Hit(*(getattr(out, f)[chunk] for f in ("lat", "lon", "h", "slant_range", "status")))
        dst.status[:] = status

        def run(rows, window):
            got = Hit(*(np.empty(rows.size) for _ in range(4)), np.empty(rows.size, np.int8))
            sub_frame = None if frame is None else tuple(f[rows] for f in frame)
            _dem_rays(
                centre[rows],
                los[rows],
                status[rows],
                sub_frame,
                window,
                method,
                refraction,
                surface,
                got,
            )
            return got

        source.march((box, status == st.OK), dst, run)
    return out.failed_as_nan()


def _locate_dem_rows(sensor, frames, dem, method, refraction, surface, out):
    from boresight.refraction import needs_frame, vertical_frame

    centre, los, status = pixel2ray(sensor, frames)
    # the vertical planes once for every pass, unless refract_los takes the rays without them (a frame's pixels)
    frame = (
        vertical_frame(centre, los) if refraction is not None and needs_frame(centre, los) else None
    )
    _dem_rays(centre, los, status, frame, dem, method, refraction, surface, out)


#: a raised chord's march starts this far before the base hit of the chord below it (inf: at the camera)
_RESTART_BEFORE_M = 1.0
#: the first pass's chords go to the DEM's lowest height (False: to its mean height, as before session 29)
_FIRST_TO_LOWEST = True
#: a pass's chord that starts from a base hit is walked this far from there before it is marched (0: marched)
_WALK_M = 20.0
#: a pass with at least this share of the rows still to do runs on every row rather than gather them
_WHOLE_PASS = 0.75


def _dem_rays(centre, los, status, frame, dem, method, refraction, surface, out):
    """Rays (and their :func:`~boresight.refraction.vertical_frame` with refraction, or None: made by
    :func:`~boresight.refraction.refract_los` where it needs it) → first hits in *out*."""
    from boresight._geolocate_kernel import dem_pass_origin, dem_pass_update, dem_pass_walk
    from boresight.refraction import refract_los
    from boresight.terrain import intersect_dem
    from boresight.terrain.first_hit import dem_grid_constants, dem_pyramid

    if refraction is None:
        intersect_dem(centre, los, dem, method=method, in_status=status, surface=surface, out=out)
        return
    for a in (out.lat, out.lon, out.h, out.t):
        a[:] = 0.0
    out.status[:] = status
    # A path reaches a higher height nearer the camera, having bent less, so its chord is raised above the chord to
    # a lower height; a chord raised about the camera in its vertical plane clears all the terrain the one below it
    # cleared (docs/model-notes.md, issue 45).  So the first pass's chords go to the DEM's lowest height (where the
    # path reaches it; else to its mean height), and every later pass's chord, raised above it, starts a metre
    # before its hit (the row's base): walked from there on the geodetic coordinates about that hit, and marched
    # only where that walk does not decide.  ``iterate`` starts at the mean height and at the camera by definition.
    first_hit = method == "first-hit"
    lowest = first_hit and _FIRST_TO_LOWEST
    h_guess = np.full(status.shape, dem.envelope[0] if lowest else dem.h_mean)
    todo = status == st.OK
    base = np.full((status.shape[0], 5), np.nan)  # lat, lon, h, t, rise of each row's base hit
    every = np.arange(status.shape[0])
    for k in range(6):
        # most rows still to do: the pass on every row (views, no gathering), the others passed by
        whole = np.count_nonzero(todo) >= _WHOLE_PASS * todo.size
        rows = every if whole else np.flatnonzero(todo)
        take = (lambda a: a) if whole else (lambda a: a[rows])  # noqa: E731
        sub_frame = None if frame is None else tuple(take(a) for a in frame)
        chord, reaches = refract_los(
            refraction, take(centre), take(los), take(h_guess), frame=sub_frame
        )
        # a path that turns back above the lowest height: its chord to the mean height
        if k == 0 and lowest:
            low = np.flatnonzero(~reaches & take(todo))
            if low.size:
                h_guess[rows[low]] = dem.h_mean
                chord[low], reaches[low] = refract_los(
                    refraction, take(centre)[low], take(los)[low], dem.h_mean,
                    frame=None if sub_frame is None else tuple(a[low] for a in sub_frame),
                )  # fmt: skip
        m = chord.shape[0]
        start, rise = np.empty(m), np.empty(m)
        if k == 0 or not first_hit:  # from the camera ("iterate": always)
            start[:] = 0.0
            sub = Hit(
                np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m, dtype=np.int8)
            )
            dem_pass_origin(chord, reaches, rows, todo, centre, rise, sub.status)
            intersect_dem(take(centre), chord, dem, method=method, in_status=sub.status, out=sub)
            dem_pass_update(*sub, start, rise, rows, todo, 0.05, *out, h_guess, base)
        else:  # from the base hit: walked (and the job's rows updated), marched where the walk does not decide
            origin, march = np.empty((m, 3)), np.empty(m, dtype=np.bool_)
            dem_pass_walk(chord, reaches, rows, todo, centre, base, _RESTART_BEFORE_M, np.ascontiguousarray(dem.h),
                          dem_pyramid(dem)[0], dem_grid_constants(dem), _WALK_M, 0.05, origin, start, rise, march,
                          *out, h_guess)  # fmt: skip
            idx = np.flatnonzero(march)
            if idx.size:
                got = intersect_dem(
                    origin[idx], chord[idx], dem, in_status=np.zeros(idx.size, np.int8)
                )
                dem_pass_update(
                    *got, start[idx], rise[idx], rows[idx], todo, 0.05, *out, h_guess, base
                )
        if not todo.any():
            break


def locate(
    sensor: SensorModel,
    frames: Frames,
    height=None,
    method: str = "exact",
    engine: str = "numba",
    refraction=REFRACTION,
    *,
    dem=None,
    dem_method: str = "first-hit",
) -> Located:
    """Locate each row's pixel on the ground: the surface of constant ellipsoidal *height*, or the first hit
    on a *dem* (mirroring :func:`project`'s ``dem=``).

    Parameters
    ----------
    sensor : SensorModel
    frames : Frames
        N rows, each a pose + gimbal + pixel.
    height : float or array_like, shape (N,)
        Intersection height above WGS-84 per row, m.  Give *height* or *dem*.
    method : {"exact", "paper"}
        See :func:`boresight.terrain.intersect_height`.
    dem : boresight.terrain.DEM, optional
        Terrain: the first crossing of the line of sight (:func:`locate_dem`, with *dem_method*).
    engine : {"numba", "numpy"}
        The fused compiled kernel (default; docs/performance.md) or the pure-numpy
        reference it is tested against; ``paper`` always runs in numpy.
    refraction : boresight.refraction.Atmosphere or None
        Treat the line of sight as the *apparent* direction and follow the refracted path
        (docs/model.md §6.3; ``boresight.refraction.STANDARD`` is US-76).  None: straight rays.

    Returns
    -------
    Located

    Notes
    -----
    Accuracy: the point lies on the modelled line of sight within 1e-6 m and
    on the height surface within 0.1 mm (``exact``); one bad row never
    affects another.

    Examples
    --------
    >>> from boresight.camera import Camera
    >>> from boresight.sensor import SensorModel, Frames
    >>> sensor = SensorModel(Camera.from_focal_mm(1000, 1000, 100.0, 10.0))
    >>> frames = Frames.from_degrees(34.0, 108.0, 5000.0, 0, 0, 0, [0, 0], 499.5, 499.5)
    >>> out = locate(sensor, frames, height=0.0)      # nadir pixel
    >>> round(float(out.lat_deg[0]), 9), round(float(out.slant_range[0]), 6)
    (34.0, 5000.0)
    """
    refraction = atmosphere(refraction)
    engine = for_job(engine, len(frames))  # numpy for a small job in a process without numba yet
    if (height is None) == (dem is None):
        raise InputError(
            "locate: give `height` (the surface of constant ellipsoidal height) or `dem`"
        )
    if dem is not None:
        return locate_dem(sensor, frames, dem, method=dem_method, refraction=refraction)
    n = len(frames)
    h_t = np.asarray(height, dtype=float)
    if h_t.ndim > 1 or (h_t.ndim == 1 and h_t.shape[0] not in (1, n)):
        raise InputError(f"expected `height` of shape () or ({n},), got {h_t.shape}")
    if refraction is None and method == "exact" and engine == "numba":
        return _locate_kernel(sensor, frames, h_t)
    if method == "exact" and engine == "numba":
        fused = _locate_refracted(sensor, frames, h_t, refraction)
        if fused is not None:
            return fused
    return _locate_general(sensor, frames, h_t, method, engine, refraction)


def _locate_general(sensor, frames, h_t, method, engine, refraction) -> Located:
    """:func:`locate` on the ellipsoid, step by step: pixel → ray, refraction, constant-height point."""
    centre, los, status = pixel2ray(sensor, frames, engine=engine)
    h_t = np.broadcast_to(h_t, status.shape)
    bad_h = ~np.isfinite(h_t)
    status = np.where((status == st.OK) & bad_h, st.INVALID_INPUT, status)
    h_safe = np.where(bad_h, 0.0, h_t)
    if refraction is not None:
        # the apparent line of sight → the chord to where the refracted path reaches the height
        from boresight.refraction import refract_los

        los, reaches = refract_los(refraction, centre, los, h_safe, engine=engine)
        status = np.where((status == st.OK) & ~reaches, st.NO_INTERSECTION, status)
    hit = intersect_height(centre, los, h_safe, method=method, engine=engine)
    status = np.where(status == st.OK, hit.status, status).astype(np.int8)
    bad = status != st.OK
    lat, lon, h, t = hit.lat, hit.lon, hit.h, hit.t
    for arr in (lat, lon, h, t):
        arr[bad] = np.nan
    return Located(lat, lon, h, t, status)


def locate_msl(
    sensor: SensorModel,
    frames: Frames,
    h_msl,
    geoid=None,
    method: str = "exact",
    engine: str = "numba",
    refraction=REFRACTION,
    tol_m: float = 1e-4,
    max_iter: int = 8,
) -> Located:
    """Locate each row's pixel on the surface of constant **orthometric** height H (above mean sea level).

    The surface is h = H + N(φ, λ) with the geoid undulation N *at the target*, not at the aircraft (50–100 km
    away N differs by metres, × 3–6 on the ground at 70–80° off nadir).  Solved as a fixed point: locate on
    h = H + N₀ with N₀ under the aircraft, take N where the ray lands, locate again, until N changes by less
    than *tol_m* (a ground shift Δx changes N by ≤ 1e-4·Δx, so the step contracts ≈ 1000-fold: 2–3 passes).

    Parameters
    ----------
    h_msl : float or array_like, shape (N,)
        Orthometric target height per row, m.
    geoid : boresight.geodesy.geoid.Geoid, optional
        Default: the shipped EGM96.

    Returns
    -------
    Located
        ``h`` is the ellipsoidal height H + N(target).  A row whose target falls outside a regional geoid grid
        gets status ``nodata``; one that has not settled after *max_iter* passes ``not_converged``.

    Examples
    --------
    >>> from boresight.geodesy.geoid import egm96
    >>> from boresight.camera import Camera
    >>> from boresight.sensor import SensorModel, Frames
    >>> sensor = SensorModel(Camera.from_focal_mm(1000, 1000, 100.0, 10.0))
    >>> frames = Frames.from_degrees(34.0, 108.0, 9000.0, 0, 0, 0, [75.0, 0], 499.5, 499.5)
    >>> out = locate_msl(sensor, frames, 500.0)
    >>> n_target = egm96().undulation(out.lat, out.lon)
    >>> bool(abs(out.h[0] - (500.0 + n_target[0])) < 1e-4)
    True
    """
    refraction = atmosphere(refraction)
    from boresight.geodesy.geoid import egm96

    geoid = geoid if geoid is not None else egm96()
    n = len(frames)
    h_msl = np.broadcast_to(np.asarray(h_msl, dtype=float), (n,))
    n_guess = np.broadcast_to(geoid.undulation(frames.lat, frames.lon), (n,)).copy()
    n_guess = np.where(
        np.isfinite(n_guess), n_guess, 0.0
    )  # a start only: off-grid aircraft, on-grid target
    settled = np.zeros(n, dtype=bool)
    for _ in range(max_iter):
        out = locate(
            sensor, frames, h_msl + n_guess, method=method, engine=engine, refraction=refraction
        )
        n_hit = geoid.undulation(out.lat, out.lon)
        ok = out.ok & np.isfinite(n_hit)
        settled = ok & (np.abs(n_hit - n_guess) <= tol_m)
        if np.all(settled | ~ok):
            break
        n_guess = np.where(ok, n_hit, n_guess)
    status = out.status.copy()
    status[out.ok & ~np.isfinite(n_hit)] = st.NODATA
    status[(status == st.OK) & ~settled] = st.NOT_CONVERGED
    bad = status != st.OK
    lat, lon, h, t = (np.where(bad, np.nan, a) for a in (out.lat, out.lon, out.h, out.slant_range))
    return Located(lat, lon, h, t, status.astype(np.int8))


def _locate_kernel(sensor: SensorModel, frames: Frames, h_t: np.ndarray) -> Located:
    """The fused numba path of :func:`locate` (same contract as the numpy path): without distortion the
    vectorised first pass, then the one-ray-at-a-time kernel on the rows it leaves (bit-identical to running
    that kernel on every row); with distortion that kernel on every row."""
    from boresight._geolocate_kernel import locate_ellipsoid_kernel

    if np.any(np.asarray(sensor.camera.distortion) != 0.0):
        rot, centre, u, v, f_u, f_v, c_u, c_v, dist, status = kernel_inputs(sensor, frames)
        n = u.shape[0]
        h_t = read_only(np.ascontiguousarray(np.atleast_1d(h_t), dtype=float))
        lat, lon, h, t = (np.empty(n) for _ in range(4))
        out_status = np.empty(n, dtype=np.int8)
        locate_ellipsoid_kernel(
            rot, centre, u, v, f_u, f_v, c_u, c_v, dist, h_t, status, lat, lon, h, t, out_status
        )
        return Located(lat, lon, h, t, out_status).failed_as_nan()
    from boresight._geolocate_kernel import locate_ellipsoid_first_pass

    r, c, u, v, f_u, f_v, c_u, c_v, dist, status = kernel_inputs(sensor, frames, rows_first=True)
    n = u.shape[0]
    k = r.shape[1]
    lat, lon, h, t = (np.empty(n) for _ in range(4))
    out_status = np.empty(n, dtype=np.int8)
    if k > 1 or f_u.shape[0] > 1:  # every quantity per row
        r = np.ascontiguousarray(np.broadcast_to(r, (9, n)))
        c = np.ascontiguousarray(np.broadcast_to(c, (3, n)))
        f_u, f_v = (np.ascontiguousarray(np.broadcast_to(f, (n,))) for f in (f_u, f_v))
        status = np.ascontiguousarray(np.broadcast_to(status, (n,)))
    h_rows = np.ascontiguousarray(np.broadcast_to(np.asarray(h_t, dtype=float), (n,)))
    # the inputs read-only whatever the job's shape made them (one compiled signature: _numba.read_only)
    r, c, f_u, f_v, status, h_rows = map(read_only, (r, c, f_u, f_v, status, h_rows))
    redo = np.empty(n, dtype=np.bool_)
    locate_ellipsoid_first_pass(
        r, c, u, v, f_u, f_v, c_u, c_v, h_rows, status, lat, lon, h, t, out_status, redo
    )
    again = np.flatnonzero(redo)
    if again.size:
        j = again if r.shape[1] > 1 else np.zeros(1, dtype=np.intp)
        out = [np.empty(again.size) for _ in range(4)]
        out_s = np.empty(again.size, dtype=np.int8)
        ro = read_only
        locate_ellipsoid_kernel(
            ro(np.ascontiguousarray(r[:, j].T).reshape(-1, 3, 3)),
            ro(np.ascontiguousarray(c[:, j].T)),
            ro(u[again]),
            ro(v[again]),
            ro(f_u[again]) if f_u.shape[0] > 1 else f_u,
            ro(f_v[again]) if f_v.shape[0] > 1 else f_v,
            c_u,
            c_v,
            dist,
            ro(h_rows[again]),
            ro(status[j]) if status.shape[0] > 1 else status,
            *out,
            out_s,
        )
        for dst, src in zip((lat, lon, h, t, out_status), (*out, out_s)):
            dst[again] = src
    return Located(lat, lon, h, t, out_status).failed_as_nan()


def _locate_refracted(sensor: SensorModel, frames: Frames, h_t, atm) -> Located | None:
    """The fused refracted path of :func:`locate` (one kernel pass, the central angle from a table of the
    frame's own): for a camera without distortion, one pose, one height below the camera and at least
    :data:`boresight.refraction.TABLE_MIN_RAYS` rows — a frame's pixels.  None where it does not apply."""
    from boresight import refraction as rf
    from boresight._geolocate_kernel import locate_refracted_first_pass
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.geoid import egm96

    n = len(frames)
    if n < rf.TABLE_MIN_RAYS or np.any(np.asarray(sensor.camera.distortion) != 0.0):
        return None
    rows_h = np.atleast_1d(h_t)
    heights = rows_h[:1]  # one height for every row (a min and a max, not a sort of a million)
    if not (np.isfinite(heights[0]) and rows_h.min() == rows_h.max()):
        return None
    r, c, u, v, f_u, f_v, c_u, c_v, dist, status = kernel_inputs(sensor, frames, rows_first=True)
    if r.shape[1] != 1 or f_u.shape[0] != 1:
        return None
    lat, lon, h0 = (float(a) for a in ecef2geodetic(c[:, 0]))
    if not h0 > heights[0]:
        return None
    n_geoid = float(np.nan_to_num(egm96().undulation(lat, lon)))
    h0m, htm = h0 - n_geoid, float(heights[0]) - n_geoid
    m_r, n_r = (float(rf.radius_in_azimuth(lat, a)) for a in (0.0, 0.5 * np.pi))
    n0, n_t = (1.0 + float(atm.refractivity(np.array(x))) for x in (h0m, htm))
    # the span of incidences from a sample of the rows — every k-th, and a row-major grid's corners; a ray
    # outside it, widened by 2 %, is located by the general path
    uu, vv = np.broadcast_to(frames.u, (n,)), np.broadcast_to(frames.v, (n,))
    if not np.any(np.isfinite(uu) & np.isfinite(vv)):
        return None
    head = np.flatnonzero(vv[: min(n, 65536)] != vv[0])
    width = (
        int(head[0]) if head.size else 1
    )  # a row-major grid's row length: its corners 0, W − 1, n − W, n − 1
    corners = [0, width - 1, n - width, n - 1]
    sample = np.unique(np.concatenate([np.arange(0, n, max(n // 4096, 1)), corners]))
    centre_s, los_s, status_s = pixel2ray(sensor, frames.take(sample))
    lat_s, _, nadir_s, az_s, _, _ = rf.vertical_frame(centre_s, los_s)
    radius_s = rf.radius_in_azimuth(lat_s, az_s) + n_geoid
    with np.errstate(invalid="ignore"):
        sigma = n0 * (radius_s + h0m) * np.sin(nadir_s) / (n_t * (radius_s + htm))
        w_s = np.arcsin(sigma[(status_s == st.OK) & (nadir_s < 0.5 * np.pi) & (sigma < 1.0)])
    if w_s.size == 0:
        return None
    poly = rf.frame_polynomial(
        atm, float(w_s.min()), float(w_s.max()), m_r + n_geoid, n_r + n_geoid, h0m, htm
    )
    if (
        poly is None
    ):  # a span the one polynomial cannot hold (rays that graze the height): the pieced table
        return None
    cam = (np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon), m_r, n_r, n_geoid, h0m, htm, n0, n_t)
    lat_o, lon_o, h_o, t_o = (np.empty(n) for _ in range(4))
    out_status, redo = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.int8)
    # the pose, the camera and the polynomial as scalars and tuples: values, not memory (see the kernel)
    args = (u, v, float(f_u[0]), float(f_v[0]), c_u, c_v, float(heights[0]), np.int8(status[0]),
            tuple(map(float, c[:, 0])), tuple(map(float, r[:, 0])), tuple(map(float, cam)), *poly)  # fmt: skip
    outs = (lat_o, lon_o, h_o, t_o, out_status)
    locate_refracted_first_pass(*args, *outs, redo)
    flagged = np.flatnonzero(redo != 0)  # one pass over the rows; the few flagged split by kind
    again, general = (flagged[redo[flagged] == k] for k in (1, 2))
    if (
        again.size
    ):  # more than one Newton step to the height (grazing, polar, above 12 km): their chords
        chord = np.stack([lat_o[again], lon_o[again], h_o[again]], axis=1)
        hit = intersect_height(np.broadcast_to(c[:, 0], chord.shape), chord, heights[0])
        for dst, src in zip(outs, (hit.lat, hit.lon, hit.h, hit.t, hit.status)):
            dst[again] = src
    if general.size:  # outside the polynomial's span: the general path
        sub = _locate_general(sensor, frames.take(general), heights, "exact", "numba", atm)
        for dst, src in zip(outs, (sub.lat, sub.lon, sub.h, sub.slant_range, sub.status)):
            dst[general] = src
    return Located(lat_o, lon_o, h_o, t_o, out_status).failed_as_nan()


def _beyond_horizon(centre, target, h_t):
    """True where the segment centre → target meets the surface of height h_t more than 1 m before the target."""
    seg = target - centre
    length = np.linalg.norm(seg, axis=-1)
    t_near, t_far = ray_ellipsoid_roots(centre, seg, A + h_t, B + h_t)
    with np.errstate(invalid="ignore", divide="ignore"):
        margin = 1.0 / np.maximum(length, 1.0)
        # the target is the far crossing: the near one lies in front of the camera
        # and well before the target
        return (t_near > 0) & (t_near < 1.0 - margin) & (t_far > 1.0 - margin)


def project(
    sensor: SensorModel, frames: Frames, lat, lon, h, refraction=REFRACTION, dem=None
) -> Projected:
    """Where ground points fall in the frames' images (docs/model.md §7).

    Parameters
    ----------
    sensor : SensorModel
    frames : Frames
        N rows (or 1, broadcast); their ``u, v`` are ignored.
    lat, lon : array_like, shape (N,)
        Geodetic latitude and longitude of the points, rad.
    h : array_like, shape (N,)
        Ellipsoidal height of the points, m.
    refraction : boresight.refraction.Atmosphere or None
        Project along the apparent direction of the refracted path (the inverse of ``locate``'s).
    dem : boresight.terrain.DEM or None
        Also test the line of sight against the terrain: a point that the ray meets the DEM more than
        1 m (or 1e-5 of the range) before is ``occluded``.

    Returns
    -------
    Projected

    Notes
    -----
    Exact inverse of :func:`locate`: a pixel → ground → pixel round trip
    closes to 1e-6 px (tests/test_geolocate.py measures ≤ 1e-7 px).
    """
    refraction = atmosphere(refraction)
    lat = np.atleast_1d(np.asarray(lat, dtype=float))
    lon = np.atleast_1d(np.asarray(lon, dtype=float))
    h = np.atleast_1d(np.asarray(h, dtype=float))
    n = max(len(frames), lat.size, lon.size, h.size)
    engine = for_job("numba", n)  # numpy for a small job in a process without numba yet
    lat, lon, h = (np.broadcast_to(a, (n,)) for a in (lat, lon, h))
    status = np.broadcast_to(row_status(frames), (n,)).copy()
    with np.errstate(invalid="ignore"):
        bad_pt = ~(
            np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h) & (np.abs(lat) <= np.pi / 2)
        )
    status[bad_pt] = st.INVALID_INPUT
    target = geodetic2ecef(lat, lon, h)
    centre = np.broadcast_to(projection_centre_ecef(sensor, frames), (n, 3))
    rel = target - centre
    if refraction is not None:
        from boresight.refraction import apparent_los

        ok_rows = status == st.OK
        if ok_rows.all():  # no row to leave out: no copies
            rel = apparent_los(refraction, centre, rel, h, engine) * np.linalg.norm(
                rel, axis=-1, keepdims=True
            )
        elif np.any(ok_rows):
            rng_ = np.linalg.norm(rel[ok_rows], axis=-1, keepdims=True)
            rel = rel.copy()
            rel[ok_rows] = (
                apparent_los(refraction, centre[ok_rows], rel[ok_rows], h[ok_rows], engine) * rng_
            )
    r = ecef_from_det(sensor, frames)
    d_det = np.swapaxes(r, -1, -2) @ rel[..., None]
    d_det = np.broadcast_to(d_det[..., 0], (n, 3))
    with np.errstate(invalid="ignore"):
        u, v, in_front = det2pixel(sensor, frames, d_det)
    u = np.broadcast_to(u, (n,)).copy()
    v = np.broadcast_to(v, (n,)).copy()
    ok = status == st.OK
    status[ok & ~in_front] = st.BEHIND_CAMERA
    ok = status == st.OK
    hidden = np.zeros(n, dtype=bool)
    hidden[ok] = _beyond_horizon(centre[ok], target[ok], h[ok])
    status[hidden] = st.BEYOND_HORIZON
    if dem is not None:
        from boresight.terrain import intersect_dem

        look = status == st.OK
        if np.any(look):
            dist = np.linalg.norm(target[look] - centre[look], axis=-1)
            chord = (target[look] - centre[look]) / dist[:, None]
            hit = intersect_dem(centre[look], chord, dem)
            t_hit, s_hit = hit.t, hit.status
            hidden_t = (s_hit == st.OK) & (t_hit < dist - np.maximum(1.0, 1e-5 * dist))
            idx = np.flatnonzero(look)
            status[idx[hidden_t]] = st.OCCLUDED
    cam = sensor.camera
    with np.errstate(invalid="ignore"):
        outside = (u < -0.5) | (u > cam.width_px - 0.5) | (v < -0.5) | (v > cam.height_px - 0.5)
    status[(status == st.OK) & outside] = st.OUTSIDE_IMAGE
    gone = (status == st.INVALID_INPUT) | (status == st.BEHIND_CAMERA)
    u[gone] = np.nan
    v[gone] = np.nan
    slant = np.linalg.norm(rel, axis=-1)
    slant = np.where(status == st.INVALID_INPUT, np.nan, slant)
    return Projected(u, v, slant, status.astype(np.int8))
