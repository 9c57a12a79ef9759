"""``boresight view`` (issue 25): the workbench server and its page, against the command line's own numbers.

The server runs as a subprocess (``python -m boresight view … --port 0 --no-browser``) on 127.0.0.1; every
request goes to 127.0.0.1.  The browser tests drive Debian's Chromium through Playwright (``executable_path``)
and skip, saying why, without either.
"""

from __future__ import annotations

import http.client
import io
import json
import os
from pathlib import Path
import shutil
import socket
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from _factories import run
from boresight.pipeline.locate import UNCERTAINTY_COLUMNS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LOCATED = ("target_lat_deg", "target_lon_deg", "target_h_m", "target_h_msl_m", "slant_range_m",
           *UNCERTAINTY_COLUMNS)  # fmt: skip

pytest.importorskip(
    "starlette", reason="boresight view needs the [view] extra (starlette, uvicorn)"
)
pytest.importorskip("uvicorn", reason="boresight view needs the [view] extra (starlette, uvicorn)")


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    """The sample kit, and `klv --at frames` of its video (the frames and sensor the CLI would use)."""
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("view")
    write_sample(d / "sample")
    r = run("klv", d / "sample" / "flight.ts", "--at", "frames", "-o", d / "vframes.csv",
            "--sensor-out", d / "vsensor.toml")  # fmt: skip
    assert r.exit_code == 0, r.output
    return d


class Server:
    def __init__(self, args, env=None):
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "boresight",
                "view",
                *map(str, args),
                "--port",
                "0",
                "--no-browser",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, **(env or {})),
        )
        self.url = self.proc.stdout.readline().strip()
        if not self.url:
            raise RuntimeError(f"boresight view did not start: {self.proc.stderr.read()}")
        self.token = self.url.split("token=")[1]
        self.host = self.url.split("//")[1].split(":")[0]
        self.port = int(self.url.split(":")[2].split("/")[0])

    def request(self, method, path, body=None, headers=None, token=True):
        c = http.client.HTTPConnection(self.host, self.port, timeout=60)
        h = dict(headers or {})
        if token and "Cookie" not in h:
            h["X-Boresight-Token"] = self.token
        data = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
        c.request(method, path, body=data, headers=h)
        r = c.getresponse()
        payload = r.read()
        c.close()
        return r, payload

    def post(self, path, body):
        r, payload = self.request("POST", path, body)
        assert r.status == 200, payload
        return (
            json.loads(payload)
            if r.getheader("content-type", "").startswith("application/json")
            else payload
        )

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        return self.proc.stderr.read()


@pytest.fixture(scope="module")
def server(sample):
    s = Server(
        [
            sample / "sample" / "flight.ts",
            "--dem",
            sample / "sample" / "dem.tif",
            "--dem-datum",
            "egm96",
        ]
    )
    yield s
    err = s.close()
    assert "Traceback" not in err, err
    assert s.proc.returncode == 0  # SIGTERM: a clean stop


def _one_row(sample, frame, pixels, extra=None):
    """The vframes.csv row of *frame* with each pixel (what a click sends the CLI), as a CSV file."""
    t = pd.read_csv(sample / "vframes.csv", dtype=str, keep_default_na=False)
    row = t[t["frame_index"] == str(frame)]
    rows = row.loc[row.index.repeat(len(pixels))].reset_index(drop=True)
    rows["u_px"] = [repr(float(u)) for u, _ in pixels]
    rows["v_px"] = [repr(float(v)) for _, v in pixels]
    for k, v in (extra or {}).items():
        rows[k] = v
    path = sample / f"one_{frame}_{len(pixels)}.csv"
    rows.to_csv(path, index=False)
    return path


