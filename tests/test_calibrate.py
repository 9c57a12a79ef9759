"""Calibration from GCPs (docs/model.md §9, issue #4): accuracy, efficiency, robustness, diagnostics, bad input."""

from __future__ import annotations

import json

from click.testing import CliRunner
import numpy as np
import pytest

from boresight.calibrate import Observations, estimate_linear, estimate_nonlinear
from boresight.calibrate.nonlinear import noise_whitening, whiten
from boresight.calibrate.result import summarize_fit
from boresight.errors import InputError
from boresight.jacobian import projection_jacobian
from boresight.simulate.paper_sec4 import TRUE_RESIDUALS_DEG, paper_sec4

TRUTH = np.array(TRUE_RESIDUALS_DEG["attitude_bias"] + TRUE_RESIDUALS_DEG["gimbal_misalignment"])


@pytest.fixture(scope="module")
def sec4():
    return paper_sec4(5000, seed=1)  # the run docs/calibration.md reports


@pytest.mark.slow
@pytest.mark.parametrize("estimator", [estimate_nonlinear, estimate_linear])
def test_paper_sec4_default_noise(sec4, estimator):
    cal = estimator(sec4.sensor_nominal, sec4.observations)
    est, sig, _ = cal.file_units()
    err = est - TRUTH
    assert np.all(np.abs(err) < 1.2 * sig), (err, sig)  # docs: every error within 1.1σ
    # docs/calibration.md: 0.0031 (nonlinear), 0.0030 (linear) for seed 1; the paper reports ≈ 1/10
    assert np.mean(np.abs(err) / np.abs(TRUTH)) <= 0.0032
    assert 0.9 < cal.fit.chi2_reduced < 1.1


def _crb(sensor_true, obs, free):
    jac = projection_jacobian(
        sensor_true, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, free, engine="numpy"
    )
    w = noise_whitening(sensor_true, jac.d_meas)
    j = -whiten(jac.d_params, *w).reshape(-1, jac.d_params.shape[2])
    return summarize_fit(j, np.zeros((obs.n, 2)), np.zeros((obs.n, 2)), j.shape[1]).covariance


def test_statistical_efficiency_over_seeds():
    """60 seeds × 400 observations: RMS error within 1.2× the Cramér–Rao bound, 2σ coverage 95 ± 4 %."""
    errors, sigmas, crb = [], [], None
    for seed in range(60):
        sim = paper_sec4(400, seed=1000 + seed)
        cal = estimate_nonlinear(sim.sensor_nominal, sim.observations)
        errors.append(cal.estimate - np.radians(TRUTH))
        sigmas.append(cal.fit.sigma)
        if crb is None:
            crb = np.sqrt(np.diag(_crb(sim.sensor_true, sim.observations, cal.free)))
    errors, sigmas = np.array(errors), np.array(sigmas)
    rms = np.sqrt(np.mean(errors**2, axis=0))
    assert np.all(rms < 1.2 * crb), rms / crb
    inside = np.abs(errors) < 2 * sigmas
    assert 0.91 <= inside.mean() <= 0.99, inside.mean()


@pytest.mark.parametrize("loss", ["huber", "soft_l1"])
def test_blunders_are_resisted_and_flagged(loss):
    clean = paper_sec4(2000, seed=5)
    dirty = paper_sec4(2000, seed=5, blunder_fraction=0.05)
    ref = estimate_nonlinear(clean.sensor_nominal, clean.observations)
    cal = estimate_nonlinear(dirty.sensor_nominal, dirty.observations, loss=loss)
    est, sig, _ = cal.file_units()
    ref_est, ref_sig, _ = ref.file_units()
    assert np.all(np.abs(est - TRUTH) < 3 * ref_sig), (est - TRUTH) / ref_sig
    flagged = cal.fit.outlier & dirty.blunder
    assert flagged.sum() >= 0.9 * dirty.blunder.sum()
    # without a robust loss the blunders move the answer more
    plain = estimate_nonlinear(dirty.sensor_nominal, dirty.observations, loss="linear")
    assert np.abs(plain.file_units()[0] - TRUTH).max() > np.abs(est - TRUTH).max()


def test_single_heading_warns():
    sim = paper_sec4(500, seed=3, headings="single")
    cal = estimate_nonlinear(sim.sensor_nominal, sim.observations)
    assert any("one heading" in w for w in cal.warnings)


