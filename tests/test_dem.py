"""DEM reading and first-hit intersection (docs/model.md §6.2, issue #3)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from _factories import fan_of_rays
from boresight import status as st
from boresight.errors import FileFormatError, InputError
from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
from boresight.geodesy.geoid import egm96
from boresight.simulate.terrain import fractal_dem
from boresight.terrain import dem_from_array, first_hit_bruteforce, intersect_dem, read_dem

AGREE_M = 1.0e-3  # docs/terrain.md: ≤ 1 mm against a brute-force 1 m march + 1 mm bisection (measured ≤ 0.98 mm)


def rays_towards(rng, dem, n, tilt_deg=(70.0, 85.0), alt=(8000.0, 10000.0), inset=0.25):
    """Cameras over the DEM's south-west quarter looking north-east-ish, so most rays hit inside it."""
    lat_min, lat_max, lon_min, lon_max = dem.bounds
    lat = lat_min + (lat_max - lat_min) * rng.uniform(0.05, inset, n)
    lon = lon_min + (lon_max - lon_min) * rng.uniform(0.05, inset, n)
    h = rng.uniform(*alt, n)
    tilt = np.radians(rng.uniform(*tilt_deg, n))
    az = np.radians(rng.uniform(20.0, 70.0, n))
    o = geodetic2ecef(lat, lon, h)
    d_ned = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], axis=1)
    return o, (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0]


@pytest.fixture(scope="module")
def rugged():
    # fractal, 2 km relief, 30 m posts, 60 km square
    return fractal_dem(size_km=60.0, post_m=30.0, relief_m=2000.0, seed=7)


def _agree_or_brute_missed_a_clip(a, b, o, d, dem):
    """Hits agree to AGREE_M, or the kernel found an earlier, genuine crossing that is shorter than the brute
    force's 1 m step (a ridge clipped by a grazing ray) — checked by a 1 cm scan around it."""
    from boresight.geodesy import ecef2geodetic

    ok = a[4] == st.OK
    dist = np.linalg.norm(
        geodetic2ecef(a[0], a[1], a[2]) - geodetic2ecef(b[0], b[1], b[2]), axis=-1
    )
    clipped = 0
    for i in np.flatnonzero(ok & (dist >= AGREE_M)):
        assert a[3][i] < b[3][i]  # the kernel's hit is the earlier one
        t = a[3][i] + np.arange(-1.0, 1.0, 0.01)
        lat, lon, h = ecef2geodetic(o[i] + np.multiply.outer(t, d[i]))
        f = h - dem.height(lat, lon)[0]
        assert np.all(f[:95] > 0) and np.any(
            f[100:] <= 0
        )  # above before, below after: a real crossing
        negative = np.flatnonzero(f[100:] <= 0)
        assert negative.size * 0.01 < 1.0 + 1e-9  # shorter than the brute-force step
        clipped += 1
    return clipped


def test_first_hit_agrees_with_bruteforce_on_rugged_terrain(rugged):
    rng = np.random.default_rng(11)
    o, d = rays_towards(rng, rugged, 150)
    a = intersect_dem(o, d, rugged)
    b = first_hit_bruteforce(o, d, rugged, step_m=1.0)
    assert np.array_equal(a[4], b[4])
    ok = a[4] == st.OK
    assert ok.sum() >= 100
    clipped = _agree_or_brute_missed_a_clip(a, b, o, d, rugged)
    assert clipped == 1  # measured: 1 of 120 (a 0.9 m clip the brute force steps over)
    terrain, ts = rugged.height(a[0][ok], a[1][ok])
    assert (
        np.abs(terrain - a[2][ok]).max() < 1e-5
    )  # the hit is on the terrain surface (measured 1.7e-6 m)


def test_iterate_fails_or_lands_wrong_where_first_hit_does_not(rugged):
    """Documents the common fixed-point scheme on the same kind of rays (measured figures in docs/terrain.md)."""
    rng = np.random.default_rng(12)
    o, d = rays_towards(rng, rugged, 3000)
    first = intersect_dem(o, d, rugged)
    it = intersect_dem(o, d, rugged, method="iterate")
    hit = first[4] == st.OK
    failed = hit & (it[4] != st.OK)
    both = hit & (it[4] == st.OK)
    dist = np.linalg.norm(
        geodetic2ecef(first[0], first[1], first[2]) - geodetic2ecef(it[0], it[1], it[2]), axis=-1
    )
    wrong = both & (dist > 1.0)
    frac_failed, frac_wrong = failed.sum() / hit.sum(), wrong.sum() / hit.sum()
    print(
        f"iterate on {hit.sum()} hitting rays at 70–85°: {frac_failed:.1%} not converged/failed, "
        f"{frac_wrong:.1%} converged to a wrong (hidden) point"
    )
    assert frac_failed + frac_wrong > 0.05  # it fails visibly often on this terrain
    # where iterate lands wrong it lands *behind* the first hit (a hidden surface)
    assert np.all(it[3][wrong] > first[3][wrong])


def test_ridge_hides_the_valley():
    # flat 0 m plain at 34° N with a 1000 m ridge running north–south 20 km east of the camera
    n = 2001
    post = 30.0
    dlat = post / 111_320.0
    dlon = post / (111_320.0 * np.cos(np.radians(34.0)))
    h = np.zeros((n, n))
    x = np.arange(n) * post
    ridge = 1000.0 * np.exp(-(((x - 21_000.0) / 300.0) ** 2))
    h += ridge[None, :]
    dem = dem_from_array(h, 34.0, 108.0, dlat, dlon)
    lat, lon = (
        np.radians(34.0 + 1000 * dlat),
        np.radians(108.0 + 100 * dlon),
    )  # 3 km from the west edge
    o = geodetic2ecef(lat, lon, 3000.0)[None]
    # aim at the plain 26 km east: the straight line meets the ridge (18 km east, 1000 m) first;
    # aim 10 km east: the plain in front of the ridge
    for target_km, expect_ridge in ((26.0, True), (10.0, False)):
        tgt = geodetic2ecef(lat, lon + np.radians(target_km * 1000 / post * dlon), 0.0)[None]
        d = (tgt - o) / np.linalg.norm(tgt - o)
        a = intersect_dem(o, d, dem)
        assert a[4][0] == st.OK
        east_km = (np.degrees(a[1][0]) - 108.0) / dlon * post / 1000
        if expect_ridge:
            assert 19.5 < east_km < 21.0 and a[2][0] > 500.0  # the ridge's face, not the valley
            it = intersect_dem(o, d, dem, method="iterate")
            # the fixed-point scheme starts from the mean height and lands on the hidden plain behind
            assert it[4][0] == st.OK and abs(it[2][0]) < 1.0 and it[3][0] > a[3][0] + 5000.0
        else:
            assert abs(east_km - 3.0 - target_km) < 0.05


