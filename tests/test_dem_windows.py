"""A DEM larger than --dem-memory-mb, read per chunk in the window its rays can reach (issue 14, item 5): the
hits, slopes and uncertainty equal those on the whole DEM to the last bit — in one window, in many, after a
ray went past its window, serially and on worker processes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from tests._factories import SENSOR, fan_of_rays, run

from boresight import status as st
from boresight.camera import Camera
from boresight.errors import InputError
from boresight.geolocate import locate_dem
from boresight.refraction import STANDARD
from boresight.sensor import Frames, SensorModel
from boresight.terrain import DEMFile, intersect_dem, open_dem, read_dem
import boresight.terrain.dem_file as dem_file

rasterio = pytest.importorskip("rasterio")
from rasterio.transform import from_origin  # noqa: E402

ROWS, COLS = 900, 1100


@pytest.fixture(scope="module")
def dem_tif(tmp_path_factory):
    """Ridges (±600 m over 1200 posts of 3″), a block of voids and one implausible post (1e30, undeclared)."""
    path = tmp_path_factory.mktemp("dem") / "ridges.tif"
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:ROWS, 0:COLS]
    h = 800 + 600 * np.sin(x / 37.0) * np.cos(y / 53.0) + rng.normal(0, 5, (ROWS, COLS))
    h[300:500, 400:700] = -32768
    h[10, 20] = 1e30
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=COLS,
        height=ROWS,
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=from_origin(108.0, 34.2, 1 / 1200, 1 / 1200),
        nodata=-32768,
    ) as f:
        f.write(h[None].astype("float32"))
    return path


def _frames(n=40_000, seed=0):
    """Oblique looks (60–85° off nadir) from 30 poses over and around the DEM."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 30, n)
    return Frames.from_degrees(
        (33.85 + rng.uniform(-0.05, 0.3, 30))[k],
        (108.45 + rng.uniform(-0.4, 0.4, 30))[k],
        rng.uniform(4000, 8000, 30)[k],
        rng.uniform(0, 360, 30)[k],
        0.0,
        0.0,
        np.stack([(-70.0 + rng.uniform(-8, 8, 30))[k], np.zeros(n)], axis=1),
        rng.uniform(0, 999, n),
        rng.uniform(0, 999, n),
    )


SENSOR_1K = SensorModel(Camera.from_focal_mm(1000, 1000, 100.0, 10.0))


def _equal(a, b):
    return all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=f != "status")
        for f in ("lat", "lon", "h", "slant_range", "status")
    )


@pytest.mark.slow
@pytest.mark.parametrize("atm", [None, STANDARD], ids=["straight", "refracted"])
def test_dem_windows_equal_whole_dem(dem_tif, atm, monkeypatch):
    with pytest.warns(UserWarning, match="1 posts outside"):
        whole = read_dem(dem_tif, datum="egm96")
    with pytest.warns(UserWarning, match="1 posts outside"):
        source = DEMFile(dem_tif, datum="egm96", memory_mb=1.0)
    # the whole DEM's statistics, from a scan in strips
    assert source.envelope == whole.envelope and source.h_mean == whole.h_mean
    assert source.bounds == whole.bounds and (source.rows, source.cols) == whole.h.shape
    frames = _frames()
    ref = locate_dem(SENSOR_1K, frames, whole, refraction=atm)
    counts = np.bincount(ref.status, minlength=9)
    # measured (seeded): 32 312 / 32 306 ok, 2 524 / 2 522 outside_dem, 5 164 / 5 172 nodata (straight / refracted)
    assert 32_000 < counts[st.OK] < 32_600 and 2_400 < counts[st.OUTSIDE_DEM] < 2_650
    assert 5_000 < counts[st.NODATA] < 5_350
    read = []
    cells_window = DEMFile.cells_window

    def spy(self, *box):
        w = cells_window(self, *box)
        read.append(w.h.size)
        return w

    monkeypatch.setattr(DEMFile, "cells_window", spy)
    # 1 MB and tiles of 128 cells: groups of rays, each on its own window
    monkeypatch.setattr(dem_file, "_GROUP_CELLS", 128)
    got = locate_dem(SENSOR_1K, frames, source, refraction=atm)
    assert _equal(ref, got)
    assert (
        25 <= len(read) <= 40 and max(read) < 0.2 * whole.h.size
    )  # measured: 32 windows, ≤ 15 % of the DEM
    # one window for the chunk when it fits (and is at most 2048 cells square)
    monkeypatch.setattr(dem_file, "_GROUP_CELLS", 1024)
    read.clear()
    big = DEMFile(dem_tif, datum="egm96", memory_mb=1e4)
    assert _equal(ref, locate_dem(SENSOR_1K, frames, big, refraction=atm))
    assert len(read) == 1
    # windows far too small: rays go past them, are found out and run again on larger ones
    read.clear()
    monkeypatch.setattr(dem_file, "_MARGIN_CELLS", -60)
    assert _equal(ref, locate_dem(SENSOR_1K, frames, big, refraction=atm))
    assert len(read) > 1


