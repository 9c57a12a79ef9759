"""Property-based fuzzing of the three readers a user feeds (issue 10 item 14): frames CSV, sensor TOML, DEM.

Whatever the input: never a traceback, the documented exit codes (0 all rows fine, 1 some rows malformed,
2 the command could not run), and ``ok`` rows always finite.
"""

from __future__ import annotations

import io
from pathlib import Path

from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as hs
import numpy as np
import pandas as pd
import pytest

from boresight import status as st
from boresight.cli import main
from boresight.errors import BoresightError, BoresightWarning, InputError

DATA = Path(__file__).parent / "data"
SENSOR = str(DATA / "sensor_rp.toml")
COLUMNS = [
    "frame_id",
    "lat_deg",
    "lon_deg",
    "h_m",
    "h_msl_m",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "alpha_deg",
    "beta_deg",
    "u_px",
    "v_px",
    "hfov_deg",
    "f_u_px",
    "target_h_m",
    "note",
    "lat_deg",
    "yaw_rad",
    "",
]
SETTINGS = settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

numbers = hs.one_of(
    hs.floats(allow_nan=True, allow_infinity=True),
    hs.integers(-(10**20), 10**20),
    hs.sampled_from([0.0, 34.0, 108.0, 9000.0, 75.0, 2047.5, -1e300, 1e300]),
)
cells = hs.one_of(
    numbers.map(str),
    hs.text(max_size=8),
    hs.sampled_from(["", " ", '"', "nan", "1e", "--1", "0x10", "1,5", "\u00e9", "\ufffd", "1 2"]),
)


def _invoke(args, stdin: bytes | None = None):
    r = CliRunner().invoke(main, args, input=stdin, catch_exceptions=True)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception  # a traceback: the bug this test exists for
    return r


BASE = [
    "lat_deg",
    "lon_deg",
    "h_m",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "alpha_deg",
    "beta_deg",
    "u_px",
    "v_px",
    "target_h_msl_m",
]
GOOD = ["34.0", "108.0", "9000", "10", "1", "-0.5", "72", "2", "2047.5", "100", "1500"]


@hs.composite
def frames_files(draw):
    """Mostly well-formed files with a few bad cells (so that rows are located), sometimes wrecked ones."""
    cols = draw(hs.lists(hs.sampled_from(COLUMNS), min_size=1, max_size=14))
    if draw(hs.integers(0, 4)) > 0:
        cols = BASE + [c for c in cols if c not in BASE]
    n = draw(hs.integers(0, 6))
    rows = []
    for _ in range(n):
        row = [
            GOOD[BASE.index(c)] if c in BASE and draw(hs.integers(0, 6)) > 0 else draw(cells)
            for c in cols
        ]
        rows.append(row)
    text = pd.DataFrame(rows, columns=cols).to_csv(index=False) if cols else ""
    data = text.encode("utf-8")
    if data and draw(hs.booleans()):  # byte-level damage
        k = draw(hs.integers(0, len(data) - 1))
        data = data[:k] + draw(hs.binary(min_size=1, max_size=4)) + data[k + 1 :]
    return data


@pytest.mark.slow
@SETTINGS
@given(data=frames_files(), mode=hs.sampled_from(["height", "msl", "uncertainty"]))
def test_fuzz_frames_csv(data, mode):
    extra = {
        "height": ["--height", "1200"],
        "msl": ["--height-from", "target_h_msl_m"],
        "uncertainty": ["--height", "1200", "--uncertainty", "--height-sigma-m", "3"],
    }[mode]
    r = _invoke(["locate", "--sensor", SENSOR, "--refraction", "none", *extra], stdin=data)
    assert r.exit_code in (0, 1, 2)
    event(f"exit {r.exit_code}")
    if r.exit_code == 2:
        assert r.stderr.startswith(("ERROR: ", "Usage:")) and r.stdout == ""
        return
    out = pd.read_csv(io.StringIO(r.stdout), dtype=str, keep_default_na=False)
    ok = (out.status == "ok").to_numpy() if "status" in out.columns else np.zeros(0, bool)
    for col in ("target_lat_deg", "target_lon_deg", "target_h_m", "slant_range_m"):
        assert np.isfinite(pd.to_numeric(out[col][ok]).to_numpy()).all()
    assert (r.exit_code == 1) == ("ERROR: row" in r.stderr)
    event(f"{int(ok.sum())} ok rows" if ok.sum() < 2 else "≥ 2 ok rows")


