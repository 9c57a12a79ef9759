"""Orthorectification (issue 13): geometry against the inverse model, occlusion against a brute-force march,
a painted-ground round trip, the COG product and the CLI.  Figures asserted here are the ones docs/ortho.md
states."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pyproj
import pytest
import rasterio
from tests._factories import run

import boresight as bs
from boresight import status as st
from boresight.geodesy import geodetic2ecef
from boresight.geodesy.conversions import ecef_from_ned
from boresight.orthorectify import (
    LATTICE_STEP,
    OrthoGrid,
    default_grid,
    ortho,
    ortho_blocks,
)
from boresight.orthorectify.geometry import block_ground, to_wgs84
from boresight.terrain import dem_from_array, first_hit_bruteforce, read_dem

W, H = 400, 300
SENSOR = bs.SensorModel(bs.Camera.from_focal_mm(W, H, 300.0, 7.5), "roll-pitch")
VISIBLE, OCCLUDED, OUTSIDE = 1, 2, 3


def aim(lat, lon, h, tlat, tlon, th):
    """A frame at (lat, lon, h) (deg, m) whose image centre looks at the target (roll-pitch gimbal:
    yaw = azimuth − 90°, α = −off-nadir)."""
    c = geodetic2ecef(np.radians([lat]), np.radians([lon]), np.array([h]))[0]
    t = geodetic2ecef(np.radians([tlat]), np.radians([tlon]), np.array([th]))[0]
    ned = ecef_from_ned(np.radians(lat), np.radians(lon)).T @ (t - c)
    az = math.degrees(math.atan2(ned[1], ned[0]))
    off = math.degrees(math.atan2(math.hypot(ned[0], ned[1]), ned[2]))
    return bs.Frames.from_degrees(lat, lon, h, az - 90.0, 0.0, 0.0, [-off, 0.0], 0.0, 0.0)


def hill_dem(lat_c=34.2, lon_c=108.45, peak_m=600.0, sigma_km=1.0):
    """Smooth synthetic terrain: a Gaussian hill on a gentle slope, 0.001° posts (ellipsoidal heights)."""
    lat = 34.0 + 0.001 * np.arange(501)
    lon = 108.0 + 0.001 * np.arange(801)
    dy = (lat[:, None] - lat_c) * 111.0
    dx = (lon[None, :] - lon_c) * 92.0
    h = 200.0 + 5.0 * dx + peak_m * np.exp(-(dx**2 + dy**2) / (2 * sigma_km**2))
    return dem_from_array(h, 34.0, 108.0, 0.001, 0.001, datum="ellipsoid", name="hill")


def uv_image():
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    return np.stack([uu, vv])


def ground_points(o):
    """The output pixel centres' ground points, transformed by PROJ at full resolution (independent of the
    lattice)."""
    t = o.grid.transform
    r, c = np.mgrid[0 : o.grid.height, 0 : o.grid.width]
    x = t.c + t.a * (c + 0.5)
    y = t.f + t.e * (r + 0.5)
    tr = pyproj.Transformer.from_crs(o.grid.crs, "EPSG:4326", always_xy=True)
    lon, lat = tr.transform(x.ravel(), y.ravel())
    return np.radians(lat), np.radians(lon)


def check_geometry(frame, dem, tol_px):
    o = ortho(SENSOR, frame, uv_image(), dem=dem, refraction=bs.STANDARD)
    lat, lon = ground_points(o)
    h, hs = dem.height(lat, lon, engine="numpy")
    p = bs.project(SENSOR, frame, lat, lon, h, refraction=bs.STANDARD, dem=dem)
    vis = o.mask.ravel()
    # no_terrain: a void at the point or on its line of sight (project calls the latter ok)
    ok = (p.status == st.OK) & (hs == st.OK) & (o.status.ravel() != 5)
    both = vis & ok
    err = max(
        np.max(np.abs(o.data[0].ravel()[both] - p.u[both])),
        np.max(np.abs(o.data[1].ravel()[both] - p.v[both])),
    )
    assert err <= tol_px, err
    # the status agrees with project --dem's pixel for pixel but for grazing rays at the 1 m tolerance
    occluded = o.status.ravel() == OCCLUDED
    assert np.sum(vis != ok) <= 1e-5 * vis.size
    assert np.all((p.status[occluded] == st.OCCLUDED) | (p.status[occluded] == st.OK))
    return o, err


@pytest.mark.slow
@pytest.mark.parametrize("tilt_h", [(75, 10_000.0), (85, 4_000.0)])
def test_uv_bands_hold_the_inverse_model_image_position_over_a_hill(tilt_h):
    off, h_cam = tilt_h
    dem = hill_dem()
    # the image centre on the summit: the upper half of the image sees the ground behind it
    rng_km = h_cam / 1000.0 * math.tan(math.radians(off))
    frame = aim(34.2, 108.45 - rng_km / 92.0, h_cam, 34.2, 108.45, 800.0)
    o, err = check_geometry(frame, dem, tol_px=1e-3)
    counts = np.bincount(o.status.ravel(), minlength=6)
    assert counts[VISIBLE] > 1000 and counts[OCCLUDED] > 1000  # the hill hides ground behind it


def test_uv_bands_hold_the_inverse_model_image_position_over_the_dted_tile(shared_data):
    dem = read_dem([shared_data / "dem" / "n00_e006_3arc_v2.dt1"])
    # São Tomé's eastern ridges from 7.4 km up over the sea, 80° off nadir
    frame = aim(0.18, 7.0, 7_400.0, 0.18, 6.62, 900.0)
    o, err = check_geometry(frame, dem, tol_px=1e-3)
    counts = np.bincount(o.status.ravel(), minlength=6)
    assert counts[VISIBLE] > 1000 and counts[OCCLUDED] > 100


def test_lattice_ground_points_agree_with_proj_everywhere():
    """Bilinear between PROJ-exact lattice nodes ≤ 50 m apart: ≤ 0.05 mm from PROJ at full resolution on 2, 20
    and 100 m grids 260 km from the zone's central meridian (measured 0.022 mm)."""
    from affine import Affine

    for res in (2.0, 20.0, 100.0):
        grid = OrthoGrid("EPSG:32649", Affine(res, 0, 240_000.0, 0, -res, 3_800_000.0), 300, 200)
        lat, lon, _, _, _ = block_ground(grid, to_wgs84(grid.crs), None, 0.0, 0, 0, 200, 300)
        o = type("O", (), {"grid": grid})
        lat_p, lon_p = ground_points(o)
        p = geodetic2ecef(lat, lon, np.zeros_like(lat))
        q = geodetic2ecef(lat_p, lon_p, np.zeros_like(lat))
        err = np.max(np.linalg.norm(p - q, axis=-1))
        assert err < 5e-5, (res, err)
    assert LATTICE_STEP == 16


