"""POS-to-camera time offset (issue 15): trajectories, the offset's Jacobian, its recovery, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from tests._factories import run

import boresight as bs
from boresight.calibrate import estimate_nonlinear
from boresight.jacobian import projection_jacobian
from boresight.simulate.latency import latency_scenario
from boresight.trajectory import Trajectory, parse_times


def straight_trajectory(yaw_deg, t=None):
    t = np.arange(len(yaw_deg), dtype=float) if t is None else np.asarray(t, float)
    n = t.size
    return Trajectory.from_degrees(
        1.7e9 + t,
        np.linspace(34.0, 34.01, n),
        np.full(n, 108.0),
        np.full(n, 5000.0),
        yaw_deg,
        np.full(n, 1.0),
        np.full(n, -2.0),
    )


def test_yaw_is_interpolated_across_360_on_the_rotation_group():
    traj = straight_trajectory([358.0, 2.0, 6.0])
    pose = traj.at(1.7e9 + np.array([0.5, 0.25, 1.5]))
    assert pose.ok.all()
    yaw = np.degrees(pose.yaw)
    wrapped = (yaw - np.array([0.0, 359.0, 4.0]) + 180.0) % 360.0 - 180.0  # 0° may come out as 360°
    assert np.max(np.abs(wrapped)) < 1e-9  # degrees: slerp about the vertical is exact here
    assert np.degrees(pose.euler_rates[:, 0]) == pytest.approx([4.0, 4.0, 4.0], abs=1e-9)


def test_euler_rates_and_velocity_are_the_interpolants_derivatives(rng):
    n = 20
    t = np.cumsum(rng.uniform(0.01, 0.05, n))
    traj = Trajectory.from_degrees(
        t,  # times near 0 here, so that the finite differences are not limited by float64 epoch seconds
        34.0 + 0.001 * rng.standard_normal(n),
        108.0 + 0.001 * rng.standard_normal(n),
        5000 + 10 * rng.standard_normal(n),
        rng.uniform(0, 360, n),
        rng.uniform(-20, 20, n),
        rng.uniform(-40, 40, n),
    )
    tq = 0.5 * (t[1:] + t[:-1])  # mid-segment: the interpolant is smooth there
    e = 1e-6
    p, a, b = traj.at(tq), traj.at(tq + e), traj.at(tq - e)
    d_ypr = np.stack([a.yaw - b.yaw, a.pitch - b.pitch, a.roll - b.roll], -1)
    d_ypr = (d_ypr + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(d_ypr / (2 * e) - p.euler_rates)) < 1e-6 * np.max(np.abs(p.euler_rates))
    ea = bs.geodesy.geodetic2ecef(a.lat, a.lon, a.h)
    eb = bs.geodesy.geodetic2ecef(b.lat, b.lon, b.h)
    v_ecef = (ea - eb) / (2 * e)
    v_ned = np.einsum("nji,nj->ni", bs.geodesy.ecef_from_ned(p.lat, p.lon), v_ecef)
    assert np.max(np.abs(v_ned - p.vel_ned)) < 1e-6 * np.max(np.abs(p.vel_ned))


def test_gaps_and_the_span_give_no_pose():
    traj = straight_trajectory([10.0, 11.0, 12.0, 13.0], t=[0.0, 0.5, 3.0, 3.2])
    tq = 1.7e9 + np.array([-0.1, 0.25, 1.0, 3.1, 3.3, np.nan, 0.5])
    pose = traj.at(tq, max_gap_s=1.0)
    assert pose.ok.tolist() == [False, True, False, True, False, False, True]
    assert np.all(np.isnan(pose.lat[~pose.ok]))
    why = traj.reasons(tq, 1.0)
    assert "outside the trajectory" in why[0] and "more than --max-gap-s 1 s apart" in why[2]
    assert traj.at(tq, max_gap_s=3.0).ok[2]


def test_iso_times_with_offsets_and_naive():
    t, bad, naive = parse_times(
        ["2026-01-01T00:00:00Z", "2026-01-01T02:00:00.5+02:00", "2026-01-01T00:00:01", "nope"]
    )
    assert bad.tolist() == [False, False, False, True] and naive
    assert t[1] - t[0] == pytest.approx(0.5, abs=1e-9)
    assert t[2] - t[0] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("errors", ["all", "none"])
def test_time_offset_jacobian_against_finite_differences(errors):
    from tests.conftest import full_error_sensor

    sc = latency_scenario(40, seed=3)
    obs = sc.observations
    sensor = full_error_sensor("roll-pitch") if errors == "all" else sc.sensor_nominal
    dt = 0.0713  # inside segments (the interpolant kinks at samples)
    f, pose = obs.at_time_offset(dt)
    j = projection_jacobian(
        sensor,
        f,
        obs.gcp_lat,
        obs.gcp_lon,
        obs.gcp_h,
        ["attitude_bias", "time_offset"],
        rates=(pose.euler_rates, pose.vel_ned),
    )
    assert j.names[-1] == ("time_offset", 0)
    e = 1e-4
    fp, _ = obs.at_time_offset(dt + e)
    fm, _ = obs.at_time_offset(dt - e)
    pp = bs.project(sensor, fp, obs.gcp_lat, obs.gcp_lon, obs.gcp_h)
    pm = bs.project(sensor, fm, obs.gcp_lat, obs.gcp_lon, obs.gcp_h)
    fd = np.stack([pp.u - pm.u, pp.v - pm.v], axis=1) / (2 * e)
    an = j.d_params[:, :, -1]
    # rows whose step stays inside one trajectory segment (the interpolant kinks at samples)
    tq = obs.times + dt
    k = np.searchsorted(sc.trajectory.t, tq)
    room = np.minimum(tq - sc.trajectory.t[k - 1], sc.trajectory.t[k] - tq)
    ok = np.isfinite(fd).all(axis=1) & (room > 2 * e)
    assert ok.sum() > 25
    assert np.max(np.abs(an[ok] - fd[ok])) <= 2e-3 * np.max(np.abs(fd[ok]))


@pytest.mark.slow
def test_recovery_over_seeds_is_at_the_cramer_rao_bound():
    """25 seeds × 100 images: the RMS error of the estimated offset (0.173 ms) is 0.93× its reported 1σ
    (0.186 ms; asserted ≤ 1.2×, docs/calibration.md), the worst 2.6σ."""
    err, sig = [], []
    for seed in range(25):
        sc = latency_scenario(100, seed=seed)
        cal = estimate_nonlinear(
            sc.sensor_nominal, sc.observations, free=["time_offset"], refraction=sc.refraction
        )
        est, s, _ = cal.file_units()
        err.append(est[0] - sc.true_offset_s)
        sig.append(s[0])
    err, sig = np.array(err), np.array(sig)
    ratio = np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sig**2))
    assert ratio <= 1.2, ratio
    assert np.max(np.abs(err / sig)) < 3.5


def test_time_offset_with_attitude_bias_and_the_straight_flight_warning():
    """With the attitude bias free too: on the orbit the offset is found to 0.13 ms and nothing is said; in
    straight, level flight without roll it rests on the along-track motion alone: 1σ 2.7 ms (20× worse), its
    correlation with the yaw bias 0.93, and the warning says why."""
    sc = latency_scenario(200, seed=5)
    free = ["attitude_bias", "time_offset"]
    cal = estimate_nonlinear(
        sc.sensor_nominal, sc.observations, free=free, refraction=sc.refraction
    )
    est, sig, _ = cal.file_units()
    assert abs(est[-1] - 0.08) < 3 * sig[-1] and sig[-1] < 0.0002
    assert not any("straight, level" in w for w in cal.warnings)
    flat = latency_scenario(200, seed=5, path="straight", roll_amplitude_deg=0.0)
    cal = estimate_nonlinear(
        flat.sensor_nominal, flat.observations, free=free, refraction=flat.refraction
    )
    assert any("straight, level flight" in w for w in cal.warnings)
    est, sig, _ = cal.file_units()
    assert abs(est[-1] - 0.08) < 3 * sig[-1] and 0.002 < sig[-1] < 0.004
    assert abs(cal.fit.correlation[-1, 0]) > 0.9


def test_time_offset_needs_a_trajectory():
    sc = latency_scenario(20, seed=1)
    plain = bs.calibrate.Observations(
        sc.observations.frames,
        sc.observations.gcp_lat,
        sc.observations.gcp_lon,
        sc.observations.gcp_h,
    )
    with pytest.raises(bs.InputError, match="time_offset needs the images' times"):
        estimate_nonlinear(sc.sensor_nominal, plain, free=["time_offset"])


def test_cli_latency_round_trip(tmp_path):
    d = tmp_path / "lat"
    r = run("simulate", "latency", "--n", "120", "--seed", "2", "-o", d)
    assert r.exit_code == 0, r.output
    assert "after (estimated offset)" in r.output
    cal = d / "cal.toml"
    r = run(
        "calibrate",
        "--sensor",
        d / "sensor_nominal.toml",
        "--gcps",
        d / "observations.csv",
        "--trajectory",
        d / "pos.csv",
        "--free",
        "time_offset",
        "-o",
        cal,
    )
    assert r.exit_code == 0, r.output
    sensor = bs.read_sensor(cal)
    sig = sensor.calibration["sigma"][0] if "sigma" in sensor.calibration else 0.001
    assert abs(sensor.value("time_offset")[0] - 0.08) < 3 * sig
    assert "time_offset_s = 0.0" in cal.read_text()
    # locate with the calibrated offset: the GCP pixels land on the GCPs (the noise floor, ≈ 10 m)
    out = tmp_path / "loc.csv"
    r = run(
        "locate",
        "--sensor",
        cal,
        "--frames",
        d / "observations.csv",
        "--trajectory",
        d / "pos.csv",
        "--height-from",
        "gcp_h_m",
        "-o",
        out,
    )
    assert r.exit_code == 0, r.output
    import pandas as pd

    t = pd.read_csv(out)
    assert (t["status"] == "ok").all()
    err = bs.accuracy.position_errors(
        np.radians(t.gcp_lat_deg),
        np.radians(t.gcp_lon_deg),
        t.gcp_h_m,
        np.radians(t.target_lat_deg),
        np.radians(t.target_lon_deg),
        t.target_h_m,
    )[0]
    assert np.mean(err) < 15.0
    # without --trajectory, a sensor with an offset says it cannot act
    r = run(
        "locate",
        "--sensor",
        cal,
        "--frames",
        d / "observations.csv",
        "--height",
        "0",
        "-o",
        tmp_path / "x.csv",
    )
    assert "time_offset_s = +0.08" in r.output and "no effect without --trajectory" in r.output


def test_cli_rows_outside_the_trajectory_are_row_errors(tmp_path):
    d = tmp_path / "lat"
    assert run("simulate", "latency", "--n", "30", "-o", d).exit_code == 0
    lines = (d / "observations.csv").read_text().splitlines()
    cols = lines[1].split(",")
    cols[0] = "2030-01-01T00:00:00+00:00"
    lines[2] = ",".join(cols)
    (d / "obs2.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "loc.csv"
    r = run(
        "locate",
        "--sensor",
        d / "sensor_nominal.toml",
        "--frames",
        d / "obs2.csv",
        "--trajectory",
        d / "pos.csv",
        "--height",
        "1000",
        "-o",
        out,
    )
    assert r.exit_code == 1
    assert "row 2: time='2030-01-01T00:00:00+00:00': outside the trajectory's time span" in r.output
    import pandas as pd

    t = pd.read_csv(out)
    assert len(t) == 30 and t.status.tolist().count("invalid_input") == 1
    # pose columns in the file are ignored, and that is said once
    lines = (d / "observations.csv").read_text().splitlines()
    lines = [lines[0] + ",lat_deg,lon_deg,h_m,yaw_deg,pitch_deg,roll_deg"] + [
        x + ",1,2,3,4,5,6" for x in lines[1:]
    ]
    (d / "obs3.csv").write_text("\n".join(lines) + "\n")
    r = run(
        "locate",
        "--sensor",
        d / "sensor_nominal.toml",
        "--frames",
        d / "obs3.csv",
        "--trajectory",
        d / "pos.csv",
        "--height",
        "1000",
        "-o",
        tmp_path / "y.csv",
    )
    assert r.exit_code == 0, r.output
    assert (
        r.output.count(
            "pose columns (lat_deg, lon_deg, yaw_deg, pitch_deg, roll_deg, h_m) are ignored"
        )
        == 1
    )
    y = pd.read_csv(tmp_path / "y.csv")
    assert not np.allclose(y.lat_deg, 1.0)
