"""numba loaded on first use (boresight._numba): a small job in a process without numba runs the numpy reference and
never imports numba; a large one, or any job once numba is loaded, runs the kernels — and what the command line prints
is the same either way.  Each case runs in a process of its own, as a user's command does (the rest of the suite
sets BORESIGHT_SMALL_JOB_ROWS=0 in tests/conftest.py, so that its jobs run the engine they name whatever ran before
them)."""

from __future__ import annotations

import io
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from tests._factories import CLI_REPORTING_IMPORTS, imported

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
SENSOR = DATA / "sensor_rp.toml"
FRAMES = DATA / "frames_rp.csv"
ENV = "BORESIGHT_SMALL_JOB_ROWS"


def _env(**kw) -> dict:
    env = {k: v for k, v in os.environ.items() if k != ENV}
    env["BORESIGHT_COMPILE_AHEAD"] = "0"
    env.update(kw)
    return env


def _command(args, env, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", CLI_REPORTING_IMPORTS, *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=600,
    )


def _numba_imported(r) -> bool:
    return "numba" in imported(r.stderr)


def _same_table(a: str, b: str, tol: dict) -> None:
    """Two outputs: the same rows, columns and text, but for the columns of *tol* (name → largest difference, and
    1e-12 of the value)."""
    x = pd.read_csv(io.StringIO(a), dtype=str, keep_default_na=False)
    y = pd.read_csv(io.StringIO(b), dtype=str, keep_default_na=False)
    assert list(x.columns) == list(y.columns) and len(x) == len(y)
    for col in x.columns:
        if col in tol:
            xv, yv = (pd.to_numeric(t[col], errors="coerce").to_numpy(float) for t in (x, y))
            assert np.array_equal(np.isnan(xv), np.isnan(yv)), col
            ok = ~np.isnan(xv)
            bound = tol[col] + 1e-12 * np.abs(
                xv[ok]
            )  # and floating point's, far off the image (−7e6 px)
            assert np.all(np.abs(xv[ok] - yv[ok]) <= bound), (col, np.abs(xv - yv).max())
        else:
            assert x[col].tolist() == y[col].tolist(), col


#: one unit of the last printed digit of the located columns (10 decimals of a degree, 0.1 mm): the engines agree
#: to 2 µm (tests/test_kernels.py::test_locate_kernel_matches_numpy_reference), which rounds to the same text but
#: where a value lies on a rounding edge
_LOCATED = {"target_lat_deg": 1e-10, "target_lon_deg": 1e-10, "slant_range_m": 1e-4}


@pytest.mark.parametrize("refraction", ["standard", "none"])
def test_a_small_locate_never_imports_numba_and_prints_what_the_kernels_print(tmp_path, refraction):
    args = [
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        FRAMES,
        "--height",
        "1200",
        "--refraction",
        refraction,
    ]
    small = _command(args, _env(), tmp_path)
    kernels = _command(args, _env(**{ENV: "0"}), tmp_path)
    assert small.returncode == kernels.returncode == 1  # the file's one malformed row
    assert not _numba_imported(small)
    assert _numba_imported(kernels)
    _same_table(small.stdout, kernels.stdout, _LOCATED)
    if refraction == "none":  # the golden test's command (tests/test_cli.py::test_locate_golden)
        _same_table(small.stdout, (DATA / "located_rp.golden.csv").read_text(), _LOCATED)


def test_a_small_project_and_uncertainty_never_import_numba(tmp_path):
    """`project` (tests/data/points.csv) and `locate --uncertainty`: numpy throughout, and the kernels' values —
    the pixels to 1e-9 px; the uncertainty columns to 0.1 mm, the ellipse's azimuth to 3e-5° where it has one
    (the Jacobian's two engines round apart: 1.4e-5° measured; at nadir the ellipse is a circle, whose azimuth is
    any, and the engines print 39.8° and 47.0°)."""
    proj = ["project", "--sensor", SENSOR, "--frames", FRAMES, "--points", DATA / "points.csv"]
    unc = ["locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "1200", "--uncertainty"]
    radii = dict.fromkeys(("cep_m", "ce90_m", "le90_m", "ellipse_major_m", "ellipse_minor_m"), 1e-4)
    for args, tol in (
        (proj, {"u_px": 1e-9, "v_px": 1e-9, "slant_range_m": 1e-4}),
        (unc, {**_LOCATED, **radii, "ellipse_azimuth_deg": np.inf}),
    ):
        small = _command(args, _env(), tmp_path)
        kernels = _command(args, _env(**{ENV: "0"}), tmp_path)
        assert small.returncode == kernels.returncode, small.stderr
        assert not _numba_imported(small), args[0]
        assert _numba_imported(kernels)
        _same_table(small.stdout, kernels.stdout, tol)
    a, b = (pd.read_csv(io.StringIO(r.stdout)) for r in (small, kernels))
    ellipse = (a.ellipse_major_m - a.ellipse_minor_m > 1e-3).to_numpy()
    assert (
        ellipse.sum() >= 3 and (~ellipse & a.ellipse_major_m.notna()).sum() == 1
    )  # the nadir row's circle
    assert np.all(np.abs(a.ellipse_azimuth_deg - b.ellipse_azimuth_deg)[ellipse] <= 3e-5)


def test_a_large_job_or_a_process_with_numba_runs_the_kernels(tmp_path):
    code = (
        "import sys\n"
        "import boresight.geolocate, boresight.refraction, boresight._formulas_nb as f\n"
        "from boresight import _numba as b\n"
        "print(b.for_job('numba', 1), b.for_job('numba', b.SMALL_JOB_ROWS), b.for_job('numpy', 10**6))\n"
        "print(type(f.brown_conrady).__name__, 'numba' in sys.modules, b.loaded())\n"
        "import numba\n"
        "print(b.for_job('numba', 1))  # numba imported by someone else: not loaded by boresight yet\n"
        "b.load()\n"
        "print(b.for_job('numba', 1), b.loaded())\n"
        "from numba.core.registry import CPUDispatcher\n"
        "print(isinstance(f.brown_conrady, CPUDispatcher), boresight.refraction.nb is numba)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:5] == [
        "numpy numba numpy",
        "_Lazy False False",
        "numpy",
        "numba True",
        "True True",
    ]


def test_a_bad_small_job_setting_is_refused_naming_it(tmp_path):
    args = ["locate", "--sensor", SENSOR, "--frames", FRAMES, "--height", "1200"]
    r = _command(args, _env(**{ENV: "some"}), tmp_path)
    assert r.returncode == 2
    assert "$BORESIGHT_SMALL_JOB_ROWS='some': expected a whole number of rows ≥ 0" in r.stderr
