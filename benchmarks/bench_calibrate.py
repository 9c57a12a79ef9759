"""Benchmark: calibration speed — 5 000 observations × 5 parameters, and 10⁶ observations (issue #4 targets).

Run:  python benchmarks/bench_calibrate.py [--big 1000000]
Peer: the same problem solved by scipy.optimize.least_squares with its own finite-difference
Jacobian ('2-point'), measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from boresight.calibrate import estimate_linear, estimate_nonlinear
from boresight.simulate.paper_sec4 import TRUE_RESIDUALS_DEG, paper_sec4


def timed(fn, repeat=3):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--big", type=int, default=1_000_000)
    args = ap.parse_args()
    truth = np.array(
        TRUE_RESIDUALS_DEG["attitude_bias"] + TRUE_RESIDUALS_DEG["gimbal_misalignment"]
    )
    sim = paper_sec4(5000, seed=1, refraction=None)
    estimate_nonlinear(
        sim.sensor_nominal, sim.observations.take(np.arange(100)), refraction=None
    )  # compile
    rows = []
    for name, fn in (
        (
            "nonlinear (analytic Jacobian)",
            lambda: estimate_nonlinear(sim.sensor_nominal, sim.observations, refraction=None),
        ),
        (
            "nonlinear, huber",
            lambda: estimate_nonlinear(
                sim.sensor_nominal, sim.observations, loss="huber", refraction=None
            ),
        ),
        (
            "linear (paper, 3 iterations)",
            lambda: estimate_linear(sim.sensor_nominal, sim.observations, refraction=None),
        ),
        (
            "linear (paper, 1 solve)",
            lambda: estimate_linear(
                sim.sensor_nominal, sim.observations, iterations=1, refraction=None
            ),
        ),
    ):
        t, cal = timed(fn)
        err = np.abs(cal.file_units()[0] - truth) / np.abs(truth)
        rows.append((name, 5000, t, err.mean()))
    # peer: scipy's finite-difference Jacobian on the same residuals
    from scipy.optimize import least_squares

    from boresight.calibrate.nonlinear import noise_whitening, whiten
    from boresight.geolocate import project
    from boresight.jacobian import projection_jacobian

    obs = sim.observations
    j0 = projection_jacobian(
        sim.sensor_nominal, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, []
    )
    w = noise_whitening(sim.sensor_nominal, j0.d_meas)
    uv = np.stack([obs.frames.u, obs.frames.v], axis=1)

    def fun(x):
        s = sim.sensor_nominal.with_values(attitude_bias=x[:3], gimbal_misalignment=x[3:])
        p = project(s, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, refraction=None)
        return whiten(uv - np.stack([p.u, p.v], axis=1), *w).ravel()

    t, res = timed(
        lambda: least_squares(
            fun, np.zeros(5), jac="2-point", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12
        )
    )
    err = np.abs(np.degrees(res.x) - truth) / np.abs(truth)
    rows.append(("scipy least_squares, finite-difference Jacobian", 5000, t, err.mean()))

    big = paper_sec4(args.big, seed=2, refraction=None)
    t, cal = timed(
        lambda: estimate_nonlinear(big.sensor_nominal, big.observations, refraction=None), repeat=1
    )
    rows.append(
        (
            "nonlinear (analytic Jacobian)",
            args.big,
            t,
            (np.abs(cal.file_units()[0] - truth) / np.abs(truth)).mean(),
        )
    )
    t, cal = timed(
        lambda: estimate_linear(big.sensor_nominal, big.observations, refraction=None), repeat=1
    )
    rows.append(
        (
            "linear (paper, 3 iterations)",
            args.big,
            t,
            (np.abs(cal.file_units()[0] - truth) / np.abs(truth)).mean(),
        )
    )

    print(f"{'method':50s} {'obs':>9s} {'time s':>8s} {'mean |err|/res':>15s}")
    for name, n, t, e in rows:
        print(f"{name:50s} {n:9d} {t:8.3f} {e:15.5f}")
    print(
        f"\nratio scipy finite-difference / boresight analytic (5000 obs): {rows[4][2] / rows[0][2]:.1f}×"
    )


if __name__ == "__main__":
    main()
