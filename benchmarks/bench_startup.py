"""Benchmark: how long the command line takes before it does any work — `boresight --help`, every subcommand's
`--help` (goal ≤ 0.3 s each, issue 22), and a warm one-row `locate` (issue 26 goal ≤ 0.6 s).  With ``--first``
also the first runs (issue 26 goals: `boresight demo` ≤ 15 s, a one-row `locate` ≤ 5 s): each in a fresh process
with an empty kernel cache of its own (``NUMBA_CACHE_DIR`` a new directory), so every kernel it uses compiles —
what a fresh install does, less compiling the package's Python bytecode (≈ 1 s; README command 1 measures that).
A first run compiles on two cores (the helper of ``boresight._compile_ahead``); ``--no-helper`` measures it on one.

With ``--wheel`` (issue 45 goal 4): the release wheel built as a release is (``python -m boresight._kernel_cache
wheel``: the kernels compiled for x86-64-v3 and generic inside it), installed in a fresh venv that sees this one's
dependencies, and its first runs each with an empty kernel cache — a one-row `locate` (goal ≤ 3 s), the demo (goal
≤ 10 s) — then, once the background compile for this CPU is done, the warm one-row `locate` (goal ≤ 0.6 s).

A one-row job runs numpy and never loads numba (``boresight._numba.for_job``); each one-row `locate` is also timed
as a large job (``BORESIGHT_SMALL_JOB_ROWS=0``), which runs the compiled kernels — the shipped ones on a first run
from the wheel.

Each figure is the median of --repeat fresh processes (`python -m boresight …`), wall clock.

Run:  python benchmarks/bench_startup.py [--repeat 5] [--first [--no-helper]] [--wheel [WHEEL]]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

SENSOR = Path(__file__).resolve().parents[1] / "tests" / "data" / "sensor_rp.toml"
ROW = (
    "frame_id,lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
    "F1,34.0,108.0,8000.0,90.0,0.0,0.0,70.0,0.0,960.0,540.0\n"
)


def timed(args: list[str], repeat: int, stdin: str | None = None, env=None, cwd=None) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "boresight", *args],
            input=stdin,
            capture_output=True,
            text=True,
            check=True,
            env=env,
            cwd=cwd,
        )
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument(
        "--first", action="store_true", help="also the first runs, each with an empty kernel cache"
    )
    ap.add_argument(
        "--no-helper",
        action="store_true",
        help="first runs without the helper process that compiles on a second core",
    )
    ap.add_argument(
        "--wheel",
        nargs="?",
        const="build",
        help="the first runs from a release wheel (built here when no path is given)",
    )
    a = ap.parse_args()
    if a.wheel:
        return from_wheel(a.wheel, a.repeat)
    from boresight.cli import COMMANDS

    rows = [("boresight --help", timed(["--help"], a.repeat))]
    for name in sorted(COMMANDS):
        rows.append((f"boresight {name} --help", timed([name, "--help"], a.repeat)))
    with tempfile.TemporaryDirectory() as tmp:
        frames = Path(tmp) / "one.csv"
        frames.write_text(ROW)
        args = ["locate", "--sensor", str(SENSOR), "--frames", str(frames), "--height", "1500"]
        big = dict(
            os.environ, BORESIGHT_SMALL_JOB_ROWS="0"
        )  # the job taken as a large one: the kernels
        timed(args, 1, env=big)  # compile/cache the kernels first: the figure is the warm one
        rows.append(("boresight locate (1 row, warm)", timed(args, a.repeat)))
        rows.append(
            ("boresight locate (1 row as a large job, warm)", timed(args, a.repeat, env=big))
        )
        if a.first:
            large = _large_jobs(Path(tmp))
            for label, cmd in (
                ("boresight locate (1 row, first run)", args),
                ("boresight demo (first run)", ["demo", "-o", str(Path(tmp) / "demo")]),
                *large,
            ):
                cache = tempfile.mkdtemp(dir=tmp)
                env = dict(os.environ, NUMBA_CACHE_DIR=cache)
                if a.no_helper:
                    env["BORESIGHT_COMPILE_AHEAD"] = "0"
                rows.append((label, timed(cmd, 1, env=env, cwd=tmp)))
    width = max(len(r[0]) for r in rows)
    print(f"{'command':{width}s}  median s ({a.repeat} runs)")
    for label, s in rows:
        print(f"{label:{width}s}  {s:.3f}")
    worst = max(s for label, s in rows if label.endswith("--help"))
    print(f"slowest --help: {worst:.3f} s (goal ≤ 0.3 s)")


def _large_jobs(tmp: Path) -> list:
    """First runs of jobs large enough (≥ 32 768 rays) for the kernels' threaded builds, refraction on: `locate --dem`
    and `project` on the sample's frames repeated (a threaded build that took minutes to compile hid there, seen by
    no warm figure: docs/performance.md, session 28)."""
    sample = tmp / "sample"
    subprocess.run(
        [sys.executable, "-m", "boresight", "sample", str(sample)], capture_output=True, check=True
    )
    lines = (sample / "frames.csv").read_text().splitlines()
    many = tmp / "frames_40k.csv"
    many.write_text("\n".join([lines[0], *(lines[1:] * 160)]) + "\n")  # 40 000 rows
    # 700 frames of their own ids (the sample's 50, 14 times; a frame's pose is its id's) × 50 points: 35 000
    frames3 = tmp / "frames_700.csv"
    frames3.write_text(
        "\n".join(
            [
                lines[0],
                *(
                    f"{x.split(',', 1)[0]}-{k}," + x.split(",", 1)[1]
                    for k in range(14)
                    for x in lines[1:]
                ),
            ]
        )
        + "\n"
    )
    points = (
        (sample / "points.csv").read_text().splitlines()
    )  # without frame_id: every point into every frame
    every = tmp / "points_every.csv"
    every.write_text(
        "\n".join(line.split(",", 1)[1] for line in points) + "\n"
    )  # 50 × 750 = 37 500
    sensor = str(sample / "sensor.toml")
    return [
        (
            "boresight locate --dem, 40 000 rays (first run)",
            ["locate", "--sensor", sensor, "--frames", str(many), "--dem", str(sample / "dem.tif"),
             "--dem-datum", "egm96", "-o", str(tmp / "located.csv")],
        ),
        (
            "boresight project, 35 000 points (first run)",
            ["project", "--sensor", sensor, "--frames", str(frames3), "--points", str(every),
             "-o", str(tmp / "projected.csv")],
        ),
    ]  # fmt: skip


def from_wheel(whl: str, repeat: int) -> None:
    """The first runs of a release wheel in a fresh venv (see the module's doc)."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        if whl == "build":
            t = time.perf_counter()
            out = subprocess.run(
                [sys.executable, "-m", "boresight._kernel_cache", "wheel", "-w", f"{tmp}/dist"],
                capture_output=True,
                text=True,
                check=True,
            )
            whl = out.stdout.strip().splitlines()[-1]
            print(
                f"wheel built in {time.perf_counter() - t:.1f} s: {Path(whl).name}, {Path(whl).stat().st_size / 2**20:.1f} MiB"
            )
        from boresight._kernel_cache import fresh_venv

        venv = Path(tmp) / "venv"
        py = fresh_venv(venv, whl)
        frames = Path(tmp) / "one.csv"
        frames.write_text(ROW)
        locate = ["locate", "--sensor", str(SENSOR), "--frames", str(frames), "--height", "1500"]
        base = {
            k: v
            for k, v in os.environ.items()
            if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "PYTHONPATH")
        }

        def run(args, cache, **env):
            t = time.perf_counter()
            subprocess.run(
                [str(venv / "bin" / "boresight"), *args],
                capture_output=True,
                check=True,
                env=dict(base, NUMBA_CACHE_DIR=cache, **env),
                cwd=tmp,
            )
            return time.perf_counter() - t

        def status(cache):
            out = subprocess.run(
                [str(py), "-m", "boresight._kernel_cache", "status"],
                capture_output=True,
                text=True,
                check=True,
                env=dict(base, NUMBA_CACHE_DIR=cache),
            )
            return json.loads(out.stdout)

        # a one-row job runs numpy and never loads numba (boresight._numba.for_job); taken as a large job
        # (BORESIGHT_SMALL_JOB_ROWS=0) it runs the kernels: the shipped ones on a first run
        big = {"BORESIGHT_SMALL_JOB_ROWS": "0"}
        rows = []
        for label, args, env in (
            ("locate, 1 row, first run (goal ≤ 3 s)", locate, {}),
            ("locate, 1 row as a large job (the kernels), first run", locate, big),
            ("demo, first run (goal ≤ 10 s)", ["demo", "-o", f"{tmp}/demo"], {}),
        ):
            times = []
            for _ in range(repeat):
                cache = tempfile.mkdtemp(dir=tmp)
                times.append(
                    run(args, cache, BORESIGHT_KERNELS="shipped", **env)
                )  # no background job beside the next
            rows.append((label, times))
        cache = tempfile.mkdtemp(dir=tmp)
        target = status(cache)["target"]
        run(locate, cache, **big)  # loads numba: starts the background compile for this CPU
        t = time.perf_counter()
        while not status(cache)["host_kernels_compiled"]:
            time.sleep(1.0)
        rows.append(
            ("the background compile for this CPU, after the first run", [time.perf_counter() - t])
        )
        rows.append(
            ("locate, 1 row, warm (goal ≤ 0.6 s)", [run(locate, cache) for _ in range(repeat)])
        )
        rows.append(
            (
                "locate, 1 row as a large job, warm, this CPU's kernels",
                [run(locate, cache, **big) for _ in range(repeat)],
            )
        )
        width = max(len(r[0]) for r in rows)
        print(f"first runs from the wheel, the shipped target on this CPU: {target}")
        for label, times in rows:
            print(
                f"{label:{width}s}  median {statistics.median(times):.2f} s  ({', '.join(f'{x:.2f}' for x in times)})"
            )


if __name__ == "__main__":
    main()