def test_occlusion_matches_a_brute_force_march_away_from_boundaries(rng):
    """Against the pure-numpy 1 m march of the chord: no pixel farther than one output pixel from a visibility
    boundary is misclassified (checked on 150 pixels, a third of them next to a boundary)."""
    from scipy import ndimage

    dem = hill_dem()
    frame = aim(
        34.2, 108.45 - 10 * math.tan(math.radians(78)) / 92.0, 10_000.0, 34.2, 108.45, 800.0
    )
    o = ortho(SENSOR, frame, uv_image()[:1], dem=dem, refraction=None)
    known = (o.status == VISIBLE) | (o.status == OCCLUDED)
    occ = o.status == OCCLUDED
    # Chebyshev distance (output pixels) of every pixel to the nearest pixel of the other class
    d_occ = ndimage.distance_transform_cdt(~occ, metric="chessboard")
    d_vis = ndimage.distance_transform_cdt(occ, metric="chessboard")
    dist = np.where(occ, d_vis, d_occ)
    near = np.argwhere(known & (dist <= 2))
    far = np.argwhere(known & (dist > 2))
    pick = np.concatenate(
        [
            near[rng.choice(len(near), 50, replace=False)],
            far[rng.choice(len(far), 100, replace=False)],
        ]
    )
    lat, lon = ground_points(o)
    flat = pick[:, 0] * o.grid.width + pick[:, 1]
    h, _ = dem.height(lat[flat], lon[flat])
    centre = bs.chain.projection_centre_ecef(SENSOR, frame)[0]
    target = geodetic2ecef(lat[flat], lon[flat], h)
    rel = target - centre
    d = np.linalg.norm(rel, axis=-1)
    out = first_hit_bruteforce(
        np.broadcast_to(centre, rel.shape), rel / d[:, None], dem, step_m=2.0
    )
    t_hit, s_hit = out[3], out[4]
    brute_occ = (s_hit == st.OK) & (t_hit < d - np.maximum(1.0, 1e-5 * d))
    wrong = brute_occ != occ[pick[:, 0], pick[:, 1]]
    assert np.all(dist[pick[wrong, 0], pick[wrong, 1]] <= 1)
    assert wrong.sum() <= 2


def test_sampled_occlusion_differs_from_exact_only_next_to_boundaries():
    """The default ``sampled`` occlusion against marching every pixel (``exact``), over the whole grid at 75°,
    80° and 85°: every pixel it classifies differently is next to (Chebyshev distance 1) a pixel the exact march
    puts in the other class."""
    from scipy import ndimage

    dem = hill_dem()
    for off, h_cam in ((75, 10_000.0), (80, 6_000.0), (85, 4_000.0)):
        rng_km = h_cam / 1000.0 * math.tan(math.radians(off))
        frame = aim(34.2, 108.45 - rng_km / 92.0, h_cam, 34.2, 108.45, 800.0)
        exact = ortho(SENSOR, frame, uv_image()[:1], dem=dem, occlusion="exact")
        fast = ortho(SENSOR, frame, uv_image()[:1], dem=dem, grid=exact.grid)
        occ = exact.status == OCCLUDED
        known = (exact.status == VISIBLE) | occ
        assert occ.sum() > 1000
        wrong = known & (fast.status != exact.status)
        box = np.ones((3, 3), dtype=bool)
        near_occ = ndimage.binary_dilation(occ, structure=box)
        near_vis = ndimage.binary_dilation(exact.status == VISIBLE, structure=box)
        assert np.all(np.where(occ, near_vis, near_occ)[wrong])
        assert np.array_equal(fast.status[~known], exact.status[~known])