def test_dted_tile_decodes(shared_data):
    dem = read_dem(shared_data / "dem" / "n00_e006_3arc_v2.dt1")
    assert dem.datum == "egm96" and dem.h.shape == (1201, 1201)
    assert abs(np.degrees(dem.lat0)) < 1e-12 and abs(np.degrees(dem.lon0) - 6.0) < 1e-12
    assert abs(np.degrees(dem.dlat) - 3 / 3600) < 1e-15
    lat = dem.lat0 + np.arange(1201)[:, None] * dem.dlat
    lon = dem.lon0 + np.arange(1201)[None, :] * dem.dlon
    h_msl = dem.h - egm96().undulation(lat, lon)
    assert np.isnan(dem.h).sum() == 4072  # voids (−32767) → NaN
    i, j = np.unravel_index(np.nanargmax(h_msl), h_msl.shape)
    assert abs(h_msl[i, j] - 1979.0) < 1e-3  # Pico de São Tomé
    assert abs(np.degrees(lat[i, 0]) - 0.269) < 0.001 and abs(np.degrees(lon[0, j]) - 6.542) < 0.001
    assert np.nanmin(h_msl) > -7.0 - 1e-3 and abs(np.nanmin(h_msl) + 7.0) < 1e-3
    assert abs(h_msl[0, 0]) < 1e-3 and abs(h_msl[-1, -1]) < 1e-3  # ocean corners
    # a void post: its neighbourhood has no height
    vi, vj = np.argwhere(np.isnan(dem.h))[0]
    _, s = dem.height(lat[vi, 0], lon[0, vj])
    assert s == st.NODATA


def test_grazing_rays_on_dted_agree_with_bruteforce(shared_data):
    dem = read_dem(shared_data / "dem" / "n00_e006_3arc_v2.dt1")
    # looking east-north-east at the peak, 80–88° off nadir
    o, d = fan_of_rays(0.2, 6.3, 3000.0, 60, (80.0, 88.0), (55.0, 80.0), seed=5)
    a = intersect_dem(o, d, dem)
    b = first_hit_bruteforce(o, d, dem, step_m=1.0)
    assert np.array_equal(a[4], b[4])
    ok = a[4] == st.OK
    assert ok.sum() == 27  # measured (seeded): 27 of 60 hit
    assert _agree_or_brute_missed_a_clip(a, b, o, d, dem) == 0  # measured: every hit within 1 mm


def test_a_ray_that_leaves_the_grid_and_goes_below_every_post_is_outside_dem():
    """A ray that passes over a grid's edge above the terrain and goes below its lowest post just beyond it, never
    crossing the surface, is ``outside_dem`` (it left the DEM before meeting the terrain), whatever points the march
    stopped at: 60 rays at 30–60° off nadir over each edge of a 200² grid, crossing it 130–300 m above the terrain, as the
    brute-force 1 m march says (docs/model-notes.md, issue 45 session 26)."""
    rng = np.random.default_rng(41)
    h = 100.0 + rng.uniform(0.0, 5.0, (200, 200))
    dem = dem_from_array(h, 10.0, 20.0, 0.001, 0.001, datum="ellipsoid")
    n = 60
    edge = rng.integers(0, 4, n)
    along = rng.uniform(20.0, 180.0, n)
    tilt = np.radians(rng.uniform(30.0, 60.0, n))
    # beyond the edge by as much as the ray drops 130–300 m in (so that it crosses the edge above every post)
    beyond = rng.uniform(130.0, 300.0, n) * np.tan(tilt) / 111_000.0 / 0.001
    # the aim point (row, column) beyond the edge, at height 0 (below every post)
    row = np.select([edge == 0, edge == 1], [-beyond, 199.0 + beyond], along)
    col = np.select([edge == 2, edge == 3], [-beyond, 199.0 + beyond], along)
    target = geodetic2ecef(
        np.radians(10.0 + 0.001 * row), np.radians(20.0 + 0.001 * col), np.zeros(n)
    )
    # the camera inward of the edge, so that the ray crosses it above the terrain on its way down
    inward = np.stack([np.select([edge == 0, edge == 1], [1.0, -1.0], 0.0),
                       np.select([edge == 2, edge == 3], [1.0, -1.0], 0.0)], 1)  # fmt: skip
    lat_t, lon_t = np.radians(10.0 + 0.001 * row), np.radians(20.0 + 0.001 * col)
    alt = 3000.0
    horiz = alt * np.tan(tilt)
    lat_c = lat_t + inward[:, 0] * horiz / 6_378_137.0
    lon_c = lon_t + inward[:, 1] * horiz / (6_378_137.0 * np.cos(lat_t))
    o = geodetic2ecef(lat_c, lon_c, np.full(n, alt))
    d = (target - o) / np.linalg.norm(target - o, axis=1, keepdims=True)
    got = intersect_dem(o, d, dem)
    assert np.all(got[4] == st.OUTSIDE_DEM), np.unique(got[4], return_counts=True)
    brute = first_hit_bruteforce(o, d, dem, step_m=1.0)
    assert np.array_equal(brute[4], got[4])


def test_the_dted_scenes_ray_that_steps_out_below_every_post_is_outside_dem(shared_data):
    """The ray of benchmarks/bench_dem_real.py's scene (pixel 213, 130) that leaves the DTED tile through its west
    edge 159 m above the lowest post and steps, in one 20 km segment's block skips, from inside the grid to below
    every post outside it: ``outside_dem``, as the brute-force march says (it was ``no_intersection``: the march
    had not stopped at a point outside the grid)."""
    dem = read_dem(shared_data / "dem" / "n00_e006_3arc_v2.dt1")
    o = np.array([[6343942.032734568, 740961.6843553666, 29805.131750199118]])
    d = np.array([[-0.010234441854863795, -0.996981638695359, -0.07696017349406152]])
    assert intersect_dem(o, d, dem)[4][0] == st.OUTSIDE_DEM
    assert first_hit_bruteforce(o, d, dem, step_m=1.0)[4][0] == st.OUTSIDE_DEM


