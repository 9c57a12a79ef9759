"""``boresight demo``: a worked example on built-in data — what each correction is worth at long range."""

from __future__ import annotations

import json
import math
from pathlib import Path
import time

import click
import numpy as np
import pandas as pd

from boresight.io import write_sensor
from boresight.simulate import correction_table, oblique_scenario
from boresight.simulate.oblique import DEMO_ERRORS_FILE_UNITS


@click.command("demo")
@click.option("-n", "n_targets", type=click.IntRange(min=10), default=400, show_default=True, help="Observations to simulate.")
@click.option("--seed", type=int, default=2026, show_default=True)
@click.option("-o", "--output-dir", type=click.Path(file_okay=False), default=None,
              help="Also write the sample data here (sensor files, frames CSV with the truth) to try `boresight locate` on.")
@click.option("--json", "as_json", is_flag=True, help="Print the table as JSON.")
def command(n_targets, seed, output_dir, as_json):
    """Simulate a long-range oblique flight and show what each correction is worth.

    An aircraft at 8–10 km images targets 25–60 km away, 70–85° off nadir,
    with a roll-pitch camera carrying a stated budget of installation
    errors.  Every target is located with the corrections applied stage by
    stage, as in the paper's Fig. 6.  Fully offline; runs in about a second.
    """
    t0 = time.perf_counter()
    scenario = oblique_scenario(n_targets, seed=seed)
    rows = correction_table(scenario)
    elapsed = time.perf_counter() - t0
    if as_json:
        click.echo(json.dumps({"n": n_targets, "seed": seed, "errors_file_units": DEMO_ERRORS_FILE_UNITS,
                               "rows": [{"correction": label, **s.as_dict()} for label, s in rows]}, indent=2))
    else:
        tilt = np.degrees(scenario.tilt)
        rng_km = scenario.slant_range / 1e3
        click.echo(f"boresight demo — {n_targets} targets, slant range {rng_km.min():.0f}–{rng_km.max():.0f} km, "
                   f"tilt {tilt.min():.0f}–{tilt.max():.0f}° off nadir, aircraft at 8–10 km (seed {seed})")
        click.echo("installation errors: " + "; ".join(f"{k} {v}" for k, v in DEMO_ERRORS_FILE_UNITS.items()))
        n = scenario.sensor_true.noise
        click.echo(f"measurement noise (1σ): position {list(n.position_m)} m, attitude "
                   f"{[round(math.degrees(x), 4) for x in n.attitude_rad]}°, gimbal "
                   f"{[round(math.degrees(x), 4) for x in n.gimbal_rad]}°, pixel {n.pixel_px} px")
        click.echo("")
        click.echo(f"{'horizontal error (m)':46s} {'max':>8s} {'min':>8s} {'CEP':>8s} {'mean':>8s} {'CE90':>8s}")
        for label, s in rows:
            click.echo(f"{label:46s} {s.max:8.1f} {s.min:8.1f} {s.cep:8.1f} {s.mean:8.1f} {s.ce90:8.1f}")
        click.echo("")
        click.echo(f"(paper, real flight: 401 → 231 → 160 → 97.5 m mean; computed in {elapsed:.2f} s)")
    if output_dir:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_sensor(scenario.sensor_true, out / "sensor_calibrated.toml")
        write_sensor(scenario.sensor_nominal, out / "sensor_nominal.toml")
        f = scenario.frames
        d = np.degrees
        table = pd.DataFrame({
            "frame_id": [f"F{i:04d}" for i in range(len(f))],
            "lat_deg": np.round(d(f.lat), 10), "lon_deg": np.round(d(f.lon), 10), "h_m": np.round(f.h, 4),
            "yaw_deg": np.round(d(f.yaw), 8), "pitch_deg": np.round(d(f.pitch), 8), "roll_deg": np.round(d(f.roll), 8),
            "alpha_deg": np.round(d(f.gimbal[:, 0]), 8), "beta_deg": np.round(d(f.gimbal[:, 1]), 8),
            "u_px": np.round(f.u, 4), "v_px": np.round(f.v, 4),
            "true_lat_deg": np.round(d(scenario.lat), 10), "true_lon_deg": np.round(d(scenario.lon), 10),
            "true_h_m": np.round(scenario.h, 4),
        })
        table.to_csv(out / "frames.csv", index=False, lineterminator="\n")
        points = pd.DataFrame({"frame_id": table.frame_id, "target_lat_deg": table.true_lat_deg,
                               "target_lon_deg": table.true_lon_deg, "target_h_m": table.true_h_m})
        points.to_csv(out / "points.csv", index=False, lineterminator="\n")
        click.echo(f"\nwrote {out / 'sensor_calibrated.toml'}, {out / 'sensor_nominal.toml'}, {out / 'frames.csv'}, "
                   f"{out / 'points.csv'}")
        click.echo(f"try: boresight locate --sensor {out / 'sensor_calibrated.toml'} --frames {out / 'frames.csv'} "
                   f"--height-from true_h_m -o {out / 'located.csv'}")
