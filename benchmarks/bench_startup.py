"""Benchmark: how long the command line takes before it does any work — `boresight --help`, every subcommand's
`--help` (goal ≤ 0.3 s each, issue 22), and a warm one-row `locate` (issue 26 goal ≤ 0.6 s).  With ``--first``
also the first runs (issue 26 goals: `boresight demo` ≤ 15 s, a one-row `locate` ≤ 5 s): each in a fresh process
with an empty kernel cache of its own (``NUMBA_CACHE_DIR`` a new directory), so every kernel it uses compiles —
what a fresh install does, less compiling the package's Python bytecode (≈ 1 s; README command 1 measures that).
A first run compiles on two cores (the helper of ``boresight._compile_ahead``); ``--no-helper`` measures it on one.

Each figure is the median of --repeat fresh processes (`python -m boresight …`), wall clock.

Run:  python benchmarks/bench_startup.py [--repeat 5] [--first [--no-helper]]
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
    a = ap.parse_args()
    from boresight.cli import COMMANDS

    rows = [("boresight --help", timed(["--help"], a.repeat))]
    for name in sorted(COMMANDS):
        rows.append((f"boresight {name} --help", timed([name, "--help"], a.repeat)))
    with tempfile.TemporaryDirectory() as tmp:
        frames = Path(tmp) / "one.csv"
        frames.write_text(ROW)
        args = ["locate", "--sensor", str(SENSOR), "--frames", str(frames), "--height", "1500"]
        timed(args, 1)  # compile/cache the kernels first: the figure is the warm one
        rows.append(("boresight locate (1 row, warm)", timed(args, a.repeat)))
        if a.first:
            for label, cmd in (
                ("boresight locate (1 row, first run)", args),
                ("boresight demo (first run)", ["demo", "-o", str(Path(tmp) / "demo")]),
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


if __name__ == "__main__":
    main()
