"""Correctness, round 2 (issue 21): each defect the second review found, pinned by a test that failed before its
fix.  The items' numbers are the issue's."""

from __future__ import annotations

import ast
from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as hs
import numpy as np
import pytest

from boresight import status as st
from boresight.terrain import DEMFile, read_dem
from boresight.terrain.dem import dem_from_array

rasterio = pytest.importorskip("rasterio")
from rasterio.transform import Affine  # noqa: E402

SRC = Path(__file__).parent.parent / "src" / "boresight"


def _write_dem(path, h_north_up, west, north, dlon, dlat, south_up=False):
    """A GeoTIFF of posts *h_north_up* (row 0 north), pixel-is-area cells of dlon × dlat degrees."""
    h = h_north_up[::-1] if south_up else h_north_up
    rows, cols = h.shape
    if south_up:
        transform = Affine(dlon, 0.0, west, 0.0, dlat, north - rows * dlat)
    else:
        transform = Affine(dlon, 0.0, west, 0.0, -dlat, north)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=cols,
        height=rows,
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=transform,
    ) as f:
        f.write(h[None].astype("float32"))
    return path


# --- item 2: DEMs wider than 180° of longitude -----------------------------------------------------------


def test_global_dem_has_heights_east_of_lon0_plus_180():
    # a whole-earth grid of 2° posts, post (0, 0) at 89° S, 179° W: 100° E is 279° east of its first column
    lat0, lon0, d = -89.0, -179.0, 2.0
    h = 1000.0 + np.arange(90 * 180, dtype=float).reshape(90, 180) % 7
    dem = dem_from_array(h, lat0, lon0, d, d)
    lat = np.radians([34.0, -20.0, 0.0, 60.0, 10.0])
    lon = np.radians([100.0, 178.5, -179.0, 170.0, -100.0])
    for engine in ("numpy", "numba"):
        hh, status = dem.height(lat, lon, engine=engine)
        assert list(status) == [st.OK] * 5, engine
    # the post at (35° N, 101° E): row 62, column 140
    hh, status = dem.height(np.radians([35.0]), np.radians([101.0]))
    assert status[0] == st.OK and hh[0] == h[62, 140]
    # slopes (the uncertainty's terrain term, `locate --uncertainty --dem`) and the triangulation's prior
    from boresight.terrain.dem import cell_slope, dem_slope

    for f in (dem_slope, cell_slope):
        assert np.all(np.isfinite(f(dem, np.radians([34.0, 10.0]), np.radians([100.0, -100.0]))))


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    west=hs.floats(-180.0, 180.0),
    span_lon=hs.sampled_from([0.01, 1.0, 90.0, 179.0, 181.0, 270.0, 359.0, 360.0]),
    south=hs.floats(-80.0, 70.0),
    rows=hs.integers(2, 40),
    cols=hs.integers(2, 60),
    south_up=hs.booleans(),
    seed=hs.integers(0, 2**31),
)
@example(west=0.0, span_lon=360.0, south=0.0, rows=2, cols=2, south_up=False, seed=0)  # a 180° cell
def test_every_point_inside_any_grid_gets_a_height(
    tmp_path_factory, west, span_lon, south, rows, cols, south_up, seed
):
    """Any grid (360° wide, south-up, across the antimeridian, a post a side to a few dozen): every point
    between its outer posts has a height, held whole (numpy and compiled) and read in windows."""
    dlon = span_lon / cols
    dlat = min(10.0, (89.0 - south)) / rows
    north = south + rows * dlat
    rng = np.random.default_rng(seed)
    h = rng.uniform(0, 3000, (rows, cols))
    path = _write_dem(
        tmp_path_factory.mktemp("grid") / "g.tif", h, west, north, dlon, dlat, south_up
    )
    whole = read_dem(path, datum="ellipsoid")
    windows = DEMFile(path, datum="ellipsoid", memory_mb=1e-3)
    lat_min, lat_max, lon_min, _ = whole.bounds
    n = 500
    fi = rng.uniform(0, rows - 1, n)
    fj = rng.uniform(0, cols - 1, n)
    # the outer posts themselves, exactly (item 10)
    fi[:4], fj[:4] = [0, rows - 1, 0, rows - 1], [0, 0, cols - 1, cols - 1]
    lat = lat_min + fi * whole.dlat
    lon = np.radians(np.mod(np.degrees(lon_min + fj * whole.dlon) + 180.0, 360.0) - 180.0)
    for dem, engine in ((whole, "numpy"), (whole, "numba"), (windows, "numpy")):
        hh, status = dem.height(lat, lon, engine=engine)
        assert np.all(status == st.OK), (engine, np.flatnonzero(status != st.OK)[:5])


