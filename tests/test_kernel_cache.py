"""The wheel's compiled kernels (boresight._kernel_cache): a wheel built with them, installed in a fresh venv, runs
its first `locate` without compiling; the background compile then makes this CPU's own, and the run after uses
them, again without compiling."""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys
import time

import pytest

from boresight import _kernel_cache as kc

REPO = Path(__file__).resolve().parents[1]
SENSOR = REPO / "tests" / "data" / "sensor_rp.toml"
ROW = (
    "frame_id,lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
    "F1,34.0,108.0,8000.0,90.0,0.0,0.0,70.0,0.0,960.0,540.0\n"
    "F2,34.0,108.0,8000.0,90.0,0.0,0.0,72.0,1.0,100.0,900.0\n"
)


def test_a_target_is_one_the_cpu_runs(monkeypatch):
    monkeypatch.setattr("platform.machine", lambda: "x86_64")
    v3 = {"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave", "sse2"}
    monkeypatch.setattr(kc, "_cpu_flags", lambda: v3)
    assert kc._best_target(["x86-64-v3", "generic"]) == "x86-64-v3"
    assert kc._best_target(["generic"]) == "generic"
    monkeypatch.setattr(kc, "_cpu_flags", lambda: v3 - {"avx2"})  # a Sandy Bridge: v3 is not for it
    assert kc._best_target(["x86-64-v3", "generic"]) == "generic"
    monkeypatch.setattr(
        kc, "_cpu_flags", lambda: None
    )  # flags unknown: only what every x86-64 runs
    assert kc._best_target(["x86-64-v3", "generic"]) == "generic"
    monkeypatch.setattr("platform.machine", lambda: "arm64")
    assert kc._best_target(["x86-64-v3", "generic"]) is None


def test_a_load_looks_in_the_users_cache_then_the_wheels_and_a_save_goes_to_the_users():
    class File:
        def __init__(self, entries):
            self.entries = dict(entries)
            self._index_path = "own.nbi"
            self._index_name = "own.nbi"

        def load(self, key):
            return self.entries.get(key)

        def save(self, key, data):
            self.entries[key] = data

        def flush(self):
            self.entries.clear()

    own, shipped = File({"a": 1}), File({"a": 2, "b": 3})
    layered = kc._Layered(own, shipped)
    assert (layered.load("a"), layered.load("b"), layered.load("c")) == (1, 3, None)
    layered.save("c", 4)
    assert own.entries == {"a": 1, "c": 4} and shipped.entries == {"a": 2, "b": 3}
    assert layered._index_path == "own.nbi"


def test_a_source_tree_has_no_shipped_kernels_and_compiles_for_its_cpu():
    """The tests run on the source tree: no shipped directory, numba's own target (this CPU)."""
    assert not Path(kc.SHIPPED).exists()
    from numba.core import config

    import boresight._numba  # noqa: F401 - the target is chosen on import

    assert config.CPU_NAME in (None, os.environ.get("NUMBA_CPU_NAME"))


def _run(argv, env, cwd, **kw):
    return subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=600, **kw)


