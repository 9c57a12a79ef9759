"""Beyond one machine (issue 14): Parquet and GeoParquet in and out, the same results on local processes and on a
Dask cluster (byte for byte), a worker killed mid-job, no work at import."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hs
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from tests._factories import FRAMES, SENSOR, run, wait_for_scheduler


def _frames_csv(tmp_path, n=3000, bad_row=None):
    """A frames CSV of n rows (the test frames repeated with other pixels)."""
    base = pd.read_csv(FRAMES, dtype=str, keep_default_na=False)
    base = base[base.yaw_deg != "abc"]  # the test file's deliberately bad row
    rng = np.random.default_rng(5)
    t = base.sample(n, replace=True, random_state=1).reset_index(drop=True)
    t["u_px"] = [f"{x:.3f}" for x in rng.uniform(0, 4095, n)]
    t["v_px"] = [f"{x:.3f}" for x in rng.uniform(0, 4095, n)]
    t["frame_id"] = [f"F{k}" for k in range(n)]
    if bad_row is not None:
        t.loc[bad_row - 1, "yaw_deg"] = "abc"
    p = tmp_path / "frames.csv"
    t.to_csv(p, index=False)
    return p


def _to_parquet(csv_path, out, parts=1):
    t = pd.read_csv(csv_path, dtype={"frame_id": str, "note": str})
    if parts == 1:
        pq.write_table(pa.Table.from_pandas(t, preserve_index=False), out)
        return out
    out.mkdir()
    for k, chunk in enumerate(np.array_split(np.arange(len(t)), parts)):
        pq.write_table(
            pa.Table.from_pandas(t.iloc[chunk], preserve_index=False), out / f"part-{k:03d}.parquet"
        )
    return out


def test_parquet_in_and_out_hold_the_csv_values(tmp_path):
    csv = _frames_csv(tmp_path)
    pqin = _to_parquet(csv, tmp_path / "frames.parquet")
    r = run(
        "locate", "--sensor", SENSOR, "--frames", csv, "--height", "1200", "-o", tmp_path / "a.csv"
    )
    assert r.exit_code == 0, r.output
    r = run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        pqin,
        "--height",
        "1200",
        "-o",
        tmp_path / "b.parquet",
    )
    assert r.exit_code == 0, r.output
    a = pd.read_csv(tmp_path / "a.csv")
    b = pq.read_table(tmp_path / "b.parquet").to_pandas()
    assert len(a) == len(b) == 3000
    for c in ("target_lat_deg", "target_lon_deg", "target_h_m", "slant_range_m"):
        assert np.allclose(a[c], b[c], rtol=0, atol=0, equal_nan=True), c
    assert (a.status == b.status).all()
    assert b["u_px"].dtype.kind == "f"  # typed columns stay typed


def test_geoparquet_output_is_valid_and_geopandas_reads_it(tmp_path):
    import shapely

    csv = _frames_csv(tmp_path, 500)
    out = tmp_path / "t.geoparquet"
    r = run("locate", "--sensor", SENSOR, "--frames", csv, "--height", "1200", "-o", out)
    assert r.exit_code == 0, r.output
    t = pq.read_table(out)
    geo = json.loads(t.schema.metadata[b"geo"])
    assert geo["version"] == "1.1.0" and geo["primary_column"] == "geometry"
    col = geo["columns"]["geometry"]
    assert col["encoding"] == "WKB" and col["geometry_types"] == ["Point Z"]
    assert col["crs"]["id"] == {"authority": "EPSG", "code": 4979}
    df = t.to_pandas()
    ok = df.status == "ok"
    # ISO WKB, as GeoParquet 1.1 requires: little-endian, type 1001 (Point Z), not EWKB's 0x80000001
    assert all(b[:5] == b"\x01\xe9\x03\x00\x00" and len(b) == 29 for b in df.geometry[ok])
    pts = shapely.from_wkb(df.geometry[ok])
    assert np.allclose(shapely.get_x(pts), df.target_lon_deg[ok])
    assert np.allclose(shapely.get_z(pts), df.target_h_m[ok])
    assert df.geometry[~ok].isna().all()
    minx, miny, maxx, maxy = col["bbox"]
    assert minx == pytest.approx(df.target_lon_deg[ok].min()) and maxy == pytest.approx(
        df.target_lat_deg[ok].max()
    )
    assert df.bbox[ok].iloc[0]["xmin"] == pytest.approx(df.target_lon_deg[ok].iloc[0])
    gpd = pytest.importorskip("geopandas")
    g = gpd.read_parquet(out)
    assert g.crs.to_epsg() == 4979 and len(g) == 500
    assert g.geometry[ok.to_numpy()].has_z.all()


def test_parquet_parts_and_globs_number_rows_globally(tmp_path):
    csv = _frames_csv(tmp_path, 900, bad_row=650)
    parts = _to_parquet(csv, tmp_path / "parts", parts=3)
    for src in (parts, str(parts / "part-*.parquet")):
        r = run(
            "locate",
            "--sensor",
            SENSOR,
            "--frames",
            src,
            "--height",
            "0",
            "-o",
            tmp_path / "o.parquet",
        )
        assert r.exit_code == 1
        assert "ERROR: row 650: yaw_deg=" in r.output
        t = pq.read_table(tmp_path / "o.parquet").to_pandas()
        assert len(t) == 900 and t.status.tolist().count("invalid_input") == 1


def _assert_ranges_are_chunks(source, chunk):
    from boresight.io.tables import parquet_ranges, read_chunks

    serial = list(read_chunks(source, chunk, "x"))
    ranges = list(parquet_ranges(source, chunk))
    assert [f for _, f in serial] == [f for _, f in ranges]
    assert len(serial) == len(ranges)
    for (a, _), (r, _) in zip(serial, ranges):
        assert a.equals(r.read())


@pytest.mark.slow
def test_parquet_ranges_are_the_serial_chunks(tmp_path):
    """A worker reads its chunk of a Parquet source itself (ParquetRange): the very tables the serial reader
    makes, for row groups and chunk sizes that do not line up, across several files."""

    rng = np.random.default_rng(4)
    d = tmp_path / "parts"
    d.mkdir()
    for k, n in enumerate((1000, 1, 2345)):
        t = pa.table({"x": rng.normal(size=n), "s": [f"r{i}" for i in range(n)]})
        pq.write_table(t, d / f"part-{k}.parquet", row_group_size=int(rng.integers(1, 700)))
    for chunk in (1, 7, 300, 1000, 5000):
        _assert_ranges_are_chunks(d, chunk)


@pytest.mark.slow
@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    files=hs.lists(
        hs.tuples(hs.integers(0, 400), hs.integers(1, 150)), min_size=1, max_size=3
    ),  # (rows, row-group size) of each file
    chunk=hs.integers(1, 500),
)
def test_parquet_ranges_hypothesis(tmp_path_factory, files, chunk):
    """Any layout of files and row groups, any chunk size: the workers' chunks are the serial reader's."""

    d = tmp_path_factory.mktemp("pq")
    for k, (n, rg) in enumerate(files):
        pq.write_table(
            pa.table({"x": np.arange(n, dtype=float) + 1000 * k}),
            d / f"p{k}.parquet",
            row_group_size=rg,
        )
    _assert_ranges_are_chunks(d, chunk)


@pytest.mark.slow
def test_parquet_input_on_processes_gives_the_serial_bytes(tmp_path):
    pytest.importorskip("distributed")
    csv = _frames_csv(tmp_path, 5000, bad_row=2222)
    t = pd.read_csv(csv, dtype={"frame_id": str, "note": str})
    src = tmp_path / "frames.parquet"
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), src, row_group_size=1300)
    outs = []
    for extra in ([], ["--scheduler", "processes", "--workers", "2"]):
        out = tmp_path / f"o{len(extra)}.csv"
        r = run("locate", "--sensor", SENSOR, "--frames", src, "--height", "900", "--chunk-rows", "700",
                "-o", out, *extra)  # fmt: skip
        assert r.exit_code == 1 and "ERROR: row 2222: yaw_deg='abc'" in r.output, r.output
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


def _locate_args(csv, chunk):
    return [
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        csv,
        "--height",
        "1200",
        "--chunk-rows",
        chunk,
    ]


def _serial_and(tmp_path, *sched, n=4000, chunk="500"):
    csv = _frames_csv(tmp_path, n, bad_row=123)
    ref, out = tmp_path / "serial.csv", tmp_path / "dask.csv"
    r0 = run(*_locate_args(csv, chunk), "-o", ref)
    r1 = run(*_locate_args(csv, chunk), "-o", out, *sched)
    return r0, r1, ref, out


@pytest.mark.slow
def test_local_processes_give_the_serial_bytes(tmp_path):
    pytest.importorskip("distributed")
    r0, r1, ref, out = _serial_and(tmp_path, "--scheduler", "processes", "--workers", "2")
    assert r0.exit_code == r1.exit_code == 1, r1.output
    assert ref.read_bytes() == out.read_bytes()
    err = lambda r: [x for x in r.output.splitlines() if x.startswith("ERROR")]  # noqa: E731
    assert err(r0) == err(r1) == ["ERROR: row 123: yaw_deg='abc': expected a number in [-360, 360]"]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1, stopped after the test."""
    pytest.importorskip("distributed")
    port = _free_port()
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [
        subprocess.Popen(
            dask + ["--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    ]
    addr = f"tcp://127.0.0.1:{port}"
    try:
        wait_for_scheduler(procs[0], port)
    except RuntimeError as exc:
        procs[0].kill()
        pytest.fail(str(exc))
    workers = []
    for _ in range(2):
        w = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                addr,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        workers.append(w)
    procs += workers
    from distributed import Client

    deadline = time.time() + 60
    while True:
        try:
            with Client(addr, timeout="5s") as c:
                if len(c.scheduler_info()["workers"]) == 2:
                    break
        except OSError:
            pass
        if time.time() > deadline:
            for p in procs:
                p.kill()
            pytest.fail("the test cluster did not start within 60 s")
        time.sleep(0.5)
    yield addr, workers
    for p in procs:
        p.kill()
    for p in procs:
        p.wait(timeout=30)


@pytest.mark.slow
def test_a_dask_cluster_gives_the_serial_bytes(tmp_path, cluster):
    addr, _ = cluster
    r0, r1, ref, out = _serial_and(tmp_path, "--scheduler", addr)
    assert r0.exit_code == r1.exit_code == 1, r1.output
    assert ref.read_bytes() == out.read_bytes()


@pytest.mark.slow
def test_a_worker_killed_mid_job_loses_no_row(tmp_path, cluster):
    addr, workers = cluster
    csv = _frames_csv(tmp_path, 150_000, bad_row=123)
    args = _locate_args(csv, "2000")
    ref, out = tmp_path / "serial.csv", tmp_path / "dask.csv"
    r0 = run(*args, "-o", ref)
    # killed 1.5 s into the cluster's run, while tasks of its 75 are in flight
    started = time.monotonic()
    killer = threading.Timer(1.5, lambda: workers[0].send_signal(signal.SIGKILL))
    killer.start()
    try:
        r1 = run(*args, "-o", out, "--scheduler", addr)
    finally:
        killer.cancel()
    took = time.monotonic() - started
    assert workers[0].poll() is not None and took > 1.5, (
        f"the worker was not killed during the job (it took {took:.1f} s)"
    )
    assert r0.exit_code == r1.exit_code == 1, r1.output
    assert ref.read_bytes() == out.read_bytes()


def test_without_the_extra_the_scheduler_says_what_to_install(tmp_path, monkeypatch):
    csv = _frames_csv(tmp_path, 10)
    monkeypatch.setitem(sys.modules, "distributed", None)
    r = run(
        "locate", "--sensor", SENSOR, "--frames", csv, "--height", "0", "--scheduler", "processes"
    )
    assert r.exit_code == 2 and 'pip install "boresight[dask]"' in r.output
    r = run("locate", "--sensor", SENSOR, "--frames", csv, "--height", "0", "--scheduler", "gpu")
    assert r.exit_code == 2 and "expected serial, threads, processes or tcp://HOST:PORT" in r.output


def test_no_dask_and_no_work_at_import():
    code = "import sys, boresight, boresight.cli; print(sorted(m for m in ('dask', 'distributed', 'tqdm') if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


@pytest.mark.slow
def test_parts_directory_resume_and_processes(tmp_path):
    import pyarrow.dataset as ds

    csv = _frames_csv(tmp_path, 3000, bad_row=10)
    pqin = tmp_path / "in.parquet"
    t = pd.read_csv(csv, dtype={"frame_id": str, "note": str})
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), pqin, row_group_size=700)
    single = tmp_path / "one.parquet"
    assert (
        run("locate", "--sensor", SENSOR, "--frames", pqin, "--height", "0", "-o", single).exit_code
        == 1
    )
    parts = tmp_path / "parts"
    r = run("locate", "--sensor", SENSOR, "--frames", pqin, "--height", "0", "-o", str(parts) + "/")
    assert r.exit_code == 1 and "ERROR: row 10: yaw_deg='abc'" in r.output
    names = sorted(p.name for p in parts.iterdir())
    assert names == [f"part-{k:05d}.parquet" for k in range(5)]  # one per row group: 700 × 4 + 200
    whole = pq.read_table(single)
    assert ds.dataset(parts).to_table().equals(whole)
    (parts / "part-00002.parquet").unlink()
    r = run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        pqin,
        "--height",
        "0",
        "-o",
        str(parts) + "/",
        "--resume",
    )
    assert r.exit_code == 0 and "4 part(s) already complete, skipped" in r.output
    assert ds.dataset(parts).to_table().equals(whole)
    if pytest.importorskip("distributed"):
        par = tmp_path / "par"
        r = run(
            "locate",
            "--sensor",
            SENSOR,
            "--frames",
            pqin,
            "--height",
            "0",
            "-o",
            str(par) + "/",
            "--scheduler",
            "processes",
            "--workers",
            "2",
        )
        assert r.exit_code == 1 and r.output.count("ERROR: row 10:") == 1
        assert ds.dataset(par).to_table().equals(whole)