def _vrt(path, tiles, width, height, west, north, d):
    """A GDAL VRT mosaic of (file, x_offset_px, y_offset_px, w, h) tiles: the XML GDAL's gdalbuildvrt writes."""
    sources = "".join(
        f"""<SimpleSource><SourceFilename relativeToVRT="1">{Path(f).name}</SourceFilename>
<SourceBand>1</SourceBand><SrcRect xOff="0" yOff="0" xSize="{w}" ySize="{h}"/>
<DstRect xOff="{x}" yOff="{y}" xSize="{w}" ySize="{h}"/></SimpleSource>"""
        for f, x, y, w, h in tiles
    )
    path.write_text(
        f"""<VRTDataset rasterXSize="{width}" rasterYSize="{height}">
<SRS>EPSG:4326</SRS><GeoTransform>{west}, {d}, 0, {north}, 0, {-d}</GeoTransform>
<VRTRasterBand dataType="Float32" band="1">{sources}</VRTRasterBand></VRTDataset>"""
    )
    return path


def test_global_vrt_read_in_windows(tmp_path):
    """A whole-earth VRT of two hemispheres held whole and read in windows (--dem-memory-mb): heights, first
    hits and the triangulation's DEM prior east of lon0 + 180° (100° E) as west of it."""
    from boresight.terrain import open_dem

    d = 0.5
    h = 500.0 + np.arange(360 * 720, dtype=float).reshape(360, 720) % 11
    _write_dem(tmp_path / "w.tif", h[:, :360], -180.0, 90.0, d, d)
    _write_dem(tmp_path / "e.tif", h[:, 360:], 0.0, 90.0, d, d)
    vrt = _vrt(
        tmp_path / "earth.vrt",
        [("w.tif", 0, 0, 360, 360), ("e.tif", 360, 0, 360, 360)],
        720,
        360,
        -180.0,
        90.0,
        d,
    )
    whole = open_dem(vrt, datum="ellipsoid")
    windows = open_dem(vrt, datum="ellipsoid", memory_mb=0.5)
    assert isinstance(windows, DEMFile) and not isinstance(whole, DEMFile)
    lat = np.radians([34.25, -45.3, 12.0, 60.1])
    lon = np.radians([100.25, 179.7, -100.0, 150.0])
    for dem in (whole, windows):
        hh, status = dem.height(lat, lon)
        assert list(status) == [st.OK] * 4
        assert hh[0] == pytest.approx(h[111, 560], abs=1e-9)  # the post at 34.25° N, 100.25° E


# --- item 10: edge posts are inside ------------------------------------------------------------------------


def test_north_and_east_edge_posts_are_inside():
    # spacings whose multiples do not round back: lat0 + (n − 1)·Δ lands a hair past the last post
    dem = dem_from_array(np.ones((4, 5)), 33.1, 107.3, 0.1, 0.1)
    lat_n = dem.lat0 + 3 * dem.dlat
    lon_e = dem.lon0 + 4 * dem.dlon
    lat = np.array([lat_n, lat_n, dem.lat0, np.nextafter(lat_n, 9.0)])
    lon = np.array([lon_e, dem.lon0, lon_e, lon_e])
    for engine in ("numpy", "numba"):
        _, status = dem.height(lat, lon, engine=engine)
        assert list(status[:3]) == [st.OK] * 3, engine


# --- item 14: no private names across modules ----------------------------------------------------------


