"""A frame's geometry for the inverse model, the PROJ lattice of an output block, its ground, and the exact ground → pixel projection of a block (refraction table included)."""

from __future__ import annotations

import math
import warnings

import numpy as np

from boresight import status as st
from boresight._ortho_kernel import (
    TABLE_MISS,
    lattice_kernel,
    project_kernel,
)
from boresight.chain import ecef_from_det, intrinsics, projection_centre_ecef
from boresight.errors import InputError
from boresight.orthorectify.frame import FrameGeometry
from boresight.orthorectify.grid import OrthoGrid, single_frame
from boresight.orthorectify.occlusion import occlusion_test
from boresight.sensor import Frames, SensorModel

#: lattice of the exact PROJ transform: nodes every LATTICE_STEP output pixels, or closer so that they are at
#: most LATTICE_M apart on the ground (bilinear between them: ≤ 0.1 mm from PROJ, tests/test_ortho.py)
LATTICE_STEP = 16


LATTICE_M = 50.0


def lattice_step(resolution_m: float) -> int:
    """Output pixels between lattice nodes for a grid of this resolution."""
    return int(min(LATTICE_STEP, max(1, math.floor(LATTICE_M / resolution_m))))


# refraction table: nodes in nadir angle, in height (at most this spacing, m), in azimuth
_TABLE_NADIR_NODES = 257


_TABLE_H_STEP_M = 100.0


#: two: the deviation depends on the azimuth only through the normal section's radius R, and 1/R =
#: (1 + c)/(2M) + (1 − c)/(2N) is linear in c = cos 2·azimuth; over c in [−1, 1] the table's error against the exact
#: deviation is the same to three digits with 2, 3, 5 or 9 nodes (1.2e-8 rad; tests/test_ortho.py), and 2 take the
#: table's time from 0.12–0.17 s to 0.05–0.07 s a block of the benchmark frame (docs/performance.md)
_TABLE_AZ_NODES = 2


def frame_geometry(sensor: SensorModel, frame: Frames, refraction) -> FrameGeometry:
    from boresight.chain import row_status
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.geoid import egm96

    frame = single_frame(frame)
    if row_status(frame, check_pixels=False)[0] != st.OK:
        raise InputError(
            "ortho: the frame's pose or gimbal angles are invalid (NaN or out of range)"
        )
    centre = projection_centre_ecef(sensor, frame)[0]
    rt = np.ascontiguousarray(ecef_from_det(sensor, frame)[0].T)
    lat, lon, h_cam = (float(a[0]) for a in ecef2geodetic(centre[None]))
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    axes = np.array([[-cl * co, -cl * so, -sl], [-sl * co, -sl * so, cl], [-so, co, 0.0]])
    f_u, f_v, c_u, c_v = intrinsics(sensor, frame)
    intr = np.array([float(np.ravel(f_u)[0]), float(np.ravel(f_v)[0]), c_u, c_v, h_cam])
    n_geoid = float(np.nan_to_num(egm96().undulation(np.array([lat]), np.array([lon]))[0]))
    cam = sensor.camera
    return FrameGeometry(
        centre=centre,
        rt=rt,
        axes=axes,
        intr=intr,
        dist=np.asarray(cam.distortion, dtype=float),
        width=cam.width_px,
        height=cam.height_px,
        lat=lat,
        h_cam=h_cam,
        n_geoid=n_geoid,
        atm=refraction,
    )


def refraction_table(g: FrameGeometry, c2_rng, h_rng, cn_rng):
    """Deviation (apparent − true nadir angle) on a regular grid of (cos 2·azimuth, height, cos nadir angle)
    spanning the ranges, for :func:`boresight._ortho_kernel.project_kernel`."""
    from boresight.refraction import msl_sphere, true_to_apparent

    def nodes(lo, hi, n):
        if hi - lo < 1e-12:
            return np.array([lo]), lo, 1.0
        return np.linspace(lo, hi, n), lo, (hi - lo) / (n - 1)

    c2, c0, dc = nodes(max(c2_rng[0], -1.0), min(c2_rng[1], 1.0), _TABLE_AZ_NODES)
    n_h = int(min(64, max(2, math.ceil((h_rng[1] - h_rng[0]) / _TABLE_H_STEP_M) + 1)))
    hh, h0, dh = nodes(*h_rng, n_h)
    lo, hi = max(cn_rng[0], 0.0), min(cn_rng[1], 1.0)
    if hi - lo < 1e-12:
        lo, hi = lo - 1e-9, hi + 1e-9
    cn, k0, dk = nodes(lo, hi, _TABLE_NADIR_NODES)
    C2, H_, K_ = np.meshgrid(c2, hh, cn, indexing="ij")
    azimuth = 0.5 * np.arccos(np.clip(C2, -1.0, 1.0))
    nadir = np.arccos(np.clip(K_, -1.0, 1.0))
    radius, h0_msl, ht_msl = msl_sphere(
        np.full(C2.shape, g.lat), azimuth, np.full(C2.shape, g.h_cam), H_, g.n_geoid
    )
    app = true_to_apparent(g.atm, radius, h0_msl, nadir, ht_msl)
    return np.ascontiguousarray(app - nadir), np.array([c0, dc, h0, dh, k0, dk])


