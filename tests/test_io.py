"""Sensor TOML and frames CSV readers: round trips and every kind of bad input (docs/model.md §13)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from boresight.errors import FileFormatError, InputError
from boresight.io import read_frames_csv, read_sensor, sensor_from_dict, write_sensor
from boresight.parameters import PARAMETERS
from conftest import full_error_sensor

DATA = Path(__file__).parent / "data"


def test_sensor_file_roundtrip(tmp_path):
    for sensor in (
        full_error_sensor("roll-pitch"),
        full_error_sensor("az-el"),
        read_sensor(DATA / "sensor_rp.toml"),
    ):
        write_sensor(sensor, tmp_path / "s.toml")
        back = read_sensor(tmp_path / "s.toml")
        assert back.camera == sensor.camera
        assert back.gimbal_type == sensor.gimbal_type
        for p in PARAMETERS:
            # file values carry 12 significant digits
            assert np.abs(back.value(p.name) - sensor.value(p.name)).max() <= 1e-11 * max(
                1.0, np.abs(sensor.value(p.name)).max()
            )
        assert np.allclose(back.noise.attitude_rad, sensor.noise.attitude_rad, rtol=1e-11, atol=0)


def test_sensor_file_units():
    s = read_sensor(DATA / "sensor_rp.toml")
    assert s.camera.f_u_px == pytest.approx(1000.0e3 / 7.5, abs=1e-9)
    assert s.value("boresight")[0] == pytest.approx(np.radians(0.07), abs=1e-18)
    assert s.value("focal_scale")[0] == pytest.approx(150e-6, abs=1e-18)
    assert s.value("principal_point").tolist() == [12.0, -8.0]


BASE = {"camera": {"width_px": 100, "height_px": 80, "focal_length_px": [500.0, 500.0]}}


@pytest.mark.parametrize(
    "doc, match",
    [
        (
            {
                "camera": {
                    "width_px": 100,
                    "height_px": 80,
                    "focal_length_mm": -50.0,
                    "pixel_pitch_um": 5.0,
                }
            },
            r"camera.focal_length_mm=-50.0",
        ),
        (
            {"camera": {"width_px": 100, "height_px": 80, "focal_lenght_mm": 50.0}},
            r"focal_lenght_mm.*did you mean 'focal_length_mm'",
        ),
        (
            {"camera": {"width_px": 0, "height_px": 80, "focal_length_px": 5.0}},
            r"camera.width_px=0",
        ),
        ({"camera": {"width_px": 100, "height_px": 80}}, r"focal_length_mm"),
        ({**BASE, "gimbal": {"type": "pan-tilt"}}, r"gimbal.type='pan-tilt'"),
        (
            {**BASE, "pos": {"boresight_deg": [0.1, 0.2]}},
            r"pos.boresight_deg=\[0.1, 0.2\]: expected a list of 3",
        ),
        (
            {**BASE, "pos": {"boresight_rad": [0.1, 0.2, 0.3]}},
            r"pos.boresight_rad.*did you mean 'boresight_deg'",
        ),
        ({**BASE, "posn": {}}, r"unknown table"),
        ({"gimbal": {"type": "az-el"}}, r"\[camera\].*missing"),
        ({**BASE, "noise": {"pixel_px": -1.0}}, r"noise.pixel_px"),
        (
            {"camera": {**BASE["camera"], "detector_mount": {"rotation_deg": 45}}},
            r"rotation_deg=45",
        ),
    ],
)
def test_sensor_bad_input_names_key_and_value(doc, match):
    with pytest.raises(InputError, match=match):
        sensor_from_dict(doc, "s.toml")


def test_sensor_empty_and_not_toml(tmp_path):
    (tmp_path / "empty.toml").write_text("")
    with pytest.raises(FileFormatError, match="empty"):
        read_sensor(tmp_path / "empty.toml")
    (tmp_path / "bad.toml").write_text("[camera\nwidth_px = 1")
    with pytest.raises(FileFormatError, match="not a valid TOML"):
        read_sensor(tmp_path / "bad.toml")
    with pytest.raises(OSError):
        read_sensor(tmp_path / "missing.toml")


def _read(text, sensor=None, **kw):
    sensor = sensor or read_sensor(DATA / "sensor_rp.toml")
    return list(read_frames_csv(io.StringIO(text), sensor, name="f.csv", **kw))


HEADER = "lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
ROW = "34,108,9000,0,0,0,10,0,100,200\n"


def test_frames_values_and_units():
    [(table, frames, errors, first)] = _read(HEADER + ROW)
    assert errors == [] and first == 1
    assert frames.lat[0] == np.radians(34.0) and frames.gimbal[0, 0] == np.radians(10.0)
    assert frames.u[0] == 100.0 and frames.h[0] == 9000.0


@pytest.mark.parametrize(
    "header, match",
    [
        (HEADER.replace("yaw_deg", "yaw_rad"), r"column 'yaw_rad': unit 'rad' is not known"),
        (HEADER.replace("h_m", "h_ft"), r"column 'h_ft': unit 'ft'"),
        (
            HEADER.replace("pitch_deg", "ptich_deg"),
            r"missing required column 'pitch_deg' \(found 'ptich_deg'",
        ),
        (HEADER.replace("alpha_deg,", ""), r"missing required column 'alpha_deg'"),
    ],
)
def test_frames_header_errors(header, match):
    with pytest.raises(InputError, match=match):
        _read(header + ROW)


def test_frames_header_with_an_unclosed_quote_is_an_error():
    """A header whose quoted name runs past its line (found by tests/test_fuzz_readers.py): pandas would read the
    quoted field on into the rows and the names would not match the columns (a traceback before)."""
    with pytest.raises(
        FileFormatError, match="a quoted column name is not closed on the header line"
    ):
        _read(HEADER.rstrip("\n") + ',"rame_id,frame_id\n' + ROW.rstrip("\n") + ',",0"\n')


def test_frames_empty_file():
    with pytest.raises(FileFormatError, match="empty"):
        _read("")


@pytest.mark.parametrize(
    "row, field, value",
    [
        ("95,108,9000,0,0,0,10,0,100,200\n", "lat_deg", "95"),
        ("34,108,9000,0,nan,0,10,0,100,200\n", "pitch_deg", "nan"),
        ("34,108,9000,0,0,0,10,0,,200\n", "u_px", ""),
        ("34,108,9000,0,0,0,10,0,100,2e\n", "v_px", "2e"),
    ],
)
def test_frames_bad_values_are_row_errors(row, field, value):
    [(table, frames, errors, first)] = _read(HEADER + ROW + row + ROW)
    assert [(e.row, e.field, e.value) for e in errors] == [(2, field, value)]
    assert np.isnan(frames.lat[1]) and np.isfinite(frames.lat[0]) and np.isfinite(frames.lat[2])
    assert str(errors[0]).startswith(f"row 2: {field}=")


def test_frames_chunks_number_rows():
    chunks = _read(HEADER + ROW * 3 + "34,108,9000,0,0,0,10,0,x,200\n" + ROW, chunk_rows=2)
    assert [c[3] for c in chunks] == [1, 3, 5]
    assert [e.row for c in chunks for e in c[2]] == [4]


def test_zoom_columns():
    text = (
        HEADER.strip()
        + ",hfov_deg,f_u_px,f_v_px\n"
        + ROW.strip()
        + ",2.0,,\n"
        + ROW.strip()
        + ",,5000,5100\n"
        + ROW
    )
    [(table, frames, errors, first)] = _read(text)
    assert errors == []
    assert frames.f_u[0] == pytest.approx(2048.0 / np.tan(np.radians(1.0)), rel=1e-15)
    assert frames.f_u[1] == 5000.0 and frames.f_v[1] == 5100.0
    assert np.isnan(frames.f_u[2])


def test_msl_heights_convert_through_egm96():
    from boresight.geodesy.geoid import egm96

    [(table, frames, errors, first)] = _read(HEADER.replace("h_m", "h_msl_m") + ROW)
    n = egm96().undulation(np.radians(34.0), np.radians(108.0))
    assert errors == [] and abs(frames.h[0] - (9000.0 + n)) < 1e-9  # h = H + N


def test_drone_lens_model_keys():
    """OpenCV-style calibration: f_x, f_y, c_x, c_y, k1–k3, p1–p2 (docs/formats.md, drone convention)."""
    doc = {
        "camera": {
            "width_px": 4000,
            "height_px": 3000,
            "focal_length_px": [2950.5, 2948.25],
            "principal_point_px": [2010.0, 1495.5],
            "distortion": {"k1": -0.11, "k2": 0.02, "k3": -0.001, "p1": 1e-4, "p2": -2e-4},
        },
        "gimbal": {"type": "absolute"},
    }
    s = sensor_from_dict(doc, "drone.toml")
    assert s.value("principal_point").tolist() == [2010.0 - 1999.5, 1495.5 - 1499.5]
    assert s.camera.f_v_px == 2948.25 and s.camera.distortion[0] == -0.11
    with pytest.raises(InputError, match="not both"):
        sensor_from_dict(
            {"camera": {**doc["camera"], "principal_point_offset_px": [0.0, 0.0]}}, "d.toml"
        )


@pytest.mark.parametrize(
    "text",
    [
        HEADER + ROW * 7,  # plain: Arrow's parser
        HEADER + ROW + "\n\n" + ROW + ROW,  # blank lines
        HEADER.replace("\n", "\r\n") + ROW.replace("\n", "\r\n") * 5,  # CRLF
        HEADER + ROW * 3 + ROW.strip(),  # no final line end
        HEADER + ROW + '34,108,9000,0,0,0,10,0,100,"2\n00"\n' + ROW,  # a quoted line break: pandas
        HEADER + ROW + "34, 108,9000,0,0,0,10,0,100,200\n" + ROW,  # a space after a comma: pandas
        HEADER + ROW + "34,108,9000,0,0,0,10,0,100\n" + ROW,  # a short row: pandas (an empty cell)
        " lat_deg , lon_deg\n1,2\n",  # spaces around header names
    ],
)
@pytest.mark.parametrize("chunk", [1, 2, 1000])
def test_csv_chunks_read_like_pandas(text, chunk):
    """Whatever parses a block (Arrow or pandas), the chunks hold what pandas reads from the whole file."""
    import pandas as pd

    from boresight.io.csv_blocks import read_csv_chunks

    ref = pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False, skipinitialspace=True)
    ref.columns = [c.strip() for c in ref.columns]
    parts = list(read_csv_chunks(io.StringIO(text), chunk, "t.csv"))
    assert [p[1] for p in parts] == list(np.cumsum([0] + [len(p[0]) for p in parts[:-1]]) + 1)
    assert all(len(p[0]) <= chunk for p in parts)
    got = pd.concat([p[0] for p in parts], ignore_index=True)
    assert list(got.columns) == list(ref.columns)
    assert got.astype(object).values.tolist() == ref.astype(object).values.tolist()


def test_csv_malformed_row_names_its_line():
    from boresight.io.csv_blocks import read_csv_chunks

    text = HEADER + ROW * 3 + "34,108,9000,0,0,0,10,0,100,200,7,8\n" + ROW
    for chunk in (1, 2, 100):
        with pytest.raises(FileFormatError, match="line 5"):
            list(read_csv_chunks(io.StringIO(text), chunk, "t.csv"))


def test_csv_longer_first_row_is_an_error_not_an_index():
    """pandas alone reads a first row with an extra field as an index and shifts every value one column
    (silently); boresight reports the row."""
    from boresight.io.csv_blocks import read_csv_chunks

    with pytest.raises(FileFormatError, match="line 2"):
        list(read_csv_chunks(io.StringIO(HEADER + "1," + ROW + ROW), 100, "t.csv"))


def test_csv_utf8_bom_is_not_part_of_the_first_name():
    from boresight.io.csv_blocks import read_csv_chunks

    [(table, first)] = list(
        read_csv_chunks(io.BytesIO(("\ufeff" + HEADER + ROW).encode("utf-8")), 100, "t.csv")
    )
    assert list(table.columns) == HEADER.strip().split(",") and table.iloc[0, 0] == "34"


def test_duplicate_column_is_refused_not_renamed():
    """Issue 10 item 12: pandas renames a second lat_deg to lat_deg.1 and the first silently wins; a header that
    names a column twice is an error naming it."""
    from boresight.io.csv_blocks import read_csv_chunks

    with pytest.raises(
        FileFormatError, match=r"column 'lat_deg' appears twice in the header \(columns 1 and 3\)"
    ):
        list(read_csv_chunks(io.BytesIO(b"lat_deg,lon_deg, lat_deg\n1,2,3\n"), name="f.csv"))


def test_ellipsoidal_and_msl_heights_must_agree(plain_sensor):
    """Issue 10 item 12: h_m and h_msl_m both given and disagreeing was silently resolved to h_m."""
    from boresight.geodesy.geoid import egm96

    n = float(egm96().undulation(np.radians(34.0), np.radians(108.0)))
    head = "lat_deg,lon_deg,h_m,h_msl_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
    rows = [
        f"34,108,{9000 + n + 0.3:.3f},9000,0,0,0,0,0,10,10",
        f"34,108,{9000 + n + 50:.3f},9000,0,0,0,0,0,10,10",
    ]
    ((table, frames, errors, _),) = read_frames_csv(
        io.StringIO(head + "\n".join(rows) + "\n"), plain_sensor
    )
    assert [e.row for e in errors] == [2]
    assert errors[0].field == "h_m" and "disagrees with h_msl_m=9000" in errors[0].expected
    assert "by 50.00 m" in errors[0].expected
    assert np.isfinite(frames.lat[0]) and np.isnan(frames.lat[1])  # row 2 is invalid as a whole
    assert frames.h[0] == pytest.approx(9000 + n + 0.3)


def test_sensor_file_writes_short_arrays_on_one_line(tmp_path):
    """As a person writes it (issue 12): ``lever_arm_m = [0.4, 0.2, -1.5]``; long arrays keep one item a line."""
    sensor = read_sensor(DATA / "sensor_rp.toml")
    write_sensor(sensor, tmp_path / "s.toml")
    text = (tmp_path / "s.toml").read_text()
    assert "lever_arm_m = [0.4, 0.2, -1.5]\n" in text
    assert "principal_point_offset_px = [12.0, -8.0]\n" in text
    assert read_sensor(tmp_path / "s.toml").value("lever_arm").tolist() == [0.4, 0.2, -1.5]


def test_column_arrays_read_as_to_numpy_gives_them():
    """column_numpy(table, name, dtype) is table[name].to_numpy(dtype) (float: missing as NaN) for every kind of
    column a frame holds — numbers with NaN, Int64 with NA, text with a missing cell, objects, flags — and a
    name that is not unique falls back to the frame's own indexing."""
    import pandas as pd

    from boresight.io.columns import column_numpy

    t = pd.DataFrame(
        {
            "f": [1.5, np.nan, -0.0],
            "i": pd.array([1, None, 3], dtype="Int64"),
            "s": ["a", None, "c"],
            "o": np.array([None, 2, "x"], dtype=object),
            "b": [True, False, True],
            "n": np.array([None, None, None], dtype=object),
        }
    )
    for c in t.columns:
        for dtype in (None, object, float):
            if dtype is float and c in ("s", "o", "n"):
                continue
            want = (
                t[c].to_numpy(dtype=dtype, na_value=np.nan)
                if dtype is float
                else t[c].to_numpy(dtype=dtype)
            )
            got = column_numpy(t, c, dtype)
            assert got.dtype == want.dtype, (c, dtype)
            assert [repr(x) for x in got] == [repr(x) for x in want], (c, dtype)
    dup = pd.DataFrame([[1.0, 2.0]], columns=["a", "a"])
    np.testing.assert_array_equal(column_numpy(dup, "a"), dup["a"].to_numpy())