def test_no_private_names_imported_across_modules():
    """A name starting with one underscore is private to its module; kernels (``_*_kernel`` modules, private
    themselves) share their inlined helpers with each other."""
    found = []
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("boresight"):
                if node.module.rsplit(".", 1)[-1].startswith("_"):
                    continue
                found += [
                    f"{path.relative_to(SRC)}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_")
                    and not a.name.startswith("__")
                    and not (node.module == "boresight" and a.name in {"_formulas"})
                ]
    assert found == []


# --- item 1: ortho resolution is metres on the ground, whatever the CRS ---------------------------------


@pytest.mark.parametrize(
    "crs",
    ["utm", "EPSG:4326", "EPSG:3857", "+proj=utm +zone=49 +datum=WGS84 +units=us-ft +no_defs"],
    ids=["utm", "degrees", "web-mercator", "utm-us-feet"],
)
def test_ortho_pixels_are_resolution_m_on_the_ground(crs, tmp_path):
    """15 m asked → the pixel spacing at the grid's centre measured along geodesics by pyproj (independent
    of the grid code) is 15 m ± 2 % in x and y; the COG's tags say it in metres and in CRS units."""
    import pyproj
    from tests.test_ortho import SENSOR, aim

    import boresight as bs
    from boresight.orthorectify import ortho_blocks, write_cog

    frame = aim(34.2, 108.2, 8000.0, 34.2, 108.35, 200.0)
    o = bs.ortho(
        SENSOR, frame, np.ones((1, 300, 400), np.uint8), height=200.0, crs=crs, resolution_m=15.0
    )
    t, g = o.grid.transform, o.grid
    inv = pyproj.Transformer.from_crs(
        pyproj.CRS.from_user_input(g.crs), "EPSG:4326", always_xy=True
    )
    geod = pyproj.Geod(ellps="WGS84")
    c, r = g.width // 2, g.height // 2
    x = t.c + t.a * (np.array([c, c + 1, c, c]) + 0.5)
    y = t.f + t.e * (np.array([r, r, r, r + 1]) + 0.5)
    lon, lat = inv.transform(x, y)
    dx = geod.inv(lon[0], lat[0], lon[1], lat[1])[2]
    dy = geod.inv(lon[2], lat[2], lon[3], lat[3])[2]
    assert abs(dx / 15.0 - 1) < 0.02 and abs(dy / 15.0 - 1) < 0.02, (dx, dy)
    assert 150 < g.width * g.height < 400  # 18 × 12 in UTM; not 1 × 1 pixel of 13.8°
    out = tmp_path / "o.tif"
    write_cog(
        out,
        ortho_blocks(SENSOR, frame, np.ones((1, 300, 400), np.uint8), g, height=200.0),
        g,
        1,
        np.uint8,
        None,
    )
    with rasterio.open(out) as src:
        gx, gy = (float(v) for v in src.tags()["GROUND_PIXEL_SIZE_M"].split())
        assert abs(gx - dx) < 0.05 and abs(gy - dy) < 0.05
        unit = src.tags()["PIXEL_SIZE_CRS_UNITS"].split(" ", 2)[2]
    assert unit == {"EPSG:4326": "degree", "utm": "metre", "EPSG:3857": "metre"}.get(
        crs, "US survey foot"
    )


# --- item 4: black is data in 8- and 16-bit orthos -----------------------------------------------------


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_black_pixels_are_data_not_nodata(dtype, tmp_path):
    """A frame with a black quarter: every visible pixel is valid in GDAL's mask (25 % were nodata)."""
    from tests.test_ortho import SENSOR, aim

    import boresight as bs
    from boresight.orthorectify import declared_nodata, ortho_blocks, write_cog

    frame = aim(34.2, 108.2, 8000.0, 34.2, 108.35, 200.0)
    img = np.full((1, 300, 400), 200, dtype)
    img[:, :150, :200] = 0
    o = bs.ortho(SENSOR, frame, img, height=200.0)
    out = tmp_path / "o.tif"
    blocks = ortho_blocks(SENSOR, frame, img, o.grid, height=200.0)
    write_cog(out, blocks, o.grid, 1, dtype, declared_nodata(dtype))
    with rasterio.open(out) as src:
        band = src.read(1, masked=True)
        status = src.read(2)
    visible = status == 1
    black = visible & (band.data == 0)
    assert black.sum() > 0.15 * visible.sum()  # the black quarter is there …
    assert (
        not band.mask[visible].any() and band.mask[~visible].all()
    )  # … and valid; the rest masked