def test_alpha_and_alpha0_refused(sec4):
    with pytest.raises(InputError, match="same rotation"):
        estimate_nonlinear(
            sec4.sensor_nominal, sec4.observations, free=["gimbal_misalignment", "gimbal_offset"]
        )


def test_boresight_and_bias_yaw_in_level_flight_warn():
    sim = paper_sec4(1000, seed=4)
    # level flight: zero pitch and roll in every frame
    from boresight.sensor import Frames

    f = sim.observations.frames
    level = Frames(f.lat, f.lon, f.h, f.yaw, 0.0 * f.pitch, 0.0 * f.roll, f.gimbal, f.u, f.v)
    obs = Observations(
        level, sim.observations.gcp_lat, sim.observations.gcp_lon, sim.observations.gcp_h
    )
    cal = estimate_nonlinear(sim.sensor_nominal, obs, free=["attitude_bias", "boresight"])
    assert any("boresight yaw and attitude-bias yaw are not separable" in w for w in cal.warnings)


def test_lever_arm_recovered_with_the_paper_set():
    """Free the 3-D lever arm with the paper's five residuals: all eight come back within 3σ."""
    from boresight.geolocate import project
    from boresight.sensor import Frames

    sim = paper_sec4(3000, seed=8)
    true = sim.sensor_nominal.with_values_deg(
        attitude_bias=[0.03, -0.015, 0.012],
        gimbal_misalignment=[0.01, -0.02],
        lever_arm=[0.5, -0.3, 1.2],
    )
    obs = sim.observations
    f = obs.frames
    p = project(true, f, obs.gcp_lat, obs.gcp_lon, obs.gcp_h)
    rng = np.random.default_rng(0)
    frames = Frames(
        f.lat,
        f.lon,
        f.h,
        f.yaw,
        f.pitch,
        f.roll,
        f.gimbal,
        p.u + rng.normal(0, 0.5, obs.n),
        p.v + rng.normal(0, 0.5, obs.n),
    )
    noise = sim.sensor_nominal.noise
    from dataclasses import replace

    pixel_only = replace(
        sim.sensor_nominal,
        noise=replace(noise, attitude_rad=(0.0,) * 3, gimbal_rad=(0.0,) * 2, position_m=(0.0,) * 3),
    )
    cal = estimate_nonlinear(
        pixel_only,
        Observations(frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h),
        free=["attitude_bias", "gimbal_misalignment", "lever_arm"],
    )
    truth = np.concatenate(
        [true.value(n) for n in ("lever_arm", "attitude_bias", "gimbal_misalignment")]
    )
    assert np.all(np.abs(cal.estimate - truth) < 3 * cal.fit.sigma), (
        cal.estimate - truth
    ) / cal.fit.sigma
    assert 0.9 < cal.fit.chi2_reduced < 1.1
    assert cal.fit.sigma[:3].max() < 0.1  # lever arm to < 10 cm from 3000 GCP images


def test_boresight_with_gimbal_misalignment_refused(sec4):
    with pytest.raises(InputError, match="boresight roll and δα"):
        estimate_nonlinear(
            sec4.sensor_nominal, sec4.observations, free=["boresight", "gimbal_misalignment"]
        )


def test_rank_deficiency_is_reported(sec4):
    # boresight pitch/roll and the gimbal offsets are the same rotations to first order here
    cal = estimate_nonlinear(
        sec4.sensor_nominal,
        sec4.observations.take(np.arange(500)),
        free=["boresight", "gimbal_offset"],
    )
    assert any("correlate" in w or "rank deficient" in w for w in cal.warnings)