def test_painted_ground_round_trip():
    """A smooth pattern (wavelength 120 output pixels) painted on the ground, rendered into the oblique image
    with the forward model (locate on the DEM), orthorectified back.  Away from occluding edges the RMS
    difference where visible is 0.34 % of the amplitude (asserted ≤ 0.5 %), the worst pixel 15 %.  Ortho
    pixels that fall within one image pixel of an occluding edge in the image (7.9 % of the visible ones here:
    ground just behind a ridge, which the image squeezes against the ridge line) mix the ridge and the ground
    behind it, as any resampling of the image must: RMS 4.2 % over all visible pixels (docs/ortho.md)."""
    from scipy import ndimage

    dem = hill_dem()
    frame = aim(
        34.2, 108.45 - 10 * math.tan(math.radians(75)) / 92.0, 10_000.0, 34.2, 108.45, 800.0
    )
    grid = default_grid(SENSOR, frame, dem=dem, refraction=bs.STANDARD)
    wavelength = 120 * grid.resolution[0]
    to_xy = pyproj.Transformer.from_crs("EPSG:4326", grid.crs, always_xy=True)

    def pattern(lat, lon):
        x, y = to_xy.transform(np.degrees(lon), np.degrees(lat))
        k = 2 * np.pi / wavelength
        return np.sin(k * np.asarray(x)) * np.cos(k * np.asarray(y))

    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    f = frame.with_pixels(uu.ravel(), vv.ravel())
    loc = bs.locate(SENSOR, f, dem=dem, refraction=bs.STANDARD)
    hit = (loc.status == st.OK).reshape(H, W)
    image = np.where(loc.status == st.OK, pattern(loc.lat, loc.lon), 0.0).reshape(1, H, W)
    o = ortho(SENSOR, frame, image, dem=dem, grid=grid, refraction=bs.STANDARD)
    lat, lon = ground_points(o)
    truth = pattern(lat, lon).reshape(o.grid.height, o.grid.width)
    # occluding edges in the image: neighbouring pixels whose ground lies > 50 m apart in range
    centre = bs.chain.projection_centre_ecef(SENSOR, frame)[0]
    rng_img = np.linalg.norm(geodetic2ecef(loc.lat, loc.lon, loc.h) - centre, axis=-1).reshape(H, W)
    rng_img[~hit] = np.nan
    jump = np.zeros((H, W), dtype=bool)
    with np.errstate(invalid="ignore"):
        dv = ~(np.abs(np.diff(rng_img, axis=0)) <= 50)
        du = ~(np.abs(np.diff(rng_img, axis=1)) <= 50)
    jump[:-1] |= dv
    jump[1:] |= dv
    jump[:, :-1] |= du
    jump[:, 1:] |= du
    jump = ndimage.binary_dilation(jump)
    m = o.mask
    ui = np.clip(np.rint(np.nan_to_num(o.u)), 0, W - 1).astype(int)
    vi = np.clip(np.rint(np.nan_to_num(o.v)), 0, H - 1).astype(int)
    edge = m & jump[vi, ui]
    diff_all = o.data[0][m] - truth[m]
    diff = o.data[0][m & ~edge] - truth[m & ~edge]
    rms = float(np.sqrt(np.mean(diff**2)))
    assert m.sum() > 100_000
    assert edge.sum() / m.sum() <= 0.09
    assert rms <= 0.005, rms
    assert np.max(np.abs(diff)) <= 0.2
    assert float(np.sqrt(np.mean(diff_all**2))) <= 0.05