def test_computed_columns_round_as_column_by_column():
    """The located columns are rounded in groups of one rounding: the same values and empty cells, bit for bit,
    as rounding each column apart — ±0, NaN, ±inf, rows not ok, a column kept where not ok, a scalar column."""
    from boresight import status as st
    from boresight.io.targets_csv import _DECIMALS, computed_columns

    rng = np.random.default_rng(12)
    n = 200
    status = np.where(rng.random(n) < 0.8, st.OK, st.NO_INTERSECTION).astype(np.int8)
    columns = {}
    for name in ("target_lat_deg", "target_lon_deg", "target_h_m", "slant_range_m", "u_px", "v_px",
                 "count", "ce90_m"):  # fmt: skip
        x = rng.normal(0, 10 ** rng.uniform(-8, 3), n)
        x[rng.random(n) < 0.1] = rng.choice([np.nan, np.inf, -np.inf, 0.0, -0.0, -4e-11])
        columns[name] = x
    columns["h_given_m"] = np.float64(-1e-9)
    got = computed_columns(columns, status, keep_when_not_ok=("u_px", "v_px"))
    ok = status == st.OK
    for name, values in columns.items():
        values = np.asarray(values, dtype=float)
        mask = np.isfinite(values) if name in ("u_px", "v_px") else ok & np.isfinite(values)
        decimals = next((d for s, d in _DECIMALS.items() if name.endswith(s)), None)
        rounded = values if decimals is None else np.round(values, decimals) + 0.0
        want = np.where(mask, rounded, np.nan)
        assert got[name].shape == want.shape and np.array_equal(
            got[name].view(np.int64), want.view(np.int64)
        ), name
    assert list(got) == [*columns, "status"]
