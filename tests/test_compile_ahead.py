"""A first run's compiling on a second core (boresight._compile_ahead): the recorded lists are current, the helper
and the command never compile the same kernel, the results are the command's own, a warm run starts no helper."""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path
import pickle
import subprocess
import sys

import pytest

from boresight import _compile_ahead as ca

SENSOR = Path(__file__).parent / "data" / "sensor_rp.toml"
ROW = (
    "frame_id,lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
    "F1,34.0,108.0,8000.0,90.0,0.0,0.0,70.0,0.0,960.0,540.0\n"
    "F2,34.0,108.0,8000.0,90.0,0.0,0.0,72.0,1.0,100.0,900.0\n"
)


def _manifest():
    return json.loads(Path(ca.MANIFEST).read_text())


def test_every_listed_kernel_is_a_boresight_kernel_with_its_recorded_types():
    import numba

    m = _manifest()
    assert m["numba"] == numba.__version__, "re-record: python -m boresight._compile_ahead record"
    assert set(m["commands"]) >= {"demo", "locate", "locate --dem", "locate --dem --uncertainty"}
    for key, entries in m["commands"].items():
        assert entries or key == "sample", key
        for e in entries:
            disp = ca._resolve(e["function"], e["build"])
            args = pickle.loads(base64.b64decode(e["args"]))
            assert ", ".join(str(a) for a in args) == e["types"]
            assert hasattr(disp, "compile"), e["function"]


def test_key_is_the_command_and_the_options_that_change_its_kernels():
    assert ca.key_of("locate", ["--sensor", "s", "--height", "1500"]) == "locate"
    assert ca.key_of("locate", ["--uncertainty", "--dem=d.tif"]) == "locate --dem --uncertainty"
    assert ca.key_of("demo", ["-o", "out"]) == "demo"


def test_a_function_lock_is_held_by_one_holder_at_a_time(tmp_path, monkeypatch):
    monkeypatch.setitem(ca._state, "lock_dir", tmp_path)

    class Disp:
        class py_func:
            __module__ = "m"
            __qualname__ = "f"

    with ca._function_lock(Disp) as first:
        assert first
        with ca._function_lock(
            Disp, blocking=False
        ) as second:  # another open file: as another process
            assert second is False
    with ca._function_lock(Disp, blocking=False) as third:
        assert third


def _run(args, env, cwd):
    return subprocess.run(
        [sys.executable, "-m", "boresight", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        check=True,
        timeout=300,
    )


def test_locate_first_run_compiles_each_kernel_once_on_two_processes_with_the_same_output(tmp_path):
    """`locate --height` with an empty kernel cache, its job taken as a large one (numba): the command and its helper compile each of the
    recorded kernels once between them (never the same one twice), the helper at least one, and the output is
    the warm run's to the byte; the next run compiles nothing and starts no helper.  The recorded list is the
    one a cold run compiles now (in order)."""
    frames = tmp_path / "one.csv"
    frames.write_text(ROW)
    args = ["locate", "--sensor", str(SENSOR), "--frames", str(frames), "--height", "1500"]
    # a job large enough for numba (a one-row job runs numpy and compiles nothing: tests/test_numba_lazy.py)
    big = {ca.SMALL_JOB_ENV: "0"}
    warm = _run(args, dict(os.environ, BORESIGHT_COMPILE_AHEAD="0", **big), tmp_path).stdout
    cache = tmp_path / "cache"
    log = tmp_path / "log.txt"
    record = tmp_path / "record.jsonl"
    env = dict(
        os.environ,
        NUMBA_CACHE_DIR=str(cache),
        BORESIGHT_COMPILE_AHEAD="1",
        BORESIGHT_COMPILE_AHEAD_LOG=str(log),
        **big,
    )
    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: no helper is started")
    first = _run(args, env, tmp_path).stdout
    assert first == warm
    lines = log.read_text().splitlines()
    helper = [x.split()[2] for x in lines if x.startswith("helper compiled")]
    command = [x.split()[2] for x in lines if x.startswith("command compiled")]
    assert helper, lines
    both = [*helper, *command]
    assert len(both) == len(set(both)), lines
    log.unlink()
    second = _run(args, dict(env, BORESIGHT_COMPILE_AHEAD_RECORD=str(record)), tmp_path).stdout
    assert second == warm
    assert not record.exists() or record.read_text() == ""  # nothing compiled
    assert not log.exists() or " compiled " not in log.read_text()
    # the list is what a cold run compiles, in order
    cold = tmp_path / "cold"
    _run(
        args,
        dict(
            os.environ,
            NUMBA_CACHE_DIR=str(cold),
            BORESIGHT_COMPILE_AHEAD="0",
            BORESIGHT_COMPILE_AHEAD_RECORD=str(record),
            **big,
        ),
        tmp_path,
    )
    got = [
        (e["function"], e["build"], e["types"])
        for e in map(json.loads, record.read_text().splitlines())
    ]
    want = [(e["function"], e["build"], e["types"]) for e in _manifest()["commands"]["locate"]]
    assert got == want
