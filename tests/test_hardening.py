"""Issue 10: results that were silently wrong and inputs that crashed — each pinned here, failing before the fix."""

from __future__ import annotations

import datetime as dt
import io
from pathlib import Path
import xml.etree.ElementTree as ET

from click.testing import CliRunner
import numpy as np
import pandas as pd
import pytest

from _factories import DATA, FRAMES, SENSOR, locate_1200, run
from boresight.cli import main

# --- item 6: a given height is not exact ------------------------------------------------------------------------


def test_uncertainty_with_a_given_height_warns_once_and_takes_a_sigma(tmp_path):
    exact = locate_1200(FRAMES, "--uncertainty")
    assert exact.stderr.count("taken as exact (σ_h = 0)") == 1
    sig = locate_1200(FRAMES, "--uncertainty", "--height-sigma-m", "10")
    assert "taken as exact" not in sig.stderr
    a, b = (pd.read_csv(io.StringIO(r.stdout)) for r in (exact, sig))
    ok = (a.status == "ok").to_numpy()
    assert (a.le90_m[ok] == 0).all()
    # LE90 = 1.6449 σ_h on a constant-height surface; the height term widens CE90 most at the oblique rows
    assert np.allclose(b.le90_m[ok], 1.6448536269514722 * 10.0, rtol=1e-5)  # as written (6 digits)
    assert (b.ce90_m[ok] > a.ce90_m[ok]).all()
    assert b.ce90_m[1] > 2 * a.ce90_m[1]
    # per row: a target_h_sigma_m column overrides the option
    frames = pd.read_csv(FRAMES, dtype=str, keep_default_na=False)
    frames["target_h_sigma_m"] = ["5", "", "5", "5", "5", "-1"]
    path = tmp_path / "f.csv"
    frames.to_csv(path, index=False)
    c = locate_1200(str(path), "--uncertainty", "--height-sigma-m", "10")
    assert c.exit_code == 1 and "row 6: target_h_sigma_m='-1'" in c.stderr
    out = pd.read_csv(io.StringIO(c.stdout))
    assert out.le90_m[0] == pytest.approx(1.6448536269514722 * 5.0, rel=1e-5)
    assert out.le90_m[1] == pytest.approx(1.6448536269514722 * 10.0, rel=1e-5)
    assert (
        run(
            "locate",
            "--sensor",
            SENSOR,
            "--frames",
            FRAMES,
            "--height",
            "0",
            "--height-sigma-m",
            "nan",
            "--uncertainty",
        ).exit_code
        == 2
    )


# --- item 8: CoT times are UTC ----------------------------------------------------------------------------------


def _located_with_times(times):
    from boresight.io.products import to_cot

    table = pd.DataFrame(
        {
            "target_lat_deg": [34.0] * len(times),
            "target_lon_deg": [108.0] * len(times),
            "target_h_m": [1200.0] * len(times),
            "status": ["ok"] * len(times),
            "time": times,
            "ce90_m": [12.0] * len(times),
            "le90_m": [0.0] * len(times),
        }
    )
    errors = []
    now = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    return to_cot(table, now=now, errors=errors), errors


def test_cot_times_are_converted_to_utc_and_bad_ones_reported():
    from boresight.errors import BoresightWarning

    with pytest.warns(BoresightWarning, match="1 row\\(s\\) have a time without a UTC offset"):
        text, errors = _located_with_times(
            ["2020-06-01T22:50:26+02:00", "2020-06-01T22:50:26", "", "yesterday at noon"]
        )
    events = [ET.fromstring(line) for line in text.splitlines()]
    assert [e.get("time") for e in events] == [
        "2020-06-01T20:50:26.000Z",
        "2020-06-01T22:50:26.000Z",
        "2026-01-01T00:00:00.000Z",
    ]
    assert errors == [
        "row 4: time='yesterday at noon': expected an ISO 8601 time (e.g. 2026-12-15T08:30:00.250Z); "
        "no CoT event written for this row"
    ]
    assert events[0].find("point").get("le") == "0.0"  # a stated 0 is not "unknown"