def test_blocks_give_the_whole_grid_result_and_bounded_pieces():
    dem = hill_dem()
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    grid = default_grid(SENSOR, frame, dem=dem, resolution_m=8.0)
    whole = ortho(SENSOR, frame, uv_image(), dem=dem, grid=grid)
    pieces = list(ortho_blocks(SENSOR, frame, uv_image(), grid, dem=dem, block=64))
    assert all(b.status.shape[0] <= 64 and b.status.shape[1] <= 64 for b in pieces)
    assert len(pieces) == -(-grid.width // 64) * -(-grid.height // 64)
    status = np.zeros_like(whole.status)
    data = np.full_like(whole.data, np.nan)
    for b in pieces:
        r, c = b.status.shape
        status[b.row0 : b.row0 + r, b.col0 : b.col0 + c] = b.status
        data[:, b.row0 : b.row0 + r, b.col0 : b.col0 + c] = b.data
    assert np.array_equal(status, whole.status)
    m = whole.mask
    # the lattice nodes and the refraction table follow the blocks: 4e-5 px apart (both ≤ 1e-3 px from exact)
    assert np.max(np.abs(data[:, m] - whole.data[:, m])) < 1e-4


def test_the_refraction_tables_two_azimuth_nodes_are_as_good_as_nine(monkeypatch):
    """The ortho's deviation table takes 2 nodes in c = cos 2·azimuth (1/R is linear in c): over c in [−1, 1], 1 500
    random points from 10 km, 0–2 000 m targets, its error against the exact deviation (true_to_apparent) is that of
    9 nodes to 5e-10 rad (measured 2.9e-10 rad, 4.5e-6 px at the benchmark frame's 15 560 px focal length), at most
    6e-8 rad at 75–85° off nadir and 2e-9 rad at 25–60° (measured 4.39e-8 against 4.37e-8 with 9 nodes, and
    1.38e-9 both: the height's 100 m nodes)."""
    from boresight._ortho_kernel import _table_dev
    from boresight.orthorectify import geometry as G
    from boresight.refraction import msl_sphere, true_to_apparent

    assert G._TABLE_AZ_NODES == 2
    g = G.frame_geometry(SENSOR, aim(34.0, 108.0, 10_000.0, 34.3, 108.0, 0.0), bs.STANDARD)
    rng = np.random.default_rng(12)
    grazing = (math.cos(math.radians(85.0)), math.cos(math.radians(75.0)))
    for cn_rng, bound in ((grazing, 6e-8), ((0.5, 0.9), 2e-9)):
        c2_rng, h_rng, n = (-1.0, 1.0), (0.0, 2000.0), 1500
        c2, hh, cn = rng.uniform(*c2_rng, n), rng.uniform(*h_rng, n), rng.uniform(*cn_rng, n)
        nadir = np.arccos(cn)
        radius, h0m, htm = msl_sphere(
            np.full(n, g.lat), 0.5 * np.arccos(c2), np.full(n, g.h_cam), hh, g.n_geoid
        )
        exact = true_to_apparent(g.atm, radius, h0m, nadir, htm) - nadir
        err = {}
        for nodes in (2, 9):
            monkeypatch.setattr(G, "_TABLE_AZ_NODES", nodes)
            table, grid = G.refraction_table(
                g, G.pad_range(*c2_rng), G.pad_range(*h_rng, eps=1e-3), G.pad_range(*cn_rng)
            )
            assert table.shape[0] == nodes
            got = np.array([_table_dev(table, grid, c2[i], hh[i], cn[i]) for i in range(n)])
            err[nodes] = np.abs(got - exact)
        assert np.max(np.abs(err[2] - err[9])) < 5e-10
        assert err[2].max() < bound, err[2].max()


def test_compiled_dem_height_equals_numpy(rng):
    dem = hill_dem()
    h = dem.h.copy()
    h[100:110, 200:205] = np.nan
    dem = dem_from_array(h, 34.0, 108.0, 0.001, 0.001, datum="ellipsoid")
    lat = np.radians(rng.uniform(33.9, 34.6, 50_000))
    lon = np.radians(rng.uniform(107.9, 108.9, 50_000))
    lat[:5] = np.nan
    a, sa = dem.height(lat, lon, engine="numpy")
    b, sb = dem.height(lat, lon, engine="numba")
    assert np.array_equal(sa, sb)
    assert np.max(np.abs(a - b)) <= 1e-9
    assert {st.OK, st.NODATA, st.OUTSIDE_DEM} <= set(np.unique(sb).tolist())


def test_resampling_methods_reproduce_what_they_should():
    """Bilinear reproduces a linear field exactly (to the image edge, by extrapolating the outer half pixel);
    cubic reproduces it away from the edge; nearest returns image values."""
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    img = uv_image()
    for method, tol in (("bilinear", 1e-9), ("cubic", 1e-9), ("nearest", 0.5 + 1e-9)):
        o = ortho(SENSOR, frame, img, height=200.0, resampling=method)
        m = o.mask
        if method == "cubic":
            m &= (o.u > 1) & (o.u < W - 2) & (o.v > 1) & (o.v < H - 2)
        assert np.max(np.abs(o.data[0][m] - o.u[m])) <= tol
        if method == "nearest":
            assert np.all(o.data[0][m] == np.round(o.data[0][m]))


def test_integer_images_keep_their_type_and_range():
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    img = np.full((2, H, W), 250, dtype=np.uint8)
    img[1] = 7
    o = ortho(SENSOR, frame, img, height=200.0, resampling="cubic")
    assert o.data.dtype == np.uint8
    assert set(np.unique(o.data[0][o.mask]).tolist()) == {250}
    assert np.all(o.data[:, ~o.mask] == 0)


def test_bad_inputs_are_clear_errors():
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    with pytest.raises(bs.InputError, match="640 × 480 px, but the sensor's camera is 400 × 300"):
        ortho(SENSOR, frame, np.zeros((480, 640)), height=0.0)
    with pytest.raises(bs.InputError, match="exactly one of a DEM or a constant height"):
        ortho(SENSOR, frame, uv_image())
    with pytest.raises(bs.InputError, match="resampling 'lanczos'"):
        ortho(SENSOR, frame, uv_image(), height=0.0, resampling="lanczos")
    up = bs.Frames.from_degrees(34.2, 108.2, 10_000.0, 0.0, 0.0, 0.0, [-120.0, 0.0], 0.0, 0.0)
    with pytest.raises(bs.InputError, match="no part of the image reaches the ground"):
        ortho(SENSOR, up, uv_image(), height=0.0)


def test_max_range_clips_the_grid_and_the_pixels():
    frame = aim(34.2, 108.2, 4_000.0, 34.2, 108.2 + 45.0 / 92.0, 0.0)
    o = ortho(SENSOR, frame, uv_image(), height=0.0, max_range_m=45_000.0, resolution_m=20.0)
    centre = bs.chain.projection_centre_ecef(SENSOR, frame)[0]
    lat, lon = ground_points(o)
    rng_m = np.linalg.norm(geodetic2ecef(lat, lon, np.zeros_like(lat)) - centre, axis=-1)
    s = o.status.ravel()
    assert np.all(rng_m[s == VISIBLE] <= 45_000.0)
    assert np.all(s[rng_m > 45_000.0 + 1] != VISIBLE)
    full = default_grid(SENSOR, frame, height=0.0, resolution_m=20.0)
    assert o.grid.width * o.grid.height < 0.8 * full.width * full.height
    ring = ortho(SENSOR, frame, uv_image(), height=0.0, max_range_m=45_000.0, grid=full)
    assert np.any(ring.status == 4) and not np.any(ring.mask & (ring.status == 4))


# --- the command line -------------------------------------------------------------------------------


def _sensor_toml(tmp_path):
    p = tmp_path / "sensor.toml"
    p.write_text(
        f"[camera]\nwidth_px = {W}\nheight_px = {H}\npixel_pitch_um = 7.5\nfocal_length_mm = 300.0\n"
        '[gimbal]\ntype = "roll-pitch"\n'
    )
    return p


def _frames_csv(tmp_path, frames, extra=None, name="frames.csv"):
    d = np.degrees
    lines = [
        "lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg"
        + (",image" if extra else "")
    ]
    for k, f in enumerate(frames):
        row = (
            f"{d(f.lat[0]):.9f},{d(f.lon[0]):.9f},{f.h[0]},{d(f.yaw[0]):.9f},0,0,"
            f"{d(f.gimbal[0, 0]):.9f},{d(f.gimbal[0, 1]):.9f}"
        )
        lines.append(row + (f",{extra[k]}" if extra else ""))
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _png(path, value=0):
    rgb = np.zeros((3, H, W), dtype=np.uint8)
    rgb[0] = (np.arange(W) % 256)[None, :]
    rgb[1] = (np.arange(H) % 256)[:, None]
    rgb[2] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(path, "w", driver="PNG", width=W, height=H, count=3, dtype="uint8") as d:
            d.write(rgb)
    return path


def test_cli_writes_a_cloud_optimized_geotiff(tmp_path):
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    sensor = _sensor_toml(tmp_path)
    frames = _frames_csv(tmp_path, [frame])
    img = _png(tmp_path / "frame.png", 77)
    out = tmp_path / "ortho.tif"
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--image",
        img,
        "--height",
        "200",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    with rasterio.open(out) as src:
        assert src.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
        assert src.tags(ns="IMAGE_STRUCTURE")["COMPRESSION"] == "DEFLATE"
        # black is data: no value is declared no-data; the dataset's mask is the status band's "visible"
        assert src.count == 4 and src.dtypes[0] == "uint8" and src.nodata is None
        assert all(f == [rasterio.enums.MaskFlags.per_dataset] for f in src.mask_flag_enums)
        mask = src.dataset_mask()
        gx, gy = (float(t) for t in src.tags()["GROUND_PIXEL_SIZE_M"].split())
        assert src.tags()["PIXEL_SIZE_CRS_UNITS"].endswith(" metre")
        assert src.descriptions == ("red", "green", "blue", "status")
        assert src.block_shapes[0] == (512, 512) or max(src.width, src.height) <= 512
        assert src.crs.to_epsg() == 32649
        tags = src.tags()
        assert "lat_deg=34.200000000" in tags["POSE"] and tags["SENSOR"].endswith("sensor.toml")
        assert "constant ellipsoidal height 200.0 m" in tags["SURFACE"]
        assert "1=visible, 2=occluded" in tags["STATUS_CODES"]
        data = src.read()
    status = data[3]
    assert set(np.unique(status).tolist()) <= {1, 3}
    assert np.all(data[2][status == 1] == 77) and np.all(data[:3][:, status != 1] == 0)
    assert np.array_equal(mask == 255, status == 1) and 0.999 < gx / src.res[0] < 1.001
    # the same as the API
    from boresight.io.images import read_image

    api = ortho(SENSOR, frame, read_image(img)[0], height=200.0, refraction=bs.STANDARD)
    assert np.array_equal(api.status, status)
    assert np.array_equal(api.data, data[:3])


def test_cli_overviews_appear_on_large_outputs(tmp_path):
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    sensor = _sensor_toml(tmp_path)
    frames = _frames_csv(tmp_path, [frame])
    img = _png(tmp_path / "frame.png")
    out = tmp_path / "o.tif"
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--image",
        img,
        "--height",
        "200",
        "--resolution-m",
        "0.5",
        "--block-px",
        "256",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    with rasterio.open(out) as src:
        assert src.width > 1024 and src.overviews(1)


def test_cli_wrong_image_size_and_missing_surface_exit_2(tmp_path):
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    sensor = _sensor_toml(tmp_path)
    frames = _frames_csv(tmp_path, [frame])
    small = tmp_path / "small.png"
    with rasterio.open(small, "w", driver="PNG", width=64, height=48, count=1, dtype="uint8") as d:
        d.write(np.zeros((1, 48, 64), np.uint8))
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--image",
        small,
        "--height",
        "0",
        "-o",
        tmp_path / "x.tif",
    )
    assert r.exit_code == 2
    assert "64 × 48 px, but the sensor's camera is 400 × 300 px" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "x.tif").exists()
    r = run(
        "ortho", "--sensor", sensor, "--frames", frames, "--image", small, "-o", tmp_path / "x.tif"
    )
    assert r.exit_code == 2 and "exactly one of --dem DEM or --height" in r.output
    (tmp_path / "junk.png").write_bytes(b"not an image")
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--image",
        tmp_path / "junk.png",
        "--height",
        "0",
        "-o",
        tmp_path / "x.tif",
    )
    assert r.exit_code == 2 and "not an image rasterio can read" in r.output