toml_values = hs.one_of(
    numbers,
    hs.booleans(),
    hs.text(max_size=5),
    hs.lists(numbers, max_size=4),
    hs.dictionaries(
        hs.sampled_from(["k1", "k2", "p1", "x", "rotation_deg", "mirror"]), numbers, max_size=3
    ),
)
KEYS = {
    "camera": [
        "width_px",
        "height_px",
        "pixel_pitch_um",
        "focal_length_mm",
        "focal_length_px",
        "principal_point_px",
        "principal_point_offset_px",
        "focal_scale_ppm",
        "distortion",
        "detector_mount",
        "bogus",
    ],
    "gimbal": ["type", "encoder_scale", "misalignment_deg", "offset_deg"],
    "pos": ["lever_arm_m", "boresight_deg", "attitude_bias_deg"],
    "noise": ["position_m", "attitude_deg", "gimbal_deg", "pixel_px"],
    "extra": ["x"],
}


@hs.composite
def sensor_docs(draw):
    import tomllib

    doc = tomllib.loads(Path(SENSOR).read_text())
    for _ in range(draw(hs.integers(0, 2))):
        table = draw(hs.sampled_from(sorted(KEYS)))
        key = draw(hs.sampled_from(KEYS[table]))
        if draw(hs.integers(0, 5)) == 0:
            doc.get(table, {}).pop(key, None)
        else:
            doc.setdefault(table, {})[key] = draw(toml_values)
    return doc


@SETTINGS
@given(doc=sensor_docs(), raw=hs.one_of(hs.none(), hs.none(), hs.none(), hs.binary(max_size=64)))
def test_fuzz_sensor_toml(tmp_path, doc, raw):
    import tomli_w

    from boresight.io import read_sensor

    path = tmp_path / "s.toml"
    try:
        text = tomli_w.dumps(doc).encode()
    except (TypeError, ValueError):  # values TOML cannot hold (NaN is fine)
        text = b"[camera]\nwidth_px = nan\n"
    path.write_bytes(text if raw is None else raw)
    try:
        sensor = read_sensor(path)
    except BoresightError:
        event("refused")
        return
    event("read")
    from boresight.geolocate import locate
    from boresight.sensor import Frames

    frames = Frames.from_degrees(
        34.0, 108.0, 9000.0, 10.0, 1.0, -0.5, [72.0, 2.0], [0.0, 2047.5], [0.0, 100.0]
    )
    out = locate(sensor, frames, 1200.0)
    assert np.isfinite(np.stack([out.lat, out.lon, out.h, out.slant_range])[:, out.ok]).all()


CRSS = [
    "EPSG:4326",
    "EPSG:4230",
    "EPSG:4301",
    "EPSG:4269",
    "EPSG:32633",
    "EPSG:3857",
    "EPSG:27700",
    "OGC:CRS84",
]
ORIGINS = {
    "EPSG:4326": (14.0, 48.0, 0.001),
    "EPSG:4230": (14.0, 48.0, 0.001),
    "EPSG:4301": (139.0, 36.0, 0.001),
    "EPSG:4269": (-100.0, 40.0, 0.001),
    "EPSG:32633": (500000.0, 5300000.0, 90.0),
    "EPSG:3857": (1.55e6, 6.1e6, 90.0),
    "EPSG:27700": (400000.0, 300000.0, 90.0),
    "OGC:CRS84": (14.0, 48.0, 0.001),
}


@hs.composite
def geotiffs(draw):
    crs = draw(hs.sampled_from(CRSS))
    rows, cols = (
        draw(hs.integers(1, 3) | hs.integers(2, 40)),
        draw(hs.integers(1, 3) | hs.integers(2, 40)),
    )
    dtype = draw(hs.sampled_from(["int16", "uint8", "float32", "float64", "int32"]))
    kind = draw(hs.sampled_from(["smooth", "random", "constant", "huge"]))
    rng = np.random.default_rng(draw(hs.integers(0, 2**31)))
    if kind == "smooth":
        data = 200.0 + 50.0 * np.add.outer(np.sin(np.arange(rows) / 5), np.cos(np.arange(cols) / 7))
    elif kind == "random":
        data = rng.uniform(-500, 3000, (rows, cols))
    elif kind == "constant":
        data = np.full((rows, cols), draw(hs.floats(-1e4, 1e4)))
    else:
        data = np.where(rng.random((rows, cols)) < 0.5, 1e30, 100.0)
    if dtype.startswith(("int", "uint")):
        info = np.iinfo(dtype)
        data = np.clip(np.nan_to_num(data), info.min, info.max)
    elif draw(hs.booleans()):
        data[rng.random((rows, cols)) < 0.2] = np.nan
    nodata = draw(hs.sampled_from([None, -32767, 0, -9999]))
    if nodata is not None and dtype == "uint8":
        nodata = 0
    scale = draw(hs.sampled_from([None, 1.0, 0.1, 0.3048, 2.0]))
    offset = draw(hs.sampled_from([None, 0.0, -100.0]))
    unit = draw(hs.sampled_from([None] * 6 + ["", "m", "metre", "ft", "US survey foot", "furlong"]))
    return crs, data.astype(dtype), nodata, scale, offset, unit