def test_slopes_and_heights_on_a_window_equal_the_whole(dem_tif):
    from boresight.terrain.dem import WindowMiss, dem_slope

    with pytest.warns(UserWarning):
        whole = read_dem(dem_tif, datum="egm96")
        source = DEMFile(dem_tif, datum="egm96", memory_mb=1.0)
    rng = np.random.default_rng(2)
    lat0, lat1, lon0, lon1 = whole.bounds
    lat = rng.uniform(lat0 + 0.3 * (lat1 - lat0), lat0 + 0.4 * (lat1 - lat0), 5000)
    lon = rng.uniform(lon0 + 0.5 * (lon1 - lon0), lon0 + 0.6 * (lon1 - lon0), 5000)
    window = source.around(lat, lon)
    assert window.h.size < 0.1 * whole.h.size
    for engine in ("numpy", "numba"):
        a, b = whole.height(lat, lon, engine=engine), window.height(lat, lon, engine=engine)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(dem_slope(whole, lat, lon), dem_slope(source, lat, lon), equal_nan=True)
    # a point of the whole grid outside the window is never read as a void or a height
    with pytest.raises(WindowMiss):
        window.height(np.array([lat0 + 0.01]), np.array([lon0 + 0.01]))


def test_dted_tile_windows_equal_whole_with_grazing_rays(shared_data):
    path = shared_data / "dem" / "n00_e006_3arc_v2.dt1"
    whole = read_dem(path)
    source = DEMFile(path, memory_mb=0.5)
    assert source.datum == "egm96" and source.sigma_h == 8.0
    o, d = fan_of_rays(0.2, 6.3, 3000.0, 20_000, (70.0, 89.0), (0.0, 360.0), seed=5)
    ref = intersect_dem(o, d, whole)
    assert 15_500 < (ref.status == st.OK).sum() < 16_100  # measured: 15 790
    # the mean height, summed in 512-row blocks: docs/model-notes.md states 2.2e-16 relative from nanmean
    assert abs(whole.h_mean / np.nanmean(whole.h) - 1) <= 4.5e-16 and source.h_mean == whole.h_mean
    box = source.reach(o, d)
    for rows, cells in source.groups(box):
        window = source.cells_window(*cells)
        got = intersect_dem(o[rows], d[rows], window)
        hit = got.status != -1  # the reach boxes hold the march: no ray had to run again
        assert hit.all()
        for a, b in zip(ref, got):
            assert np.array_equal(a[rows], b)