def test_statuses_outside_nodata_and_bad_files(tmp_path, rugged):
    lat_min, lat_max, lon_min, lon_max = rugged.bounds
    # a camera 100 km west of the DEM looking west: never over it
    lat, lon = 0.5 * (lat_min + lat_max), lon_min - np.radians(1.0)
    o = geodetic2ecef(lat, lon, 9000.0)[None]
    d = (ecef_from_ned(lat, lon) @ np.array([0.0, -np.sin(1.3), np.cos(1.3)]))[None]
    assert intersect_dem(o, d, rugged)[4][0] == st.OUTSIDE_DEM
    # a void under the hit
    h = np.full((200, 200), 100.0)
    h[90:110, 90:110] = np.nan
    dem = dem_from_array(h, 10.0, 20.0, 0.001, 0.001)
    lat, lon = np.radians(10.1), np.radians(20.1)
    o = geodetic2ecef(lat, lon, 5000.0)[None]
    d = (ecef_from_ned(lat, lon) @ np.array([0.0, 0.0, 1.0]))[None]
    assert intersect_dem(o, d, dem)[4][0] == st.NODATA
    # not a DEM; a GeoTIFF without a vertical datum
    (tmp_path / "x.tif").write_text("not a raster")
    with pytest.raises(FileFormatError):
        read_dem(tmp_path / "x.tif")
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    path = tmp_path / "utm.tif"
    rows, cols = np.mgrid[0:100, 0:120]
    data = (2.0 * cols + 1.0 * rows).astype(
        np.float32
    )  # a tilted plane: bilinear resampling is exact
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=120,
        height=100,
        count=1,
        dtype="float32",
        crs="EPSG:32649",
        transform=from_origin(500_000.0, 3_800_000.0, 30.0, 30.0),
    ) as dst:
        dst.write(data, 1)
    with pytest.raises(InputError, match="vertical datum"):
        read_dem(path)
    with pytest.raises(InputError, match="egm2008"):
        read_dem(path, datum="egm2008")
    dem = read_dem(path, datum="ellipsoid")
    # the post at row 50, col 60 (pixel centre) of the UTM raster, sampled through the reprojection
    import pyproj

    x, y = 500_000.0 + 30.0 * 60.5, 3_800_000.0 - 30.0 * 50.5
    lon_, lat_ = pyproj.Transformer.from_crs("EPSG:32649", "EPSG:4326", always_xy=True).transform(
        x, y
    )
    val, s = dem.height(np.radians(lat_), np.radians(lon_))
    assert (
        s == st.OK and abs(val - data[50, 60]) < 0.035
    )  # measured 0.031 m (the reprojected grid is not UTM-aligned)


def test_dem_with_refraction_and_occlusion_in_project(rugged):
    """locate on the DEM with refraction, then project back: same pixel, and not occluded; a point behind a
    ridge is reported occluded."""
    import boresight as bs
    from boresight.geolocate import locate_dem, project
    from boresight.refraction import STANDARD

    lat_min, lat_max, lon_min, lon_max = rugged.bounds
    sensor = bs.SensorModel(bs.Camera.from_focal_mm(2048, 2048, 300.0, 7.5), "roll-pitch")
    rng = np.random.default_rng(2)
    n = 400
    lat_c = np.degrees(0.5 * (lat_min + lat_max))
    lon_c = np.degrees(lon_min) + 0.02
    frames = bs.Frames.from_degrees(
        lat_c,
        lon_c,
        10_000.0,
        0.0,
        0.0,
        0.0,
        [-74.0, 0.0],
        rng.uniform(0, 2047, n),
        rng.uniform(0, 2047, n),
    )
    loc = locate_dem(sensor, frames, rugged, refraction=STANDARD)
    assert loc.ok.sum() > 0.9 * n
    back = project(sensor, frames, loc.lat, loc.lon, loc.h, refraction=STANDARD, dem=rugged)
    ok = loc.ok & (back.status == st.OK)
    assert ok.sum() >= loc.ok.sum() - 2  # the located points are visible (grazing ties aside)
    err = np.hypot(back.u - frames.u, back.v - frames.v)[ok]
    # ≤ 1e-4 px but for rays grazing a ridge, where the hit height (and so the refraction) flips between passes
    # measured: 399 of 400 within 6.6e-5 px; one ray grazing a ridge at 0.040 px
    assert np.sum(err >= 1e-4) <= 1 and err.max() < 0.05
    plain = locate_dem(sensor, frames, rugged, refraction=None)
    both = loc.ok & plain.ok
    shift = np.linalg.norm(
        geodetic2ecef(loc.lat, loc.lon, loc.h) - geodetic2ecef(plain.lat, plain.lon, plain.h),
        axis=-1,
    )
    assert 1.0 < np.median(shift[both]) < 100.0  # refraction at ~35 km slant range from 10 km
    # a point under the terrain surface (200 m below a located hit) is hidden by the terrain in front of it
    i = np.flatnonzero(loc.ok)[0]
    hidden = project(
        sensor, frames.take(np.array([i])), loc.lat[i], loc.lon[i], loc.h[i] - 200.0, dem=rugged
    )
    assert hidden.status[0] == st.OCCLUDED


def test_kernel_cubics_follow_the_exact_geodetic_coordinates(rugged):
    """The march's Hermite cubics of (row, column, height) along a ray, against numpy's converged geodetic
    conversion: ≤ 6e-6 m in height and ≤ 7e-7 cells (21 µm on these 30 m posts; measured 4.8e-6 m and 5.6e-7
    cells) over the 20 km segments, anywhere between the camera and the ground, 0–89° off nadir."""
    from boresight.geodesy import ecef2geodetic
    from boresight.terrain import intersect_height
    from boresight.terrain._first_hit_kernel import _SEG_M, _ev, _fit, grid_constants

    rng = np.random.default_rng(3)
    o, d = rays_towards(rng, rugged, 200, tilt_deg=(0.0, 89.0))
    t_ground = intersect_height(o, d, np.full(o.shape[0], -100.0))[3]
    geo = grid_constants(rugged)
    x = np.linspace(0.0, 1.0, 61)
    worst = np.zeros(3)
    for k in range(o.shape[0]):
        ta = rng.uniform(0.0, max(0.0, t_ground[k] - _SEG_M))
        ci, cj, ch = _fit(*o[k], *d[k], ta, _SEG_M, geo)
        lat, lon, h = ecef2geodetic(o[k] + np.multiply.outer(ta + x * _SEG_M, d[k]))
        exact = ((lat - rugged.lat0) / rugged.dlat, (lon - rugged.lon0) / rugged.dlon, h)
        for q, c in enumerate((ci, cj, ch)):
            worst[q] = max(worst[q], np.abs(np.array([_ev(c, xx) for xx in x]) - exact[q]).max())
    assert worst[0] < 7e-7 and worst[1] < 7e-7 and worst[2] < 6e-6, worst