# --- items 11, 12: options that were ignored or crashed ------------------------------------------------------------


def test_locate_refuses_paper_method_with_a_dem(tmp_path):
    r = run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        FRAMES,
        "--dem",
        str(tmp_path / "x.tif"),
        "--method",
        "paper",
    )
    assert r.exit_code == 2 and "does not apply with --dem" in r.stderr


def test_locate_refuses_paper_method_with_a_dem_even_before_reading_it(tmp_path):
    r = run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        FRAMES,
        "--dem",
        str(tmp_path / "none.tif"),
        "--method",
        "paper",
    )
    assert "--method paper" in r.stderr


# --- item 10: bytes that are not UTF-8 --------------------------------------------------------------------------


def test_non_utf8_row_is_reported_and_the_others_written(tmp_path):
    raw = (
        Path(FRAMES).read_bytes().replace(b",nadir\n", b",nad\xe9r \xff\n")
    )  # Latin-1 bytes in row 1
    path = tmp_path / "latin.csv"
    path.write_bytes(raw)
    r = locate_1200(str(path))
    assert r.exit_code == 1
    assert "ERROR: row 1: note='nad\ufffdr \ufffd': UTF-8 text" in r.stderr
    out = pd.read_csv(io.StringIO(r.stdout))
    assert out.status.tolist() == [
        "invalid_input",
        "ok",
        "ok",
        "invalid_input",
        "no_intersection",
        "ok",
    ]
    gold = pd.read_csv(DATA / "located_rp.golden.csv")
    assert np.array_equal(out.target_lat_deg[1:3], gold.target_lat_deg[1:3])


def test_non_utf8_header_and_sensor_file_exit_2(tmp_path):
    bad_head = tmp_path / "h.csv"
    bad_head.write_bytes(b"lat_deg\xff,lon_deg\n1,2\n")
    r = run("locate", "--sensor", SENSOR, "--frames", str(bad_head), "--height", "0")
    assert r.exit_code == 2 and "the header is not UTF-8 text" in r.stderr
    bad_sensor = tmp_path / "s.toml"
    bad_sensor.write_bytes(Path(SENSOR).read_bytes().replace(b"Test sensor", b"Test s\xe9nsor"))
    r = run("locate", "--sensor", str(bad_sensor), "--frames", FRAMES, "--height", "0")
    assert r.exit_code == 2 and "not UTF-8 text (line 1" in r.stderr


# --- item 11: calibrate options -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--f-scale", "0"], "expected a positive number"),
        (["--f-scale", "nan"], "expected a positive number"),
        (["--f-scale", "-1"], "expected a positive number"),
        (
            ["--method", "linear", "--loss", "huber"],
            "--loss and --f-scale belong to --method nonlinear",
        ),
        (
            ["--method", "linear", "--f-scale", "2"],
            "--loss and --f-scale belong to --method nonlinear",
        ),
        (["--iterations", "5"], "--iterations belongs to --method linear"),
    ],
)
def test_calibrate_refuses_meaningless_options(tmp_path, args, message):
    r = CliRunner().invoke(
        main,
        ["calibrate", "--sensor", SENSOR, "--gcps", FRAMES, "-o", str(tmp_path / "c.toml"), *args],
    )
    assert r.exit_code == 2 and message in r.stderr
    assert not (tmp_path / "c.toml").exists()


# --- item 12: values that were accepted silently -------------------------------------------------------------------


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("boresight_deg", "[1e300, 0, 0]", "expected magnitudes ≤ 360"),
        ("lever_arm_m", "[1e30, 0, 0]", "expected magnitudes ≤ 1000"),
        ("attitude_bias_deg", "[0, 0, 400]", "expected magnitudes ≤ 360"),
    ],
)
def test_sensor_values_beyond_physics_are_refused(tmp_path, key, value, message):
    import re

    text = re.sub(rf"^{key} = .*$", f"{key} = {value}", Path(SENSOR).read_text(), flags=re.M)
    path = tmp_path / "s.toml"
    path.write_text(text)
    r = run("locate", "--sensor", str(path), "--frames", FRAMES, "--height", "0")
    assert r.exit_code == 2 and f"pos.{key}=" in r.stderr and message in r.stderr