def lattice_nodes(grid: OrthoGrid, transformer, row0, col0, rows, cols, step):
    """lat/lon (rad) of the lattice nodes every *step* pixels covering the block (PROJ, exact)."""
    nr = -(-(rows - 1) // step) + 1 if rows > 1 else 2
    nc = -(-(cols - 1) // step) + 1 if cols > 1 else 2
    rr = row0 + 0.5 + step * np.arange(nr, dtype=float)
    cc = col0 + 0.5 + step * np.arange(nc, dtype=float)
    C, R = np.meshgrid(cc, rr)
    t = grid.transform
    x = t.c + t.a * C + t.b * R
    y = t.f + t.d * C + t.e * R
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lon, lat = transformer.transform(x, y)
    lon = np.asarray(lon, dtype=float)
    lat = np.asarray(lat, dtype=float)
    if not (np.all(np.isfinite(lon)) and np.all(np.isfinite(lat))):
        raise InputError(f"ortho grid: CRS {grid.crs} cannot express some of the block's pixels")
    ref = lon[0, 0]
    lon = ref + np.mod(lon - ref + 180.0, 360.0) - 180.0
    return np.radians(lat), np.radians(lon)


def to_wgs84(crs):
    import pyproj

    try:
        return pyproj.Transformer.from_crs(
            pyproj.CRS.from_user_input(crs), "EPSG:4326", always_xy=True
        )
    except pyproj.exceptions.CRSError as exc:
        raise InputError(f"--crs {crs!r}: {exc}") from None


def block_ground(grid, transformer, dem, height, row0, col0, rows, cols):
    """(lat, lon, h, ok) of the block's pixel centres, flat arrays, and the lattice (lat, lon nodes)."""
    step = lattice_step(max(grid.ground_resolution))
    lat_n, lon_n = lattice_nodes(grid, transformer, row0, col0, rows, cols, step)
    n = rows * cols
    lat = np.empty(n)
    lon = np.empty(n)
    lattice_kernel(lat_n, lon_n, float(step), 0, 0, rows, cols, lat, lon)
    if dem is not None:
        h, s = dem.height(lat, lon)
        ok = s == st.OK
    else:
        h = np.full(n, float(height))
        ok = np.ones(n, dtype=bool)
    return lat, lon, h, ok, (lat_n, lon_n)


def view_angles(g: FrameGeometry, chord):
    """(cos nadir angle, cos 2·azimuth) of unit chords at the projection centre."""
    cn = chord @ g.axes[0]
    north, east = chord @ g.axes[1], chord @ g.axes[2]
    hz = north * north + east * east
    with np.errstate(invalid="ignore", divide="ignore"):
        c2 = np.where(hz > 0, (north * north - east * east) / hz, 1.0)
    return cn, c2


def chords(g: FrameGeometry, lat, lon, h):
    from boresight.geodesy import geodetic2ecef

    rel = geodetic2ecef(lat, lon, h) - g.centre
    return rel / np.linalg.norm(rel, axis=-1, keepdims=True)


def pad_range(lo, hi, frac=1e-3, eps=1e-7):
    span = hi - lo
    return lo - frac * span - eps, hi + frac * span + eps


def block_table(g: FrameGeometry, lat_n, lon_n, h_rng):
    """The refraction table of a block: its (cos 2·azimuth, cos nadir) span from the lattice nodes at the
    block's lowest and highest ground, padded; points that still fall outside make :func:`project_block`
    widen it."""
    lat = np.concatenate([lat_n.ravel()] * 2)
    lon = np.concatenate([lon_n.ravel()] * 2)
    h = np.repeat(np.asarray(h_rng, dtype=float), lat_n.size)
    cn, c2 = view_angles(g, chords(g, lat, lon, h))
    return (float(c2.min()), float(c2.max())), (float(cn.min()), float(cn.max()))


def project_block(g: FrameGeometry, lat, lon, h, ok, max_range_m, dem, lattice, shape, occlusion):
    """(u, v, status) of the block's ground points (*shape*: rows, cols); occlusion tested against *dem*."""
    n = lat.shape[0]
    u = np.empty(n)
    v = np.empty(n)
    chord = np.empty((n, 3))
    rng = np.empty(n)
    status = np.empty(n, dtype=np.uint8)
    max_r = np.inf if max_range_m is None else float(max_range_m)
    args = (lat, lon, h, ok, g.centre, g.rt, g.axes, g.intr, g.dist, g.width, g.height, max_r)
    outs = (u, v, chord, rng, status)
    if g.atm is None:
        table = (np.zeros((1, 1, 2)), np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0]))
        project_kernel(*args, *table, False, *outs)
    else:
        hv = h[ok]
        h_rng = (float(hv.min()), float(hv.max())) if hv.size else (0.0, 0.0)
        c2_rng, cn_rng = block_table(g, *lattice, h_rng)
        for _ in range(3):
            table = refraction_table(
                g, pad_range(*c2_rng), pad_range(*h_rng, eps=1e-3), pad_range(*cn_rng)
            )
            project_kernel(*args, *table, True, *outs)
            miss = status == TABLE_MISS
            if not np.any(miss):
                break
            cn, c2 = view_angles(g, chord[miss])
            c2_rng = (min(c2_rng[0], float(c2.min())), max(c2_rng[1], float(c2.max())))
            cn_rng = (min(cn_rng[0], float(cn.min())), max(cn_rng[1], float(cn.max())))
        else:
            raise RuntimeError("ortho: the refraction table does not cover the block")
    if dem is not None:
        occlusion_test(g, chord, rng, dem, status, shape, occlusion)
    return u, v, status