# --- item 13: a sample made by the tool raises no false alarm ----------------------------------------------


def test_paper_sec4_sample_raises_no_outlier_alarm(tmp_path):
    from tests._factories import run

    r = run("simulate", "paper-sec4", "-o", tmp_path / "ps4")
    assert r.exit_code == 0, r.output
    assert "outliers 0" in r.output and "flagged as outliers" not in r.output, r.output


def test_outlier_rule_false_alarm_rate_over_a_whole_set():
    """Seeded: 2 000 clean sets of 5 000 whitened 2-D residuals; a set with any flag ≤ 1 % of the time
    (the old 3.72 σ rule flagged 4.97 a set on average, measured)."""
    from boresight.calibrate.result import outlier_threshold

    rng = np.random.default_rng(21)
    t = outlier_threshold(5000)
    norms = np.sqrt(rng.chisquare(2, size=(2000, 5000)))
    alarms = np.mean((norms > t).any(axis=1))
    # measured 0.012 (seeded); expected 1 − (1 − 0.01/5000)^5000 = 0.00995, binomial σ over 2 000 sets 0.0022
    assert 0.0075 < alarms < 0.0145
    assert np.mean((norms > 3.7169).sum(axis=1)) == pytest.approx(5.0, rel=0.05)


# --- item 12: a wrong or unreachable scheduler is exit 2 naming the address -------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("server", ["garbage", "silent", "closed"])
def test_wrong_or_unreachable_scheduler_is_exit_2(server, monkeypatch):
    """Only on loopback: a plain TCP server the test starts on 127.0.0.1 that answers garbage or nothing,
    and a closed port."""
    pytest.importorskip("distributed")
    import socket
    import threading
    import time

    from tests._factories import FRAMES, SENSOR, run

    import boresight.cli._parallel as par

    monkeypatch.setattr(par, "CONNECT_TIMEOUT_S", 3.0)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    held = []
    if server == "closed":
        srv.close()
    else:
        srv.listen(4)
        srv.settimeout(10)

        def serve():
            for _ in range(4):
                try:
                    c, _ = srv.accept()
                except OSError:
                    return
                held.append(c)
                if server == "garbage":
                    c.sendall(b"\xff" * 64 + b"HTTP/1.1 200 OK\r\n\r\n")

        threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{port}"
    t0 = time.monotonic()
    r = run(
        "locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "0", "--scheduler", address
    )
    took = time.monotonic() - t0
    for c in held:
        c.close()
    if server != "closed":
        srv.close()
    assert r.exit_code == 2 and address in r.output and "Traceback" not in r.output, r.output
    assert took < 3.0 + 5.0, took


# --- item 11: a failed ray is no place ------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("surface", ["height", "refracted", "dem", "msl"])
def test_failed_rays_are_nan_not_null_island(surface):
    import boresight as bs
    from boresight.uncertainty import predict_uncertainty

    s = bs.SensorModel(bs.Camera.from_focal_mm(1000, 1000, 100.0, 10.0), "roll-pitch")
    f = bs.Frames.from_degrees([95.0, 34.0], 108.0, 5000.0, 0, 0, 0, [[0, 0], [0, 0]], 499.5, 499.5)
    dem = dem_from_array(np.full((50, 50), 0.0), 33.9, 107.9, 0.004, 0.004)
    r = {
        "height": lambda: bs.locate(s, f, height=0.0),
        "refracted": lambda: bs.locate(s, f, height=0.0, refraction=bs.STANDARD),
        "dem": lambda: bs.locate(s, f, dem=dem),
        "msl": lambda: bs.locate_msl(s, f, 0.0),
    }[surface]()
    assert list(r.status) == [st.INVALID_INPUT, st.OK]
    for a in (r.lat, r.lon, r.h, r.slant_range):
        assert np.isnan(a[0]) and np.isfinite(a[1])
    u = predict_uncertainty(s, f, r.lat, r.lon, r.h, sigma_h=5.0)
    assert np.isnan(u.ce90[0]) and np.isnan(u.le90[0]) and np.isfinite(u.ce90[1])


