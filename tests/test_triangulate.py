"""Multi-look triangulation (issue 15): coverage of its predicted uncertainty, agreement with a brute-force
minimiser, robustness to a wrong look, degenerate geometry, priors, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from tests._factories import look_cost, run

from boresight import status as st
from boresight.accuracy import position_errors
from boresight.simulate.multilook import compare, multilook_scenario
from boresight.triangulate import triangulate


@pytest.mark.slow
def test_monte_carlo_coverage_of_cep_ce90_le90():
    """2 000 targets (4 seeds × 500), 12 looks each: the predicted CEP / CE90 / LE90 hold 49.8 % / 90.2 % /
    90.0 % of the true errors (asserted 50 ± 3 % / 90 ± 3 %)."""
    inside = {"cep": [], "ce90": [], "le90": []}
    for seed in range(1, 5):
        sc = multilook_scenario(500, seed=seed)
        ids, tri = triangulate(sc.sensor, sc.frames, sc.target_id, refraction=sc.refraction)
        assert np.all(tri.status == st.OK)
        hz, vt = position_errors(sc.truth_lat, sc.truth_lon, sc.truth_h, tri.lat, tri.lon, tri.h)
        u = tri.uncertainty()
        inside["cep"].append(hz <= u.cep)
        inside["ce90"].append(hz <= u.ce90)
        inside["le90"].append(np.abs(vt) <= u.le90)
    frac = {k: float(np.mean(np.concatenate(v))) for k, v in inside.items()}
    assert abs(frac["cep"] - 0.5) <= 0.03, frac
    assert abs(frac["ce90"] - 0.9) <= 0.03, frac
    assert abs(frac["le90"] - 0.9) <= 0.03, frac


@pytest.mark.slow
def test_agrees_with_a_brute_force_minimiser():
    from scipy.optimize import minimize

    from boresight.geodesy import geodetic2ecef

    sc = multilook_scenario(5, seed=7)
    ids, tri = triangulate(
        sc.sensor, sc.frames, sc.target_id, refraction=sc.refraction, loss="linear"
    )
    for t in range(5):
        rows = np.flatnonzero(sc.target_id == ids[t])
        f = sc.frames.take(rows)
        x0 = geodetic2ecef(tri.lat[t : t + 1], tri.lon[t : t + 1], tri.h[t : t + 1])[0]

        cost = look_cost(sc.sensor, f, x0, sc.refraction)

        start = np.array([30.0, -20.0, 15.0])  # 40 m away
        res = minimize(
            cost,
            start,
            method="Nelder-Mead",
            options={"xatol": 1e-4, "fatol": 1e-10, "maxiter": 4000},
        )
        assert (
            np.linalg.norm(res.x) < 0.01
        )  # the brute-force minimum is where triangulate put it (≤ 1 cm)
        assert cost(np.zeros(3)) <= res.fun + 1e-6


def test_a_wrong_look_is_flagged_and_does_not_pull_the_target():
    """One look of each of 20 targets 300 px off: least squares moves the targets by 42 m (median), huber
    flags the wrong look of every target and solves without it: 1.3 m from the clean solution."""
    sc = multilook_scenario(20, seed=3)
    f = sc.frames
    u = np.array(f.u, dtype=float)
    first = np.array([np.flatnonzero(sc.target_id == t)[0] for t in np.unique(sc.target_id)])
    u[first] += 300.0  # a wrong track point in one look of every target
    from dataclasses import replace

    bad = replace(f, u=u)
    _, clean = triangulate(sc.sensor, f, sc.target_id, refraction=sc.refraction, loss="huber")
    _, lin = triangulate(sc.sensor, bad, sc.target_id, refraction=sc.refraction, loss="linear")
    _, rob = triangulate(sc.sensor, bad, sc.target_id, refraction=sc.refraction, loss="huber")
    e_lin = position_errors(clean.lat, clean.lon, clean.h, lin.lat, lin.lon, lin.h)[0]
    e_rob = position_errors(clean.lat, clean.lon, clean.h, rob.lat, rob.lon, rob.h)[0]
    assert np.all(rob.n_flagged >= 1) and np.all(rob.flagged[first])
    assert np.median(e_rob) < 0.2 * np.median(e_lin)
    assert np.median(e_rob) < 2.0


def test_degenerate_geometry_gets_a_status_not_a_number():
    sc = multilook_scenario(3, looks=4, seed=2)
    f = sc.frames
    # T0001: every look from one point (the first look's), T0002: a single look, T0003: untouched
    rows1 = np.flatnonzero(sc.target_id == "T0001")
    lat, lon, h = (np.array(a, dtype=float) for a in (f.lat, f.lon, f.h))
    lat[rows1], lon[rows1], h[rows1] = lat[rows1[0]], lon[rows1[0]], h[rows1[0]]
    from dataclasses import replace

    g = np.array(f.gimbal)
    g[rows1] = g[rows1[0]]
    u, v = np.array(f.u, dtype=float), np.array(f.v, dtype=float)
    u[rows1], v[rows1] = u[rows1[0]], v[rows1[0]]
    yaw, pitch, roll = (np.array(a, dtype=float) for a in (f.yaw, f.pitch, f.roll))
    for a in (yaw, pitch, roll):
        a[rows1] = a[rows1[0]]
    f2 = replace(f, lat=lat, lon=lon, h=h, yaw=yaw, pitch=pitch, roll=roll, gimbal=g, u=u, v=v)
    keep = np.flatnonzero(
        (sc.target_id != "T0002")
        | (np.arange(len(f)) == np.flatnonzero(sc.target_id == "T0002")[0])
    )
    ids, tri = triangulate(sc.sensor, f2.take(keep), sc.target_id[keep], refraction=sc.refraction)
    s = dict(zip(ids, st.names(tri.status)))
    assert s == {"T0001": "weak_geometry", "T0002": "few_looks", "T0003": "ok"}
    assert np.isnan(tri.lat[:2]).all() and np.isfinite(tri.lat[2])
    # a height prior fixes the depth of the one-point looks
    ids, tri = triangulate(
        sc.sensor,
        f2.take(keep),
        sc.target_id[keep],
        refraction=sc.refraction,
        dem=sc.dem_true,
        height_sigma_m=1.0,
    )
    s = dict(zip(ids, st.names(tri.status)))
    assert s["T0001"] == "ok"
    err = position_errors(
        sc.truth_lat[:1], sc.truth_lon[:1], sc.truth_h[:1], tri.lat[:1], tri.lon[:1], tri.h[:1]
    )
    assert err[0][0] < 30.0


@pytest.mark.slow
def test_multilook_beats_single_look_on_an_8_m_dem():
    """The issue's scenario: measured, seed 1, 200 targets: triangulated mean 3.4 m, CE90 6.0 m; single look
    on the DEM with 8 m error mean 60 m, CE90 135 m (docs/accuracy.md)."""
    res = compare(multilook_scenario(200, seed=1))
    tri, one = res["triangulated"], res["single_look_dem"]
    assert tri["n"] == 200 and one["n"] == 2400
    assert tri["mean_m"] < 4.0 and tri["ce90_m"] < 7.0
    assert one["mean_m"] > 50.0 and one["ce90_m"] > 100.0
    assert one["mean_m"] > 10 * tri["mean_m"]


def test_cli_triangulate(tmp_path):
    d = tmp_path / "ml"
    r = run("simulate", "multilook", "--targets", "30", "-o", d)
    assert r.exit_code == 0, r.output
    assert "triangulated (no DEM)" in r.output
    out = tmp_path / "tri.csv"
    r = run(
        "triangulate",
        "--sensor",
        d / "sensor.toml",
        "--frames",
        d / "looks.csv",
        "--uncertainty",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    import pandas as pd

    t = pd.read_csv(out)
    truth = pd.read_csv(d / "truth.csv")
    assert len(t) == 30 and (t.status == "ok").all() and (t.n_looks == 12).all()
    m = t.merge(truth, on="target_id")
    hz, _ = position_errors(
        np.radians(m.true_lat_deg),
        np.radians(m.true_lon_deg),
        m.true_h_m,
        np.radians(m.target_lat_deg),
        np.radians(m.target_lon_deg),
        m.target_h_m,
    )
    assert np.mean(hz) < 5.0
    assert {"cep_m", "ce90_m", "le90_m", "ellipse_major_m"} <= set(t.columns)
    # a bad row is reported by its number and left out of its target; the others are written
    lines = (d / "looks.csv").read_text().splitlines()
    cols = lines[3].split(",")
    cols[1] = "95.0"  # latitude out of range
    lines[3] = ",".join(cols)
    (d / "bad.csv").write_text("\n".join(lines) + "\n")
    r = run("triangulate", "--sensor", d / "sensor.toml", "--frames", d / "bad.csv", "-o", out)
    assert r.exit_code == 1 and "row 3: lat_deg='95.0'" in r.output
    t = pd.read_csv(out)
    assert len(t) == 30 and t.n_looks.tolist().count(11) == 1
    r = run(
        "triangulate",
        "--sensor",
        d / "sensor.toml",
        "--frames",
        d / "looks.csv",
        "--target-column",
        "track",
        "-o",
        out,
    )
    assert r.exit_code == 2 and "no 'track' column" in r.output