def test_block_steps_end_at_the_edge_on_the_cubic_itself(rugged):
    """A block step's exit (:func:`_dim_step`) is solved on a coordinate's whole cubic, whose cubic term reaches
    3.2e-3 cells over a 20 km segment of these 30 m posts (measured; ≤ 3.5e-3 asserted): over the step the
    coordinate stays inside the block's edges to 3e-7 cells (measured 1.4e-7), and a step by the series ends on
    the edge to 1e-6 cells (measured 7.0e-7: the series' next terms, 5e-9 of a 128-cell step), ≪ the 1e-4 cells
    a step goes past an edge."""
    from boresight.terrain._first_hit_kernel import _SEG_M, _dim_step, _ev, _fit, grid_constants

    rng = np.random.default_rng(31)
    o, d = rays_towards(rng, rugged, 150, tilt_deg=(0.0, 89.0))
    geo = grid_constants(rugged)
    s = np.linspace(0.0, 1.0, 2001)
    worst_inside = worst_edge = c3_max = 0.0
    series = 0
    for k in range(o.shape[0]):
        ci, cj, _ = _fit(*o[k], *d[k], rng.uniform(0.0, 20_000.0), _SEG_M, geo)
        for c in (ci, cj):
            c3_max = max(c3_max, abs(c[3]))
            for blk in (8, 32, 128):
                x = rng.uniform(0.0, 0.9)
                f = _ev(c, x)
                b = np.floor(f / blk)
                lo, hi = b * blk - 1e-4, (b + 1) * blk + 1e-4
                step = _dim_step(c, x, f, lo, hi)
                assert step > 0.0
                xs = x + min(step, 1.0 - x) * s
                along = c[0] + xs * (c[1] + xs * (c[2] + xs * c[3]))
                worst_inside = max(worst_inside, np.max(lo - along), np.max(along - hi))
                rate = c[1] + 2 * c[2] * x + 3 * c[3] * x * x
                k_curv = (c[2] + 3 * c[3] * x) * ((hi if rate > 0 else lo) - f) / rate**2
                if abs(k_curv) < 1e-3 and x + step <= 1.0:  # the series: the step ends on the edge
                    series += 1
                    end = _ev(c, x + step)
                    worst_edge = max(worst_edge, min(abs(end - lo), abs(end - hi)))
    assert series > 500
    assert c3_max < 3.5e-3, c3_max
    assert worst_inside < 3e-7, worst_inside
    assert worst_edge < 1e-6, worst_edge


def test_kernel_arctangent_series():
    import math

    from boresight.terrain._first_hit_kernel import _atan2_near

    rng = np.random.default_rng(4)
    for y, x in zip(rng.uniform(-0.2, 0.2, 20_000), rng.uniform(0.5, 2.0, 20_000)):
        assert abs(_atan2_near(y, x) - math.atan2(y, x)) <= 2.3e-16 * max(
            1.0, abs(math.atan2(y, x))
        )
    for y, x in (
        (1.0, -1.0),
        (-3.0, 0.0),
        (0.0, -2.0),
        (5.0, 1.0),
    ):  # off the series: math.atan2 itself
        assert _atan2_near(y, x) == math.atan2(y, x)


def test_pyramid_is_conservative():
    """Cell and block maxima in float32 are never below the float64 posts; voids are +inf, beyond the grid −inf."""
    from boresight.terrain._first_hit_kernel import build_pyramid

    rng = np.random.default_rng(5)
    h = rng.uniform(-400.0, 8000.0, (301, 203)) + 1e-3 * rng.random((301, 203))
    h[17, 40] = np.nan
    cell, flat, offs, rows, cols, sizes = build_pyramid(h, (16, 4))
    hh = np.where(np.isnan(h), np.inf, h)
    exact = np.maximum(np.maximum(hh[:-1, :-1], hh[:-1, 1:]), np.maximum(hh[1:, :-1], hh[1:, 1:]))
    fin = np.isfinite(exact)
    assert np.all(cell.astype(float) >= exact) and np.all(
        cell.astype(float)[fin] - exact[fin] < 1e-3
    )
    assert np.isinf(cell[16:18, 39:41]).all()
    for lev, b in enumerate(sizes):
        blocks = (
            flat[offs[lev] : offs[lev] + rows[lev] * cols[lev]]
            .reshape(rows[lev], cols[lev])
            .astype(float)
        )
        for bi, bj in ((0, 0), (rows[lev] - 1, cols[lev] - 1), (3, 5)):
            ref = exact[bi * b : (bi + 1) * b, bj * b : (bj + 1) * b].max()
            assert ref <= blocks[bi, bj] <= ref + 1e-3 or (
                np.isinf(ref) and np.isinf(blocks[bi, bj])
            )
    with pytest.raises(ValueError, match="power of two"):
        build_pyramid(h, (12,))


def test_first_hit_steep_inside_and_upward_rays(rugged):
    """Near-nadir rays, rays starting inside the height envelope (a camera on a mountain side) and rays
    pointing up agree with the brute force; upward rays from above the envelope never hit."""
    rng = np.random.default_rng(12)
    o, d = rays_towards(rng, rugged, 60, tilt_deg=(0.0, 30.0))
    a = intersect_dem(o, d, rugged)
    b = first_hit_bruteforce(o, d, rugged, step_m=1.0)
    assert np.array_equal(a[4], b[4]) and (a[4] == st.OK).all()
    assert _agree_or_brute_missed_a_clip(a, b, o, d, rugged) == 0
    # inside the envelope: 1 m above the terrain somewhere in the middle, looking 60–89° off nadir
    lat_min, lat_max, lon_min, lon_max = rugged.bounds
    lat = lat_min + (lat_max - lat_min) * rng.uniform(0.3, 0.7, 60)
    lon = lon_min + (lon_max - lon_min) * rng.uniform(0.3, 0.7, 60)
    ground, _ = rugged.height(lat, lon)
    o = geodetic2ecef(lat, lon, ground + 1.0)
    tilt = np.radians(rng.uniform(60.0, 89.0, 60))
    az = rng.uniform(0, 2 * np.pi, 60)
    d_ned = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], axis=1)
    d = (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0]
    a = intersect_dem(o, d, rugged)
    b = first_hit_bruteforce(o, d, rugged, step_m=1.0)
    assert np.array_equal(a[4], b[4]) and (a[4] == st.OK).sum() > 40
    assert _agree_or_brute_missed_a_clip(a, b, o, d, rugged) <= 1
    # pointing up from above the envelope
    a = intersect_dem(geodetic2ecef(lat, lon, 9000.0), -d, rugged)
    assert np.all(a[4] != st.OK)