# --- item 9: triangulation with a DEM prior converges --------------------------------------------------


@pytest.mark.slow
def test_dem_prior_triangulation_converges_and_is_the_minimum():
    """Two looks 7° apart, 2 px pixel noise, the DEM prior (σ 8 m): plain Gauss–Newton left 51 of 400
    targets not_converged (limit cycles of 25/36 m steps over the bilinear DEM's kinks); now all converge,
    and Nelder–Mead on the same cost (whitened image residuals + prior) finds nothing lower."""
    from scipy.optimize import minimize
    from tests._factories import look_cost

    from boresight.geodesy import geodetic2ecef
    from boresight.simulate.multilook import multilook_scenario
    from boresight.triangulate import triangulate

    sc = multilook_scenario(400, looks=2, transit_km=6.1, seed=3, pixel_px=2.0)
    dem, sigma = sc.dem_survey, 8.0
    ids, tri = triangulate(
        sc.sensor, sc.frames, sc.target_id, refraction=sc.refraction, dem=dem, height_sigma_m=sigma
    )
    assert np.all(tri.status == st.OK), np.bincount(tri.status)
    for t in range(0, 400, 50):
        f = sc.frames.take(np.flatnonzero(sc.target_id == ids[t]))
        x0 = geodetic2ecef(tri.lat[t : t + 1], tri.lon[t : t + 1], tri.h[t : t + 1])[0]

        cost = look_cost(sc.sensor, f, x0, sc.refraction, dem=dem, sigma_h=sigma)

        res = minimize(
            cost,
            np.array([20.0, -15.0, 10.0]),
            method="Nelder-Mead",
            options={"xatol": 1e-4, "fatol": 1e-12, "maxiter": 4000},
        )
        assert cost(np.zeros(3)) <= res.fun + 1e-6, t
        assert np.linalg.norm(res.x) < 0.05, (t, res.x)  # the same point (≤ 5 cm)


# --- item 7: ST 0601 time is MISP time (ST 0603), with tags 136 and 137 ---------------------------------


@pytest.mark.parametrize(
    "case, tag2, extra, option, expect, warned",
    [
        # 2020-09-13T12:26:40Z is POSIX 1 600 000 000 s; TAI − UTC = 37 s then, so MISP time 1 600 000 037 s
        ("misp, no tag 136: the table", 1_600_000_037_000_000, {}, None, "12:26:40.000000", True),
        ("misp told, no warning", 1_600_000_037_000_000, {}, "misp", "12:26:40.000000", False),
        (
            "tag 136 and 137 as ST 0601 writes them",
            1_600_000_037_000_000,
            {"leap_seconds": -37, "correction_offset_us": 250},
            None,
            "12:26:40.000250",
            False,
        ),
        ("an encoder writing POSIX", 1_600_000_000_000_000, {}, "posix", "12:26:40.000000", False),
    ],
)
def test_klv_time_is_utc_from_misp_time(tmp_path, case, tag2, extra, option, expect, warned):
    import pandas as pd
    from tests._factories import run
    from tests._media import synthetic_flight

    packets, _ = synthetic_flight(4, t0_us=tag2, **extra)
    path = tmp_path / "f.klv"
    path.write_bytes(b"".join(p for p, _ in packets))
    out = tmp_path / "f.csv"
    args = ["klv", path, "-o", out] + (["--klv-time", option] if option else [])
    r = run(*args)
    assert r.exit_code == 0, r.output
    t = pd.read_csv(out)
    assert t["time"][0] == f"2020-09-13T{expect}+00:00", case
    assert t["klv_precision_time_us"][0] == tag2
    assert t["klv_time_scale"][0] == (
        "posix" if option == "posix" else "misp+tag136" if extra else "misp+table"
    )
    assert ("no packet carries tag 136" in r.output) == warned, r.output


