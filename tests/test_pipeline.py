"""The job layer (boresight.pipeline): what the command line runs is these functions, so a front-end calling
them gets the command's numbers to the last digit.  Regression tests against our own CLI (not validations)."""

from __future__ import annotations

import io
import tomllib

from click.testing import CliRunner
import numpy as np
import pandas as pd
import pytest

from boresight.cli import main
from boresight.errors import OptionError
from boresight.io import read_sensor
from boresight.pipeline import LocateJob, locate_chunk, located_chunks, surface_from


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("kit")
    write_sample(d)
    return d


def run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


def test_locate_chunk_is_what_locate_writes(kit, tmp_path):
    """One call of locate_chunk on the whole table = the CLI's CSV, byte for byte (DEM, geoid, uncertainty)."""
    run("locate", "--sensor", kit / "sensor.toml", "--frames", kit / "frames.csv", "--dem",
        kit / "dem.tif", "--dem-datum", "egm96", "--uncertainty", "--mgrs", "-o", tmp_path / "cli.csv")  # fmt: skip
    sensor = read_sensor(kit / "sensor.toml")
    surface = surface_from([str(kit / "dem.tif")], dem_datum="egm96")
    job = LocateJob(sensor, surface, with_uncertainty=True, with_mgrs=True, label="frames.csv")
    from boresight.io.tables import open_sink

    table = pd.read_csv(kit / "frames.csv", dtype=str, keep_default_na=False)
    ours = [c.table for c in located_chunks(job, str(kit / "frames.csv"), chunk_rows=7)]
    with open_sink(str(tmp_path / "job.csv"), "csv") as out:
        for t in ours:
            out.write(t)
    assert (tmp_path / "job.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()
    one = locate_chunk(job, table)
    assert one.errors == [] and len(one.table) == len(table)
    got = one.table[["target_lat_deg", "target_lon_deg", "ce90_m"]].astype(float).to_numpy()
    cli = pd.read_csv(tmp_path / "cli.csv")[["target_lat_deg", "target_lon_deg", "ce90_m"]]
    np.testing.assert_array_equal(got, cli.to_numpy(float))


def test_surface_options_are_named_when_refused(kit):
    for kwargs, option in (
        (dict(height_m=1e9), "--height"),
        (dict(height_m=0.0, height_sigma_m=-1.0), "--height-sigma-m"),
        (dict(), None),
        (dict(height_m=0.0, height_column="target_h_m"), None),
    ):
        with pytest.raises(OptionError) as e:
            surface_from(**kwargs)
        assert e.value.option == option, (kwargs, e.value)
    r = CliRunner().invoke(
        main, ["locate", "--sensor", str(kit / "sensor.toml"), "--height", "1e9"]
    )
    assert (
        r.exit_code == 2 and "--height" in r.output and "expected an ellipsoidal height" in r.output
    )


def test_klv_conversion_is_what_klv_writes(kit, tmp_path):
    from boresight.pipeline.klv import KlvConversion, KlvOptions

    run("klv", kit / "flight.ts", "--at", "frames", "--points", "all", "-o", tmp_path / "cli.csv")
    conv = KlvConversion(kit / "flight.ts", KlvOptions(at="frames", points="all"))
    buf = io.StringIO()
    for k, t in enumerate(conv.tables()):
        t.to_csv(buf, index=False, header=k == 0, lineterminator="\n", float_format="%.12g")
    assert buf.getvalue() == (tmp_path / "cli.csv").read_text()
    assert conv.problems == [] and conv.n_rows == len(pd.read_csv(tmp_path / "cli.csv"))


def test_calibration_saves_the_file_the_cli_writes(kit, tmp_path):
    """The workbench saves the sensor TOML from calibrate_observations: the CLI's file, but for its date."""
    import datetime as dt

    from boresight.defaults import atmosphere
    from boresight.io import write_sensor
    from boresight.pipeline import read_observations
    from boresight.pipeline.calibration import calibrate_observations

    run("calibrate", "--sensor", kit / "sensor.toml", "--gcps", kit / "gcps.csv", "--free", "boresight",
        "-o", tmp_path / "cli.toml")  # fmt: skip
    sensor = read_sensor(kit / "sensor.toml")
    obs, errors = read_observations(sensor, str(kit / "gcps.csv"), "gcps.csv")
    done = calibrate_observations(
        sensor,
        obs,
        free="boresight",
        refraction=atmosphere("standard"),
        now=dt.datetime.now(dt.UTC),
    )
    write_sensor(done.sensor, tmp_path / "job.toml")
    strip = lambda p: [x for x in p.read_text().splitlines() if not x.startswith("date = ")]  # noqa: E731
    assert strip(tmp_path / "job.toml") == strip(tmp_path / "cli.toml")
    assert tomllib.loads((tmp_path / "job.toml").read_text())["calibration"]["refraction"]


#: the column names a Recording frame was asked for
_SEEN: set = set()


class _Recording(pd.DataFrame):
    """A frame that notes every column read by name or through its array (a regression guard for
    ``columns_read``)."""

    @property
    def _constructor(self):
        return _Recording

    def __getitem__(self, key):
        if isinstance(key, str):
            _SEEN.add(key)
        elif isinstance(key, list):
            _SEEN.update(k for k in key if isinstance(k, str))
        return super().__getitem__(key)

    def _get_column_array(self, i):  # what boresight.io.columns reads a column by
        _SEEN.add(self.columns[i])
        return super()._get_column_array(i)


def test_located_columns_of_arrays_equal_those_of_their_frame(kit):
    """locate_columns of a live packet's rows held as arrays (``ColumnTable``: no frame built) gives what it gives
    for the frame of those arrays — every located column bit for bit and the same row errors — on a DEM, one
    height and a --height-from column, with bad cells (a latitude out of range, a missing yaw, a height that is
    not a number)."""
    from boresight.io.columns import ColumnTable
    from boresight.klv.frames import packet_rows, pose_columns, sensor_for_klv
    from boresight.klv.st0601 import decode_stream
    from boresight.pipeline.locate import locate_columns

    packets = decode_stream((kit / "flight.klv").read_bytes())[0][:6]
    poses = pose_columns(packets, pts_s=np.arange(6.0), pts_source=["pts"] * 6, time_scale="misp")
    rows = packet_rows(packets, poses, 640, 360, frame=False)
    arrays = {c: rows.array(c) for c in rows.columns}
    n = len(rows)
    bad = dict(arrays)
    bad["lat_deg"] = np.where(np.arange(n) == 2, 95.0, arrays["lat_deg"])
    bad["yaw_deg"] = np.where(np.arange(n) == 7, np.nan, arrays["yaw_deg"])
    height = arrays["klv_frame_center_h_msl_m"].astype(object)
    height[4] = "high"
    bad["klv_frame_center_h_msl_m"] = height
    hfov = next(p.values["sensor_hfov_deg"] for p in packets if p.values.get("sensor_hfov_deg"))
    sensor = sensor_for_klv(640, 360, hfov)
    surfaces = (
        surface_from([str(kit / "dem.tif")], dem_datum="egm96"),
        surface_from(height_m=1500.0),
        surface_from(height_column="klv_frame_center_h_msl_m"),
    )
    for surface in surfaces:
        job = LocateJob(sensor, surface, with_uncertainty=True)
        for columns in (arrays, bad):
            light = locate_columns(job, ColumnTable(columns, n))
            framed = locate_columns(job, ColumnTable(columns, n).frame())
            assert light.errors == framed.errors and light.replaced == framed.replaced
            assert (len(light.errors) > 0) == (columns is bad)
            assert list(light.columns) == list(framed.columns)
            for c, x in light.columns.items():
                np.testing.assert_array_equal(x, framed.columns[c], err_msg=c)


def test_locate_reads_only_columns_read(kit):
    """locate_chunk reads no column outside ``columns_read(job)`` (the rest pass through): a table cut to those
    columns gives the same located values, for the kit's frames (α-β gimbal, text cells) and for live KLV rows
    (az-el), on a DEM with uncertainty, one height and a --height-from column."""
    from boresight.klv.frames import packet_rows, pose_columns, sensor_for_klv
    from boresight.klv.st0601 import decode_stream
    from boresight.pipeline.locate import OUTPUT_COLUMNS, columns_read

    frames = pd.read_csv(kit / "frames.csv", dtype=str, keep_default_na=False)
    frames["note"] = "x"
    frames["target_h_sigma_m"] = "12.5"
    packets = decode_stream((kit / "flight.klv").read_bytes())[0][:6]
    assert any(p.vmti for p in packets)
    poses = pose_columns(packets, pts_s=np.arange(6.0), pts_source=["pts"] * 6, time_scale="misp")
    klv = packet_rows(packets, poses, 640, 360)
    hfov = next(p.values["sensor_hfov_deg"] for p in packets if p.values.get("sensor_hfov_deg"))
    dem = surface_from([str(kit / "dem.tif")], dem_datum="egm96")
    cases = [
        (read_sensor(kit / "sensor.toml"), frames, dem),
        (read_sensor(kit / "sensor.toml"), frames, surface_from(height_m=1500.0)),
        (sensor_for_klv(640, 360, hfov), klv, dem),
        (
            sensor_for_klv(640, 360, hfov),
            klv,
            surface_from(height_column="klv_frame_center_h_msl_m"),
        ),
    ]
    for sensor, table, surface in cases:
        job = LocateJob(sensor, surface, with_uncertainty=True, with_mgrs=True)
        read = columns_read(job)
        _SEEN.clear()
        whole = locate_chunk(job, _Recording(table))
        assert {"lat_deg", "u_px", "h_m"} <= _SEEN and _SEEN - set(OUTPUT_COLUMNS) <= read, (
            _SEEN - read
        )
        cut = locate_chunk(job, table[[c for c in table.columns if c in read]])
        assert whole.errors == cut.errors and len(whole.table) == len(table) > 0
        located = [c for c in whole.table.columns if c not in table.columns]
        assert "ce90_m" in located and "mgrs" in located
        assert (whole.table["status"] == "ok").mean() > 0.5
        pd.testing.assert_frame_equal(
            pd.DataFrame(whole.table[located]), cut.table[located], check_exact=True
        )
