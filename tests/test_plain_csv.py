"""A small plain CSV file located without pandas (boresight.io.plain_csv, issue 45 goal 4): the same bytes as the full
way for every file it takes, the full way for every file it does not, and a one-row `locate` that never imports
pandas, Arrow or numba."""

from __future__ import annotations

import io
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from tests._factories import CLI_REPORTING_IMPORTS, imported

from boresight.io.csv_blocks import read_csv_chunks
from boresight.io.plain_csv import PLAIN_MAX_BYTES, number_text, read_head, read_plain
from boresight.io.sensor_toml import read_sensor
from boresight.io.targets_csv import write_table
from boresight.pipeline.locate import LocateJob, locate_chunk, locate_plain
from boresight.pipeline.surface import surface_from
from boresight.sensor import SensorModel
from boresight.simulate.oblique import demo_camera

REPO = Path(__file__).resolve().parents[1]
SENSOR = REPO / "tests" / "data" / "sensor_rp.toml"


def test_number_text_writes_what_arrows_cast_writes():
    """10⁶ values: located degrees (1e-10), metres (1e-4), any magnitude and the edges of the notations."""
    rng = np.random.default_rng(45)
    n = 200_000
    sign = rng.choice([-1.0, 1.0], n)
    values = np.concatenate(
        [
            np.round(rng.uniform(-180, 180, n), 10),
            np.round(rng.uniform(0, 3e5, n), 4),
            np.round(10 ** rng.uniform(-12, 8, n) * sign, 10),
            np.round(10 ** rng.uniform(-8, 12, n), 4),
            10 ** rng.uniform(-300, 300, n) * sign,
            [
                1e-7,
                1e-6,
                9.99999e-7,
                1e9,
                9999999999.0,
                1e10,
                1e15,
                1e16,
                1e21,
                5e-324,
                1.7976931348623157e308,
            ],
            [0.0, 1500.0, -12000.0, 1e7, np.inf, -np.inf],
        ]
    )
    arrow = pc.cast(pa.array(values), pa.string()).to_pylist()
    ours = [number_text(x) for x in values.tolist()]
    assert ours == arrow
    assert number_text(float("nan")) == ""


@pytest.mark.parametrize(
    "data",
    [
        b'a,b\n"1",2\n',  # a quote
        b"a,b\r\n1,2\r\n",  # CRLF
        b"a,b\n1, 2\n",  # a space after a comma (pandas' skipinitialspace)
        b"a,b\n 1,2\n",  # a line starting with a space
        b"\xef\xbb\xbfa,b\n1,2\n",  # a byte order mark
        b"a,b\n1,2\n\n3,4\n",  # a blank line (skipped by pandas)
        b"a,b\n1\n",  # a short row (pandas fills it)
        b"a,b\n1,2,3\n",  # a long row (an error)
        b"a,a\n1,2\n",  # a name twice
        b"a,\n1,2\n",  # an empty name
        b"a,b\n1,\xff\n",  # not UTF-8
        b"a,b\n1,\xef\xbf\xbd\n",  # U+FFFD itself
        b"",  # empty
        b"a" * (PLAIN_MAX_BYTES + 1),  # too large
    ],
)
def test_a_file_that_is_not_plain_is_left_to_the_full_reader(data):
    assert read_plain(data) is None