def test_cli_many_frames_one_bad_row_and_a_mosaic(tmp_path):
    from affine import Affine

    dem = hill_dem()
    f1 = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    f2 = aim(34.21, 108.22, 9_000.0, 34.2, 108.491, 200.0)
    sensor = _sensor_toml(tmp_path)
    _png(tmp_path / "a.png", 10)
    _png(tmp_path / "b.png", 20)
    frames = _frames_csv(tmp_path, [f1, f2, f1], extra=["a.png", "b.png", "missing.png"])
    dem_path = tmp_path / "dem.tif"
    with rasterio.open(
        dem_path,
        "w",
        driver="GTiff",
        width=dem.h.shape[1],
        height=dem.h.shape[0],
        count=1,
        dtype="float64",
        crs="EPSG:4979",
        transform=Affine(0.001, 0, 107.9995, 0, -0.001, 34.5005),
    ) as d:
        d.write(dem.h[::-1][None])
    outdir = tmp_path / "out"
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--dem",
        dem_path,
        "--dem-datum",
        "ellipsoid",
        "--resolution-m",
        "10",
        "-o",
        outdir,
        "--mosaic",
        tmp_path / "mosaic.tif",
        "--occlusion",
        "exact",
    )
    assert r.exit_code == 1, r.output
    assert "row 3" in r.output and "missing.png" in r.output
    assert sorted(p.name for p in outdir.iterdir()) == ["a.tif", "b.tif"]
    with rasterio.open(tmp_path / "mosaic.tif") as src:
        assert src.descriptions[-2:] == ("status", "source")
        m = src.read()
    status, source = m[3], m[4]
    assert set(np.unique(source[status == 1]).tolist()) == {1, 2}
    assert np.all(m[2][source == 1] == 10) and np.all(m[2][source == 2] == 20)
    assert np.all(source[status != 1] == 0)
    # where both frames see the ground, the one with the smaller ground sample distance won
    grid = OrthoGrid(str(src.crs), src.transform, src.width, src.height)
    g1 = ortho(SENSOR, f1, np.zeros((1, H, W)), dem=dem, grid=grid, refraction=bs.STANDARD)
    g2 = ortho(SENSOR, f2, np.zeros((1, H, W)), dem=dem, grid=grid, refraction=bs.STANDARD)
    both = g1.mask & g2.mask
    assert both.sum() > 100
    assert np.array_equal(source[both], np.where(g1.gsd_m[both] < g2.gsd_m[both], 1, 2))