def test_first_hit_across_the_antimeridian():
    """A DEM straddling ±180° longitude: rays over it hit, in the right place (the kernel's longitudes are taken
    relative to the DEM's centre)."""
    h = fractal_dem(
        lat0_deg=-16.0, lon0_deg=179.8, size_km=40.0, post_m=90.0, relief_m=800.0, seed=2
    ).h
    dem = dem_from_array(
        h, -16.0, 179.8, 90.0 / 111_320.0, 90.0 / (111_320.0 * np.cos(np.radians(16.0)))
    )
    assert np.degrees(dem.bounds[3]) > 180.0
    rng = np.random.default_rng(6)
    o, d = rays_towards(rng, dem, 80, tilt_deg=(40.0, 80.0), alt=(4000.0, 6000.0))
    a = intersect_dem(o, d, dem)
    b = first_hit_bruteforce(o, d, dem, step_m=1.0)
    assert np.array_equal(a[4], b[4]) and (a[4] == st.OK).sum() > 50
    assert _agree_or_brute_missed_a_clip(a, b, o, d, dem) <= 1
    east = np.degrees(a[1][a[4] == st.OK])
    assert (
        np.any(east < -179.0)
        and np.all((east > 179.0) | (east < -179.0))
        and np.all(np.abs(east) <= 180.0)
    )


def test_locate_dem_in_chunks_equals_one_pass(rugged, monkeypatch):
    import boresight as bs
    from boresight import geolocate
    from boresight.refraction import STANDARD

    sensor = bs.SensorModel(bs.Camera.from_focal_mm(1024, 1024, 300.0, 7.5), "roll-pitch")
    lat_min, lat_max, lon_min, _ = rugged.bounds
    rng = np.random.default_rng(8)
    u, v = rng.uniform(0, 1023, 300), rng.uniform(0, 1023, 300)
    u[5] = np.nan
    frames = bs.Frames.from_degrees(
        np.degrees(0.5 * (lat_min + lat_max)),
        np.degrees(lon_min) + 0.02,
        10_000.0,
        0.0,
        0.0,
        0.0,
        [-74.0, 0.0],
        u,
        v,
    )
    for kw in ({}, {"refraction": STANDARD}, {"method": "iterate"}):
        whole = geolocate.locate_dem(sensor, frames, rugged, **kw)
        monkeypatch.setattr(geolocate, "DEM_CHUNK_ROWS", 7)
        parts = geolocate.locate_dem(sensor, frames, rugged, **kw)
        monkeypatch.undo()
        assert whole.status[5] == st.INVALID_INPUT and whole.ok.sum() > (
            50 if kw.get("method") else 250
        )
        for f in ("lat", "lon", "h", "slant_range", "status"):
            assert np.array_equal(getattr(whole, f), getattr(parts, f), equal_nan=f != "status"), (
                kw,
                f,
            )


@pytest.mark.parametrize("n", [300, 40_000])
def test_a_march_without_positions_gives_the_same_distances_and_statuses(rugged, n):
    """``positions=False`` (an occlusion test's march) skips the hits' geodetic coordinates only: the distances and
    statuses bit for bit those of the full march — hits, misses, rays leaving the DEM, rays not ok on entry — with
    the serial build (few rays) and the threaded one."""
    import boresight as bs
    from boresight.chain import pixel2ray

    sensor = bs.SensorModel(bs.Camera.from_focal_mm(1024, 1024, 300.0, 7.5), "roll-pitch")
    lat_min, lat_max, lon_min, _ = rugged.bounds
    rng = np.random.default_rng(16)
    u, v = rng.uniform(-200, 1223, n), rng.uniform(-400, 1023, n)
    frames = bs.Frames.from_degrees(np.degrees(0.5 * (lat_min + lat_max)), np.degrees(lon_min) + 0.02,
                                    10_000.0, 0.0, 0.0, 0.0, [-74.0, 0.0], u, v)  # fmt: skip
    centre, los, status = pixel2ray(sensor, frames)
    status[::97] = st.INVALID_INPUT
    los[1::7] *= -1.0  # upwards: no terrain met
    los[3::11, 2] += 0.3  # towards the pole, grazing: some leave the DEM first
    los /= np.linalg.norm(los, axis=1, keepdims=True)
    full = intersect_dem(centre, los, rugged, in_status=status)
    bare = intersect_dem(centre, los, rugged, in_status=status, positions=False)
    assert {st.OK, st.INVALID_INPUT} <= set(np.unique(full.status))
    assert len(set(np.unique(full.status))) >= 3
    assert np.array_equal(bare.t, full.t) and np.array_equal(bare.status, full.status)
    assert bare.lat.size == bare.lon.size == bare.h.size == 0


def test_compiled_slopes_are_the_numpy_slopes_bit_for_bit(rugged, monkeypatch):
    """The compiled ``dem_slope`` (what the live locator turns on, for calls under 4 096 points) gives numpy's
    slopes to the last bit: points inside, on posts, on the edges and outside, next to voids (one-sided and
    cell-gradient differences), on a grid wider than 180° across the antimeridian, and on a window of a DEM file
    (a neighbour's cell not held: the numpy code's WindowMiss)."""
    from boresight.terrain import dem as dem_module
    from boresight.terrain.dem import DEMWindow, WindowMiss, dem_from_array, dem_slope

    rng = np.random.default_rng(7)
    holed = rugged.h.copy()
    holed[rng.integers(0, holed.shape[0], 300), rng.integers(0, holed.shape[1], 300)] = np.nan
    wide = dem_from_array(
        rng.normal(0, 300, (40, 200)), 10.0, 60.0, 0.05, 1.5
    )  # 298.5° of longitude
    for dem in (rugged, replace(rugged, h=holed), wide):
        lat0, lon0, n, m, _, _ = dem.whole_grid
        for trial in range(20):
            k = int(rng.integers(1, 600))
            lat = lat0 + rng.uniform(-2.0, n + 1.0, k) * dem.dlat
            lon = lon0 + rng.uniform(-2.0, m + 1.0, k) * dem.dlon
            on_posts = rng.random(k) < 0.2
            lat[on_posts] = lat0 + rng.integers(0, n, on_posts.sum()) * dem.dlat
            if trial % 4 == 0:
                lon = (lon + np.pi) % (2 * np.pi) - np.pi  # the same points written across ±180°
            monkeypatch.setattr(dem_module, "_slope_compiled", lambda: False)
            ref = dem_slope(dem, lat, lon)
            monkeypatch.setattr(dem_module, "_slope_compiled", lambda: True)
            np.testing.assert_array_equal(dem_slope(dem, lat, lon), ref)
    # one latitude for many longitudes (broadcast): the same
    lat0, lon0, n, m, _, _ = rugged.whole_grid
    lat, lon = lat0 + 50.5 * rugged.dlat, lon0 + np.arange(10, 40) * 1.3 * rugged.dlon
    monkeypatch.setattr(dem_module, "_slope_compiled", lambda: False)
    ref = dem_slope(rugged, lat, lon)
    monkeypatch.setattr(dem_module, "_slope_compiled", lambda: True)
    np.testing.assert_array_equal(dem_slope(rugged, lat, lon), ref)
    # a window whose posts stop short of a neighbour: both raise WindowMiss (the caller reads more)
    lat0, lon0, n, m, _, _ = rugged.whole_grid
    h_lo, h_hi = rugged.envelope
    window = replace(
        rugged, h=np.ascontiguousarray(rugged.h[10:30, 10:30]), lat0=lat0 + 10 * rugged.dlat,
        lon0=lon0 + 10 * rugged.dlon, window=DEMWindow(10, 10, n, m, lat0, lon0, h_lo, h_hi, rugged.h_mean),
    )  # fmt: skip
    inside = (
        lat0 + rng.uniform(12, 27, 50) * rugged.dlat,
        lon0 + rng.uniform(12, 27, 50) * rugged.dlon,
    )
    edge = (np.array([lat0 + 28.5 * rugged.dlat]), np.array([lon0 + 20.0 * rugged.dlon]))
    got = []
    for flag in (False, True):
        monkeypatch.setattr(dem_module, "_slope_compiled", lambda flag=flag: flag)
        got.append(dem_slope(window, *inside))
        with pytest.raises(WindowMiss):
            dem_slope(window, *edge)
    np.testing.assert_array_equal(got[0], got[1])
    np.testing.assert_array_equal(got[0], dem_slope(rugged, *inside))