@pytest.mark.timeout(900)
def test_a_wheel_with_its_kernels_runs_its_first_locate_without_compiling(tmp_path):
    """Built as a release is (`python -m boresight._kernel_cache build`, then the wheel), for the generic target
    and the one-row `locate`'s kernels; installed in a fresh venv; the first `locate` there (an empty kernel cache)
    compiles nothing and gives the source tree's figures; the background compile for this CPU then leaves its
    marker, and the next run uses this CPU's target, again compiling nothing."""
    pytest.importorskip("setuptools")
    pytest.importorskip("wheel")
    made = _run(
        [
            sys.executable,
            "-m",
            "boresight._kernel_cache",
            "wheel",
            "--target=generic",
            "--command=locate",
            "-w",
            str(tmp_path / "dist"),
        ],
        dict(os.environ),
        tmp_path,
    )
    assert made.returncode == 0, made.stdout + made.stderr
    whl = Path(made.stdout.strip().splitlines()[-1])
    import zipfile

    names = zipfile.ZipFile(whl).namelist()
    info = json.loads(zipfile.ZipFile(whl).read("boresight/_kernels/info.json"))
    assert (
        info["targets"] == ["generic"] and info["commands"] == ["locate"] and info["kernels"] >= 5
    ), info
    assert sum(n.endswith(".nbc") for n in names) == info["kernels"]
    assert not Path(kc.SHIPPED).exists()  # the source tree is left as it was

    # a fresh venv: the wheel installed alone, its dependencies seen from this one
    venv = tmp_path / "venv"
    py = kc.fresh_venv(venv, whl)

    frames = tmp_path / "one.csv"
    frames.write_text(ROW)
    args = ["locate", "--sensor", str(SENSOR), "--frames", str(frames), "--height", "1500"]
    # this CPU's target on both sides (a NUMBA_CPU_NAME of the caller's would make the reference another's)
    host = {
        k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")
    }
    host["NUMBA_CACHE_DIR"] = str(tmp_path / "reference_cache")
    # the job taken as a large one, which runs the kernels (a one-row job runs numpy: tests/test_numba_lazy.py)
    host["BORESIGHT_SMALL_JOB_ROWS"] = "0"
    reference = _run([sys.executable, "-m", "boresight", *args], host, tmp_path)
    assert reference.returncode == 0, reference.stderr
    cache = tmp_path / "cache"
    fresh = {k: v for k, v in host.items() if k != "PYTHONPATH"}
    fresh["NUMBA_CACHE_DIR"] = str(cache)
    where = _run([str(py), "-c", "import boresight; print(boresight.__file__)"], fresh, tmp_path)
    assert where.stdout.strip().startswith(str(venv)), where.stdout + where.stderr

    def status():
        out = _run([str(py), "-m", "boresight._kernel_cache", "status"], fresh, tmp_path)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    before = status()
    assert before["target"] == "generic" and before["shipped_in_use"], before
    record = tmp_path / "record.jsonl"
    first = _run(
        [str(venv / "bin" / "boresight"), *args],
        dict(fresh, BORESIGHT_COMPILE_AHEAD_RECORD=str(record)),
        tmp_path,
    )
    assert first.returncode == 0, first.stderr
    assert not record.exists() or record.read_text() == "", record.read_text()  # nothing compiled
    _same_points(first.stdout, reference.stdout)

    deadline = time.monotonic() + 600
    while not status()["host_kernels_compiled"]:  # the background compile for this CPU
        assert time.monotonic() < deadline, status()
        time.sleep(1.0)
    after = status()
    assert after["target"] == "this CPU", after
    second = _run(
        [str(venv / "bin" / "boresight"), *args],
        dict(fresh, BORESIGHT_COMPILE_AHEAD_RECORD=str(record)),
        tmp_path,
    )
    assert second.returncode == 0, second.stderr
    assert not record.exists() or record.read_text() == "", record.read_text()
    assert second.stdout == reference.stdout  # this CPU's code, as the source tree's


def _same_points(a: str, b: str) -> None:
    """Two `locate` outputs: the same rows and columns, the positions within 1 mm (another CPU target changes
    the last bits: FMA contraction, vector width)."""
    import io

    import pandas as pd

    x, y = pd.read_csv(io.StringIO(a)), pd.read_csv(io.StringIO(b))
    assert list(x.columns) == list(y.columns) and len(x) == len(y)
    for col in x.columns:
        if x[col].dtype.kind == "f":
            tol = 1e-8 if col.endswith("_deg") else 1e-3  # 1e-8 degrees ≈ 1 mm
            assert (abs(x[col] - y[col]) <= tol).all(), col
        else:
            assert (x[col] == y[col]).all(), col
