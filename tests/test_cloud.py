"""Data where it lives (issue 27): inputs and outputs in object storage, against a real S3 API server.

The server is moto's (``moto[server]``), started by this module on 127.0.0.1 with a counting wrapper that adds
up the bytes it serves per object; every request goes to 127.0.0.1.  The endpoint reaches every reader and
writer through the standard ``AWS_ENDPOINT_URL`` alone.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest

from _factories import run

pytest.importorskip("s3fs", reason="object storage needs the [cloud] extra (s3fs)")
pytest.importorskip("moto", reason="the S3 API test server is moto[server] (the test extra)")


class _Counting:
    """WSGI middleware: bytes of GET responses per object key, and the requests seen."""

    def __init__(self, app):
        self.app, self.bytes, self.requests = app, {}, []
        self.lock = threading.Lock()

    def __call__(self, environ, start_response):
        key = environ.get("PATH_INFO", "")
        method = environ.get("REQUEST_METHOD")
        with self.lock:
            self.requests.append((method, key, environ.get("HTTP_RANGE")))
        body = self.app(environ, start_response)
        if method != "GET":
            return body
        out = []
        for chunk in body:
            out.append(chunk)
        with self.lock:
            self.bytes[key] = self.bytes.get(key, 0) + sum(len(c) for c in out)
        return out


@pytest.fixture(scope="module")
def s3():
    """An S3 API server on 127.0.0.1 (moto), its endpoint, a boto3 client and the byte counter."""
    import boto3
    from moto.server import DomainDispatcherApplication, MotoRequestHandler, create_backend_app
    from werkzeug.serving import make_server

    counting = _Counting(DomainDispatcherApplication(create_backend_app))
    server = make_server(
        "127.0.0.1", 0, counting, threaded=True, request_handler=MotoRequestHandler
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    endpoint = f"http://127.0.0.1:{server.server_port}"
    env = {"AWS_ENDPOINT_URL": endpoint, "AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
           "AWS_DEFAULT_REGION": "us-east-1", "AWS_REGION": "us-east-1"}  # fmt: skip
    saved = {
        k: os.environ.get(k) for k in [*env, "AWS_S3_ENDPOINT", "AWS_HTTPS", "AWS_VIRTUAL_HOSTING"]
    }
    os.environ.update(env)
    client = boto3.client("s3", endpoint_url=endpoint)
    client.create_bucket(Bucket="flights")
    yield endpoint, client, counting
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    server.shutdown()


@pytest.fixture(scope="module")
def kit(tmp_path_factory, s3):
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("cloud")
    write_sample(d / "sample")
    _, client, _ = s3
    client.upload_file(str(d / "sample" / "frames.parquet"), "flights", "in/frames.parquet")
    client.upload_file(str(d / "sample" / "frames.csv"), "flights", "in/frames.csv")
    return d


def _get(client, key) -> bytes:
    return client.get_object(Bucket="flights", Key=key)["Body"].read()


def _keys(client, prefix=""):
    return sorted(
        o["Key"]
        for o in client.list_objects_v2(Bucket="flights", Prefix=prefix).get("Contents", [])
    )


def test_locate_from_a_bucket_to_a_bucket_equals_the_local_run(kit, s3, tmp_path):
    _, client, _ = s3
    sensor = kit / "sample" / "sensor.toml"
    local = tmp_path / "located.geoparquet"
    r = run("locate", "--sensor", sensor, "--frames", kit / "sample" / "frames.parquet", "--height", "1500",
            "-o", local)  # fmt: skip
    assert r.exit_code == 0, r.output
    r = run("locate", "--sensor", sensor, "--frames", "s3://flights/in/frames.parquet", "--height", "1500",
            "-o", "s3://flights/out/located.geoparquet")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert _get(client, "out/located.geoparquet") == local.read_bytes()
    # CSV in, CSV out, by URL too
    r = run("locate", "--sensor", sensor, "--frames", kit / "sample" / "frames.csv", "--height", "1500",
            "-o", tmp_path / "l.csv")  # fmt: skip
    r2 = run("locate", "--sensor", sensor, "--frames", "s3://flights/in/frames.csv", "--height", "1500",
             "-o", "s3://flights/out/l.csv")  # fmt: skip
    assert r.exit_code == r2.exit_code == 0, r2.output
    assert _get(client, "out/l.csv") == (tmp_path / "l.csv").read_bytes()


def _big_cog(kit, path):
    """The sample DEM mirrored out to 3 × 3 its size (continuous terrain, 60 km across) as a tiled COG."""
    import numpy as np
    import rasterio
    from rasterio.shutil import copy as rio_copy
    from rasterio.transform import Affine

    with rasterio.open(kit / "sample" / "dem.tif") as src:
        h, t, crs = src.read(1), src.transform, src.crs
    n, m = h.shape
    big = np.pad(h, ((n, n), (m, m)), mode="reflect")
    tiled = path.with_suffix(".gtiff.tif")
    with rasterio.open(tiled, "w", driver="GTiff", width=big.shape[1], height=big.shape[0], count=1,
                       dtype=big.dtype, crs=crs, transform=t * Affine.translation(-m, -n)) as dst:  # fmt: skip
        dst.write(big, 1)
        # exact statistics, as `gdalinfo -stats` writes them: a DEM in a bucket that states them is not scanned
        dst.update_tags(1, STATISTICS_MINIMUM=repr(float(big.min())), STATISTICS_MAXIMUM=repr(float(big.max())),
                        STATISTICS_MEAN=repr(float(big.mean(dtype=np.float64))))  # fmt: skip
    rio_copy(str(tiled), str(path), driver="COG", BLOCKSIZE=256, COMPRESS="DEFLATE")
    return path


def test_a_cog_dem_in_a_bucket_is_read_in_windows(kit, s3, tmp_path):
    import rasterio

    """A 60 km COG DEM in the bucket, read in windows (--dem-memory-mb): the same hits as the local file,
    fetched by ranges — a fraction of the file."""
    _, client, counting = s3
    cog = _big_cog(kit, tmp_path / "dem_cog.tif")
    # two names: GDAL's HTTP cache (per process) must not hide what the second reading fetches
    client.upload_file(str(cog), "flights", "dem/a.tif")
    client.upload_file(str(cog), "flights", "dem/b.tif")
    frames = tmp_path / "few.csv"
    pd.read_csv(kit / "sample" / "frames.csv").head(20).to_csv(frames, index=False)
    args = ["locate", "--sensor", kit / "sample" / "sensor.toml", "--frames", frames, "--dem-datum", "egm96",
            "--dem-memory-mb", "1"]  # fmt: skip
    r = run(*args, "--dem", cog, "-o", tmp_path / "local.csv")
    assert r.exit_code == 0, r.output
    r = run(*args, "--dem", "s3://flights/dem/a.tif", "-o", tmp_path / "remote.csv")
    assert r.exit_code == 0, r.output
    local = pd.read_csv(tmp_path / "local.csv", dtype=str)
    remote = pd.read_csv(tmp_path / "remote.csv", dtype=str)
    assert (remote["status"] == "ok").all()
    # the remote DEM starts its search from its stated mean, the local one from its scanned mean: the same hits
    # to the printed digits (measured: every cell equal)
    pd.testing.assert_frame_equal(local, remote)
    # what is fetched: opening reads the header and the stated statistics (no scan); locating then reads only
    # the windows its rays reach, by ranges
    from boresight.geolocate import locate
    from boresight.io import read_sensor
    from boresight.io.frames_csv import read_frames_csv
    from boresight.terrain import open_dem

    counting.bytes.clear()
    dem = open_dem(["s3://flights/dem/b.tif"], datum="egm96", memory_mb=1)
    scan = counting.bytes.get("/flights/dem/b.tif", 0)
    sensor = read_sensor(kit / "sample" / "sensor.toml")
    ((_, fr, _, _),) = list(read_frames_csv(str(frames), sensor, name="few"))
    counting.bytes.clear()
    hit = locate(sensor, fr, dem=dem)
    windows = counting.bytes.get("/flights/dem/b.tif", 0)
    size = cog.stat().st_size
    print(f"COG {size} B: the scan fetched {scan} B, the 20 rows' windows {windows} B")
    assert (hit.status == 0).all()
    assert scan < 64 * 1024, (scan, size)  # measured 16 KB: the header
    assert 0.2 * size < windows < 0.35 * size, (windows, size)  # measured 0.28 (4.8 of 17.0 MB)
    with rasterio.open(cog) as src:  # (the COG driver kept the statistics the test wrote)
        assert "STATISTICS_MEAN" in src.tags(1)


def test_parts_in_a_bucket_and_resume(kit, s3):
    _, client, _ = s3
    args = ["locate", "--sensor", kit / "sample" / "sensor.toml", "--frames", "s3://flights/in/frames.csv",
            "--height", "1500", "--chunk-rows", "60", "-o", "s3://flights/parts/"]  # fmt: skip
    r = run(*args)
    assert r.exit_code == 0, r.output
    parts = _keys(client, "parts/")
    assert len(parts) >= 3 and all(k.endswith(".parquet") for k in parts)
    whole = {k: _get(client, k) for k in parts}
    client.delete_object(Bucket="flights", Key=parts[1])
    seen = len(s3[2].requests)
    r = run(*args, "--resume")
    assert r.exit_code == 0, r.output
    assert _keys(client, "parts/") == parts
    assert {k: _get(client, k) for k in parts} == whole
    puts = [
        x
        for x in s3[2].requests[seen:]
        if x[0] == "PUT"
        and x[1].startswith("/flights/parts/")
        and ".boresight-write-check-"
        not in x[1]  # the write check before the work (issue 42 item 10)
    ]
    assert [p[1] for p in puts] == [f"/flights/{parts[1]}"]  # only the missing part written again


def test_a_killed_upload_leaves_no_object(kit, s3, tmp_path):
    """A locate killed (SIGKILL) while it writes to the bucket: nothing under the final name."""
    endpoint, client, _ = s3
    big = tmp_path / "big.csv"
    t = pd.read_csv(kit / "sample" / "frames.csv")
    pd.concat([t] * 400, ignore_index=True).to_csv(big, index=False)  # ≈ 100 000 rows
    p = subprocess.Popen(
        [sys.executable, "-m", "boresight", "locate", "--sensor", str(kit / "sample" / "sensor.toml"), "--frames",
         str(big), "--height", "1500", "--uncertainty", "-o", "s3://flights/killed/located.parquet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ),
    )  # fmt: skip
    time.sleep(4.0)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    assert _keys(client, "killed/") == []


def test_bad_credentials_a_missing_bucket_and_no_such_object_are_said(kit, s3, monkeypatch):
    sensor = kit / "sample" / "sensor.toml"
    r = run(
        "locate",
        "--sensor",
        sensor,
        "--frames",
        "s3://no-such-bucket/frames.csv",
        "--height",
        "1500",
    )
    assert (
        r.exit_code == 2 and "s3://no-such-bucket/frames.csv" in r.output and "no such" in r.output
    ), r.output
    r = run(
        "locate",
        "--sensor",
        sensor,
        "--frames",
        "s3://flights/in/nothing.parquet",
        "--height",
        "1500",
    )
    assert r.exit_code == 2 and "s3://flights/in/nothing.parquet" in r.output, r.output
    assert "Traceback" not in r.output
    # a 403: moto checks every request's signature once told to; these keys are then unknown to it
    from moto import settings

    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "wrong-secret")
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "AKIAWRONGWRONGWRONG0")
    monkeypatch.setattr(settings, "INITIAL_NO_AUTH_ACTION_COUNT", 0)
    r = run(
        "locate", "--sensor", sensor, "--frames", "s3://flights/in/frames.csv", "--height", "1500"
    )
    assert (
        r.exit_code == 2
        and "access denied" in r.output
        and "s3://flights/in/frames.csv" in r.output
    ), r.output
    assert "wrong-secret" not in r.output and "AKIAWRONG" not in r.output  # never the credentials
    assert "Traceback" not in r.output


def test_without_the_extra_a_url_says_what_to_install(kit, monkeypatch):
    import fsspec  # noqa: F401

    monkeypatch.setitem(sys.modules, "s3fs", None)
    monkeypatch.delitem(sys.modules["fsspec.registry"]._registry, "s3", raising=False)
    r = run("locate", "--sensor", kit / "sample" / "sensor.toml", "--frames", "s3://flights/in/frames.csv",
            "--height", "1500")  # fmt: skip
    assert r.exit_code == 2 and "boresight[cloud]" in r.output, r.output


def test_a_video_an_ortho_and_layers_by_url(kit, s3, tmp_path):
    """`klv` of a TS in the bucket = of the local file; an ortho COG and a GeoPackage written to the bucket =
    the local ones (the GeoPackage's tables but its last-change time stamp)."""
    import sqlite3

    _, client, _ = s3
    client.upload_file(str(kit / "sample" / "flight.ts"), "flights", "video/flight.ts")
    r1 = run("klv", kit / "sample" / "flight.ts", "--at", "frames", "-o", tmp_path / "vf.csv",
             "--sensor-out", tmp_path / "vs.toml")  # fmt: skip
    r2 = run(
        "klv", "s3://flights/video/flight.ts", "--at", "frames", "-o", "s3://flights/out/vf.csv"
    )
    assert r1.exit_code == r2.exit_code == 0, r2.output
    assert _get(client, "out/vf.csv") == (tmp_path / "vf.csv").read_bytes()
    r = run("frame", kit / "sample" / "flight.ts", "--pts-s", "2.0", "-o", tmp_path / "still.png",
            "--frames-out", tmp_path / "still.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    ortho = ["ortho", "--sensor", tmp_path / "vs.toml", "--frames", tmp_path / "still.csv", "--image",
             tmp_path / "still.png", "--height", "1000"]  # fmt: skip
    r1 = run(*ortho, "-o", tmp_path / "o.tif")
    r2 = run(*ortho, "-o", "s3://flights/out/o.tif")
    assert r1.exit_code == r2.exit_code == 0, r2.output
    assert _get(client, "out/o.tif") == (tmp_path / "o.tif").read_bytes()
    fp = ["footprints", tmp_path / "vf.csv", "--sensor", tmp_path / "vs.toml", "--height", "1000"]
    r1 = run(*fp, "-o", tmp_path / "l.gpkg")
    r2 = run(*fp, "-o", "s3://flights/out/l.gpkg")
    assert r1.exit_code == r2.exit_code == 0, r2.output
    (tmp_path / "l_s3.gpkg").write_bytes(_get(client, "out/l.gpkg"))

    def tables(path):
        with sqlite3.connect(path) as db:
            names = [n for (n,) in db.execute("select name from sqlite_master where type='table'")]
            return {
                n: db.execute(f'select * from "{n}"').fetchall()
                for n in names
                if n != "gpkg_contents"
            }

    assert tables(tmp_path / "l.gpkg") == tables(tmp_path / "l_s3.gpkg")


@pytest.mark.slow
def test_dask_workers_read_their_own_ranges_from_the_bucket(kit, s3, tmp_path):
    """Parquet in the bucket on a local cluster of 2 processes: each worker opens the bucket itself (only its
    row groups' ranges); the output in the bucket equals the serial local run."""
    pytest.importorskip("distributed")
    _, client, counting = s3
    sensor = kit / "sample" / "sensor.toml"
    r = run("locate", "--sensor", sensor, "--frames", kit / "sample" / "frames.parquet", "--height", "1500",
            "--chunk-rows", "50", "-o", tmp_path / "serial.parquet")  # fmt: skip
    assert r.exit_code == 0, r.output
    seen = len(counting.requests)
    r = run("locate", "--sensor", sensor, "--frames", "s3://flights/in/frames.parquet", "--height", "1500",
            "--chunk-rows", "50", "-o", "s3://flights/out/dask.parquet", "--scheduler", "processes",
            "--workers", "2")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert _get(client, "out/dask.parquet") == (tmp_path / "serial.parquet").read_bytes()
    ranged = [x for x in counting.requests[seen:] if x[1] == "/flights/in/frames.parquet" and x[2]]
    assert len(ranged) >= 2  # read by ranges (footer, row groups), not whole


def test_calibrate_project_and_an_image_by_url(kit, s3, tmp_path):
    """GCP observations, frames, points and an image in the bucket: `calibrate`, `project` and `ortho --image`
    give what they give from the local files."""
    _, client, _ = s3
    for name in ("gcps.csv", "points.csv"):
        client.upload_file(str(kit / "sample" / name), "flights", f"in/{name}")
    sensor = kit / "sample" / "sensor.toml"
    cal = ["calibrate", "--sensor", sensor, "--free", "boresight"]
    r1 = run(*cal, "--gcps", kit / "sample" / "gcps.csv", "-o", tmp_path / "a.toml")
    r2 = run(*cal, "--gcps", "s3://flights/in/gcps.csv", "-o", tmp_path / "b.toml")
    assert r1.exit_code == r2.exit_code == 0, r2.output
    strip = lambda p: [x for x in p.read_text().splitlines() if not x.startswith("date")]  # noqa: E731
    assert strip(tmp_path / "a.toml") == strip(tmp_path / "b.toml")
    pr = ["project", "--sensor", sensor]
    r1 = run(*pr, "--frames", kit / "sample" / "frames.csv", "--points", kit / "sample" / "points.csv",
             "-o", tmp_path / "p1.csv")  # fmt: skip
    r2 = run(*pr, "--frames", "s3://flights/in/frames.csv", "--points", "s3://flights/in/points.csv",
             "-o", tmp_path / "p2.csv")  # fmt: skip
    assert r1.exit_code == r2.exit_code == 0, r2.output
    assert (tmp_path / "p1.csv").read_bytes() == (tmp_path / "p2.csv").read_bytes()
    # an image by URL (GDAL's /vsis3/): the ortho of the still is the local one's
    r = run("klv", kit / "sample" / "flight.ts", "--at", "frames", "-o", tmp_path / "vf.csv",
            "--sensor-out", tmp_path / "vs.toml")  # fmt: skip
    r = run("frame", kit / "sample" / "flight.ts", "--pts-s", "2.0", "-o", tmp_path / "still.png",
            "--frames-out", tmp_path / "still.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    client.upload_file(str(tmp_path / "still.png"), "flights", "in/still.png")
    ortho = [
        "ortho",
        "--sensor",
        tmp_path / "vs.toml",
        "--frames",
        tmp_path / "still.csv",
        "--height",
        "1000",
    ]
    r1 = run(*ortho, "--image", tmp_path / "still.png", "-o", tmp_path / "o1.tif")
    r2 = run(*ortho, "--image", "s3://flights/in/still.png", "-o", tmp_path / "o2.tif")
    assert r1.exit_code == r2.exit_code == 0, r2.output
    import rasterio

    with rasterio.open(tmp_path / "o1.tif") as a, rasterio.open(tmp_path / "o2.tif") as b:
        assert (a.read() == b.read()).all()
    # a still and footprints straight from the bucket
    client.upload_file(str(tmp_path / "vf.csv"), "flights", "in/vf.csv")
    client.upload_file(str(kit / "sample" / "flight.ts"), "flights", "video/flight.ts")
    r = run(
        "frame", "s3://flights/video/flight.ts", "--pts-s", "2.0", "-o", tmp_path / "still_s3.png"
    )
    assert r.exit_code == 0, r.output
    fp = ["footprints", "--sensor", tmp_path / "vs.toml", "--height", "1000"]
    r1 = run(*fp[:1], tmp_path / "vf.csv", *fp[1:], "-o", tmp_path / "f1.geojson")
    r2 = run(*fp[:1], "s3://flights/in/vf.csv", *fp[1:], "-o", tmp_path / "f2.geojson")
    assert r1.exit_code == r2.exit_code == 0, r2.output


def test_sensor_trajectory_targets_and_report_inputs_by_url(kit, s3, tmp_path):
    """The auxiliary inputs too: a sensor TOML, a POS trajectory, located targets for `footprints` and `report`."""
    _, client, _ = s3
    for name in ("sensor.toml", "pos.csv"):
        client.upload_file(str(kit / "sample" / name), "flights", f"aux/{name}")
    loc = ["locate", "--frames", kit / "sample" / "frames.csv", "--height", "1500"]
    r1 = run(*loc, "--sensor", kit / "sample" / "sensor.toml", "--trajectory", kit / "sample" / "pos.csv",
             "-o", tmp_path / "t1.csv")  # fmt: skip
    r2 = run(*loc, "--sensor", "s3://flights/aux/sensor.toml", "--trajectory", "s3://flights/aux/pos.csv",
             "-o", tmp_path / "t2.csv")  # fmt: skip
    assert r1.exit_code == r2.exit_code == 0, r2.output
    assert (tmp_path / "t1.csv").read_bytes() == (tmp_path / "t2.csv").read_bytes()
    client.upload_file(str(tmp_path / "t1.csv"), "flights", "aux/located.csv")
    r = run("report", "--located", "s3://flights/aux/located.csv", "-o", tmp_path / "r.html")
    assert r.exit_code == 0, r.output
    fp = ["footprints", kit / "sample" / "frames.csv", "--sensor", kit / "sample" / "sensor.toml", "--height",
          "1500"]  # fmt: skip
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    r1 = run(*fp, "--targets", tmp_path / "t1.csv", "-o", tmp_path / "a" / "f.geojson")
    r2 = run(*fp, "--targets", "s3://flights/aux/located.csv", "-o", tmp_path / "b" / "f.geojson")
    assert r1.exit_code == r2.exit_code == 0, r2.output
    assert (tmp_path / "a" / "f.geojson").read_bytes() == (
        tmp_path / "b" / "f.geojson"
    ).read_bytes()


def test_the_workbench_opens_a_video_in_a_bucket(kit, s3):
    """`boresight view s3://…/flight.ts`: the frames, a picture and a click, the video read by ranges."""
    import json
    import urllib.request

    _, client, _ = s3
    client.upload_file(str(kit / "sample" / "flight.ts"), "flights", "video/flight.ts")
    p = subprocess.Popen([sys.executable, "-m", "boresight", "view", "s3://flights/video/flight.ts", "--height",
                          "1000", "--port", "0", "--no-browser"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ))  # fmt: skip
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), p.stderr.read()
        base, token = url.split("?")[0], url.split("token=")[1]
        get = lambda path, body=None: urllib.request.urlopen(
            urllib.request.Request(  # noqa: E731
                base + path, data=body, headers={"X-Boresight-Token": token}
            ),
            timeout=60,
        ).read()
        assert json.loads(get("api/meta"))["n_frames"] == 246
        assert get("api/frame/120.jpg")[:2] == b"\xff\xd8"
        got = json.loads(
            get("api/locate", json.dumps({"frame": 120, "u": 10.0, "v": 20.0}).encode())
        )
        assert got["status"] == "ok" and got["target_h_m"] == 1000.0
    finally:
        p.terminate()
        p.wait(timeout=10)


def test_stated_statistics_bound_the_scanned_envelope(kit):
    """The envelope made from a DEM's exact statistics holds the scanned one (it only bounds where rays may
    meet the terrain); implausible statistics (a no-data value counted) are refused and the DEM scanned."""
    import numpy as np
    import rasterio

    from boresight.terrain import open_dem

    dem = open_dem([kit / "sample" / "dem.tif"], datum="egm96", memory_mb=0.01)
    scanned, mean = dem.envelope, dem.h_mean
    with rasterio.open(kit / "sample" / "dem.tif") as src:
        h = src.read(1, masked=True)
    tags = {"STATISTICS_MINIMUM": str(h.min()), "STATISTICS_MAXIMUM": str(h.max()),
            "STATISTICS_MEAN": str(float(h.mean()))}  # fmt: skip
    assert dem._from_statistics(tags)
    assert dem.envelope[0] <= scanned[0] and dem.envelope[1] >= scanned[1]
    assert (
        dem.envelope[0] > scanned[0] - 4 and dem.envelope[1] < scanned[1] + 3.5
    )  # 2 m pad + the geoid's range
    assert abs(dem.h_mean - mean) < 1e-4  # measured 6e-6 m (the geoid on a lattice vs per post)
    assert not dem._from_statistics(dict(tags, STATISTICS_MINIMUM="-32767"))
    assert not dem._from_statistics(dict(tags, STATISTICS_APPROXIMATE="YES"))
    assert np.isfinite(dem.h_mean)


def test_presigned_urls_are_read_and_never_shown_or_stored(kit, s3, tmp_path):
    """Issue 42 item 11: a presigned URL's query string (key id, signature) went into the COG's IMAGE tag and
    every error line, and a `?` in a table URL was taken for a Parquet glob, so a presigned table could not be
    read at all. Now the query is a query: the table is read, the ortho's image too, and neither the tags nor
    the errors hold the signature or a password of a URL."""
    import rasterio

    from boresight.io.remote import redact, redact_text

    _, client, _ = s3
    sign = lambda key: client.generate_presigned_url(  # noqa: E731
        "get_object", Params={"Bucket": "flights", "Key": key}, ExpiresIn=600
    )
    url = sign("in/frames.parquet")
    assert "?" in url and "Signature" in url
    r1 = run("locate", "--sensor", kit / "sample" / "sensor.toml", "--frames", url, "--height", "1500",
             "-o", tmp_path / "a.csv")  # fmt: skip
    r2 = run("locate", "--sensor", kit / "sample" / "sensor.toml", "--frames",
             kit / "sample" / "frames.parquet", "--height", "1500", "-o", tmp_path / "b.csv")  # fmt: skip
    assert r1.exit_code == r2.exit_code == 0, r1.output
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    # the ortho of a still by its presigned URL: the tags name it without its query
    assert run("klv", kit / "sample" / "flight.ts", "--at", "frames", "-o", tmp_path / "vf.csv",
               "--sensor-out", tmp_path / "vs.toml").exit_code == 0  # fmt: skip
    assert run("frame", kit / "sample" / "flight.ts", "--pts-s", "2.0", "-o", tmp_path / "s.png",
               "--frames-out", tmp_path / "s.csv").exit_code == 0  # fmt: skip
    client.upload_file(str(tmp_path / "s.png"), "flights", "in/presigned-still.png")
    image = sign("in/presigned-still.png")
    r = run("ortho", "--sensor", tmp_path / "vs.toml", "--frames", tmp_path / "s.csv", "--height", "1000",
            "--image", image, "-o", tmp_path / "o.tif")  # fmt: skip
    assert r.exit_code == 0, r.output
    with rasterio.open(tmp_path / "o.tif") as ds:
        tags = ds.tags()
    assert tags["IMAGE"].endswith("/flights/in/presigned-still.png?[query hidden]"), tags["IMAGE"]
    assert not any("Signature" in v or "AWSAccessKeyId" in v or "X-Amz" in v for v in tags.values())
    # an error about a presigned URL, and a URL with a password: neither on the terminal
    missing = sign("in/no-such.parquet")
    r = run(
        "locate",
        "--sensor",
        kit / "sample" / "sensor.toml",
        "--frames",
        missing,
        "--height",
        "1500",
    )
    assert r.exit_code == 2 and "no-such.parquet" in r.output, r.output
    assert (
        "Signature" not in r.output and "AWSAccessKeyId" not in r.output and "X-Amz" not in r.output
    )
    assert redact("https://user:secret@host.example/a/b.tif?sig=1&se=2") == (
        "https://host.example/a/b.tif?[query hidden]"
    )
    assert "secret" not in redact_text("failed: 'https://user:secret@h.example/x?sv=1' (403)")


def test_an_upload_that_fails_keeps_the_output_and_a_refused_one_fails_first(
    kit, s3, tmp_path, monkeypatch
):
    """Issue 42 item 10: a failed upload (permission denied at the end) deleted the finished local output. Now
    it is kept and the error says where; write access is checked before the work starts (wrong credentials:
    refused at once, nothing computed)."""
    import boresight.io.remote as remote

    sensor = kit / "sample" / "sensor.toml"
    args = [
        "locate",
        "--sensor",
        sensor,
        "--frames",
        kit / "sample" / "frames.csv",
        "--height",
        "1500",
    ]
    assert run(*args, "-o", tmp_path / "local.csv").exit_code == 0

    def denied(local, url):
        raise PermissionError("Access Denied")

    monkeypatch.setattr(remote, "upload", denied)
    r = run(*args, "-o", "s3://flights/denied/located.csv")
    assert r.exit_code == 2 and "the upload failed" in r.output, r.output
    from pathlib import Path

    kept = Path(r.output.split("the finished output is kept at ", 1)[1].split()[0])
    assert kept.read_bytes() == (tmp_path / "local.csv").read_bytes()
    monkeypatch.undo()
    # refused before the work: these keys are unknown to the server once it checks signatures
    from moto import settings

    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "wrong-secret")
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "AKIAWRONGWRONGWRONG0")
    monkeypatch.setattr(settings, "INITIAL_NO_AUTH_ACTION_COUNT", 0)
    t0 = time.monotonic()
    r = run(*args, "--uncertainty", "-o", "s3://flights/refused/located.csv")
    assert r.exit_code == 2 and "checking that it can be written" in r.output, r.output
    assert "wrong-secret" not in r.output and time.monotonic() - t0 < 10


def test_sigterm_removes_the_staged_output_and_leaves_no_object(kit, s3, tmp_path):
    """Issue 42 item 10: SIGTERM during a job writing to a bucket — the staged file removed (the default action
    killed the process on the spot, leaving it), no object under the name, exit 143."""
    _, client, _ = s3
    big = tmp_path / "big.csv"
    t = pd.read_csv(kit / "sample" / "frames.csv")
    pd.concat([t] * 400, ignore_index=True).to_csv(big, index=False)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    p = subprocess.Popen(
        [sys.executable, "-m", "boresight", "locate", "--sensor", str(kit / "sample" / "sensor.toml"), "--frames",
         str(big), "--height", "1500", "--uncertainty", "-o", "s3://flights/terminated/located.parquet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ, TMPDIR=str(tmp)),
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not list(tmp.glob("boresight-upload-*")) and time.monotonic() < deadline:
        time.sleep(0.1)  # the job is writing its staged output
    assert list(tmp.glob("boresight-upload-*"))
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=60)
    assert p.returncode == 143, p.stderr.read()
    assert list(tmp.glob("boresight-upload-*")) == []
    assert _keys(client, "terminated/") == []