def test_progress_bar_only_on_a_terminal(monkeypatch, capsys):
    from boresight.cli._parallel import progress

    with progress(False, 100) as tick:
        tick(50)
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    with progress(True, 100) as tick:  # --quiet
        tick(50)
    assert capsys.readouterr().err == ""


@pytest.mark.slow
def test_project_parquet_points_and_processes_equal_serial(tmp_path):
    from tests._factories import DATA

    points = DATA / "points.csv"
    frames = FRAMES
    ref = tmp_path / "p.csv"
    r0 = run("project", "--sensor", SENSOR, "--frames", frames, "--points", points, "-o", ref)
    t = pd.read_csv(points)
    pqp = tmp_path / "points.parquet"
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), pqp)
    r1 = run(
        "project",
        "--sensor",
        SENSOR,
        "--frames",
        frames,
        "--points",
        pqp,
        "-o",
        tmp_path / "p.geoparquet",
    )
    assert r1.exit_code == r0.exit_code, r1.output
    a = pd.read_csv(ref)
    b = pq.read_table(tmp_path / "p.geoparquet").to_pandas()
    assert np.allclose(a.u_px, b.u_px, equal_nan=True) and (a.status == b.status).all()
    assert (
        json.loads(pq.read_schema(tmp_path / "p.geoparquet").metadata[b"geo"])["version"] == "1.1.0"
    )
    if pytest.importorskip("distributed"):
        out = tmp_path / "par.csv"
        r2 = run(
            "project",
            "--sensor",
            SENSOR,
            "--frames",
            frames,
            "--points",
            points,
            "-o",
            out,
            "--scheduler",
            "processes",
            "--workers",
            "2",
            "--chunk-rows",
            "2",
        )
        assert r2.exit_code == r0.exit_code and ref.read_bytes() == out.read_bytes()