def _frames_csv(tmp_path, n=6000):
    rng = np.random.default_rng(1)
    k = rng.integers(0, 20, n)
    t = pd.DataFrame(
        {
            "lat_deg": (33.85 + rng.uniform(-0.05, 0.3, 20))[k],
            "lon_deg": (108.45 + rng.uniform(-0.4, 0.4, 20))[k],
            "h_m": rng.uniform(6000, 10000, 20)[k],
            "yaw_deg": rng.uniform(0, 360, 20)[k],
            "pitch_deg": 0.0,
            "roll_deg": 0.0,
            "alpha_deg": (-70 + rng.uniform(-10, 10, 20))[k],
            "beta_deg": 0.0,
            "u_px": rng.uniform(0, 4095, n),
            "v_px": rng.uniform(0, 4095, n),
        }
    ).astype({"h_m": object})
    t.loc[41, "h_m"] = "bad"
    path = tmp_path / "frames.csv"
    t.to_csv(path, index=False)
    return path


@pytest.mark.slow
def test_locate_reads_a_large_dem_in_windows_with_the_same_bytes(tmp_path, dem_tif):
    frames = _frames_csv(tmp_path)
    base = [
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        frames,
        "--dem",
        dem_tif,
        "--dem-datum",
        "egm96",
    ]
    base += ["--uncertainty", "--chunk-rows", "1500"]
    outs = {}
    for label, extra in (
        ("whole", []),
        ("windows", ["--dem-memory-mb", "2"]),
        (
            "windows on processes",
            ["--dem-memory-mb", "2", "--scheduler", "processes", "--workers", "2"],
        ),
    ):
        if "processes" in label:
            pytest.importorskip("distributed")
        out = tmp_path / f"{label}.csv"
        r = run(*base, *extra, "-o", out)
        assert r.exit_code == 1, r.output  # the bad row
        assert "ERROR: row 42: h_m='bad'" in r.output
        outs[label] = out.read_bytes()
    assert outs["whole"] == outs["windows"] == outs["windows on processes"]
    # the map report's hillshade comes from the window around the located points
    r = run(*base, "--dem-memory-mb", "2", "--format", "html", "-o", tmp_path / "r.html")
    assert r.exit_code == 1 and "located targets" in r.output, r.output
    assert (tmp_path / "r.html").stat().st_size > 100_000
    t = pd.read_csv(tmp_path / "whole.csv")
    assert (
        3750 < (t.status == "ok").sum() < 3850 and t.ce90_m.notna().sum() > 3750
    )  # measured: 3793


def test_what_windows_cannot_read_is_said(tmp_path, dem_tif):
    # several tiles over the budget: one VRT is asked for
    r = run(
        "locate", "--sensor", SENSOR, "--frames", _frames_csv(tmp_path, 10), "--dem", dem_tif,
        "--dem", dem_tif, "--dem-datum", "egm96", "--dem-memory-mb", "1",
    )  # fmt: skip
    assert r.exit_code == 2 and "gdalbuildvrt" in r.output, r.output
    # a projected DEM over the budget: warp it once
    utm = tmp_path / "utm.tif"
    with rasterio.open(
        utm, "w", driver="GTiff", width=300, height=300, count=1, dtype="float32",
        crs="EPSG:32649", transform=from_origin(500000, 3760000, 30, 30),
    ) as f:  # fmt: skip
        f.write(np.full((1, 300, 300), 500.0, np.float32))
    with pytest.raises(InputError, match="gdalwarp -t_srs EPSG:4326"):
        open_dem(utm, datum="egm96", memory_mb=0.1)
    # the comparison scheme needs the DEM whole
    with pytest.warns(UserWarning):
        source = DEMFile(dem_tif, datum="egm96", memory_mb=1.0)
    with pytest.raises(InputError, match="first-hit only"):
        locate_dem(SENSOR_1K, _frames(10), source, method="iterate")
    # under the budget it is read whole, as before
    assert type(open_dem(dem_tif, datum="egm96")).__name__ == "DEM"