def test_read_head_hands_on_every_byte():
    for size, limit in ((10, 100), (5000, 100), (101, 100), (100, 100)):
        data = bytes(range(256)) * (size // 256 + 1)
        data = data[:size]
        head, stream = read_head(io.BytesIO(data), limit)
        assert head == (data if size <= limit else None)
        assert stream.read() == data


def _random_frames(rng, gimbal: str, k: int) -> tuple[str, dict]:
    """A plain frames file of *k* rows (columns in a random order, an id and a note, numbers written in several
    ways) and the job's options."""
    n = int(rng.integers(1, 40))
    cols = {
        "lat_deg": rng.uniform(-80, 80, n),
        "lon_deg": rng.uniform(-180, 359, n),
        "h_m": rng.uniform(200, 20_000, n),
    }
    if gimbal == "absolute":
        cols |= {
            "cam_yaw_deg": rng.uniform(-360, 360, n),
            "cam_pitch_deg": rng.uniform(-89, -5, n),
            "cam_roll_deg": rng.uniform(-10, 10, n),
        }
    else:
        cols |= {
            "yaw_deg": rng.uniform(-360, 360, n),
            "pitch_deg": rng.uniform(-5, 5, n),
            "roll_deg": rng.uniform(-5, 5, n),
        }
        if gimbal == "az-el":
            cols |= {"az_deg": rng.uniform(-180, 180, n), "el_deg": rng.uniform(-90, -5, n)}
        else:
            cols |= {"alpha_deg": rng.uniform(-85, 85, n), "beta_deg": rng.uniform(-30, 30, n)}
    w, h = 1920, 1080
    cols |= {"u_px": rng.uniform(-2 * w, 3 * w, n), "v_px": rng.uniform(-h, 2 * h, n)}
    if k % 3 == 0:
        cols["target_h_m"] = rng.uniform(-400, 3000, n)
    if k % 5 == 0:
        cols["hfov_deg"] = rng.uniform(1, 40, n)
    names = list(cols)
    order = rng.permutation(len(names))
    names = [names[i] for i in order]

    def text(x: float, j: int) -> str:
        form = (j + k) % 6
        if form == 0:
            return repr(float(x))
        if form == 1:
            return f"{x:.3f}"
        if form == 2:
            return f"{x:.6e}"
        if form == 3:
            return f"{x:+.4f}"
        if form == 4:
            return str(round(x))
        return f"{x:.2f}".rstrip("0")  # "12." too

    lines = ["frame_id," + ",".join(names) + ",note"]
    for i in range(n):
        cells = []
        for j, name in enumerate(names):
            if name == "hfov_deg" and i % 4 == 1:
                cells.append("")  # an optional value not given
            else:
                cells.append(text(cols[name][i], i + j))
        lines.append(f"F{k}-{i}," + ",".join(cells) + f",note {i}; x=y")
    return "\n".join(lines) + "\n", {"height_from": "target_h_m" in cols}


def _full_way(job, data: bytes) -> str:
    out = io.StringIO()
    header = True
    for table, first in read_csv_chunks(io.BytesIO(data), 100_000, "frames", job.header_check()):
        write_table(locate_chunk(job, table, first).table, out, header)
        header = False
    return out.getvalue()


def test_a_plain_file_gives_the_full_ways_bytes_over_random_files():
    """60 random files: the three gimbals, a height, each row's height, refraction on and off — rows off the
    image, above the horizon, behind the camera among them (empty cells)."""
    rng = np.random.default_rng(4501)
    sensors = {
        "roll-pitch": read_sensor(SENSOR),
        "az-el": SensorModel(camera=demo_camera(), gimbal_type="az-el"),
        "absolute": SensorModel(camera=demo_camera(), gimbal_type="absolute"),
    }
    statuses: set = set()
    taken = 0
    for k in range(60):
        gimbal = list(sensors)[k % 3]
        text, opts = _random_frames(rng, gimbal, k)
        surface = (
            surface_from(height_column="target_h_m")
            if opts["height_from"]
            else surface_from(height_m=float(rng.uniform(-300, 2500)))
        )
        job = LocateJob(sensors[gimbal], surface, "standard" if k % 2 else "none")
        data = text.encode()
        plain = read_plain(data)
        assert plain is not None
        got = locate_plain(job, plain)
        full = _full_way(job, data)
        if got is None:  # a row error somewhere: the full way's
            continue
        taken += 1
        assert got[0] == full, k
        assert got[1] == (["target_h_m"] if opts["height_from"] else []), k
        statuses |= {line.rsplit(",", 2)[-2] for line in full.splitlines()[1:]}
    assert taken == 60, taken  # measured: every file the plain way (none has a row error)
    assert {"ok", "no_intersection"} <= statuses


def _run(args, env_extra=None, stdin=None):
    env = {k: v for k, v in os.environ.items() if k != "BORESIGHT_SMALL_JOB_ROWS"}
    env |= {"BORESIGHT_COMPILE_AHEAD": "0"} | (env_extra or {})
    return subprocess.run(
        [sys.executable, "-c", CLI_REPORTING_IMPORTS, *map(str, args)],
        capture_output=True,
        input=stdin,
        env=env,
        timeout=300,
    )


ROW = (
    "frame_id,lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg,alpha_deg,beta_deg,u_px,v_px\n"
    "F1,34.0,108.0,8000.0,90.0,0.0,0.0,70.0,0.0,960.0,540.0\n"
)


def test_a_one_row_locate_imports_neither_pandas_nor_arrow_nor_numba_and_writes_the_full_ways_bytes(
    tmp_path,
):
    frames = tmp_path / "one.csv"
    frames.write_text(ROW)
    args = ["locate", "--sensor", SENSOR, "--frames", frames, "--height", "1500"]
    plain = _run(args)
    full = _run(args, {"BORESIGHT_PLAIN_CSV": "0"})
    assert plain.returncode == full.returncode == 0, plain.stderr
    assert imported(plain.stderr.decode()) == set()
    assert "pandas" in imported(full.stderr.decode())
    assert plain.stdout == full.stdout
    assert plain.stdout.decode().splitlines()[1].endswith(',ok,"us76(P0=1013.25 hPa, T0=288.15 K)"')
    # stdin, and a file written with -o: the same bytes
    piped = _run(["locate", "--sensor", SENSOR, "--height", "1500"], stdin=ROW.encode())
    assert piped.stdout == full.stdout and imported(piped.stderr.decode()) == set()
    out = tmp_path / "out.csv"
    written = _run([*args, "-o", out])
    assert written.returncode == 0 and out.read_bytes() == full.stdout


_HEADER = ROW.splitlines()[0]
CASES = {
    # a row error: the full way's message, naming the cell's text
    "row error": (
        ROW + "F2,abc,108.0,8000.0,90.0,0.0,0.0,70.0,0.0,960.0,540.0\n",
        ["--height", "1500"],
    ),
    # not plain (a quoted cell): the full way
    "quoted": (ROW.replace("F1,", '"F,1",'), ["--height", "1500"]),
    # the plain way, with an input column replaced by the located one where it stands (and said)
    "replaced": (
        _HEADER + ",target_h_m,note\n" + ROW.splitlines()[1] + ",1234.5,x\n",
        ["--height-from", "target_h_m"],
    ),
    # a --height-from column that is not there: the full way's message
    "no height column": (ROW, ["--height-from", "target_h_m"]),
    # the plain way, saying a warning once: radians where degrees are expected
    "radians": (
        _HEADER + "\nF1,0.59,1.88,8000.0,1.5,0.0,0.0,1.2,0.0,960.0,540.0\n",
        ["--height", "0"],
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_what_is_written_and_said_is_the_full_ways(tmp_path, case):
    text, options = CASES[case]
    frames = tmp_path / "f.csv"
    frames.write_text(text)
    args = ["locate", "--sensor", SENSOR, "--frames", frames, *options]
    ours, full = _run(args), _run(args, {"BORESIGHT_PLAIN_CSV": "0"})
    assert (
        ours.returncode == full.returncode == {"row error": 1, "no height column": 2}.get(case, 0)
    )
    assert ours.stdout == full.stdout
    said, full_said = (r.stderr.decode().strip().splitlines() for r in (ours, full))
    assert said[:-1] == full_said[:-1]  # the last line: what was imported
    assert ("pandas" in imported(ours.stderr.decode())) == (
        case in ("row error", "quoted", "no height column")
    )
    expected = {
        "row error": "row 2: lat_deg='abc'",
        "replaced": "input column(s) target_h_m replaced by the located values",
        "radians": "are these radians?",
        "no height column": "--height-from column 'target_h_m' not found; columns: frame_id, lat_deg,",
    }.get(case)
    if expected:
        assert sum(expected in line for line in said) == 1
    piped = _run(["locate", "--sensor", SENSOR, *options], stdin=text.encode())
    assert piped.stdout == full.stdout


def test_a_directory_of_parts_is_written_the_full_way(tmp_path):
    """-o DIR/ (one part a chunk, Parquet): never the plain way's one CSV text."""
    frames = tmp_path / "one.csv"
    frames.write_text(ROW)
    out = tmp_path / "parts"
    r = _run(
        ["locate", "--sensor", SENSOR, "--frames", frames, "--height", "1500", "-o", f"{out}/"]
    )
    assert r.returncode == 0, r.stderr
    assert [p.name for p in out.iterdir()] == ["part-00000.parquet"]
