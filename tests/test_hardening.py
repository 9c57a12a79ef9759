"""Issue 10: results that were silently wrong and inputs that crashed — each pinned here, failing before the fix."""

from __future__ import annotations

import datetime as dt
import io
from pathlib import Path
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from boresight.cli import main

DATA = Path(__file__).parent / "data"
SENSOR = str(DATA / "sensor_rp.toml")
FRAMES = str(DATA / "frames_rp.csv")


def run(*args, input=None):
    return CliRunner().invoke(main, list(args), input=input, catch_exceptions=False)


# --- item 6: a given height is not exact ------------------------------------------------------------------------

def test_uncertainty_with_a_given_height_warns_once_and_takes_a_sigma(tmp_path):
    exact = run("locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "1200", "--refraction", "none",
                "--uncertainty")
    assert exact.stderr.count("taken as exact (σ_h = 0)") == 1
    sig = run("locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "1200", "--refraction", "none",
              "--uncertainty", "--height-sigma-m", "10")
    assert "taken as exact" not in sig.stderr
    a, b = (pd.read_csv(io.StringIO(r.stdout)) for r in (exact, sig))
    ok = (a.status == "ok").to_numpy()
    assert (a.le90_m[ok] == 0).all()
    # LE90 = 1.6449 σ_h on a constant-height surface; the height term widens CE90 most at the oblique rows
    assert np.allclose(b.le90_m[ok], 1.6448536269514722 * 10.0, rtol=1e-5)         # as written (6 digits)
    assert (b.ce90_m[ok] > a.ce90_m[ok]).all()
    assert b.ce90_m[1] > 2 * a.ce90_m[1]
    # per row: a target_h_sigma_m column overrides the option
    frames = pd.read_csv(FRAMES, dtype=str, keep_default_na=False)
    frames["target_h_sigma_m"] = ["5", "", "5", "5", "5", "-1"]
    path = tmp_path / "f.csv"
    frames.to_csv(path, index=False)
    c = run("locate", "--sensor", SENSOR, "--frames", str(path), "--height", "1200", "--refraction", "none",
            "--uncertainty", "--height-sigma-m", "10")
    assert c.exit_code == 1 and "row 6: target_h_sigma_m='-1'" in c.stderr
    out = pd.read_csv(io.StringIO(c.stdout))
    assert out.le90_m[0] == pytest.approx(1.6448536269514722 * 5.0, rel=1e-5)
    assert out.le90_m[1] == pytest.approx(1.6448536269514722 * 10.0, rel=1e-5)
    assert run("locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "0", "--height-sigma-m", "nan",
               "--uncertainty").exit_code == 2


# --- item 8: CoT times are UTC ----------------------------------------------------------------------------------

def _located_with_times(times):
    from boresight.io.products import to_cot

    table = pd.DataFrame({"target_lat_deg": [34.0] * len(times), "target_lon_deg": [108.0] * len(times),
                          "target_h_m": [1200.0] * len(times), "status": ["ok"] * len(times), "time": times,
                          "ce90_m": [12.0] * len(times), "le90_m": [0.0] * len(times)})
    errors = []
    now = dt.datetime(2026, 1, 1, tzinfo=dt.timezone.utc)
    return to_cot(table, now=now, errors=errors), errors


def test_cot_times_are_converted_to_utc_and_bad_ones_reported():
    from boresight.errors import BoresightWarning

    with pytest.warns(BoresightWarning, match="1 row\\(s\\) have a time without a UTC offset"):
        text, errors = _located_with_times(["2020-06-01T22:50:26+02:00", "2020-06-01T22:50:26", "",
                                            "yesterday at noon"])
    events = [ET.fromstring(line) for line in text.splitlines()]
    assert [e.get("time") for e in events] == ["2020-06-01T20:50:26.000Z", "2020-06-01T22:50:26.000Z",
                                              "2026-01-01T00:00:00.000Z"]
    assert errors == ["row 4: time='yesterday at noon': expected an ISO 8601 time (e.g. 2026-12-15T08:30:00.250Z); "
                      "no CoT event written for this row"]
    assert events[0].find("point").get("le") == "0.0"          # a stated 0 is not "unknown"


# --- items 11, 12: options that were ignored or crashed ------------------------------------------------------------

def test_locate_refuses_paper_method_with_a_dem(tmp_path):
    r = run("locate", "--sensor", SENSOR, "--frames", FRAMES, "--dem", str(tmp_path / "x.tif"), "--method", "paper")
    assert r.exit_code == 2 and "does not apply with --dem" in r.stderr