def test_project_occlusion_on_windows_equals_the_whole_dem(dem_tif, tmp_path):
    from boresight.geolocate import project

    with pytest.warns(UserWarning):
        whole = read_dem(dem_tif, datum="egm96")
        source = DEMFile(dem_tif, datum="egm96", memory_mb=1.0)
    rng = np.random.default_rng(8)
    n = 20_000
    frames = _frames(n, seed=3)
    lat0, lat1, lon0, lon1 = whole.bounds
    lat = rng.uniform(lat0, lat1, n)
    lon = rng.uniform(lon0, lon1, n)
    h, ok = whole.height(lat, lon)
    h = np.where(
        ok == st.OK, h + 2.0, 1000.0
    )  # 2 m above the terrain: hidden behind ridges from afar
    a = project(SENSOR_1K, frames, lat, lon, h, refraction=STANDARD, dem=whole)
    b = project(SENSOR_1K, frames, lat, lon, h, refraction=STANDARD, dem=source)
    for f in ("u", "v", "slant_range", "status"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    counts = np.bincount(a.status, minlength=10)
    visible = counts[st.OK] + counts[st.OUTSIDE_IMAGE]  # seen (in the image or not)
    assert (
        1_640 < counts[st.OCCLUDED] < 1_720 and visible > 7_700
    )  # measured: 1 682 occluded, 7 918 seen
    # the command: the same bytes
    pts = tmp_path / "points.csv"
    pd.DataFrame(
        {
            "target_lat_deg": np.degrees(lat[:300]),
            "target_lon_deg": np.degrees(lon[:300]),
            "target_h_m": h[:300],
        }
    ).to_csv(pts, index=False)
    fr = tmp_path / "frames.csv"
    pd.DataFrame(
        {"lat_deg": [34.0], "lon_deg": [108.5], "h_m": [7000.0], "yaw_deg": [300.0], "pitch_deg": [0.0],
         "roll_deg": [0.0], "alpha_deg": [-72.0], "beta_deg": [0.0]}
    ).to_csv(fr, index=False)  # fmt: skip
    outs = []
    for extra in ([], ["--dem-memory-mb", "1"]):
        out = tmp_path / f"p{len(extra)}.csv"
        r = run("project", "--sensor", SENSOR, "--frames", fr, "--points", pts, "--dem", dem_tif,
                "--dem-datum", "egm96", "-o", out, *extra)  # fmt: skip
        assert r.exit_code == 0, r.output
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] and b"occluded" in outs[0]


@pytest.mark.parametrize("occlusion", ["sampled", "exact"])
def test_ortho_on_windows_equals_the_whole_dem(dem_tif, occlusion):
    """ortho over a DEM read in windows (ground heights around each block, the occlusion march in its rays'
    windows): the same pixels, statuses and grid as over the DEM held whole."""
    from boresight.orthorectify import ortho

    with pytest.warns(UserWarning):
        whole = read_dem(dem_tif, datum="egm96")
        source = DEMFile(dem_tif, datum="egm96", memory_mb=1.0)
    frame = Frames.from_degrees(33.95, 108.45, 5000.0, 20.0, 0, 0, [-78.0, 0.0], 0.0, 0.0)
    image = np.random.default_rng(1).integers(0, 255, (1000, 1000), dtype=np.uint8)
    a = ortho(
        SENSOR_1K,
        frame,
        image,
        dem=whole,
        refraction=STANDARD,
        resolution_m=20.0,
        occlusion=occlusion,
    )
    b = ortho(
        SENSOR_1K,
        frame,
        image,
        dem=source,
        refraction=STANDARD,
        resolution_m=20.0,
        occlusion=occlusion,
    )
    assert a.grid == b.grid
    assert np.array_equal(a.data, b.data) and np.array_equal(a.status, b.status)
    counts = np.bincount(a.status.ravel(), minlength=6)
    # measured: 61 804 / 61 677 visible, 7 220 / 7 347 occluded (sampled / exact occlusion)
    assert a.status.shape == (322, 657)
    assert 60_500 < counts[1] < 63_000 and 7_000 < counts[2] < 7_450