def test_the_batched_entry_and_positions_are_each_rays_own_bits(rugged, monkeypatch):
    """The first-hit kernel enters its rays, and converts their hits to latitude, longitude and height, a batch at a
    time in loops without branches (vectorised), whether the ray's origin is above the height envelope or inside
    it; a ray whose entry or conversion takes another path (no root ahead, a hit too far from the DEM's centre
    for the arctangent series) is done by the one-ray code.  Checked: the batch's values are the one-ray code's bit for bit, both paths are taken, and a
    ray's results do not depend on the rays it shares a batch with (the rays shuffled) and are the serial build's
    (which marches one ray at a time) — also across the antimeridian, and on a grid 298° wide."""
    from boresight.terrain._first_hit_kernel import (
        _BATCH,
        _SEG_M,
        _atan2_near,
        _enter_batch,
        _fit_from,
        _geodetic_sc,
        _node,
        _node_at,
        _positions_batch,
        _scaled_root,
        _wrap_pi,
        grid_constants,
    )
    from boresight.terrain.dem import dem_from_array
    from boresight.terrain.first_hit import dem_grid_constants

    rng = np.random.default_rng(21)
    o, d = rays_towards(rng, rugged, 3 * _BATCH, tilt_deg=(0.0, 88.0), alt=(100.0, 12_000.0))
    d[
        ::7
    ] *= -1.0  # away from the terrain: above the envelope, no root ahead (the march's own entry)
    h_max = rugged.envelope[1]
    h_top = h_max + max(0.05, 2e-6 * abs(h_max))
    ia2, ib2 = 1.0 / (6378137.0 + h_top) ** 2, 1.0 / (6356752.314245179 + h_top) ** 2
    geo = grid_constants(rugged)
    ray, ent = np.empty(6 * _BATCH), np.empty(20 * _BATCH)
    paths = {"above": 0, "inside": 0, "march": 0}
    for r0 in range(0, o.shape[0], _BATCH):
        _enter_batch(o, d, r0, _BATCH, h_top, ia2, ib2, geo, ray, ent)
        for k in range(_BATCH):
            r = r0 + k
            above = np.sum(o[r, :2] ** 2) * ia2 + o[r, 2] ** 2 * ib2 > 1.0
            t_top, s_top = _scaled_root(*o[r], *d[r], h_top)
            if ent[13 * _BATCH + k] == 0.0:
                assert above and s_top != st.OK  # the series is in range on this DEM
                paths["march"] += 1
                continue
            paths["above" if above else "inside"] += 1
            if above:  # the one-ray code's two entries
                assert s_top == st.OK
                p = o[r] + t_top * d[r]
            else:
                t_top, p = 0.0, o[r]
            n0 = _node(*p, *_geodetic_sc(*p, 1), *d[r], geo)
            cubics = np.ravel(_fit_from(*o[r], *d[r], t_top, _SEG_M, geo, n0))
            assert ent[k] == t_top
            assert np.array_equal(ent[_BATCH + k : 13 * _BATCH : _BATCH], cubics)
            # the node at the first segment's end, where the next segment starts
            n1 = _node_at(*o[r], *d[r], t_top + _SEG_M, geo)
            assert np.array_equal(ent[14 * _BATCH + k : 20 * _BATCH : _BATCH], n1)
    assert min(paths.values()) > 0.1 * o.shape[0], (
        paths
    )  # origins above and inside the envelope, no root

    # the conversion of hits: on the DEM, across the antimeridian, and over grids 60° and 298° wide (across it
    # too), where the series is out of range off their centres: (DEM, its span in latitude and longitude, °)
    wide = dem_from_array(rng.normal(0.0, 300.0, (121, 241)), -30.0, 0.0, 0.5, 0.25)
    across = dem_from_array(rng.normal(0.0, 300.0, (41, 41)), -16.0, 179.9, 0.005, 0.005)
    widest = dem_from_array(rng.normal(0.0, 300.0, (40, 200)), 10.0, 60.0, 0.05, 1.5)
    cases = ((rugged, 0.2, 0.2, False), (across, 0.2, 0.2, False), (wide, 30.0, 60.0, True),
             (widest, 1.9, 298.0, True))  # fmt: skip
    for dem, span_lat, span_lon, far in cases:
        gc = dem_grid_constants(dem)
        lat_c, lon_c = gc[8], gc[9]
        lat = lat_c + rng.uniform(-0.5, 0.5, _BATCH) * np.radians(span_lat)
        lon = lon_c + rng.uniform(-0.5, 0.5, _BATCH) * np.radians(span_lon)
        target = geodetic2ecef(lat, lon, rng.uniform(0.0, 2000.0, _BATCH))
        orig = target + rng.normal(0.0, 20_000.0, (_BATCH, 3))
        th = np.linalg.norm(target - orig, axis=1)
        los = (target - orig) / th[:, None]
        hit = np.where(np.arange(_BATCH) % 9 == 0, -1.0, th)  # some rays without a hit
        for k in range(_BATCH):
            ray[k::_BATCH] = np.concatenate([orig[k], los[k]])
        out = np.full((3, _BATCH), np.nan)
        _positions_batch(ray, hit, 0, _BATCH, gc, ent, out[0], out[1], out[2])
        fallback = 0
        for k in range(_BATCH):
            if hit[k] < 0.0:
                assert np.all(out[:, k] == 0.0)
                continue
            p = orig[k] + hit[k] * los[k]
            sphi, cphi, hh, _ = _geodetic_sc(*p, 2)
            y_lat, x_lat = sphi * gc[1] - cphi * gc[0], cphi * gc[1] + sphi * gc[0]
            y_lon, x_lon = p[1] * gc[3] - p[0] * gc[2], p[0] * gc[3] + p[1] * gc[2]
            fallback += ent[3 * _BATCH + k] == 0.0
            one = (
                lat_c + _atan2_near(y_lat, x_lat),
                _wrap_pi(lon_c + _atan2_near(y_lon, x_lon)),
                hh,
            )
            assert tuple(out[:, k]) == one, (k, tuple(out[:, k]), one)
            assert -np.pi < out[1, k] <= np.pi
        assert (fallback > 5) if far else fallback == 0, fallback
        if dem is across:  # both sides of ±180° among the hits
            lons = out[1][hit >= 0.0]
            assert np.any(lons > 3.1) and np.any(lons < -3.1)

    # a ray's results whatever batch it is in (the rays shuffled), and those of the serial build, one ray at a time
    from boresight import _numba

    n = _numba.PARALLEL_MIN_ROWS + 500
    o, d = rays_towards(rng, rugged, n, tilt_deg=(60.0, 88.0), alt=(1500.0, 10_000.0))
    in_status = np.zeros(n, np.int8)
    in_status[::37] = st.INVALID_INPUT
    perm = rng.permutation(n)
    a = intersect_dem(o, d, rugged, in_status=in_status)
    b = intersect_dem(o[perm], d[perm], rugged, in_status=in_status[perm])
    h = fractal_dem(
        lat0_deg=-16.0, lon0_deg=179.8, size_km=40.0, post_m=90.0, relief_m=800.0, seed=2
    ).h
    am = dem_from_array(
        h, -16.0, 179.8, 90.0 / 111_320.0, 90.0 / (111_320.0 * np.cos(np.radians(16.0)))
    )
    oa, da = rays_towards(rng, am, n, tilt_deg=(40.0, 80.0), alt=(4000.0, 6000.0))
    a_am = intersect_dem(oa, da, am)
    monkeypatch.setattr(_numba, "PARALLEL_MIN_ROWS", 10**9)
    c = intersect_dem(o, d, rugged, in_status=in_status)
    c_am = intersect_dem(oa, da, am)
    assert len(set(np.unique(a.status))) >= 3
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x[perm], y) and np.array_equal(x, z)
    east = a_am.lon[a_am.status == st.OK]
    assert np.any(east > 3.1) and np.any(east < -3.1)  # hits on both sides of ±180°
    for x, z in zip(a_am, c_am):
        assert np.array_equal(x, z)


