"""The self-contained HTML map report (issue 16), opened in a real browser: headless Chromium from disk."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path
import shutil
import subprocess
import tempfile

from click.testing import CliRunner
import numpy as np
import pytest

from boresight.cli import main

DATA = Path(__file__).parent / "data"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--virtual-time-budget=5000",
]
needs_browser = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Chromium not installed (Debian package `chromium`; .ci/run installs it)",
)


def locate_test_frames(*args):
    """``boresight locate`` of the committed test frames with the test sensor, plus *args*."""
    return CliRunner().invoke(
        main,
        [
            "locate",
            "--sensor",
            str(DATA / "sensor_rp.toml"),
            "--frames",
            str(DATA / "frames_rp.csv"),
            *map(str, args),
        ],
    )


def browse(path: Path, *extra) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *extra, path.resolve().as_uri()],
            capture_output=True,
            text=True,
            timeout=120,
        )


class _Body(HTMLParser):
    """Collects <body>'s data attributes and checks that every opened element is closed (void ones aside)."""

    VOID = {
        "meta",
        "br",
        "img",
        "input",
        "link",
        "hr",
        "col",
        "source",
        "wbr",
        "area",
        "base",
        "embed",
        "track",
    }

    def __init__(self):
        super().__init__()
        self.body, self.stack, self.errors = None, [], []

    def handle_starttag(self, tag, attrs):
        if tag == "body":
            self.body = dict(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        pass

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
        else:
            self.stack.pop()


def rendered(path: Path) -> dict:
    r = browse(path, "--dump-dom")
    parser = _Body()
    parser.feed(r.stdout)
    assert parser.body is not None, r.stderr[-2000:]
    return parser.body


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    r = CliRunner().invoke(main, ["demo", "-o", str(d)])
    assert r.exit_code == 0, r.output
    return d


@pytest.mark.slow
def test_demo_report_is_well_formed_small_and_self_contained(demo):
    page = (demo / "report.html").read_text()
    parser = _Body()
    parser.feed(page)
    assert parser.errors == [] and parser.stack == []
    size = (demo / "report.html").stat().st_size
    assert (
        1_100_000 < size < 1_300_000
    )  # measured 1.19 MB (Leaflet: 0.16 MB of it); the bound 2 MB
    assert "http://" not in page.replace("http://www.w3.org", "").split("<script>")[0]
    assert (
        "BSD 2-Clause" in page or "BSD-2-Clause" in page or "Redistribution and use" in page
    )  # Leaflet licence


@pytest.mark.slow
@needs_browser
def test_demo_report_in_a_real_browser(demo, tmp_path):
    body = rendered(demo / "report.html")
    assert body["data-ready"] == "1"
    assert body["data-errors"] == "0"  # no JavaScript error
    assert body["data-requests"] == "0"  # nothing fetched: works air-gapped
    assert body["data-features"] == "200"  # every located check point drawn
    import json

    counts = json.loads(body["data-layer-counts"])
    assert (
        counts["located targets"]
        == counts["error ellipses (90 %)"]
        == counts["check points"]
        == 200
    )
    assert counts["GCPs"] == counts["residuals after calibration"] == 60
    shot = tmp_path / "shot.png"
    browse(demo / "report.html", "--window-size=1400,850", f"--screenshot={shot}")
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert img.shape == (850, 1400) and img.std() > 20  # not blank


@needs_browser
def test_locate_html_and_report_command(tmp_path):
    r = locate_test_frames(
        "--height",
        "1200",
        "--uncertainty",
        "--height-sigma-m",
        "5",
        "--format",
        "html",
        "-o",
        str(tmp_path / "loc.html"),
    )
    assert r.exit_code == 1 and "wrote" in r.stderr  # exit 1: the frames file has one bad row
    body = rendered(tmp_path / "loc.html")
    assert body["data-errors"] == "0" and body["data-requests"] == "0"
    assert body["data-features"] == "4"  # the 4 ok rows of 6
    csv = locate_test_frames("--height", "1200", "-o", str(tmp_path / "l.csv"))
    assert csv.exit_code == 1
    rep = CliRunner().invoke(
        main, ["report", "--located", str(tmp_path / "l.csv"), "-o", str(tmp_path / "r.html")]
    )
    assert rep.exit_code == 0, rep.stderr
    assert rendered(tmp_path / "r.html")["data-features"] == "4"
    assert (
        CliRunner()
        .invoke(
            main,
            [
                "locate",
                "--sensor",
                str(DATA / "sensor_rp.toml"),
                "--frames",
                str(DATA / "frames_rp.csv"),
                "--height",
                "0",
                "--format",
                "html",
            ],
        )
        .exit_code
        == 2
    )


@needs_browser
def test_calibrate_and_evaluate_maps(tmp_path):
    assert (
        CliRunner()
        .invoke(main, ["simulate", "paper-sec4", "--n", "300", "-o", str(tmp_path)])
        .exit_code
        == 0
    )
    r = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--sensor",
            str(tmp_path / "sensor_nominal.toml"),
            "--gcps",
            str(tmp_path / "observations.csv"),
            "-o",
            str(tmp_path / "cal.toml"),
            "--html",
            str(tmp_path / "cal.html"),
        ],
    )
    assert r.exit_code == 0, r.output
    body = rendered(tmp_path / "cal.html")
    import json

    counts = json.loads(body["data-layer-counts"])
    assert (
        body["data-errors"] == "0"
        and body["data-requests"] == "0"
        and body["data-features"] == "300"
    )
    assert counts["errors before calibration"] == counts["errors after calibration"] == 300
    e = CliRunner().invoke(
        main,
        [
            "evaluate",
            "--sensor",
            str(tmp_path / "cal.toml"),
            "--checkpoints",
            str(tmp_path / "observations.csv"),
            "--html",
            str(tmp_path / "ev.html"),
        ],
    )
    assert e.exit_code == 0, e.output
    assert rendered(tmp_path / "ev.html")["data-features"] == "300"