@pytest.mark.slow
def test_triangulate_and_evaluate_on_windows_equal_the_whole_dem(tmp_path):
    """The DEM height prior of `triangulate` and the first hits of `evaluate` on a DEM read in windows: the
    same bytes as on the DEM held whole (the simulator's survey DEM, 1668² posts, forced into windows)."""
    ml = tmp_path / "ml"
    assert run("simulate", "multilook", "--targets", "20", "-o", ml).exit_code == 0
    dem = ml / "survey_dem.tif"
    outs = []
    for extra in ([], ["--dem-memory-mb", "5"]):
        out = tmp_path / f"tri{len(extra)}.csv"
        r = run("triangulate", "--sensor", ml / "sensor.toml", "--frames", ml / "looks.csv", "--dem", dem,
                "--dem-datum", "ellipsoid", "--height-prior-sigma-m", "8", "--uncertainty", "-o", out,
                *extra)  # fmt: skip
        assert r.exit_code == 0, r.output
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] and outs[0].count(b",ok,") == 20
    # evaluate: the looks as check points (their targets' true positions), located on the DEM
    looks = pd.read_csv(ml / "looks.csv", dtype={"target_id": str})
    truth = pd.read_csv(ml / "truth.csv", dtype={"target_id": str})
    checks = looks.merge(truth, on="target_id").rename(
        columns={"target_id": "gcp_id", "true_lat_deg": "gcp_lat_deg", "true_lon_deg": "gcp_lon_deg",
                 "true_h_m": "gcp_h_m"}
    )  # fmt: skip
    checks.to_csv(tmp_path / "checks.csv", index=False)
    reports = []
    for extra in ([], ["--dem-memory-mb", "5"]):
        r = run("evaluate", "--sensor", ml / "sensor.toml", "--checkpoints", tmp_path / "checks.csv",
                "--dem", dem, "--dem-datum", "ellipsoid", "--json", *extra)  # fmt: skip
        assert r.exit_code == 0, r.output
        reports.append(r.stdout)
    assert reports[0] == reports[1] and '"n"' in reports[0]


def test_any_grid_in_windows_equals_the_whole_dem(tmp_path):
    """Seeded grids of 2–400 posts a side at 1″, 3″ and 30″, north-up and south-up, one across the
    antimeridian, always read in windows (--dem-memory-mb 0): 3000 rays 30–89° off nadir each, the same hits."""
    from rasterio.transform import Affine

    rng = np.random.default_rng(0)
    for case in range(12):
        rows, cols = int(rng.integers(2, 400)), int(rng.integers(2, 400))
        res = float(rng.choice([1 / 3600, 1 / 1200, 1 / 120]))
        south_up = bool(rng.integers(0, 2)) and case % 3 == 0
        top, west = 34.0 + res * rows / 2, (180.0 if case == 5 else 108.0) - res * cols / 2
        transform = (
            Affine(res, 0, west, 0, res, top - res * rows)
            if south_up
            else Affine(res, 0, west, 0, -res, top)
        )
        path = tmp_path / f"g{case}.tif"
        with rasterio.open(
            path, "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
            crs="EPSG:4326", transform=transform,
        ) as f:  # fmt: skip
            f.write((500 + 400 * rng.random((1, rows, cols))).astype("float32"))
        whole = read_dem(path, datum="egm96")
        lat0, lat1, lon0, lon1 = np.degrees(whole.bounds)
        o, d = fan_of_rays(
            0.5 * (lat0 + lat1), 0.5 * (lon0 + lon1), 3000.0, 3000, (30.0, 89.0), (0.0, 360.0), case
        )
        a = intersect_dem(o, d, whole)
        b = intersect_dem(o, d, DEMFile(path, datum="egm96", memory_mb=0.0))
        assert all(np.array_equal(x, y) for x, y in zip(a, b)), case
        assert (a.status == st.OK).sum() >= 450, case  # measured: 489–2958 hits a grid