@pytest.mark.slow
def test_calibrate_write_locate_at_noise_floor(tmp_path, sec4):
    from boresight.accuracy import position_errors
    from boresight.geolocate import locate
    from boresight.io import read_sensor, write_sensor

    cal = estimate_nonlinear(sec4.sensor_nominal, sec4.observations)
    from dataclasses import replace

    write_sensor(
        replace(cal.sensor, calibration=cal.record("2026-12-13T00:00:00+00:00")),
        tmp_path / "c.toml",
    )
    back = read_sensor(tmp_path / "c.toml")
    for name in ("attitude_bias", "gimbal_misalignment"):
        assert np.abs(back.value(name) - cal.sensor.value(name)).max() < 1e-14
    assert back.calibration["observations"] == 5000
    # independent check points: new observations from the same scenario family
    check = paper_sec4(300, seed=99).observations
    floor = locate(paper_sec4(300, seed=99).sensor_true, check.frames, check.gcp_h)
    ours = locate(back, check.frames, check.gcp_h)
    e_ours, _ = position_errors(
        check.gcp_lat, check.gcp_lon, check.gcp_h, ours.lat, ours.lon, ours.h
    )
    e_floor, _ = position_errors(
        check.gcp_lat, check.gcp_lon, check.gcp_h, floor.lat, floor.lon, floor.h
    )
    nominal = locate(sec4.sensor_nominal, check.frames, check.gcp_h)
    e_nom, _ = position_errors(
        check.gcp_lat, check.gcp_lon, check.gcp_h, nominal.lat, nominal.lon, nominal.h
    )
    assert np.mean(e_ours) < 1.05 * np.mean(e_floor)
    assert np.mean(e_nom) > 3 * np.mean(e_ours)


def test_bad_input(sec4):
    few = sec4.observations.take(np.arange(2))
    with pytest.raises(InputError, match="need at least"):
        estimate_nonlinear(sec4.sensor_nominal, few, free=["attitude_bias", "gimbal_misalignment"])
    with pytest.raises(InputError, match="unknown parameter 'boresite'"):
        estimate_nonlinear(sec4.sensor_nominal, sec4.observations, free=["boresite"])
    f = sec4.observations.frames
    from boresight.sensor import Frames

    u = f.u.copy()
    u[3] = np.nan
    with pytest.raises(InputError, match="observation rows 4"):
        Observations(
            Frames(f.lat, f.lon, f.h, f.yaw, f.pitch, f.roll, f.gimbal, u, f.v),
            sec4.observations.gcp_lat,
            sec4.observations.gcp_lon,
            sec4.observations.gcp_h,
        )


def test_cli_calibrate(tmp_path):
    from boresight.cli import main

    r = CliRunner().invoke(
        main, ["simulate", "paper-sec4", "--n", "600", "-o", str(tmp_path), "--json"]
    )
    assert r.exit_code == 0
    out = json.loads(r.stdout)
    assert out["nonlinear"]["mean_error_over_residual"] < 0.05
    # break two rows: a missing GCP and a NaN pixel
    text = (tmp_path / "observations.csv").read_text().splitlines()
    head = text[0].split(",")
    row = text[2].split(",")
    row[head.index("gcp_lat_deg")] = ""
    text[2] = ",".join(row)
    row = text[5].split(",")
    row[head.index("u_px")] = "nan"
    text[5] = ",".join(row)
    (tmp_path / "obs.csv").write_text("\n".join(text) + "\n")
    r = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--sensor",
            str(tmp_path / "sensor_nominal.toml"),
            "--gcps",
            str(tmp_path / "obs.csv"),
            "-o",
            str(tmp_path / "cal.toml"),
        ],
    )
    assert r.exit_code == 1
    assert "ERROR: row 2: gcp_lat_deg='': missing value" in r.stderr
    assert "ERROR: row 5: u_px='nan'" in r.stderr
    assert "598 observations (2 rows excluded" in r.stdout
    assert "attitude_bias.yaw" in r.stdout
    r = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--sensor",
            str(tmp_path / "sensor_nominal.toml"),
            "--gcps",
            str(tmp_path / "observations.csv"),
            "--free",
            "attitude_bias,nonsense",
            "-o",
            str(tmp_path / "x.toml"),
        ],
    )
    assert r.exit_code == 2 and "unknown parameter 'nonsense'" in r.stderr
    r = CliRunner().invoke(
        main,
        [
            "calibrate",
            "--sensor",
            str(tmp_path / "sensor_nominal.toml"),
            "--gcps",
            str(tmp_path / "observations.csv"),
            "--method",
            "linear",
            "--json",
            "-o",
            str(tmp_path / "lin.toml"),
        ],
    )
    assert r.exit_code == 0
    rec = json.loads(r.stdout)
    assert rec["method"] == "linear" and len(rec["residuals"]) == 600
    # the calibrated file is accepted by locate
    r = CliRunner().invoke(
        main,
        [
            "locate",
            "--sensor",
            str(tmp_path / "lin.toml"),
            "--frames",
            str(tmp_path / "observations.csv"),
            "--height-from",
            "gcp_h_m",
        ],
    )
    assert r.exit_code == 0 and r.stdout.count(",ok") == 600