def test_a_dem_whose_one_valid_post_reprojection_loses_is_refused(tmp_path):
    """Found by test_fuzz_dem_reader (session 25): on the British grid, one valid post among voids and 1e30s —
    bilinear resampling to WGS-84 left no valid post, and the DEM was read as all voids.  Now refused, saying
    why."""
    import rasterio
    from rasterio.transform import from_origin

    from boresight.terrain import read_dem

    x0, y0, d = ORIGINS["EPSG:27700"]
    nan = np.nan
    data = np.array([[nan, 1e30, nan], [1e30, 1e30, 1e2], [nan, nan, 1e30]], dtype=np.float32)
    path = tmp_path / "d.tif"
    with rasterio.open(path, "w", driver="GTiff", width=3, height=3, count=1, dtype=data.dtype,
                       crs="EPSG:27700", transform=from_origin(x0, y0, d, d)) as dst:  # fmt: skip
        dst.write(data, 1)
    with pytest.warns(BoresightWarning, match="4 posts outside"):
        with pytest.raises(
            InputError, match="no valid height left after reprojecting from EPSG:27700"
        ):
            read_dem(path, datum="ellipsoid")


@pytest.mark.slow
@SETTINGS
@given(spec=geotiffs(), datum=hs.sampled_from(["ellipsoid", "egm96"] * 4 + [None, "nonsense"]))
def test_fuzz_dem_reader(tmp_path, spec, datum):
    import warnings

    import rasterio
    from rasterio.transform import from_origin

    from boresight.geodesy import ecef_from_ned, geodetic2ecef
    from boresight.terrain import intersect_dem, read_dem

    crs, data, nodata, scale, offset, unit = spec
    x0, y0, d = ORIGINS[crs]
    path = tmp_path / "d.tif"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with rasterio.open(
            path,
            "w",
            driver="GTiff",
            width=data.shape[1],
            height=data.shape[0],
            count=1,
            dtype=data.dtype,
            crs=crs,
            transform=from_origin(x0, y0, d, d),
            nodata=nodata,
        ) as dst:
            dst.write(data, 1)
            if scale is not None or offset is not None:
                dst.scales, dst.offsets = (scale or 1.0,), (offset or 0.0,)
            if unit is not None:
                dst.units = (unit,)
        try:
            dem = read_dem(path, datum=datum)
        except BoresightError as exc:
            event(f"refused: {type(exc).__name__}")
            return
    event(f"read {crs}")
    assert dem.h.ndim == 2 and min(dem.h.shape) >= 2
    assert np.isfinite(dem.h).any()
    finite = dem.h[np.isfinite(dem.h)]
    assert (finite > -12_200).all() and (finite < 10_200).all()  # plausible posts (+ |N| ≤ 110 m)
    lat_min, lat_max, lon_min, lon_max = dem.bounds
    rng = np.random.default_rng(0)
    n = 50
    lat = rng.uniform(lat_min, lat_max, n)
    lon = rng.uniform(lon_min, lon_max, n)
    o = geodetic2ecef(lat, lon, np.full(n, 12_000.0))
    tilt = np.radians(rng.uniform(0, 60, n))
    d_ned = np.stack([np.sin(tilt), np.zeros(n), np.cos(tilt)], axis=1)
    los = (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0]
    with np.errstate(all="ignore"):
        la, lo, h, t, s = intersect_dem(o, los, dem)
    ok = s == st.OK
    event("some rays hit" if ok.any() else "no ray hit")
    assert np.isfinite(np.stack([la, lo, h, t])[:, ok]).all()
    assert set(np.unique(s)) <= {
        st.OK,
        st.NO_INTERSECTION,
        st.OUTSIDE_DEM,
        st.NODATA,
        st.NOT_CONVERGED,
    }


def test_fuzz_dem_reader_large(tmp_path):
    """One large random GeoTIFF in a projected CRS (2000 × 2000, int16 with scale and voids) reads and is used."""
    import rasterio
    from rasterio.transform import from_origin

    from boresight.terrain import read_dem

    rng = np.random.default_rng(4)
    data = (rng.uniform(0, 20000, (2000, 2000))).astype(np.int16)
    data[rng.random(data.shape) < 0.01] = -32767
    path = tmp_path / "big.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=2000,
        height=2000,
        count=1,
        dtype="int16",
        crs="EPSG:32633",
        transform=from_origin(500000.0, 5300000.0, 30.0, 30.0),
        nodata=-32767,
    ) as dst:
        dst.write(data, 1)
        dst.scales, dst.offsets = (0.1,), (0.0,)
    dem = read_dem(path, datum="egm96")
    finite = dem.h[np.isfinite(dem.h)]
    assert finite.size > 0.9 * 2000 * 2000 and finite.max() < 2100.0  # 20000 × 0.1 m + N