def test_tai_minus_utc_table_and_the_leap_second_boundary():
    from boresight.klv.misp_time import packet_utc_us, tai_minus_utc

    assert tai_minus_utc(1483228799) == 36 and tai_minus_utc(1483228800) == 37
    assert tai_minus_utc(1341100800) == 35 and tai_minus_utc(63072000) == 10
    # the MISP time of 2017-01-01T00:00:00Z and of the second before it (36 s then)
    assert packet_utc_us(1_483_228_837_000_000) == 1_483_228_800_000_000
    assert packet_utc_us(1_483_228_835_000_000) == 1_483_228_799_000_000


# --- item 8: CoT ce/le are 1-sigma, as the CoT schema defines them --------------------------------------


def test_cot_ce_le_are_one_sigma_and_unknown_stays_9999999():
    import xml.etree.ElementTree as ET

    import pandas as pd

    from boresight.io.products import to_cot

    t = pd.DataFrame(
        {
            "frame_id": ["a", "b"],
            "point": ["c", "c"],
            "time": ["2026-12-16T10:00:00Z"] * 2,
            "target_lat_deg": [34.0, 34.1],
            "target_lon_deg": [108.0, 108.1],
            "target_h_m": [500.0, 510.0],
            "status": ["ok", "ok"],
            "ce90_m": [21.46, None],
            "le90_m": [16.45, None],
        }
    )
    events = [ET.fromstring(line) for line in to_cot(t).splitlines()]
    p = [e.find("point") for e in events]
    # CE90 = 2.1460 σ (circular normal), LE90 = 1.6449 σ: 21.46 m → 10.0 m, 16.45 m → 10.0 m
    assert p[0].get("ce") == "10.0" and p[0].get("le") == "10.0"
    assert p[1].get("ce") == "9999999.0" and p[1].get("le") == "9999999.0"
    assert "CE90 21.5 m, LE90 16.4 m" in events[0].find("detail/remarks").text


# --- item 3: footprints and tracks across the antimeridian ----------------------------------------------


def _dateline_frames(tmp_path):
    """Five nadir frames flying east over 180° (179.995° E → 179.995° W) at 9 km."""
    import pandas as pd

    lon = np.array([179.985, 179.992, 179.999, -179.994, -179.987])
    t = pd.DataFrame(
        {
            "frame_id": [f"F{k}" for k in range(5)],
            "lat_deg": 10.0,
            "lon_deg": lon,
            "h_m": 9000.0,
            "yaw_deg": 90.0,
            "pitch_deg": 0.0,
            "roll_deg": 0.0,
            "alpha_deg": 0.0,
            "beta_deg": 0.0,
            "u_px": 2047.5,
            "v_px": 2047.5,
        }
    )
    path = tmp_path / "frames.csv"
    t.to_csv(path, index=False)
    return path


