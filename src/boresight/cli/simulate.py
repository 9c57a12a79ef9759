"""``boresight simulate``: reference scenarios (MODEL.md §11)."""

from __future__ import annotations

import json
import math
from pathlib import Path
import time

import click
import numpy as np
import pandas as pd

from boresight.calibrate import estimate_linear, estimate_nonlinear
from boresight.io import write_sensor
from boresight.simulate.paper_sec4 import (DEFAULT_NOISE, GCP_DEG, PAPER_ESTIMATES_DEG, PAPER_QUOTED_ERRORS_DEG,
                                           TRUE_RESIDUALS_DEG, paper_sec4)

_LABELS = ["δy (attitude-bias yaw)", "δp (attitude-bias pitch)", "δr (attitude-bias roll)",
           "δα (barrel axis)", "δβ (mirror axis)"]


@click.group("simulate")
def command() -> None:
    """Run a reference scenario of MODEL.md §11."""


@command.command("paper-sec4")
@click.option("--n", "n_obs", type=click.IntRange(min=5), default=5000, show_default=True, help="Observations of the GCP.")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--blunders", type=click.FloatRange(0.0, 0.5), default=0.0, show_default=True,
              help="Fraction of observations replaced by 50 px blunders (wrong GCP).")
@click.option("--loss", type=click.Choice(["linear", "huber", "soft_l1"]), default="linear", show_default=True,
              help="Loss of the nonlinear estimator.")
@click.option("--json", "as_json", is_flag=True)
@click.option("-o", "--output-dir", type=click.Path(file_okay=False), default=None,
              help="Also write the nominal sensor file and the observations CSV (for `boresight calibrate`).")
def paper_sec4_command(n_obs, seed, blunders, loss, as_json, output_dir):
    """The paper's §4: one GCP imaged N times; recover the five residuals with both estimators."""
    t0 = time.perf_counter()
    sim = paper_sec4(n_obs, seed=seed, blunder_fraction=blunders)
    truth = np.array(TRUE_RESIDUALS_DEG["attitude_bias"] + TRUE_RESIDUALS_DEG["gimbal_misalignment"])
    results = {}
    for name, fn in (("nonlinear", lambda: estimate_nonlinear(sim.sensor_nominal, sim.observations, loss=loss)),
                     ("linear", lambda: estimate_linear(sim.sensor_nominal, sim.observations))):
        t = time.perf_counter()
        cal = fn()
        est, sig, _ = cal.file_units()
        results[name] = dict(cal=cal, est=est, sig=sig, seconds=time.perf_counter() - t)
    elapsed = time.perf_counter() - t0
    nz = DEFAULT_NOISE
    noise_text = (f"attitude {math.degrees(nz.attitude_rad[0]):.4f}°, gimbal {math.degrees(nz.gimbal_rad[0]):.4f}°, "
                  f"pixel {nz.pixel_px} px, position {nz.position_m[0]} m (1σ)")
    if as_json:
        out = {"scenario": "paper-sec4", "n": n_obs, "seed": seed, "gcp_deg_m": list(GCP_DEG), "noise": noise_text,
               "blunder_fraction": blunders, "truth_deg": truth.tolist(), "paper_estimates_deg": PAPER_ESTIMATES_DEG,
               "paper_quoted_errors_deg": PAPER_QUOTED_ERRORS_DEG}
        for name, r in results.items():
            err = r["est"] - truth
            out[name] = {"estimate_deg": r["est"].tolist(), "sigma_deg": r["sig"].tolist(), "error_deg": err.tolist(),
                         "error_over_residual": (np.abs(err) / np.abs(truth)).tolist(),
                         "mean_error_over_residual": float(np.mean(np.abs(err) / np.abs(truth))),
                         "chi2_reduced": r["cal"].fit.chi2_reduced, "outliers": int(r["cal"].fit.outlier.sum()),
                         "blunders_flagged": int((r["cal"].fit.outlier & sim.blunder).sum()),
                         "seconds": r["seconds"], "warnings": r["cal"].warnings}
        click.echo(json.dumps(out, indent=1))
    else:
        click.echo(f"paper-sec4 — GCP {GCP_DEG[0]}° N, {GCP_DEG[1]}° E, {GCP_DEG[2]} m; {n_obs} observations from "
                   f"25–40 km, 8–10 km altitude, all headings (seed {seed})")
        click.echo(f"noise: {noise_text}" + (f"; {blunders:.0%} blunders of 50 px" if blunders else ""))
        for name, r in results.items():
            cal = r["cal"]
            err = r["est"] - truth
            click.echo(f"\n{name} estimator ({'loss ' + cal.loss + ', ' if name == 'nonlinear' else ''}"
                       f"{r['seconds']:.2f} s, reduced χ² {cal.fit.chi2_reduced:.3f}, outliers {int(cal.fit.outlier.sum())}"
                       + (f", of them blunders {int((cal.fit.outlier & sim.blunder).sum())}/{int(sim.blunder.sum())}"
                          if blunders else "") + ")")
            click.echo(f"{'residual (deg)':26s} {'truth':>9s} {'estimate':>10s} {'error':>10s} {'1σ':>9s} "
                       f"{'|err|/res':>9s} {'paper est.':>10s} {'paper err.':>10s}")
            for k in range(5):
                click.echo(f"{_LABELS[k]:26s} {truth[k]:9.4f} {r['est'][k]:10.5f} {err[k]:10.5f} {r['sig'][k]:9.5f} "
                           f"{abs(err[k]) / abs(truth[k]):9.4f} {PAPER_ESTIMATES_DEG[k]:10.4f} {PAPER_QUOTED_ERRORS_DEG[k]:10.4f}")
            click.echo(f"mean |error| / |residual| = {np.mean(np.abs(err) / np.abs(truth)):.4f}   (paper: ≈ 1/10)")
            for w in cal.warnings:
                click.echo(f"warning: {w}")
        click.echo(f"\n(total {elapsed:.1f} s)")
    if output_dir:
        out_dir = Path(output_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_sensor(sim.sensor_nominal, out_dir / "sensor_nominal.toml")
        write_sensor(sim.sensor_true, out_dir / "sensor_true.toml")
        f = sim.observations.frames
        d = np.degrees
        pd.DataFrame({"lat_deg": np.round(d(f.lat), 10), "lon_deg": np.round(d(f.lon), 10), "h_m": np.round(f.h, 4),
                      "yaw_deg": np.round(d(f.yaw), 9), "pitch_deg": np.round(d(f.pitch), 9),
                      "roll_deg": np.round(d(f.roll), 9), "alpha_deg": np.round(d(f.gimbal[:, 0]), 9),
                      "beta_deg": np.round(d(f.gimbal[:, 1]), 9), "u_px": np.round(f.u, 5), "v_px": np.round(f.v, 5),
                      "gcp_lat_deg": GCP_DEG[0], "gcp_lon_deg": GCP_DEG[1], "gcp_h_m": GCP_DEG[2],
                      "blunder": sim.blunder.astype(int)}).to_csv(out_dir / "observations.csv", index=False,
                                                                  lineterminator="\n")
        if not as_json:
            click.echo(f"wrote {out_dir / 'sensor_nominal.toml'}, {out_dir / 'sensor_true.toml'}, "
                       f"{out_dir / 'observations.csv'}")