def test_cli_video_frame_input(tmp_path):
    from tests._media import frame_number, make_ts

    video = make_ts(tmp_path / "v.ts", [], width=W, height=H, duration_s=0.5)
    frame = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    sensor = _sensor_toml(tmp_path)
    frames = _frames_csv(tmp_path, [frame])
    out = tmp_path / "v.tif"
    r = run(
        "ortho",
        "--sensor",
        sensor,
        "--frames",
        frames,
        "--video",
        video,
        "--frame-index",
        "3",
        "--height",
        "200",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    with rasterio.open(out) as src:
        assert src.count == 4 and src.descriptions[:3] == ("red", "green", "blue")
        assert np.any(src.read(4) == 1)
    # the COG holds frame 3 as PyAV decodes it, orthorectified as the API does it
    from boresight.io.images import read_video_frame

    image, _ = read_video_frame(video, 3)
    api = ortho(SENSOR, frame, image, height=200.0, refraction=bs.STANDARD)
    with rasterio.open(out) as src:
        assert np.array_equal(src.read(4), api.status)
        assert np.array_equal(src.read([1, 2, 3]), api.data)
    assert frame_number(np.moveaxis(image, 0, -1)) == 3  # and it is frame 3


@pytest.mark.slow
def test_cli_many_frames_on_local_processes_equal_serial(tmp_path):
    pytest.importorskip("distributed")
    f1 = aim(34.2, 108.2, 10_000.0, 34.2, 108.49, 200.0)
    f2 = aim(34.21, 108.22, 9_000.0, 34.2, 108.491, 200.0)
    sensor = _sensor_toml(tmp_path)
    _png(tmp_path / "a.png", 10)
    _png(tmp_path / "b.png", 20)
    frames = _frames_csv(tmp_path, [f1, f2, f1], extra=["a.png", "b.png", "missing.png"])
    outs = {}
    for label, extra in (("serial", ()), ("par", ("--scheduler", "processes", "--workers", "2"))):
        d = tmp_path / label
        r = run(
            "ortho",
            "--sensor",
            sensor,
            "--frames",
            frames,
            "--height",
            "200",
            "--resolution-m",
            "10",
            "-o",
            d,
            *extra,
        )
        assert r.exit_code == 1 and "row 3" in r.output, r.output
        assert (
            f"{d / 'a.tif'}: " in r.output and "None" not in r.output
        )  # each COG's line, from any worker
        outs[label] = d
    for name in ("a.tif", "b.tif"):
        with rasterio.open(outs["serial"] / name) as s1, rasterio.open(outs["par"] / name) as s2:
            assert np.array_equal(s1.read(), s2.read()) and s1.transform == s2.transform
            assert s1.tags() == s2.tags()


def test_sines_and_cosines_from_a_nearby_angle_are_the_c_librarys_to_an_ulp():
    """project_kernel's sines and cosines of a block's latitudes, longitudes and refraction deviations come from
    a nearby angle's by their series and the angle sum: within 2.3e-16 (an ulp of 1) of the C library's over 10⁶
    random angles each within 1e-6, 1e-4 and 2e-3 rad of their reference, a deviation's sine within an ulp of
    its own; beyond 2e-3 rad the C library's own."""
    import math

    import numba as nb

    from boresight._ortho_kernel import _NEAR, _sin_cos_near

    @nb.njit
    def both(x, ref):
        s, c = np.empty(x.size), np.empty(x.size)
        for i in range(x.size):
            s[i], c[i] = _sin_cos_near(x[i], ref[i], math.sin(ref[i]), math.cos(ref[i]))
        return s, c

    @nb.njit
    def libm(x):  # the C library's, as the kernels call it (numpy's own may differ by an ulp)
        s, c = np.empty(x.size), np.empty(x.size)
        for i in range(x.size):
            s[i], c[i] = math.sin(x[i]), math.cos(x[i])
        return s, c

    rng = np.random.default_rng(26)
    ref = rng.uniform(-np.pi, np.pi, 10**6)
    for span in (1e-6, 1e-4, _NEAR):
        x = ref + rng.uniform(-span, span, ref.size)
        (s, c), (s0, c0) = both(x, ref), libm(x)
        assert np.max(np.abs(s - s0)) <= 2.3e-16 and np.max(np.abs(c - c0)) <= 2.3e-16
    dev = rng.uniform(-_NEAR, _NEAR, 10**6)
    (s, c), (s0, c0) = both(dev, np.zeros_like(dev)), libm(dev)
    assert np.all(np.abs(s - s0) <= np.spacing(np.abs(s0))) and np.max(np.abs(c - c0)) <= 2.3e-16
    far = ref + rng.choice([-1.0, 1.0], ref.size) * rng.uniform(1.01 * _NEAR, 0.1, ref.size)
    (s, c), (s0, c0) = both(far, ref), libm(far)
    assert np.array_equal(s, s0) and np.array_equal(c, c0)
    # a longitude wrapped across the antimeridian from its block's first (±360° away): the C library's
    wrapped = ref + rng.choice([-2.0, 2.0], ref.size) * np.pi + rng.uniform(-_NEAR, _NEAR, ref.size)
    (s, c), (s0, c0) = both(wrapped, ref), libm(wrapped)
    assert np.array_equal(s, s0) and np.array_equal(c, c0)


def test_the_threaded_projection_in_batches_is_the_serial_one_bit_for_bit(monkeypatch):
    """The threaded ``project_kernel`` projects its points 64 at a time in loops without a branch (vectorised) and
    hands a point whose path differs to the one-point code: the orthos' image positions, statuses and data are the
    serial build's (one point at a time) to the bit, on a 1024² grid with every status — visible, occluded,
    outside the image, beyond the range, no terrain (voids) — and ground points far enough from their block's
    first that their sines take the C library's path."""
    from boresight import _numba

    dem = hill_dem(peak_m=900.0)
    h = dem.h.copy()
    h[100:140, 300:360] = np.nan
    dem = dem_from_array(h, 34.0, 108.0, 0.001, 0.001, datum="ellipsoid", name="holed hill")
    frame = aim(34.15, 108.1, 10_000.0, 34.2, 108.47, 300.0)  # over the hill's crest
    from affine import Affine

    def around(res_m):  # a 1024² grid centred on the footprint's
        g = default_grid(SENSOR, frame, dem=dem, resolution_m=res_m)
        t = g.transform
        x, y = t.c + t.a * g.width / 2, t.f + t.e * g.height / 2
        return OrthoGrid(g.crs, Affine(t.a, 0, x - 512 * t.a, 0, t.e, y - 512 * t.e), 1024, 1024)

    fine, wide = around(1.0), around(30.0)
    lat, lon, *_ = block_ground(wide, to_wgs84(wide.crs), dem, None, 0, 0, 1024, 1024)
    assert np.max(np.abs(lat - lat[0])) > 2e-3 and np.max(np.abs(lon - lon[0])) > 2e-3

    def run():
        out = []
        for grid in (fine, wide):
            for b in ortho_blocks(SENSOR, frame, uv_image(), grid, dem=dem, refraction=bs.STANDARD,
                                  max_range_m=37_000.0):  # fmt: skip
                out += [b.status, b.u, b.v, b.data]
        return out

    threaded = run()
    statuses = set(np.unique(np.concatenate([s.ravel() for s in threaded[::4]])))
    assert {1, 2, 3, 4, 5} <= statuses, statuses
    monkeypatch.setattr(_numba, "PARALLEL_MIN_ROWS", 10**9)
    serial = run()
    for a, b in zip(threaded, serial):
        assert np.array_equal(a, b, equal_nan=True)


def _beam_scenes():
    """(DEM, frame, grid resolution m): rugged terrain seen at 75° and 82° off nadir, across the antimeridian
    with the camera off the DEM's west edge, and a holed hill (voids on lines of sight)."""
    from boresight.simulate.terrain import fractal_dem

    rugged = fractal_dem(lat0_deg=34.0, lon0_deg=108.0, size_km=16.0, relief_m=1500.0, seed=5)
    across = fractal_dem(lat0_deg=-17.0, lon0_deg=179.95, size_km=12.0, relief_m=900.0, seed=9)
    holed = hill_dem(peak_m=900.0)
    h = holed.h.copy()
    h[119:121, 461:464] = np.nan  # ≈ 0.6–0.9 km before the target
    holed = dem_from_array(h, 34.0, 108.0, 0.001, 0.001, datum="ellipsoid", name="holed hill")
    at = 34.0 + 8.0 / 111.32, 108.0 + 8.0 / 92.3
    return (
        (rugged, aim(at[0] - 0.02, at[1] - 27.0 / 92.3, 7_000.0, *at, 1200.0), 1.0),
        (rugged, aim(at[0] + 0.05, at[1] + 40.0 / 92.3, 6_000.0, *at, 1200.0), 1.0),
        (across, aim(-16.95, 179.85, 5_000.0, -16.95, 180.02, 700.0), 1.0),
        (holed, aim(34.12, 108.2, 8_000.0, 34.12, 108.47, 300.0), 1.0),
    )


def test_beams_give_every_chord_the_status_of_its_march_from_the_centre(monkeypatch):
    """The occlusion test marches a tile's chords from where their central ray meets the beam's DEM (the
    highest post within 2 posts, raised by the tiles' spread): every pixel's status is the one the march from
    the projection centre gives — sampled and exact, on rugged terrain at 75° and 82°, across the antimeridian
    from off the DEM, and with voids on lines of sight — while most chords start kilometres from the centre."""
    from affine import Affine

    from boresight.orthorectify import occlusion

    starts = []
    real = occlusion.beam_starts

    def spy(*args):
        rays = real(*args)
        if rays is not None:
            starts.append(rays[2])
        return rays

    for dem, frame, res in _beam_scenes():
        g = default_grid(SENSOR, frame, dem=dem, resolution_m=res)
        t = g.transform
        x, y = t.c + t.a * g.width / 2, t.f + t.e * g.height / 2
        grid = OrthoGrid(g.crs, Affine(t.a, 0, x - 256 * t.a, 0, t.e, y - 256 * t.e), 512, 512)
        for mode in ("sampled", "exact"):
            monkeypatch.setattr(occlusion, "beam_starts", spy)
            starts.clear()
            beams = ortho(SENSOR, frame, uv_image()[:1], grid=grid, dem=dem, occlusion=mode)
            assert starts, (dem.name, mode)  # beams applied (tiles of 16 or more)
            s0 = np.concatenate(starts)
            monkeypatch.setattr(occlusion, "beam_starts", lambda *args: None)
            centre = ortho(SENSOR, frame, uv_image()[:1], grid=grid, dem=dem, occlusion=mode)
            assert np.array_equal(beams.status, centre.status), (dem.name, mode)
            counts = np.bincount(centre.status.ravel(), minlength=6)
            assert counts[VISIBLE] > 5_000, counts
            if (
                "holed" in dem.name
            ):  # voids on lines of sight: their beams end there, and they march whole
                assert counts[5] > 100_000 and np.all(s0 == 0.0), counts
            else:
                assert counts[OCCLUDED] > 4_000 and np.median(s0) > 15_000.0, (
                    counts,
                    np.median(s0),
                )


def test_the_beams_dem_is_above_the_terrain_within_its_budget(rng):
    """The beam's DEM at a point is at least 1 m above the terrain at any point within the budget of it
    (horizontally; the budget is also its rise): 200 000 random pairs on rugged terrain, and where a void is
    within 2 posts the beam's DEM is a void."""
    from boresight.orthorectify.occlusion import BEAM_POSTS, beam_budget, beam_window
    from boresight.simulate.terrain import fractal_dem

    dem = fractal_dem(lat0_deg=50.0, lon0_deg=10.0, size_km=8.0, relief_m=1500.0, seed=3)
    h = dem.h.copy()
    h[100:103, 50:60] = np.nan
    dem = dem_from_array(h, np.degrees(dem.lat0), np.degrees(dem.lon0), np.degrees(dem.dlat),
                         np.degrees(dem.dlon), datum="ellipsoid")  # fmt: skip
    n, m = dem.h.shape
    k = BEAM_POSTS
    window = beam_window(dem, (0, n + 2 * k - 1, 0, m + 2 * k - 1))
    budget = beam_budget(dem)
    assert 29.0 < budget < 30.0
    count = 200_000
    lat_q = dem.lat0 + rng.uniform(-k, n - 1 + k, count) * dem.dlat
    lon_q = dem.lon0 + rng.uniform(-k, m - 1 + k, count) * dem.dlon
    az = rng.uniform(0.0, 2 * np.pi, count)
    dist = budget * np.sqrt(rng.uniform(0.0, 1.0, count))
    lat_p = lat_q + dist * np.cos(az) / 6_335_439.0
    lon_p = lon_q + dist * np.sin(az) / (6_378_137.0 * np.cos(lat_q))
    top, s_top = window.height(lat_q, lon_q)
    ground, s_ground = dem.height(lat_p, lon_p)
    on = s_ground == st.OK
    assert on.sum() > 0.9 * count
    assert np.all(s_top[on] != st.OUTSIDE_DEM)
    assert np.all(s_top[s_ground == st.NODATA] == st.NODATA)
    both = on & (s_top == st.OK)
    assert np.all(top[both] >= ground[both] + budget + 1.0 - 1e-9)
    assert np.min(top[both] - ground[both] - budget - 1.0) < 0.5  # the bound is tight somewhere


def test_no_beams_on_grids_wider_than_180_degrees_or_reaching_a_pole():
    """Beams (their DEM padded by 2 posts, a budget in metres of longitude) are not used on a grid that would
    wrap past 180° once padded, nor on one whose padded rows reach a pole: those chords march from the centre."""
    from boresight.orthorectify.occlusion import beam_budget, beam_starts

    wide = dem_from_array(np.zeros((11, 61)), -10.0, -150.0, 1.0, 3.0)  # 180° of longitude
    polar = dem_from_array(np.zeros((11, 11)), 89.9, 0.0, 0.01, 0.01)
    ok = dem_from_array(np.zeros((11, 11)), 89.0, 0.0, 0.01, 0.01)
    assert beam_budget(polar) == 0.0 and beam_budget(ok) > 0.0
    for dem in (wide, polar):
        assert beam_starts(None, None, None, dem, np.arange(4), (2, 2)) is None