def _refracted_dem_gap_m(monkeypatch, name, value):
    """`locate_dem` with refraction on 2 km of fractal relief, 75° off nadir from 10 km (128² rays), then again
    with ``geolocate.<name>`` set to *value*: the same statuses (> 99 % ok) asserted, and the distance (m) between
    the two runs' hits."""
    from _factories import oblique_over_relief
    from boresight import geolocate

    dem, sensor, frames = oblique_over_relief(128)
    first = geolocate.locate_dem(sensor, frames, dem)
    monkeypatch.setattr(geolocate, name, value)
    second = geolocate.locate_dem(sensor, frames, dem)
    assert np.array_equal(first.status, second.status) and first.ok.mean() > 0.99
    ok = first.ok
    return np.linalg.norm(
        geodetic2ecef(first.lat[ok], first.lon[ok], first.h[ok])
        - geodetic2ecef(second.lat[ok], second.lon[ok], second.h[ok]),
        axis=1,
    )


def test_a_raised_chords_march_from_the_hit_below_it_finds_the_march_from_the_camera(monkeypatch):
    """With refraction each pass after the first marches a chord raised above the last one (the path reaches a
    higher height nearer the camera) from a metre before the last hit, not from the camera: a raised chord clears
    what the one below it cleared.  On 2 km of fractal relief, 75° off nadir from 10 km (128² rays): the same
    statuses, and hits ≤ 0.3 mm from those of marching every pass from the camera (measured 0.21 mm, median
    1.1 µm: a march from elsewhere has other 20 km segments, whose cubics differ by µm, and a ray can then stop one
    pass sooner or later at the 5 cm test; 0.042 mm with 6 km segments)."""
    assert _refracted_dem_gap_m(monkeypatch, "_RESTART_BEFORE_M", np.inf).max() < 3e-4


def test_a_pass_over_most_rows_on_every_row_finds_the_gathered_passes_hits(monkeypatch):
    """A refracted DEM pass with at least 75 % of its rows still to do runs on every row, passing the done ones by,
    rather than gathering the others (geolocate._WHOLE_PASS): its refraction table then spans every row's target
    height, which moves the chords within the table's tolerance.  On 2 km of fractal relief, 75° off nadir from
    10 km (128² rays, one table): the same statuses and hits ≤ 2 µm from those of gathering every pass (measured
    1.2 µm here, 0.82 µm on the 1024² frame of benchmarks/bench_dem.py, 0.03 µm on the DTED scene; with the pieced
    table before the run's polynomials, 0.16 and 0.97 µm; docs/model-notes.md)."""
    # every pass gathers its rows
    assert _refracted_dem_gap_m(monkeypatch, "_WHOLE_PASS", np.inf).max() < 2e-6


def test_a_pass_walked_from_its_base_hit_finds_the_march_from_there(monkeypatch):
    """A refracted DEM pass after the first walks each chord from a metre before its base hit, on the geodetic
    coordinates about that hit taken to second order (geolocate._WALK_M = 20 m), and marches it only where the walk
    does not decide.  On 2 km of fractal relief, 75° off nadir from 10 km (128² rays; 97 % of the rows walked to
    their hit): the same statuses, and hits ≤ 60 µm from those of marching every pass from there (measured 52 µm,
    p99.9 11 µm; a grazing ray turns a µm of height into tens along it)."""
    assert _refracted_dem_gap_m(monkeypatch, "_WALK_M", 0.0).max() < 6e-5