@pytest.mark.slow
def test_klv_many_files_serial_and_on_processes(tmp_path):
    from tests._media import make_ts, synthetic_flight

    d = tmp_path / "flights"
    d.mkdir()
    for k in range(3):
        pk, _ = synthetic_flight(20, rate_hz=5.0, heading0=10.0 * k)
        make_ts(d / f"f{k}.ts", [pk], fps=10.0)
    (d / "junk.ts").write_bytes(b"not a video at all" * 100)
    outs = {}
    for label, extra in (("serial", ()), ("par", ("--scheduler", "processes", "--workers", "2"))):
        out = tmp_path / label
        r = run(
            "klv",
            d,
            "--at",
            "frames",
            "-o",
            out,
            "--sensor-out",
            tmp_path / f"{label}_sensors",
            *extra,
        )
        assert r.exit_code == 2, r.output  # the junk file could not be read
        assert f"{d / 'junk.ts'}: ERROR:" in r.output
        assert sorted(p.name for p in out.iterdir()) == ["f0.csv", "f1.csv", "f2.csv"]
        assert len(list((tmp_path / f"{label}_sensors").iterdir())) == 3
        outs[label] = out
    for k in range(3):
        assert (outs["serial"] / f"f{k}.csv").read_bytes() == (
            outs["par"] / f"f{k}.csv"
        ).read_bytes()
    single = tmp_path / "one.csv"
    assert run("klv", d / "f1.ts", "--at", "frames", "-o", single).exit_code == 0
    assert single.read_bytes() == (outs["serial"] / "f1.csv").read_bytes()
    r = run("klv", str(d / "f*.ts"), "--at", "frames", "-o", tmp_path / "glob")
    assert r.exit_code == 0 and len(list((tmp_path / "glob").iterdir())) == 3