def _cli_locate(sample, frame, pixels):
    frames = _one_row(sample, frame, pixels)
    out = sample / "one_located.csv"
    r = run("locate", "--sensor", sample / "vsensor.toml", "--frames", frames, "--dem",
            sample / "sample" / "dem.tif", "--dem-datum", "egm96", "--uncertainty", "--mgrs", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    return pd.read_csv(out, dtype=str, keep_default_na=False)


def test_a_click_is_the_command_lines_row_to_the_last_digit(server, sample):
    rng = np.random.default_rng(25)
    clicks = [(int(f), float(u), float(v)) for f, u, v in zip(rng.integers(0, 246, 8),
              rng.uniform(-0.5, 319.5, 8), rng.uniform(-0.5, 179.5, 8))]  # fmt: skip
    for frame, u, v in clicks:
        got = server.post("/api/locate", {"frame": frame, "u": u, "v": v})
        cli = _cli_locate(sample, frame, [(u, v)]).iloc[0]
        assert got["status"] == cli["status"] == "ok"
        assert got["mgrs"] == cli["mgrs"]
        for c in LOCATED:  # the CSV's printed value is the page's value: the same float
            assert got[c] == float(cli[c]), (c, got[c], cli[c])
        ring = np.asarray(got["ellipse90"])
        assert ring.shape == (49, 2)


def test_a_map_click_is_boresight_project_with_occlusion(server, sample):
    loc = server.post("/api/locate", {"frame": 100, "u": 200.25, "v": 50.5})
    got = server.post(
        "/api/project", {"frame": 100, "lat": loc["target_lat_deg"], "lon": loc["target_lon_deg"]}
    )
    assert got["status"] == "ok"
    # the located point goes back to its pixel (rounded lat/lon: 1e-10° ≈ 1 cm ≈ 4e-5 px here)
    assert abs(got["u_px"] - 200.25) < 2e-4 and abs(got["v_px"] - 50.5) < 2e-4
    # = boresight project of that point against the frame's row (the DEM for occlusion, its height there)
    frames = _one_row(sample, 100, [(0.0, 0.0)], {"frame_id": "F"})
    pts = sample / "pts.csv"
    pd.DataFrame({"frame_id": ["F"], "target_lat_deg": [repr(got["lat"])], "target_lon_deg": [repr(got["lon"])],
                  "target_h_m": [repr(got["h_m"])]}).to_csv(pts, index=False)  # fmt: skip
    out = sample / "proj.csv"
    r = run("project", "--sensor", sample / "vsensor.toml", "--frames", frames, "--points", pts, "--dem",
            sample / "sample" / "dem.tif", "--dem-datum", "egm96", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    cli = pd.read_csv(out, dtype=str).iloc[0]
    assert (float(cli["u_px"]), float(cli["v_px"]), cli["status"]) == (
        got["u_px"],
        got["v_px"],
        got["status"],
    )
    # a point behind the ridge / outside the image says so
    far = server.post("/api/project", {"frame": 100, "lat": 34.02, "lon": 108.2})
    assert far["status"] != "ok"


def test_triangulation_and_calibration_are_the_command_lines(server, sample):
    # a ground point seen in three frames: its pixel in each from the inverse model, then triangulated
    loc = server.post("/api/locate", {"frame": 60, "u": 160.0, "v": 90.0})
    looks = []
    for f in (20, 45, 60, 80, 105):
        p = server.post("/api/project", {"frame": f, "lat": loc["target_lat_deg"], "lon": loc["target_lon_deg"],
                                         "h": loc["target_h_m"]})  # fmt: skip
        if p["status"] == "ok":
            looks.append({"frame": f, "u": p["u_px"], "v": p["v_px"]})
    assert len(looks) == 5
    tri = server.post("/api/triangulate", {"looks": looks})
    looks_csv = sample / "looks.csv"
    looks_csv.write_text(tri["csv"])
    out = sample / "tri.csv"
    r = run(
        "triangulate",
        "--sensor",
        sample / "vsensor.toml",
        "--frames",
        looks_csv,
        "--uncertainty",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    cli = pd.read_csv(out, dtype=str, keep_default_na=False).iloc[0]
    for c, text in cli.items():  # every column the command writes, the page's value
        want = (
            None
            if text == ""
            else text
            if c in ("target_id", "status", "refraction")
            else float(text)
        )
        assert tri[c] == want, (c, tri[c], text)
    # 10 s of the sample's flight see the point under 0.73°, less than the command's 1°: both say so
    assert (tri["status"], tri["n_looks"]) == ("weak_geometry", 5)
    assert tri["intersection_angle_deg"] == pytest.approx(0.73, abs=0.01)  # docs/view.md

    # GCP mode: the sample's GCPs (true ground points) picked where they fall (projected), boresight freed
    gcps = []
    for k, f in enumerate((10, 50, 90, 130, 170, 210)):
        for du, dv in ((-80, -40), (60, 30), (0, 0)):
            lo = server.post("/api/locate", {"frame": f, "u": 159.5 + du, "v": 89.5 + dv})
            gcps.append({"frame": f, "u": 159.5 + du + 0.3, "v": 89.5 + dv - 0.2, "lat": lo["target_lat_deg"],
                         "lon": lo["target_lon_deg"], "h": lo["target_h_m"], "gcp_id": f"G{k}{du}"})  # fmt: skip
    cal = server.post("/api/calibrate", {"gcps": gcps, "free": "boresight"})
    obs = sample / "gcps_view.csv"
    obs.write_text(cal["observations_csv"])
    toml = sample / "cal_cli.toml"
    r = run(
        "calibrate",
        "--sensor",
        sample / "vsensor.toml",
        "--gcps",
        obs,
        "--free",
        "boresight",
        "-o",
        toml,
    )
    assert r.exit_code == 0, r.output
    strip = lambda text: [x for x in text.splitlines() if not x.startswith("date")]  # noqa: E731
    assert strip(cal["sensor_toml"]) == strip(toml.read_text())
    # a shifted pick moves the residuals: before ≈ 0.36 px each, after smaller
    before = np.hypot(*np.asarray(cal["residuals_before_px"]).T)
    after = np.hypot(*np.asarray(cal["residuals_after_px"]).T)
    assert np.allclose(before, np.hypot(0.3, 0.2), atol=2e-3)
    assert np.sqrt(np.mean(after**2)) < 0.5 * np.sqrt(np.mean(before**2))
    assert [p["name"] for p in cal["parameters"]] == [
        "boresight.yaw",
        "boresight.pitch",
        "boresight.roll",
    ]
    assert cal["rms_px"] == pytest.approx(np.sqrt(np.mean(after**2)), rel=1e-6)


def test_exports_and_distance(server, sample):
    pts = [
        {"frame": 100, "u": 200.25, "v": 50.5, "id": "a"},
        {"frame": 150, "u": 120.0, "v": 100.0, "id": "b"},
    ]
    csv = server.post("/api/export/csv", {"points": pts})
    t = pd.read_csv(io.BytesIO(csv), dtype=str)
    assert list(t["pick_id"]) == ["a", "b"] and (t["status"] == "ok").all()
    one = server.post("/api/locate", {"frame": 100, "u": 200.25, "v": 50.5})
    assert float(t["target_lat_deg"][0]) == one["target_lat_deg"]
    gj = json.loads(server.post("/api/export/geojson", {"points": pts}))
    assert gj["type"] == "FeatureCollection" and len(gj["features"]) == 2
    assert b"<kml" in server.post("/api/export/kml", {"points": pts})
    assert server.post("/api/export/cot", {"points": pts}).count(b"<event") == 2
    gpkg = server.post("/api/export/gpkg", {"points": pts})
    path = sample / "points.gpkg"
    path.write_bytes(gpkg)
    import pyogrio

    assert len(pyogrio.read_dataframe(path)) == 2
    d = server.post("/api/distance", {"points": pts})
    from pyproj import Geod

    b = server.post("/api/locate", {"frame": 150, "u": 120.0, "v": 100.0})
    _, _, dist = Geod(ellps="WGS84").inv(one["target_lon_deg"], one["target_lat_deg"], b["target_lon_deg"],
                                         b["target_lat_deg"])  # fmt: skip
    assert d["distance_m"] == pytest.approx(dist, abs=1e-6)
    # σ of the difference of two independent points: between the smaller and the root-sum of their major axes
    assert min(one["ellipse_minor_m"], b["ellipse_minor_m"]) < d["distance_sigma_m"]
    assert d["distance_sigma_m"] < np.hypot(one["ellipse_major_m"], b["ellipse_major_m"])


def test_the_frame_on_the_map_is_its_ortho(server):
    """/api/frame/N/ortho.png: the frame orthorectified on a Web Mercator grid; its bounds hold the footprint,
    and the located frame centre is a visible pixel of it."""
    from PIL import Image

    r, png = server.request("GET", "/api/frame/100/ortho.png")
    assert r.status == 200
    (s, w), (n, e) = json.loads(r.getheader("X-Bounds"))
    info = json.loads(server.request("GET", "/api/frame/100/info")[1])
    for lat, lon in info["footprint"]:
        assert s - 1e-4 <= lat <= n + 1e-4 and w - 1e-4 <= lon <= e + 1e-4
    img = np.asarray(Image.open(io.BytesIO(png)))
    merc = lambda la: np.log(np.tan(np.pi / 4 + np.radians(la) / 2))  # noqa: E731
    c = info["centre"]
    row = int((merc(n) - merc(c["lat"])) / (merc(n) - merc(s)) * img.shape[0])
    col = int((c["lon"] - w) / (e - w) * img.shape[1])
    assert img[row, col, 3] == 255


def test_frames_decoded_on_demand_are_the_decoder_frames(sample):
    from boresight.io.video import decode_frame
    from boresight.view.frames import VideoFrames

    path = sample / "sample" / "flight.ts"
    v = VideoFrames(path)
    assert len(v) == 246 and (v.width, v.height) == (320, 180)
    rng = np.random.default_rng(3)
    order = [0, 1, 2, 245, 100, 99, 101, 13, 12, *rng.integers(0, 246, 12)]
    for k in order:  # forward, backward, across GOPs, random: each the frame decode_frame gives
        ref, _, _ = decode_frame(path, frame_index=int(k))
        assert np.array_equal(v.rgb(int(k)), ref), k
    v.close()


def _status(server, *args, **kw):
    r, payload = server.request(*args, **kw)
    return r.status, payload


def test_the_server_refuses_what_it_should_and_survives(server):
    assert _status(server, "GET", "/api/meta", token=False)[0] == 403
    assert (
        _status(server, "GET", "/api/meta", token=False, headers={"X-Boresight-Token": "x" * 22})[0]
        == 403
    )
    r, _ = server.request("GET", f"/?token={server.token}", token=False)
    assert r.status == 200
    cookie = r.getheader("set-cookie")
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie
    csp = r.getheader("content-security-policy")
    assert "script-src 'self'" in csp and "default-src 'none'" in csp and "unsafe" not in csp
    assert (
        _status(server, "GET", "/api/meta", token=False, headers={"Cookie": cookie.split(";")[0]})[
            0
        ]
        == 200
    )
    # DNS rebinding: a page of another name that resolves here is refused
    for host in ("evil.example", "127.0.0.1.evil.example", "localhost.evil:80", ""):
        assert _status(server, "GET", "/api/meta", headers={"Host": host})[0] in (400, 421), host
    assert (
        _status(server, "GET", "/api/meta", headers={"Host": f"localhost:{server.port}"})[0] == 200
    )
    # nothing from a request path reaches the file system
    for path in ("/static/../../../etc/passwd", "/static/%2e%2e%2fview.js", "/static/index.html", "/etc/passwd",
                 "/api/frame/..%2f..%2fetc.jpg", "/api/frame/-1.jpg", "/api/frame/99999999999.jpg"):  # fmt: skip
        st, payload = _status(server, "GET", path)
        assert 400 <= st < 500 and b"root:" not in payload, (path, st)
    assert _status(server, "GET", "/api/frame/246.jpg")[0] == 422
    # bodies: too big, not JSON, wrong types, wrong method → 4xx with a message
    assert _status(server, "POST", "/api/locate", b"{" + b" " * (1 << 21) + b"}")[0] == 413
    for body in (b"not json", b"[1,2]", b'{"frame": "1", "u": 1, "v": 1}', b'{"frame": 1, "u": "nan", "v": 1}',
                 b'{"frame": 1, "u": 1e300, "v": 1}', b'{"frame": 1, "u": true, "v": 1}', b'{"frame": 5}'):  # fmt: skip
        st, payload = _status(server, "POST", "/api/locate", body)
        assert st == 422 and json.loads(payload)["error"], (body, st, payload)
    assert _status(server, "GET", "/api/locate")[0] == 405
    st, payload = _status(
        server, "POST", "/api/export/exe", {"points": [{"frame": 1, "u": 1, "v": 1}]}
    )
    assert st == 422 and b"format" in payload
    # garbage on the socket: the server answers or closes, and still serves
    for junk in (
        b"\x00\x01\x02garbage\r\n\r\n",
        b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n",
        b"GET / HTTP/9\r\n\r\n",
    ):
        with socket.create_connection((server.host, server.port), timeout=10) as s:
            s.sendall(junk)
            try:
                s.recv(100)
            except OSError:
                pass
    assert _status(server, "GET", "/api/meta")[0] == 200
    assert server.proc.poll() is None


def test_listening_elsewhere_is_said_and_the_token_kept(sample, tmp_path):
    s = Server([sample / "sample" / "flight.ts", "--height", "1000", "--host", "127.0.0.2"])
    try:
        assert s.host == "127.0.0.2"
        assert s.request("GET", "/api/meta", token=False)[0].status == 403
        assert (
            s.request("GET", "/api/meta", headers={"Host": f"127.0.0.2:{s.port}"})[0].status == 200
        )
    finally:
        err = s.close()
    assert "warning: listening on 127.0.0.2" in err
    r = run(
        "view",
        sample / "sample" / "flight.ts",
        "--height",
        "1000",
        "--token",
        "short",
        "--no-browser",
    )
    assert r.exit_code == 2 and "--token" in r.output


def test_a_frames_table_with_images_and_a_blank_klv(sample):
    """A frames table whose rows name their images (`boresight frame --frames-out`), and a raw KLV file
    without pictures (a blank frame: clicks locate all the same)."""
    d = sample
    r = run("frame", d / "sample" / "flight.ts", "--pts-s", "2.0", "-o", d / "still.png", "--frames-out",
            d / "still.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    t = pd.read_csv(d / "still.csv", dtype=str, keep_default_na=False)
    t["image"] = "still.png"
    t.to_csv(d / "still_img.csv", index=False)
    s = Server([d / "still_img.csv", "--sensor", d / "vsensor.toml", "--height", "1000"])
    try:
        meta = json.loads(s.request("GET", "/api/meta")[1])
        assert meta["n_frames"] == 1 and meta["has_pictures"]
        r, jpg = s.request("GET", "/api/frame/0.jpg")
        assert r.status == 200 and jpg[:2] == b"\xff\xd8"
        got = s.post("/api/locate", {"frame": 0, "u": 10.0, "v": 20.0})
        assert got["status"] == "ok" and got["target_h_m"] == 1000.0
    finally:
        s.close()
    s = Server([d / "sample" / "flight.klv", "--height", "1000"])
    try:
        meta = json.loads(s.request("GET", "/api/meta")[1])
        assert meta["n_frames"] == 50 and not meta["has_pictures"]
        r, jpg = s.request("GET", "/api/frame/3.jpg")
        assert r.status == 200 and jpg[:2] == b"\xff\xd8"
        assert s.post("/api/locate", {"frame": 3, "u": 100.0, "v": 50.0})["status"] == "ok"
    finally:
        s.close()


# ---- in the browser ---------------------------------------------------------------------------------------


def _browser():
    if CHROMIUM is None:
        pytest.skip("Chromium not installed (Debian package `chromium`; .ci/run installs it)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="Playwright for Python (the test extra)"
    )
    return sync_api


FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]  # fmt: skip


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium for the module (Playwright's sync API allows one driver at a time)."""
    sync_api = _browser()
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def page(server, browser):
    pg = browser.new_page(viewport={"width": 1400, "height": 1000})
    problems = []
    pg.on("console", lambda m: problems.append(m.text) if m.type in ("error", "warning") else None)
    pg.on("pageerror", lambda e: problems.append(str(e)))
    pg.goto(server.url.replace("/?", "/?frame=100&"))
    pg.wait_for_selector("body[data-ready='1']")
    pg.wait_for_selector("img[data-frame='100']")
    pg.problems = problems
    yield pg
    pg.close()


@pytest.mark.slow
def test_clicking_the_frame_shows_the_command_lines_point(page, server, sample):
    frame = page.get_by_test_id("frame")
    box = frame.bounding_box()
    for fx, fy in ((0.6, 0.3), (0.25, 0.75)):
        page.get_by_test_id("result-status").evaluate("e => e.textContent = ''")
        frame.click(position={"x": box["width"] * fx, "y": box["height"] * fy})
        page.wait_for_selector("[data-testid=result-status]:not(:empty)")
        # the box spans the image's outer edges: fraction x is u = x·W − 0.5 (pixel centres at integers);
        # the browser rounds a click to whole CSS pixels (here 0.47 image px)
        u, v = fx * 320 - 0.5, fy * 180 - 0.5
        cli = _cli_locate(sample, 100, [(u, v)]).iloc[0]
        assert float(page.get_by_test_id("result-u").text_content()) == pytest.approx(
            u, abs=320 / box["width"]
        )
        assert float(page.get_by_test_id("result-v").text_content()) == pytest.approx(
            v, abs=180 / box["height"]
        )
        lat = float(page.get_by_test_id("result-lat").text_content())
        lon = float(page.get_by_test_id("result-lon").text_content())
        # the browser's click lands on a CSS pixel: within one of them of the fraction asked (≈ 10 m here)
        assert (
            abs(lat - float(cli["target_lat_deg"])) < 3e-4
            and abs(lon - float(cli["target_lon_deg"])) < 3e-4
        )
        # and the page's numbers are the CLI's for the pixel it sent (data-value: the number as sent)
        sent = [
            float(page.get_by_test_id(k).get_attribute("data-value"))
            for k in ("result-u", "result-v")
        ]
        exact = _cli_locate(sample, 100, [sent]).iloc[0]
        for k, c in (("result-lat", "target_lat_deg"), ("result-lon", "target_lon_deg")):
            assert float(page.get_by_test_id(k).get_attribute("data-value")) == float(exact[c])
            assert page.get_by_test_id(k).text_content() == f"{float(exact[c]):.9f}"
    assert page.locator("#points tbody tr").count() == 2
    assert not page.problems, page.problems


@pytest.mark.slow
def test_stepping_scrubbing_and_the_map(page, server):
    page.get_by_test_id("next").click()
    page.wait_for_selector("img[data-frame='101']")
    page.keyboard.press("ArrowLeft")
    page.wait_for_selector("img[data-frame='100']")
    page.get_by_test_id("frame-number").fill("200")
    page.get_by_test_id("frame-number").dispatch_event("change")
    page.wait_for_selector("img[data-frame='200']")
    assert "frame=200" in page.url
    # the frame on the map: the ortho layer, drawn when switched on
    page.get_by_label("frame on the map (ortho)").check()
    page.wait_for_selector("img.leaflet-image-layer[src^='blob:']")
    # a map click: where the point falls in the frame, the readout the projection's
    page.get_by_test_id("result-status").evaluate("e => e.textContent = ''")
    m = page.get_by_test_id("map").bounding_box()
    page.get_by_test_id("map").click(position={"x": m["width"] / 2, "y": m["height"] / 2})
    page.wait_for_selector("[data-testid=result-status]:not(:empty)")
    lat = float(page.get_by_test_id("result-lat").text_content())
    lon = float(page.get_by_test_id("result-lon").text_content())
    got = server.post("/api/project", {"frame": 200, "lat": lat, "lon": lon})
    assert page.get_by_test_id("result-status").text_content() == got["status"]
    if got["u_px"] is not None:
        assert float(page.get_by_test_id("result-u").text_content()) == pytest.approx(
            got["u_px"], abs=1e-3
        )
    assert not page.problems, page.problems


@pytest.mark.slow
def test_gcp_mode_calibrates_from_the_page(page, server, sample, tmp_path):
    page.get_by_test_id("mode-gcp").check()
    frame = page.get_by_test_id("frame")
    box = frame.bounding_box()
    for k, (fx, fy) in enumerate(((0.2, 0.2), (0.8, 0.25), (0.5, 0.5), (0.3, 0.8), (0.75, 0.7))):
        u, v = fx * 320 - 0.5, fy * 180 - 0.5
        truth = server.post(
            "/api/locate", {"frame": 200, "u": u + 0.4, "v": v}
        )  # the ground 0.4 px to the right
        frame.click(position={"x": box["width"] * fx, "y": box["height"] * fy})
        page.get_by_test_id("gcp-lat").fill(f"{truth['target_lat_deg']:.10f}")
        page.get_by_test_id("gcp-lon").fill(f"{truth['target_lon_deg']:.10f}")
        page.get_by_test_id("gcp-h").fill(f"{truth['target_h_m']:.4f}")
        page.get_by_test_id("gcp-add").click()
    assert page.locator("#gcps tbody tr").count() == 5
    page.get_by_test_id("calibrate").click()
    page.wait_for_selector("[data-testid=cal-report]:not(:empty)")
    report = page.get_by_test_id("cal-report").text_content()
    assert "boresight calibrate — nonlinear" in report and "boresight" in report
    assert page.get_by_test_id("save-toml").is_enabled()
    with page.expect_download() as dl:
        page.get_by_test_id("save-toml").click()
    text = Path(dl.value.path()).read_text()
    assert "[calibration]" in text
    # the observations the page calibrated from, through `boresight calibrate`: the page's sensor file
    with page.expect_download() as dl_obs:
        page.locator("#save-obs").click()
    obs = tmp_path / "gcps_page.csv"
    obs.write_bytes(Path(dl_obs.value.path()).read_bytes())
    r = run("calibrate", "--sensor", sample / "vsensor.toml", "--gcps", obs, "--free", "boresight", "-o",
            tmp_path / "cli.toml")  # fmt: skip
    assert r.exit_code == 0, r.output
    strip = lambda t: [x for x in t.splitlines() if not x.startswith("date")]  # noqa: E731
    assert strip(text) == strip((tmp_path / "cli.toml").read_text())
    page.get_by_test_id("mode-locate").check()
    assert not page.problems, page.problems


def test_vmti_detections_are_drawn_on_their_frames(server, sample):
    """The sample's VMTI detections (`klv --points vmti`: rows with their packet's PTS) land on the video frame
    of that PTS, located as `locate` locates the rows."""
    t = pd.read_csv(sample / "vframes.csv", dtype=str, keep_default_na=False)
    r = run(
        "klv",
        sample / "sample" / "flight.ts",
        "--at",
        "frames",
        "--points",
        "vmti",
        "-o",
        sample / "vm.csv",
    )
    assert r.exit_code == 0, r.output
    vm = pd.read_csv(sample / "vm.csv", dtype=str, keep_default_na=False)
    row = vm.iloc[0]
    frame = int(t["frame_index"][t["pts_s"].astype(float).sub(float(row["pts_s"])).abs().idxmin()])
    info = json.loads(server.request("GET", f"/api/frame/{frame}/info")[1])
    assert len(info["vmti"]) >= 1
    out = sample / "vm_loc.csv"
    r = run("locate", "--sensor", sample / "vsensor.toml", "--frames", sample / "vm.csv", "--dem",
            sample / "sample" / "dem.tif", "--dem-datum", "egm96", "-o", out)  # fmt: skip
    cli = pd.read_csv(out, dtype=str, keep_default_na=False).iloc[0]
    got = info["vmti"][0]
    assert (got["lat"], got["lon"], got["u"]) == (float(cli["target_lat_deg"]), float(cli["target_lon_deg"]),
                                                  float(cli["u_px"]))  # fmt: skip


def test_klv_points_vmti_of_a_video_without_vmti_is_a_header(tmp_path):
    """A regression found by the workbench: `klv --at frames --points vmti` of a stream without any VMTI set
    raised a KeyError ('klv_status'); now 0 rows, exit 0."""
    from _media import make_ts, synthetic_flight

    pk, _ = synthetic_flight(10, rate_hz=5.0)
    ts = make_ts(tmp_path / "novmti.ts", [pk], fps=10.0)
    r = run("klv", ts, "--at", "frames", "--points", "vmti", "-o", tmp_path / "v.csv")
    assert r.exit_code == 0, r.output
    assert "→ 0 rows" in r.output


def test_gcp_mode_frees_the_time_offset_with_a_trajectory(tmp_path):
    """`simulate latency`'s GCP images (a POS stamped 80 ms late) opened as a frames table with --trajectory:
    the workbench's calibration of time_offset is `boresight calibrate --trajectory … --free time_offset`'s."""
    from boresight.io import read_sensor
    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    r = run("simulate", "latency", "-o", tmp_path)
    assert r.exit_code == 0, r.output
    obs = pd.read_csv(tmp_path / "observations.csv", dtype=str, keep_default_na=False)
    sensor = read_sensor(tmp_path / "sensor_nominal.toml")
    wb = Workbench(tmp_path / "observations.csv", surface_from(height_m=0.0), sensor=sensor,
                   trajectory=str(tmp_path / "pos.csv"))  # fmt: skip
    picks = [{"frame": k, "u": float(x["u_px"]), "v": float(x["v_px"]), "lat": float(x["gcp_lat_deg"]),
              "lon": float(x["gcp_lon_deg"]), "h": float(x["gcp_h_m"]), "gcp_id": x.get("gcp_id", f"G{k}")}
             for k, x in obs.iterrows()]  # fmt: skip
    got = wb.calibrate(picks, "time_offset", "nonlinear", "linear")
    out = tmp_path / "cal.toml"
    r = run("calibrate", "--sensor", tmp_path / "sensor_nominal.toml", "--gcps", tmp_path / "observations.csv",
            "--trajectory", tmp_path / "pos.csv", "--free", "time_offset", "-o", out)  # fmt: skip
    assert r.exit_code == 0, r.output
    cli = read_sensor(out)
    (tmp_path / "view.toml").write_text(got["sensor_toml"])
    view = read_sensor(tmp_path / "view.toml")
    assert float(view.value("time_offset")[0]) == pytest.approx(
        float(cli.value("time_offset")[0]), abs=1e-9
    )
    assert float(view.value("time_offset")[0]) == pytest.approx(0.08, abs=1e-3)


@pytest.fixture(scope="module")
def truck(shared_data, tmp_path_factory):
    """The shared Truck.klv (a real flight, 711 packets) in a 29.97 fps TS, and `klv --at frames` of it."""
    from _media import make_ts, split_klv

    d = tmp_path_factory.mktemp("truck_view")
    pk = split_klv((shared_data / "misb0601_sitrec/Truck.klv").read_bytes())
    ts = make_ts(d / "truck.ts", [[(b, t - pk[0][1]) for b, t in pk]])
    r = run("klv", ts, "--at", "frames", "-o", d / "frames.csv", "--sensor-out", d / "sensor.toml")
    assert r.exit_code == 0, r.output
    return d, ts


@pytest.mark.slow
def test_the_truck_flight_in_the_browser(truck, browser):
    """A TS made from the shared Truck.klv, opened at a frame: a click's read-out is `klv --at frames` +
    `locate` at that frame and pixel to 1e-7°; a map click's marker lands on `project`'s pixel within 0.5 px;
    no JavaScript error and no request to anywhere but 127.0.0.1."""
    d, ts = truck
    height = ["--height-from", "klv_frame_center_h_msl_m"]
    s = Server([ts, *height])
    frames = pd.read_csv(d / "frames.csv", dtype=str, keep_default_na=False)
    frame = 300
    try:
        pg = browser.new_page(viewport={"width": 1400, "height": 1000})
        problems, hosts = [], set()
        pg.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        pg.on("pageerror", lambda e: problems.append(str(e)))
        pg.on(
            "request",
            lambda r: hosts.add(r.url.split("/")[2] if "://" in r.url else r.url.split(":")[0]),
        )
        pg.goto(s.url.replace("/?", f"/?frame={frame}&"))
        pg.wait_for_selector("body[data-ready='1']")
        pg.wait_for_selector(f"img[data-frame='{frame}']")
        box = pg.get_by_test_id("frame").bounding_box()
        pg.get_by_test_id("frame").click(
            position={"x": box["width"] * 0.3, "y": box["height"] * 0.6}
        )
        pg.wait_for_selector("[data-testid=result-status]:not(:empty)")
        u, v = (
            float(pg.get_by_test_id(k).get_attribute("data-value"))
            for k in ("result-u", "result-v")
        )
        row = frames[frames["frame_index"] == str(frame)].copy()
        row["u_px"], row["v_px"] = repr(u), repr(v)
        row.to_csv(d / "click.csv", index=False)
        r = run("locate", "--sensor", d / "sensor.toml", "--frames", d / "click.csv", *height, "-o",
                d / "click_loc.csv")  # fmt: skip
        assert r.exit_code == 0, r.output
        cli = pd.read_csv(d / "click_loc.csv", dtype=str).iloc[0]
        for k, c in (("result-lat", "target_lat_deg"), ("result-lon", "target_lon_deg")):
            assert abs(float(pg.get_by_test_id(k).text_content()) - float(cli[c])) < 1e-7
        # a map click beside the located point (8 CSS px east of its marker): the frame's marker on project's pixel
        pg.get_by_test_id("result-status").evaluate("e => e.textContent = ''")
        m = pg.get_by_test_id("map").bounding_box()
        dot = pg.locator("path.leaflet-interactive[stroke='#d10']").first.bounding_box()
        x, y = dot["x"] + dot["width"] / 2 + 8 - m["x"], dot["y"] + dot["height"] / 2 - m["y"]
        pg.get_by_test_id("map").click(position={"x": x, "y": y})
        pg.wait_for_selector("[data-testid=result-status]:not(:empty)")
        lat, lon = (
            float(pg.get_by_test_id(k).get_attribute("data-value"))
            for k in ("result-lat", "result-lon")
        )
        got = s.post("/api/project", {"frame": frame, "lat": lat, "lon": lon})
        if (
            got["u_px"] is None
        ):  # the map's centre is outside this frame: click the located point instead
            pytest.fail(f"the map click projected to no pixel: {got}")
        pg.wait_for_selector("#overlay[data-mark-x]")
        ov = pg.locator("#overlay")
        mx, my = float(ov.get_attribute("data-mark-x")), float(ov.get_attribute("data-mark-y"))
        w, h = 160, 90
        assert abs(mx / box["width"] * w - 0.5 - got["u_px"]) < 0.5
        assert abs(my / box["height"] * h - 0.5 - got["v_px"]) < 0.5
        pg.close()
    finally:
        s.close()
    assert not problems, problems
    assert hosts <= {f"127.0.0.1:{s.port}", "blob", "data"}, hosts


def test_a_frame_across_the_antimeridian(sample, tmp_path):
    """The sample's frames moved 71.915° east so that the footprint of row 20 straddles 180°: the map gets one
    continuous footprint, ellipse and ortho (no polygon round the Earth); the read-out and the exports keep the
    −180…180° longitudes of `boresight locate`."""
    from PIL import Image

    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    t = pd.read_csv(sample / "sample" / "frames.csv", dtype=str, keep_default_na=False)
    t = t[[c for c in t.columns if not c.startswith("klv_")]].iloc[[20]].copy()
    t["lon_deg"] = repr(float(t["lon_deg"].iloc[0]) + 71.915)
    rng = np.random.default_rng(9)
    Image.fromarray(rng.integers(0, 255, (180, 320, 3), dtype=np.uint8)).save(tmp_path / "img.png")
    t["image"] = "img.png"
    t.to_csv(tmp_path / "am.csv", index=False)
    from boresight.io import read_sensor

    wb = Workbench(
        tmp_path / "am.csv",
        surface_from(height_m=1000.0),
        sensor=read_sensor(sample / "sample" / "sensor.toml"),
    )
    info = wb.frame_info(0)
    lons = np.array(
        [b for _, b in info["footprint"]] + [info["centre"]["lon"], info["platform"][1]]
    )
    assert lons.max() - lons.min() < 1.0  # one continuous footprint with its platform
    corners = ((-0.5, -0.5), (319.5, -0.5), (319.5, 179.5), (-0.5, 179.5))
    raw = [wb.locate(0, u, v)["target_lon_deg"] for u, v in corners]
    assert all(-180 <= x <= 180 for x in raw)
    assert min(raw) < -179.99 and max(raw) > 179.99  # the footprint does straddle 180°
    p = wb.locate(0, 0.0, 0.0)
    ring = np.asarray(p["ellipse90"])
    assert np.ptp(ring[:, 1]) < 0.01 and abs(p["map_lon_deg"] - ring[:, 1].mean()) < 0.01
    _, ((s, w), (n, e)) = wb.frame_ortho(0)
    assert 0 < e - w < 1.0 and w < 180 < e  # one grid across 180°, not round the Earth
    for lat, lon in info["footprint"]:
        assert s - 1e-3 <= lat <= n + 1e-3 and w - 1e-3 <= lon <= e + 1e-3
    # the exports keep the command line's longitudes
    csv = pd.read_csv(io.BytesIO(wb.export([{"frame": 0, "u": 0.0, "v": 0.0}], "csv")[0]))
    assert (
        -180 <= csv["target_lon_deg"][0] <= 180 and csv["target_lon_deg"][0] == p["target_lon_deg"]
    )


@pytest.mark.slow
def test_register_this_frame_in_the_browser(browser, tmp_path):
    """`view --reference` on the sample kit's ground video: "register this frame" gives the pseudo-GCPs that
    `boresight register --frames-at` gives for that frame (the same numbers to the CSV's digits), shows the
    predicted view and the residuals before/after, and feeds the GCP table, which then calibrates."""
    from boresight.simulate.sample import write_sample

    kit = tmp_path / "kit"
    write_sample(kit, ground=True)
    args = ["--sensor", kit / "sensor.toml", "--dem", kit / "dem.tif", "--dem-datum", "egm96"]
    r = run("register", "--video", kit / "ground.ts", *args, "--reference", kit / "reference.tif",
            "--dem-sigma-m", "0", "--reference-ce90-m", "0", "--frames-at", "20", "-o", tmp_path / "obs.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    cli = pd.read_csv(tmp_path / "obs.csv")
    s = Server([kit / "ground.ts", *args, "--height-sigma-m", "0", "--reference", kit / "reference.tif",
                "--reference-ce90-m", "0"])  # fmt: skip
    try:
        r_meta, payload = s.request("GET", "/api/meta")
        assert r_meta.status == 200 and json.loads(payload)["can_register"] is True
        got = s.post("/api/register", {"frame": 20})
        assert got["status"] == "registered" and len(got["gcps"]) == len(cli) >= 15
        for q, (_, row) in zip(got["gcps"], cli.iterrows()):
            assert abs(q["u"] - row["u_px"]) < 1e-4 and abs(q["v"] - row["v_px"]) < 1e-4
            assert (
                abs(q["lat"] - row["gcp_lat_deg"]) < 1e-9
                and abs(q["lon"] - row["gcp_lon_deg"]) < 1e-9
            )
            assert q["sigma_px"] == pytest.approx(row["sigma_px"], abs=1e-4)
        after = np.hypot(*np.array([q["after"] for q in got["gcps"]]).T)
        before = np.hypot(*np.array([q["before"] for q in got["gcps"]]).T)
        assert np.sqrt(np.mean(after**2)) < np.sqrt(np.mean(before**2))
        pg = browser.new_page(viewport={"width": 1400, "height": 1000})
        problems = []
        pg.on("pageerror", lambda e: problems.append(str(e)))
        pg.goto(s.url.replace("/?", "/?frame=20&"))
        pg.wait_for_selector("body[data-ready='1']")
        pg.wait_for_selector("img[data-frame='20']")
        assert pg.get_by_test_id("register-panel").is_visible()
        pg.get_by_test_id("register").click()
        pg.wait_for_selector("[data-testid=register-summary]:not(:empty)")
        summary = pg.get_by_test_id("register-summary").text_content()
        assert f"{len(cli)} pseudo-GCPs" in summary and "px before" in summary, summary
        assert (
            pg.get_by_test_id("predicted").get_attribute("src").startswith("data:image/png;base64,")
        )
        pg.get_by_test_id("register-add").click()
        assert pg.locator("#gcps tbody tr").count() == len(cli)
        pg.get_by_test_id("calibrate").click()
        pg.wait_for_selector("[data-testid=cal-report]:not(:empty)")
        assert f"{len(cli)} observations" in pg.get_by_test_id("cal-report").text_content()
        assert not problems, problems
        pg.close()
    finally:
        err = s.close()
    assert "Traceback" not in err, err


@pytest.mark.slow
def test_the_workbench_draws_tracks_with_their_ids(browser, tmp_path):
    """A video whose VMTI carries six vehicles (the tracking scene of tests/test_track.py as ST 0601 + ST 0903):
    the map draws `boresight track`'s tracks of it, each labelled with its id — the same ids and end points as
    the command line gives."""
    from _media import make_ts
    from boresight.simulate.tracks import track_scene, track_stream

    sc = track_scene(seed=1, duration_s=30.0)
    pk = track_stream(sc)
    ts = make_ts(
        tmp_path / "det.ts", [[(b, t - pk[0][0]) for t, b in pk]], fps=25, width=160, height=90
    )
    r = run("klv", ts, "-o", tmp_path / "f.csv", "--width-px", "1280", "--height-px", "720", "--sensor-out",
            tmp_path / "s.toml")  # fmt: skip
    assert r.exit_code == 0, r.output
    r = run(
        "track",
        "--sensor",
        tmp_path / "s.toml",
        "--video",
        ts,
        "--height",
        "300",
        "-o",
        tmp_path / "t.csv",
    )
    assert r.exit_code == 0, r.output
    cli = pd.read_csv(tmp_path / "t.csv")
    cli = cli[cli["status"].isin(["confirmed", "coasting"])]
    s = Server([ts, "--sensor", tmp_path / "s.toml", "--height", "300"])
    try:
        r_api, payload = s.request("GET", "/api/tracks")
        got = json.loads(payload)["tracks"]
        assert [t["id"] for t in got] == sorted(cli["track_id"].unique())
        for t in got:
            last = cli[cli["track_id"] == t["id"]].iloc[-1]
            assert t["points"][-1] == pytest.approx([last["lat_deg"], last["lon_deg"]], abs=1e-9)
        pg = browser.new_page(viewport={"width": 1400, "height": 1000})
        problems = []
        pg.on("pageerror", lambda e: problems.append(str(e)))
        pg.goto(s.url)
        pg.wait_for_selector("body[data-tracks]")
        labels = sorted(x.text_content() for x in pg.locator(".track-label").all())
        assert labels == [t["id"] for t in got] and len(labels) == 6
        assert not problems, problems
        pg.close()
    finally:
        err = s.close()
    assert "Traceback" not in err, err
