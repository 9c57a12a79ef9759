"""Geoid (EGM96 15′ shipped): reference undulations, sign convention h = H + N, grid edges, files."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from boresight.errors import FileFormatError, InputError
from boresight.geodesy.geoid import egm96, geoid_for_datum, load_geoid

TOL_M = 0.06  # the 15′ grid with bilinear interpolation (docs/terrain.md: measured ≤ 0.056 m)


def test_reference_undulations(shared_data):
    ref = pd.read_csv(shared_data / "geoid" / "egm96_test_points.csv")
    n = egm96().undulation(np.radians(ref.lat_deg), np.radians(ref.lon_deg))
    assert np.abs(n - ref.egm96_undulation_m).max() < TOL_M


def test_sign_convention_h_equals_H_plus_N():
    g = egm96()
    lat, lon = (
        np.radians(38.628155),
        np.radians(-90.220845),
    )  # N ≈ −31.6 m (geoid below the ellipsoid)
    n = g.undulation(lat, lon)
    assert -32.0 < n < -31.2
    assert abs(g.ellipsoidal(lat, lon, 100.0) - (100.0 + n)) < 1e-12
    assert abs(g.orthometric(lat, lon, g.ellipsoidal(lat, lon, 100.0)) - 100.0) < 1e-12


def test_matches_proj_vgridshift(shared_data):
    pyproj = pytest.importorskip("pyproj")
    pyproj.datadir.append_data_dir(str(shared_data / "geoid"))
    pipe = (
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=vgridshift "
        "+grids=egm96_15.gtx +multiplier=1 +step +proj=unitconvert +xy_in=rad +xy_out=deg"
    )
    tr = pyproj.Transformer.from_pipeline(pipe)
    rng = np.random.default_rng(3)
    lat = rng.uniform(-89.9, 89.9, 2000)
    lon = rng.uniform(-180, 180, 2000)
    _, _, n_proj = tr.transform(lon, lat, np.zeros_like(lat))
    ours = egm96().undulation(np.radians(lat), np.radians(lon))
    # with +multiplier=1, h_out = h_in + N: from h = 0 PROJ returns N itself (same bilinear grid)
    assert np.abs(ours - n_proj).max() < 1e-3


def test_wrap_and_poles():
    g = egm96()
    a = g.undulation(np.radians(10.0), np.radians(179.99))
    b = g.undulation(np.radians(10.0), np.radians(-179.99))
    assert abs(a - b) < 0.05
    assert np.isfinite(g.undulation(np.radians([90.0, -90.0]), 0.0)).all()
    assert np.isnan(g.undulation(np.nan, 0.0))


def test_bad_files(tmp_path):
    (tmp_path / "x.gtx").write_bytes(b"\x00" * 10)
    with pytest.raises(FileFormatError, match="GTX"):
        load_geoid(tmp_path / "x.gtx")
    with pytest.raises(InputError, match="not found"):
        load_geoid(tmp_path / "missing.gtx")
    with pytest.raises(InputError, match="egm2008"):
        geoid_for_datum("egm2008")
    assert geoid_for_datum("ellipsoid") is None


def _write_gtx(path, lat0, lon0, dlat, dlon, grid):
    grid = np.asarray(grid, dtype=">f4")
    header = (
        np.array([lat0, lon0, dlat, dlon], dtype=">f8").tobytes()
        + np.array(grid.shape, dtype=">i4").tobytes()
    )
    path.write_bytes(header + grid.tobytes())
    return path


def test_gtx_nodata_is_not_an_undulation(tmp_path):
    """GTX marks missing posts with −88.8888 m: those are no data, and a point next to one has no N — never
    −88.89 m nor a value interpolated halfway to it (issue 10 item 4)."""
    grid = np.full((3, 3), 20.0)
    grid[2, 2] = -88.8888
    g = load_geoid(_write_gtx(tmp_path / "regional.gtx", 40.0, 10.0, 1.0, 1.0, grid))
    assert np.isnan(g.grid[2, 2])
    r = np.radians
    assert np.isnan(g.undulation(r(42.0), r(12.0)))  # the no-data post itself
    assert np.isnan(g.undulation(r(41.5), r(11.5)))  # between it and valid posts
    assert g.undulation(r(40.5), r(10.5)) == pytest.approx(20.0, abs=1e-6)


def test_regional_grid_accepts_0_360_longitudes(tmp_path):
    """A regional grid west of Greenwich is found with longitudes given as 0…360 as well as −180…180,
    and a grid stored with 0…360 longitudes (lon0 = 190) with −180…180 ones (issue 10 item 9)."""
    r = np.radians
    grid = np.arange(9, dtype=float).reshape(3, 3)
    g = load_geoid(_write_gtx(tmp_path / "west.gtx", 50.0, -170.0, 1.0, 1.0, grid))
    assert g.undulation(r(51.0), r(-169.0)) == pytest.approx(4.0, abs=1e-6)
    assert g.undulation(r(51.0), r(191.0)) == pytest.approx(4.0, abs=1e-6)
    g2 = load_geoid(_write_gtx(tmp_path / "east360.gtx", 50.0, 190.0, 1.0, 1.0, grid))
    assert g2.undulation(r(51.0), r(-169.0)) == pytest.approx(4.0, abs=1e-6)
    assert g2.undulation(r(51.0), r(191.0)) == pytest.approx(4.0, abs=1e-6)
    assert np.isnan(g.undulation(r(51.0), r(-160.0)))  # east of the grid


def test_a_few_points_are_interpolated_as_arrays_are(tmp_path):
    """Up to FEW_POINTS points are interpolated one by one on Python floats (a live packet's sensor: 64 → 10
    µs a point here): the same bits as the vectorised path over 100 000 random points of each — longitudes
    in any turn, the poles, ±180°, a regional grid's edges and outside it, NaN and infinities — and the
    same shapes (a scalar, broadcast arguments)."""
    from boresight.geodesy.geoid import FEW_POINTS, Geoid

    rng = np.random.default_rng(96)
    n = 100_000
    regional = Geoid(
        "regional", 50.0, -170.0, 0.5, 0.5, rng.normal(0, 10, (7, 9)).astype(np.float32), False
    )
    for g, (lat0, lat1, lon0, lon1) in (
        (egm96(), (-90, 90, -720, 720)),
        (regional, (49, 54, -171, -165)),
    ):
        lat = np.radians(
            np.concatenate([rng.uniform(lat0, lat1, n), [90, -90, 0, 50, 53, 53, 51.0]])
        )
        lon = np.radians(
            np.concatenate([rng.uniform(lon0, lon1, n), [180, -180, 360, -170, -166, 194, 191]])
        )
        lat, lon = (
            np.append(lat, [np.nan, np.inf, -np.inf, 0.9]),
            np.append(lon, [0.1, 0.2, 0.3, np.nan]),
        )
        want = g._many(lat, lon)
        got = np.array([g._one(a, b) for a, b in zip(lat.tolist(), lon.tolist())])
        assert np.array_equal(got.view(np.int64), want.view(np.int64))
        assert 0 < np.isnan(want).sum() < len(want)
        few = g.undulation(lat[:FEW_POINTS], lon[:FEW_POINTS])
        assert few.shape == (FEW_POINTS,) and np.array_equal(few, want[:FEW_POINTS], equal_nan=True)
        one = g.undulation(lat[0], lon[0])
        assert one.shape == () and np.array_equal(one, want[0], equal_nan=True)
        both = g.undulation(lat[:3], lon[0])  # broadcast
        assert np.array_equal(both, g._many(lat[:3], np.full(3, lon[0])), equal_nan=True)