def test_the_walks_geodetic_coordinates_are_the_exact_ones_to_a_third_of_a_micrometre():
    """The walk's second-order geodetic coordinates about a hit (terrain._first_hit_kernel.local_setup) against the
    exact conversion, over 2 000 random points within 0.08 rad of a DEM's centre at −500 … 9 000 m and rays in every
    direction 20 m either side of them: ≤ 0.4 µm across (measured 0.29 µm) and ≤ 10 nm in height (measured 2 nm,
    the reference conversion's own rounding)."""
    from boresight import _numba
    from boresight.terrain import _first_hit_kernel as fk
    from boresight.terrain.first_hit import dem_grid_constants

    _numba.load()
    rng = np.random.default_rng(29)
    dem = dem_from_array(np.zeros((101, 101)), 33.5, 107.5, 1e-2, 1e-2)
    geo = dem_grid_constants(dem)
    worst_xy = worst_h = 0.0
    for _ in range(2000):
        lat = geo[8] + rng.uniform(-0.08, 0.08)
        lon = geo[9] + rng.uniform(-0.08, 0.08)
        h = rng.uniform(-500.0, 9000.0)
        q = geodetic2ecef(lat, lon, h)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        o = q - 20.0 * d + rng.normal(size=3)  # the ray passes within a few metres of the point
        c = fk.local_setup(*o, *d, lat, lon, h, geo)
        assert c[15]
        for s in (0.0, 13.0, 27.0, 40.0):
            lat_s = lat + c[9] + s * (c[10] + s * c[11])
            lon_s = lon + c[12] + s * (c[13] + s * c[14])
            h_s = c[6] + s * (c[7] + s * c[8])
            exact = np.array(ecef2geodetic(o + s * d)).ravel()
            worst_xy = max(
                worst_xy, 6.4e6 * max(abs(lat_s - exact[0]), abs(lon_s - exact[1]) * np.cos(lat))
            )
            worst_h = max(worst_h, abs(h_s - exact[2]))
            # row and column follow the same quadratics
            assert abs(c[0] + s * (c[1] + s * c[2]) - (geo[4] + (lat_s - geo[8]) * geo[6])) < 1e-9
    assert worst_xy < 4e-7 and worst_h < 1e-8, (worst_xy, worst_h)


def test_the_first_chord_to_the_lowest_height_finds_the_hits_of_the_first_chord_to_the_mean(
    monkeypatch,
):
    """The first refracted pass's chords go to the DEM's lowest height, so that every later chord is raised above it
    and starts from its hit (geolocate._FIRST_TO_LOWEST); a path that turns back above that height takes its chord
    to the mean height, as every path did before.  Against the first chords to the mean height — the same fixed
    point, found to the 5 cm of hit height at which a row stops, which a grazing ray turns into millimetres along
    it: on 2 km of fractal relief, 75° off nadir from 10 km (128² rays), the same statuses and hits ≤ 2.5 mm apart
    (measured 2.2 mm, p99 0.23 mm, median 1.5 µm); on a fan of near-horizon rays from 6 km (86–89.5° off nadir)
    over 400 km of relief with a pit to −400 m, 417 of whose hits come from paths that never reach the lowest
    height: the same statuses, and hits 1.7 mm apart at the median and ≤ 6 cm for 99 % (measured 5.7 cm: these rays
    meet the terrain at a fraction of a degree) — but 8 of the 2 309 hits, on rays that graze a ridge, settle on
    another crossing up to 2.2 km away with either first chord (docs/model-notes.md)."""
    import boresight as bs
    from boresight import geolocate
    from boresight.chain import pixel2ray
    from boresight.refraction import STANDARD, refract_los

    assert _refracted_dem_gap_m(monkeypatch, "_FIRST_TO_LOWEST", False).max() < 2.5e-3
    monkeypatch.setattr(geolocate, "_FIRST_TO_LOWEST", True)
    relief = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=400.0, post_m=300.0, relief_m=2000.0, seed=3
    )
    h = relief.h.copy()
    h[0, 0] = -400.0  # a pit far from the rays: the lowest height
    dem = dem_from_array(h, *np.degrees([relief.lat0, relief.lon0, relief.dlat, relief.dlon]))
    sensor = bs.SensorModel(bs.Camera.from_focal_mm(64, 64, 30.0, 7.5), "roll-pitch")
    nadir = np.linspace(86.0, 89.5, 4096)
    frames = bs.Frames.from_degrees(35.8, 110.15, 6000.0, 0.0, 0.0, 0.0, np.c_[-nadir, 0 * nadir], 31.5,
                                    31.5)  # fmt: skip
    centre, los, _ = pixel2ray(sensor, frames)
    misses_lowest = ~refract_los(STANDARD, centre, los, dem.envelope[0])[1]
    first = geolocate.locate_dem(sensor, frames, dem)
    monkeypatch.setattr(geolocate, "_FIRST_TO_LOWEST", False)
    second = geolocate.locate_dem(sensor, frames, dem)
    assert np.array_equal(first.status, second.status)
    ok = first.ok
    assert np.count_nonzero(ok & misses_lowest) >= 400
    gap = np.linalg.norm(
        geodetic2ecef(first.lat[ok], first.lon[ok], first.h[ok])
        - geodetic2ecef(second.lat[ok], second.lon[ok], second.h[ok]),
        axis=1,
    )
    assert np.median(gap) < 2e-3 and np.quantile(gap, 0.99) < 6e-2, np.quantile(gap, [0.5, 0.99])
    assert np.count_nonzero(gap > 1.0) <= 10, np.count_nonzero(gap > 1.0)


def test_a_walk_across_the_antimeridian_finds_the_march(monkeypatch):
    """The walk's longitudes are taken about the DEM's centre and wrapped to (−π, π], as the march's are: a
    refracted frame 70° off nadir from 6 km over 800 m of relief straddling ±180° (256² rays, hits on both sides):
    the same statuses, and hits ≤ 60 µm from marching every pass (measured 36 µm)."""
    import boresight as bs
    from boresight import geolocate

    h = fractal_dem(
        lat0_deg=-16.0, lon0_deg=179.8, size_km=40.0, post_m=90.0, relief_m=800.0, seed=2
    ).h
    dem = dem_from_array(
        h, -16.0, 179.8, 90.0 / 111_320.0, 90.0 / (111_320.0 * np.cos(np.radians(16.0)))
    )
    sensor = bs.SensorModel(bs.Camera.from_focal_mm(256, 256, 20.0, 7.5), "roll-pitch")
    uu, vv = np.meshgrid(np.arange(256.0), np.arange(256.0))
    frames = bs.Frames.from_degrees(
        -15.82, -179.87, 6000.0, 0.0, 0.0, 0.0, [70.0, 0.0], uu.ravel(), vv.ravel()
    )
    walked = geolocate.locate_dem(sensor, frames, dem)
    monkeypatch.setattr(geolocate, "_WALK_M", 0.0)
    marched = geolocate.locate_dem(sensor, frames, dem)
    assert np.array_equal(walked.status, marched.status) and walked.ok.all()
    east = walked.lon[walked.ok]
    assert np.any(east > np.radians(179.99)) and np.any(east < np.radians(-179.99))
    assert np.all((-np.pi < east) & (east <= np.pi))
    gap = np.linalg.norm(
        geodetic2ecef(walked.lat, walked.lon, walked.h)
        - geodetic2ecef(marched.lat, marched.lon, marched.h),
        axis=1,
    )
    assert gap.max() < 6e-5, gap.max()