def test_footprints_and_tracks_across_the_antimeridian_are_split(tmp_path):
    """A footprint straddling 180° was one polygon 359.98° wide (4.95 deg²); now a MultiPolygon whose parts
    lie on either side, of the area of the footprint itself; tracks MultiLineStrings; the GeoJSON (RFC 7946
    §3.1.9) and GeoPackage hold them so."""
    import json

    import pyogrio
    import shapely
    from tests._factories import SENSOR, run

    frames = _dateline_frames(tmp_path)
    for out in (tmp_path / "l.gpkg", tmp_path / "l.geojson"):
        r = run("footprints", frames, "--sensor", SENSOR, "--height", "0", "-o", out)
        assert r.exit_code == 0, r.output
    fp = pyogrio.read_dataframe(tmp_path / "l.gpkg", layer="footprints")
    areas = shapely.area(fp.geometry.values)
    # 4096 px of 7.5 µrad at 9 km: 276 m square, 6.30e-6 deg² at 10° N, each the same (the split one too)
    assert len(fp) == 5 and np.allclose(areas, 6.3027e-6, rtol=1e-3), areas
    kinds = shapely.get_type_id(fp.geometry.values)
    assert set(kinds) == {6}  # the layer is MultiPolygon (some split, the others promoted)
    # the frame at 179.999° E straddles 180°: two parts; the others one
    assert list(shapely.get_num_geometries(fp.geometry.values)) == [1, 1, 2, 1, 1]
    for layer in ("platform_track", "frame_center_track"):
        tr = pyogrio.read_dataframe(tmp_path / "l.gpkg", layer=layer).geometry.values[0]
        assert shapely.get_type_id(tr) == 5 and shapely.length(tr) < 0.05
    gj = json.loads((tmp_path / "l.geojson").read_text())
    for f in gj["features"]:
        xs = np.asarray(shapely.get_coordinates(shapely.from_geojson(json.dumps(f["geometry"]))))
        assert xs.size == 0 or (np.all(xs[:, 0] >= -180) and np.all(xs[:, 0] <= 180))
    assert any(f["geometry"]["type"] == "MultiPolygon" for f in gj["features"])


def test_report_map_draws_dateline_footprints_side_by_side(tmp_path):
    import json
    import re

    import pandas as pd
    from tests._factories import SENSOR

    from boresight.io.layers import frame_layers
    from boresight.report.maps import located_report

    layers = frame_layers(
        _dateline_frames(tmp_path), __import__("boresight").read_sensor(SENSOR), height_m=0.0
    )
    table = pd.DataFrame({"target_lat_deg": [10.0], "target_lon_deg": [-179.99], "status": ["ok"]})
    out = tmp_path / "r.html"
    located_report(table, out, title="t", frame_layers=layers)
    page = out.read_text()
    spec = json.loads(
        re.search(r'<script type="application/json" id="report-data">(.*?)</script>', page, re.S)
        .group(1)
        .replace("<\\/", "</")
    )
    (s, w), (n, e) = spec["bounds"]
    assert e - w < 0.1, (w, e)  # the map spans the flight, not the whole world


# --- item 5: the DEM hillshade on the HTML map is registered ----------------------------------------------


@pytest.mark.parametrize("lat_south", [34.0, 60.0])
def test_hillshade_overlay_registers_a_known_post(lat_south):
    """A 1° tile of 0.001° posts with one void post mid-tile: where Leaflet's L.imageOverlay puts that
    (transparent) pixel — linear in Web Mercator between the overlay's bounds — is the post, to within half a
    post (56 m); before, bounds at post centres and rows linear in latitude put it 167 m (34° N) / 429 m
    (60° N) off."""
    import base64
    import io

    from PIL import Image

    from boresight.report.html import hillshade

    h = np.full((1001, 1001), 500.0)
    i, j = 600, 400  # row 0 south: the post at lat_south + 0.6°, 108.4° E
    h[i, j] = np.nan
    dem = dem_from_array(h, lat_south, 108.0, 0.001, 0.001)
    url, ((s, w), (n, e)) = hillshade(dem)
    img = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    rows, cols = np.nonzero(img[..., 3] == 0)
    merc = lambda la: np.log(np.tan(np.pi / 4 + np.radians(la) / 2))  # noqa: E731
    y = merc(n) - (rows.mean() + 0.5) * (merc(n) - merc(s)) / img.shape[0]
    lat = np.degrees(2 * np.arctan(np.exp(y)) - np.pi / 2)
    lon = w + (cols.mean() + 0.5) * (e - w) / img.shape[1]
    err_n = (lat - (lat_south + 0.6)) * 111_000
    err_e = (lon - 108.4) * 111_000 * np.cos(np.radians(lat))
    # < half a post (56 m) by construction; measured 49.3 m (34° N) / −31.1 m (60° N) north, 0 east
    assert abs(err_n - {34.0: 49.32, 60.0: -31.14}[lat_south]) < 0.5 and abs(err_e) < 0.5, (
        err_n,
        err_e,
    )
