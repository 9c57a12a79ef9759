"""DEM horizontal datums, scale/offset/units, implausible posts, DTED datum tags and slope (issue 10 items 2, 3, 5,
9, 12): each of these was silently wrong before."""

from __future__ import annotations

import warnings

import numpy as np
from pyproj import Transformer
import pytest
import rasterio
from rasterio.transform import from_origin

from boresight import status as st
from boresight.errors import BoresightWarning, InputError
from boresight.terrain import dem_from_array, read_dem
from boresight.terrain.dem import datum_of, dem_slope


def write_tif(
    path,
    data,
    crs,
    west,
    north,
    dx,
    dy=None,
    dtype="float32",
    nodata=None,
    scale=None,
    offset=None,
    unit=None,
):
    data = np.asarray(data)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=data.shape[1],
        height=data.shape[0],
        count=1,
        dtype=dtype,
        crs=crs,
        transform=from_origin(west, north, dx, dy or dx),
        nodata=nodata,
    ) as dst:
        dst.write(data.astype(dtype), 1)
        if scale is not None or offset is not None:
            dst.scales = (scale if scale is not None else 1.0,)
            dst.offsets = (offset if offset is not None else 0.0,)
        if unit is not None:
            dst.units = (unit,)
    return path


def _plane(lon, lat):
    """A tilted plane in the source datum's coordinates: 1 m per 0.0001° (≈ 9–11 m) of easting and northing."""
    return 500.0 + (lon - 10.0) * 1e4 + (lat - 50.0) * 1e4


@pytest.mark.parametrize("epsg, lon0, lat0", [(4230, 10.0, 50.1), (4301, 139.6, 35.8)])
def test_geographic_dem_on_another_datum_is_transformed(tmp_path, epsg, lon0, lat0):
    """A GeoTIFF in ED50 (EPSG:4230) or Tokyo (EPSG:4301) is moved to WGS-84 by PROJ: heights at WGS-84
    positions are those of the same ground point in the source datum (before: read as WGS-84, 100–460 m off)."""
    n, d = 200, 0.0005
    lon = lon0 + d * (np.arange(n) + 0.5)
    lat = lat0 - d * (np.arange(n) + 0.5)
    grid = 500.0 + (lon[None, :] - lon0) * 1e4 + (lat[:, None] - lat0) * 1e4
    dem = read_dem(
        write_tif(tmp_path / f"e{epsg}.tif", grid, f"EPSG:{epsg}", lon0, lat0, d, dtype="float64"),
        datum="ellipsoid",
    )
    from pyproj.aoi import AreaOfInterest

    aoi = AreaOfInterest(lon0, lat0 - 0.1, lon0 + 0.1, lat0)
    to_src = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True, area_of_interest=aoi)
    rng = np.random.default_rng(5)
    lon84 = rng.uniform(lon0 + 0.02, lon0 + 0.08, 200)
    lat84 = rng.uniform(lat0 - 0.08, lat0 - 0.02, 200)
    x, y = to_src.transform(lon84, lat84)
    shift_m = np.hypot((x - lon84) * 111e3 * np.cos(np.radians(lat84)), (y - lat84) * 111e3)
    assert shift_m.min() > 100.0  # the datum shift the old reader ignored
    expected = 500.0 + (np.asarray(x) - lon0) * 1e4 + (np.asarray(y) - lat0) * 1e4
    h, s = dem.height(np.radians(lat84), np.radians(lon84))
    assert (s == st.OK).all()
    # the plane rises 1 m per ≈ 10 m, so height agreement is position agreement / 10: GDAL (through rasterio)
    # and pyproj use the same PROJ transformation for the area (measured ≤ 2.1e-5 m; shifts 119 m, 461 m)
    assert np.abs(h - expected).max() < 3e-5


def test_wgs84_geographic_is_not_resampled(tmp_path):
    grid = np.arange(20.0).reshape(4, 5)
    dem = read_dem(
        write_tif(tmp_path / "w.tif", grid, "EPSG:4326", 10.0, 50.0, 0.01), datum="ellipsoid"
    )
    assert dem.h.shape == (4, 5)
    assert np.array_equal(dem.h, grid[::-1])