@pytest.mark.slow
def test_calibrate_and_triangulate_read_parquet_as_csv(tmp_path):
    lat = tmp_path / "lat"
    assert run("simulate", "latency", "--n", "40", "-o", lat).exit_code == 0
    obs = pd.read_csv(lat / "observations.csv", dtype={"gcp_id": str, "time": str})
    pq.write_table(pa.Table.from_pandas(obs, preserve_index=False), lat / "obs.parquet")
    outs = []
    for src in (lat / "observations.csv", lat / "obs.parquet"):
        out = tmp_path / f"cal_{src.suffix[1:]}.toml"
        r = run(
            "calibrate",
            "--sensor",
            lat / "sensor_nominal.toml",
            "--gcps",
            src,
            "--trajectory",
            lat / "pos.csv",
            "--free",
            "time_offset",
            "-o",
            out,
        )
        assert r.exit_code == 0, r.output
        outs.append(bs_value(out))
    assert outs[0] == outs[1]
    ml = tmp_path / "ml"
    assert run("simulate", "multilook", "--targets", "10", "-o", ml).exit_code == 0
    looks = pd.read_csv(ml / "looks.csv", dtype={"target_id": str})
    pq.write_table(pa.Table.from_pandas(looks, preserve_index=False), ml / "looks.parquet")
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert (
        run(
            "triangulate", "--sensor", ml / "sensor.toml", "--frames", ml / "looks.csv", "-o", a
        ).exit_code
        == 0
    )
    assert (
        run(
            "triangulate", "--sensor", ml / "sensor.toml", "--frames", ml / "looks.parquet", "-o", b
        ).exit_code
        == 0
    )
    assert a.read_bytes() == b.read_bytes()
    # and writes Parquet and GeoParquet holding the CSV's values
    c, g = tmp_path / "c.parquet", tmp_path / "g.geoparquet"
    for out in (c, g):
        r = run(
            "triangulate",
            "--sensor",
            ml / "sensor.toml",
            "--frames",
            ml / "looks.parquet",
            "-o",
            out,
        )
        assert r.exit_code == 0, r.output
    want = pd.read_csv(a, dtype={"target_id": str})
    got = pq.read_table(c).to_pandas()
    assert list(got.columns) == list(want.columns) and len(got) == 10
    for col in want.columns:
        if want[col].dtype.kind == "f":
            assert np.array_equal(want[col], got[col], equal_nan=True), col
        else:
            assert (want[col].astype(str) == got[col].astype(str)).all(), col
    meta = json.loads(pq.read_schema(g).metadata[b"geo"])
    assert meta["primary_column"] == "geometry" and meta["columns"]["geometry"]["bbox"][0] < 180
    r = run(
        "triangulate",
        "--sensor",
        ml / "sensor.toml",
        "--frames",
        ml / "looks.csv",
        "--format",
        "parquet",
    )
    assert r.exit_code == 2 and "give -o FILE.parquet" in r.output


def bs_value(path):
    import boresight as bs

    return float(bs.read_sensor(path).value("time_offset")[0])