def test_absurd_pixel_is_invalid_input_not_behind_camera(tmp_path):
    frames = pd.read_csv(FRAMES, dtype=str, keep_default_na=False)
    frames.loc[0, "u_px"] = "1e300"
    frames.loc[1, "u_px"] = "-20000"  # extrapolated, 5 image widths out: still a ray
    path = tmp_path / "f.csv"
    frames.to_csv(path, index=False)
    r = locate_1200(str(path))
    assert "ERROR: row 1: u_px='1e300': expected a number in [-40960, 45056]" in r.stderr
    out = pd.read_csv(io.StringIO(r.stdout))
    assert out.status[0] == "invalid_input" and out.status[1] != "invalid_input"


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "the file is empty"),
        (
            bytes(np.random.default_rng(3).integers(0, 256, 5000, dtype=np.uint8)),
            "neither a KLV stream (no ST 0601 key in its first 64 KB)",
        ),
    ],
)
def test_klv_on_empty_or_random_file_exits_2(tmp_path, content, message):
    path = tmp_path / "x.klv"
    path.write_bytes(content)
    r = run("klv", str(path))
    assert r.exit_code == 2 and message in r.stderr


def test_no_runtime_warnings_on_stderr(tmp_path):
    """Rows that miss, NaN cells and a point beyond the horizon: statuses, never numpy noise on stderr."""
    frames = pd.read_csv(FRAMES, dtype=str, keep_default_na=False)
    frames.loc[2, "pitch_deg"] = "nan"
    path = tmp_path / "f.csv"
    frames.to_csv(path, index=False)
    r = run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        str(path),
        "--height",
        "1200",
        "--uncertainty",
        "--height-sigma-m",
        "5",
    )
    assert "RuntimeWarning" not in r.stderr and "Warning:" not in r.stderr
    assert [line.split(":")[0] for line in r.stderr.splitlines()] == ["ERROR"] * 2


# --- item 13: atomic outputs ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_interrupted_output_never_looks_whole(tmp_path):
    """A locate of a large file killed mid-run leaves no file under the output name (only a .partial one)."""
    import signal
    import subprocess
    import sys
    import time

    header, _, row = Path(FRAMES).read_text().splitlines()[:3]
    big = (
        tmp_path / "big.csv"
    )  # one frame's row 400 000 times (written as text: pd.concat took 44 s)
    big.write_text(header + "\n" + (row + "\n") * 400_000)
    out = tmp_path / "located.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from boresight.cli import main; main()",
            "locate",
            "--sensor",
            SENSOR,
            "--frames",
            str(big),
            "--height",
            "1200",
            "--chunk-rows",
            "20000",
            "-o",
            str(out),
        ],
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(tmp_path.glob(".located.csv.partial-*")):
        time.sleep(0.05)
    partial = list(tmp_path.glob(".located.csv.partial-*"))
    assert partial, "the run never started writing"
    while time.monotonic() < deadline and partial[0].exists() and partial[0].stat().st_size == 0:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert not out.exists()
    assert partial[0].stat().st_size > 0  # killed while writing
    # and an uninterrupted run replaces the name in one step
    r = run("locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "1200", "-o", str(out))
    assert out.exists() and not list(tmp_path.glob(".located.csv.partial-*"))[1:]
    assert r.exit_code == 1


def test_interrupt_removes_the_partial_file(tmp_path, monkeypatch):
    from boresight.io.atomic import atomic_open

    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_open(target, "w") as f:
            f.write("half")
            raise KeyboardInterrupt
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