def test_scale_and_offset_are_applied(tmp_path):
    raw = np.full((4, 4), 1000, dtype=np.int16)
    dem = read_dem(
        write_tif(
            tmp_path / "s.tif",
            raw,
            "EPSG:4326",
            10.0,
            50.0,
            0.01,
            dtype="int16",
            nodata=-32768,
            scale=0.1,
            offset=5.0,
        ),
        datum="ellipsoid",
    )
    assert np.allclose(dem.h, 105.0)  # 1000 × 0.1 + 5 m, not 1000 m


def test_feet_are_converted_with_a_warning_and_unknown_units_refused(tmp_path):
    raw = np.full((4, 4), 1000.0)
    with pytest.warns(BoresightWarning, match="'ft' converted to metres"):
        dem = read_dem(
            write_tif(tmp_path / "ft.tif", raw, "EPSG:4326", 10.0, 50.0, 0.01, unit="ft"),
            datum="ellipsoid",
        )
    assert np.allclose(dem.h, 304.8)
    with pytest.warns(BoresightWarning, match="US-ft"):
        dem = read_dem(
            write_tif(tmp_path / "usft.tif", raw, "EPSG:4326", 10.0, 50.0, 0.01, unit="US-ft"),
            datum="ellipsoid",
        )
    assert np.allclose(dem.h, 1000.0 * 1200.0 / 3937.0)
    with pytest.raises(InputError, match="height unit 'fathom' is not known"):
        read_dem(
            write_tif(tmp_path / "fa.tif", raw, "EPSG:4326", 10.0, 50.0, 0.01, unit="fathom"),
            datum="ellipsoid",
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error", BoresightWarning)
        dem = read_dem(
            write_tif(tmp_path / "m.tif", raw, "EPSG:4326", 10.0, 50.0, 0.01, unit="metre"),
            datum="ellipsoid",
        )
    assert np.allclose(dem.h, 1000.0)


def test_implausible_posts_are_voids_and_an_all_void_dem_is_refused(tmp_path):
    grid = np.full((5, 5), 300.0)
    grid[2, 2] = 1e30
    with pytest.warns(BoresightWarning, match="1 posts outside .* taken as voids"):
        dem = read_dem(
            write_tif(tmp_path / "one.tif", grid, "EPSG:4326", 10.0, 50.0, 0.01), datum="ellipsoid"
        )
    assert np.isnan(dem.h[2, 2]) and np.isfinite(dem.h).sum() == 24
    with pytest.raises(InputError, match="no valid height"), pytest.warns(BoresightWarning):
        read_dem(
            write_tif(tmp_path / "all.tif", np.full((5, 5), 1e30), "EPSG:4326", 10.0, 50.0, 0.01),
            datum="ellipsoid",
        )


class _FakeDted:
    driver = "DTED"

    def __init__(self, tag):
        self._tag = tag

    def tags(self):
        return {} if self._tag is None else {"DTED_VerticalDatum": self._tag}


def test_dted_vertical_datum_tags():
    assert datum_of(_FakeDted("E96"), None, "t.dt1") == "egm96"
    assert datum_of(_FakeDted("MSL"), None, "t.dt1") == "egm96"
    assert datum_of(_FakeDted(None), None, "t.dt1") == "egm96"  # the format's default
    with pytest.raises(InputError, match="DTED vertical datum tag 'WGE'"):
        datum_of(_FakeDted("WGE"), None, "t.dt1")
    assert (
        datum_of(_FakeDted("WGE"), "ellipsoid", "t.dt1") == "ellipsoid"
    )  # the user says what it is


def test_slope_uses_only_valid_posts_on_the_ellipsoid():
    """Next to a void or an edge a flat DEM has slope 0 (was 0.45: voids read as height 0), and a tilted plane's
    slope uses the ellipsoid's radii of curvature (was a 6371 km sphere: 0.3–0.7 % off)."""
    flat = np.full((6, 6), 1000.0)
    flat[3, 4] = np.nan
    dem = dem_from_array(flat, 45.0, 7.0, 0.001, 0.001)
    lat = np.radians([45.0015, 45.0, 45.0025, 45.00499])
    lon = np.radians([7.0035, 7.0025, 7.0, 7.0025])  # beside the void, south edge, west edge, north
    slope = dem_slope(dem, lat, lon)
    assert np.abs(slope).max() < 1e-12
    # a plane rising 50 m per post northwards and 20 m per post eastwards at 60°N
    i, j = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    dem = dem_from_array(50.0 * i + 20.0 * j, 60.0, 7.0, 0.001, 0.002)
    lat0 = np.radians(60.0035)
    from boresight.geodesy.ellipsoid import E2, A

    w = np.sqrt(1 - E2 * np.sin(lat0) ** 2)
    north = 50.0 / (np.radians(0.001) * A * (1 - E2) / w**3)
    east = 20.0 / (np.radians(0.002) * A / w * np.cos(lat0))
    s = dem_slope(
        dem, [lat0, lat0], np.radians([7.007, 7.0])
    )  # inside, and on the west edge (one-sided)
    assert np.allclose(s[:, 0], east, rtol=1e-9) and np.allclose(s[:, 1], north, rtol=1e-9)
    outside = dem_slope(dem, [np.radians(70.0)], [np.radians(7.0)])
    assert np.isnan(outside).all()


def _slope_five_calls(dem, lat, lon):
    """dem_slope as it was: the point and each neighbour a height call of its own (the reference)."""
    from boresight import status as st
    from boresight.geodesy.ellipsoid import E2, A
    from boresight.terrain.dem import _cell_gradient

    w = np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    h0, s0 = dem.height(lat, lon)
    cell = _cell_gradient(dem, dem._cells_of(lat, lon))
    grads = []
    for k, (d, shift) in enumerate(((dem.dlat, (1.0, 0.0)), (dem.dlon, (0.0, 1.0)))):
        hp, sp = dem.height(lat + shift[0] * d, lon + shift[1] * d)
        hm, sm = dem.height(lat - shift[0] * d, lon - shift[1] * d)
        okp, okm = sp == st.OK, sm == st.OK
        one_sided = np.where(okp, (hp - h0) / d, np.where(okm, (h0 - hm) / d, cell[k]))
        grads.append(np.where(okp & okm, (hp - hm) / (2 * d), one_sided))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack(
            [grads[1] / (A / w * np.cos(lat)), grads[0] / (A * (1.0 - E2) / w**3)], axis=-1
        )
    out[s0 != st.OK] = np.nan
    return out


@pytest.mark.parametrize("n", [25, 5000])
def test_slope_in_one_height_call_equals_five(n):
    """The point and its four neighbours looked up in one call give the five calls' slopes bit for bit — beside
    voids, on the edges and outside, with the numpy heights (few points) and the compiled ones (≥ 4096)."""
    rng = np.random.default_rng(3)
    posts = 900.0 + 300.0 * rng.random((40, 50))
    posts[rng.random(posts.shape) < 0.05] = np.nan
    dem = dem_from_array(posts, 45.0, 7.0, 0.001, 0.001)
    lat = np.radians(45.0 + rng.uniform(-0.002, 0.041, n))
    lon = np.radians(7.0 + rng.uniform(-0.002, 0.051, n))
    got = dem_slope(dem, lat, lon)
    assert np.isfinite(got).mean() > 0.5 and np.isnan(got).any()
    assert np.array_equal(got, _slope_five_calls(dem, lat, lon), equal_nan=True)


@pytest.mark.parametrize("lon0, dlon, cols", [(179.98, 0.001, 50), (-179.0, 1.0, 300)])
def test_slope_in_one_call_across_the_antimeridian(lon0, dlon, cols):
    """The same across ±180° and on a grid 299° wide: every slope defined, bit for bit the five calls'."""
    rng = np.random.default_rng(5)
    dem = dem_from_array(900.0 + 300.0 * rng.random((40, cols)), 45.0, lon0, 0.001, dlon)
    lat = np.radians(45.0 + rng.uniform(0, 0.039, 4000))
    lon = np.radians((lon0 + rng.uniform(0, dlon * (cols - 1), 4000) + 180.0) % 360.0 - 180.0)
    assert (np.degrees(lon) < 0).any() and (np.degrees(lon) > 0).any()
    got = dem_slope(dem, lat, lon)
    assert np.isfinite(got).all()
    assert np.array_equal(got, _slope_five_calls(dem, lat, lon))
