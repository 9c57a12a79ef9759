"""Registration against a reference orthoimage and a DEM (issue 44, docs/register.md).

The validation runs on real data: a real Landsat 5 TM crop (public domain) draped over the real SRTM DTED1 tile
of São Tomé — **not of the same place**: :mod:`boresight.simulate.registration` georeferences the crop onto the
tile's relief.  Frames are rendered through the *true* sensor (a boresight error) on the *true* DEM under the
Landsat scene's sun, with haze, blur and noise; they are registered through the *nominal* sensor against a
reference DEM that is not the truth (smoothed and noisy) and a reference ortho lit by another sun.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("cv2")

from boresight.sensor import Frames, Noise, SensorModel  # noqa: E402

TRUE_BORESIGHT_DEG = (0.05, -0.08, 0.03)
#: the reference DEM: the tile smoothed over 1 post and 3 m of noise added → 13.7 m RMS from the truth
SMOOTH_POSTS, NOISE_M = 1.0, 3.0


@pytest.fixture(scope="module")
def scene(shared_data):
    from boresight.simulate.registration import registration_scene

    return registration_scene(shared_data, smooth_posts=SMOOTH_POSTS, noise_m=NOISE_M)


def _nominal(**noise):
    from boresight.simulate.registration import scene_camera

    zero = dict(position_m=(0, 0, 0), attitude_rad=(0, 0, 0), gimbal_rad=(0, 0), pixel_px=0.3)
    zero.update(noise)
    return SensorModel(scene_camera(), noise=Noise(**zero))


# --- the validation on real imagery over real relief -------------------------------------------------------


def test_scene_is_what_the_tests_say(scene):
    """≥ 75° off nadir at ≈ 45 km for each look; the reference DEM's stated σ is its RMS error (13.7 m)."""
    from boresight.simulate.registration import LOOKS, frame_at

    nominal = _nominal()
    for az, rel in LOOKS:
        f, off = frame_at(scene, nominal, az, relative_az_deg=rel)
        assert off >= 75.0
    assert scene.dem_reference.sigma_h == pytest.approx(13.73, abs=0.05)


def test_boresight_recovered_through_the_command_line(scene, tmp_path):
    """render → register → calibrate, as a user runs them: the boresight error (0.05, −0.08, 0.03)° is
    recovered to ≤ 0.01° on every axis (the issue's bound) and within 3σ of the σ calibrate reports; measured:
    errors (−0.0009, −0.0011, −0.0013)°, σ (0.0010, 0.0037, 0.0025)°, reduced χ² 0.91 (bench_register.py's run of
    the same scene: errors up to 0.0026°) — asserted ≤ 0.004°."""
    from click.testing import CliRunner

    from boresight.cli import main
    from boresight.io import read_sensor, write_sensor
    from boresight.sensor import concat_frames
    from boresight.simulate.registration import FRAME_SUN, LOOKS, frame_at, write_scene
    from boresight.simulate.runs import frame_columns

    paths = write_scene(scene, tmp_path, bands=(3,))
    nominal = _nominal()
    true = nominal.with_values_deg(boresight=list(TRUE_BORESIGHT_DEG))
    write_sensor(nominal, tmp_path / "nominal.toml")
    write_sensor(true, tmp_path / "true.toml")
    fr = concat_frames([frame_at(scene, nominal, az, relative_az_deg=rel)[0] for az, rel in LOOKS])
    table = pd.DataFrame({"frame_id": ["side", "fwd", "aft"], **frame_columns(fr)})
    table.drop(columns=["u_px", "v_px"]).to_csv(tmp_path / "frames.csv", index=False)
    run = CliRunner().invoke
    d = str(tmp_path)
    r = run(main, ["render", "--sensor", f"{d}/true.toml", "--frames", f"{d}/frames.csv",
                   "--reference", str(paths["albedo_b3"]), "--dem", str(paths["dem_true"]),
                   "--dem-datum", "ellipsoid", "--sun", f"{FRAME_SUN[0]},{FRAME_SUN[1]}", "--ambient", "0.5",
                   "--haze-km", "60", "--blur-px", "0.8", "--noise", "1", "-o", f"{d}/shot"])  # fmt: skip
    assert r.exit_code == 0, r.output
    shot = pd.read_csv(tmp_path / "shot" / "frames.csv")
    assert shot["image"].tolist() == ["side.tif", "fwd.tif", "aft.tif"]
    r = run(main, ["register", "--sensor", f"{d}/nominal.toml", "--frames", f"{d}/shot/frames.csv",
                   "--reference", str(paths["reference_b3"]), "--dem", str(paths["dem_reference"]),
                   "--dem-datum", "ellipsoid", "--dem-sigma-m", f"{scene.dem_reference.sigma_h:.2f}",
                   "--reference-ce90-m", "0", "--report", f"{d}/report.csv", "--predicted", f"{d}/pred",
                   "-o", f"{d}/obs.csv"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "registered 3 of 3 frames" in r.output
    report = pd.read_csv(tmp_path / "report.csv")
    assert report["status"].tolist() == ["registered"] * 3
    assert (report["n_observations"] >= 15).all()
    assert ((report["chi2_dof"] > 0.2) & (report["chi2_dof"] < 2.5)).all()
    assert (tmp_path / "pred" / "fwd_predicted.png").exists()
    assert (tmp_path / "pred" / "fwd_matches.png").exists()
    obs = pd.read_csv(tmp_path / "obs.csv")
    from boresight.register import OBSERVATION_COLUMNS

    assert set(OBSERVATION_COLUMNS) <= set(obs.columns) and "frame_id" in obs.columns
    r = run(main, ["calibrate", "--sensor", f"{d}/nominal.toml", "--gcps", f"{d}/obs.csv", "--free",
                   "boresight", "--json", "-o", f"{d}/cal.toml"])  # fmt: skip
    assert r.exit_code == 0, r.output
    cal = read_sensor(tmp_path / "cal.toml")
    est = np.degrees(cal.value("boresight"))
    import json

    out = json.loads(r.output[r.output.index("{") :])
    sigma = np.array(out["sigma"])
    err = est - np.array(TRUE_BORESIGHT_DEG)
    assert np.all(np.abs(err) <= 0.004), err
    assert np.all(np.abs(err) <= 3 * sigma), (err, sigma)
    assert 0.5 < out["chi2_reduced"] < 1.5


def _looks(scene, sensor_true, nominal, band=3, offsets_deg=None):
    from boresight.register import render
    from boresight.sensor import concat_frames
    from boresight.simulate.registration import LOOKS, frame_at, frame_look

    frames, images = [], []
    for k, (az, rel) in enumerate(LOOKS):
        f, _ = frame_at(scene, nominal, az, relative_az_deg=rel)
        shot = f
        if (
            offsets_deg is not None
        ):  # the attitude the platform really had: the recorded one + an error
            d = np.radians(offsets_deg[k])
            shot = Frames(
                f.lat, f.lon, f.h, f.yaw + d[0], f.pitch + d[1], f.roll + d[2], f.gimbal, f.u, f.v
            )
        images.append(
            render(sensor_true, shot, scene.albedo[band], scene.dem_true, look=frame_look(k)).image
        )
        frames.append(f)
    return concat_frames(frames), images


def test_pose_noise_shared_by_a_frame_is_in_the_sigma(scene):
    """Each frame shot with its own attitude error (0.01° 1σ per axis, seed 13), the sensor file saying so: the
    attitude noise is one draw per frame (``pose_group``), so the boresight's σ carries it.  Measured over seeds
    11–13: errors ≤ 1.9σ of the σ reported (0.006–0.011°); weighting every pseudo-GCP as independent reports
    σ 2.4–3.9× smaller and errors up to 7.3σ (seed 13)."""
    from boresight.calibrate import estimate_nonlinear
    from boresight.io.observations_csv import read_observations_csv
    from boresight.register import register_frames
    from boresight.simulate.registration import reference_of

    att = math.radians(0.01)
    nominal = _nominal(attitude_rad=(att, att, att))
    true = nominal.with_values_deg(boresight=list(TRUE_BORESIGHT_DEG))
    offsets = np.random.default_rng(13).normal(0.0, 0.01, (3, 3))
    frames, images = _looks(scene, true, nominal, offsets_deg=offsets)
    reg = register_frames(nominal, frames, images, reference_of(scene), scene.dem_reference)
    assert reg.registered == 3
    import io

    text = io.StringIO(reg.observations.to_csv(index=False))
    obs, errors, _ = read_observations_csv(text, nominal)
    assert not errors and obs.weights is not None
    assert sorted(set(obs.weights.group_size.tolist())) == sorted(set(reg.report["n_observations"]))
    cal = estimate_nonlinear(nominal, obs, ["boresight"])
    err = np.degrees(cal.estimate) - np.array(TRUE_BORESIGHT_DEG)
    sigma = np.degrees(cal.fit.sigma)
    assert np.all(np.abs(err) <= 2.0 * sigma), (err, sigma)
    # the same observations as if each were of a frame of its own: σ 2.4–3.9× smaller, an error at 7.3σ
    from dataclasses import replace

    alone = replace(obs, weights=replace(obs.weights, group=np.full(obs.n, -1)))
    naive = estimate_nonlinear(nominal, alone, ["boresight"])
    assert np.all(naive.fit.sigma < 0.5 * cal.fit.sigma)
    assert np.max(np.abs(err) / np.degrees(naive.fit.sigma)) > 5.0
    assert np.allclose(naive.estimate, cal.estimate)  # one estimator: only its covariance differs


def test_shared_pose_covariance_equals_the_dense_sandwich():
    """The grouped covariance against C·Aᵀ Σ̃ A·C built densely from every pair's covariance (two groups of
    three rows and one row of its own)."""
    import boresight as bs
    from boresight.calibrate.nonlinear import noise_whitening, shared_pose_covariance, whiten
    from boresight.calibrate.observations import Observations, ObservationWeights
    from boresight.calibrate.result import summarize_fit
    from boresight.jacobian import projection_jacobian

    dem, _, sensor, frame = _flat_scene()
    sensor = SensorModel(
        sensor.camera, noise=Noise(attitude_rad=(2e-4, 1e-4, 3e-4), gimbal_rad=(1e-4, 2e-4))
    )
    rng = np.random.default_rng(5)
    f = frame.take(np.zeros(7, dtype=int)).with_pixels(rng.uniform(0, 63, 7), rng.uniform(0, 47, 7))
    loc = bs.locate(sensor, f, dem=dem, refraction=None)
    w = ObservationWeights(
        np.full(7, 0.4), np.zeros(7), np.full(7, 5.0), np.array([0, 0, 0, 1, 1, 1, -1])
    )
    obs = Observations(f, loc.lat, loc.lon, loc.h, weights=w)
    free = ["boresight"]
    jac = projection_jacobian(sensor, f, loc.lat, loc.lon, loc.h, free, engine="numba")
    from boresight.calibrate.nonlinear import ground_jacobian

    wh = noise_whitening(sensor, jac.d_meas, w, ground_jacobian(sensor, obs, free))
    a = whiten(jac.d_params, *wh).reshape(-1, 3)
    fit = summarize_fit(a, np.zeros((7, 2)), np.zeros((7, 2)), 3)
    got = shared_pose_covariance(fit, a, sensor, obs, jac.d_meas, wh).covariance
    nz = sensor.noise
    sig = np.array(list(nz.attitude_rad) + list(nz.gimbal_rad) + list(nz.position_m))
    e = whiten(jac.d_meas * sig, *wh)  # L_k⁻¹ J_m,k S^½
    dense = np.eye(14)
    for k in range(7):
        for m in range(7):
            if k != m and w.group[k] >= 0 and w.group[k] == w.group[m]:
                dense[2 * k : 2 * k + 2, 2 * m : 2 * m + 2] = e[k] @ e[m].T
    c = np.linalg.inv(a.T @ a)
    want = c @ a.T @ dense @ a @ c
    assert np.allclose(got, want, rtol=1e-9, atol=0)


def test_time_offset_recovered_over_a_frame_sequence(scene, tmp_path):
    """Six frames 1 s apart on a straight pass at 200 m/s, each shot from where the platform was 0.08 s after
    its POS time: register, then calibrate --trajectory --free time_offset recovers 0.0786 s ± 0.0019 s
    (asserted: within 3σ and 0.004 s of 0.08 s)."""
    from click.testing import CliRunner

    from boresight.cli import main
    from boresight.io import write_sensor
    from boresight.register import register_frames, render
    from boresight.simulate.registration import flight, frame_look, reference_of
    from boresight.simulate.runs import frame_columns, iso_times

    nominal = _nominal()
    t = np.arange(6.0)
    recorded, actual, pose = flight(scene, nominal, t, offset_s=0.08)
    t0 = 1.8e9
    images = [
        render(nominal, actual.take([k]), scene.albedo[3], scene.dem_true, look=frame_look(k)).image
        for k in range(t.size)
    ]
    table = pd.DataFrame({"time": iso_times(t0 + t), **frame_columns(recorded)})
    table = table.drop(columns=["u_px", "v_px"])
    reg = register_frames(
        nominal, recorded, images, reference_of(scene), scene.dem_reference, table=table
    )
    assert reg.registered == 6, reg.report
    reg.observations.to_csv(tmp_path / "obs.csv", index=False)
    tt = np.arange(-2.0, 8.0001, 0.1)
    la, lo, hh, yaw = pose(tt)
    traj = pd.DataFrame({"time": iso_times(t0 + tt), "lat_deg": np.degrees(la), "lon_deg": np.degrees(lo),
                         "h_m": hh, "yaw_deg": np.degrees(yaw), "pitch_deg": 0.0, "roll_deg": 0.0})  # fmt: skip
    traj.to_csv(tmp_path / "pos.csv", index=False)
    write_sensor(nominal, tmp_path / "nominal.toml")
    r = CliRunner().invoke(main, ["calibrate", "--sensor", str(tmp_path / "nominal.toml"), "--gcps",
                                  str(tmp_path / "obs.csv"), "--trajectory", str(tmp_path / "pos.csv"),
                                  "--free", "time_offset", "--json", "-o", str(tmp_path / "cal.toml")])  # fmt: skip
    assert r.exit_code == 0, r.output
    import json

    out = json.loads(r.output[r.output.index("{") :])
    assert out["parameters"] == ["time_offset.dt"]
    est, sigma = out["estimate"][0], out["sigma"][0]
    assert abs(est - 0.08) <= min(3 * sigma, 0.004), out


def test_red_frames_against_a_near_infrared_reference_are_refused(scene):
    """Band 3 (red) frames against a band 4 (near-infrared) reference: no frame is registered — each refused
    for too few matches (measured: 2–5 SIFT matches near the prediction, 1–3 correlated tiles)."""
    from boresight.register import register_frames
    from boresight.simulate.registration import reference_of

    nominal = _nominal()
    true = nominal.with_values_deg(boresight=list(TRUE_BORESIGHT_DEG))
    frames, images = _looks(scene, true, nominal, band=3)
    reg = register_frames(nominal, frames, images, reference_of(scene, 4), scene.dem_reference)
    assert reg.registered == 0
    assert reg.report["status"].tolist() == ["too_few_matches"] * 3
    assert all("within 64 px of the prediction" in r for r in reg.report["reason"])
    assert len(reg.observations) == 0


def test_direct_matching_against_the_ortho_fails(scene):
    """Why registration renders a predicted view: SIFT straight between an oblique frame (77° off nadir) and
    the nadir ortho finds 10–14 matches, of which a homography keeps the 4 it needs, and maps the ortho
    ≈ 190–260 px (median) from where the truth puts it.  The predicted view, on the same frames, gives 45–62
    inliers and pseudo-GCPs within ≈ 1–3 px (the tests above)."""
    import cv2
    from pyproj import Transformer

    import boresight as bs
    from boresight.register import render
    from boresight.register.match import match_direct
    from boresight.simulate.registration import LOOKS, frame_at, frame_look, reference_of

    nominal = _nominal()
    ref = reference_of(scene)
    rows, cols = ref.data.shape[1:]
    rr, cc = np.mgrid[20 : rows - 20 : 10, 20 : cols - 20 : 10]
    x, y = ref.transform @ (cc.ravel() + 0.5, rr.ravel() + 0.5)
    lon, lat = Transformer.from_crs(ref.crs, "EPSG:4326", always_xy=True).transform(x, y)
    lat, lon = np.radians(lat), np.radians(lon)
    h, _ = scene.dem_true.height(lat, lon)
    for k, (az, rel) in enumerate(LOOKS):
        f, _ = frame_at(scene, nominal, az, relative_az_deg=rel)
        image = render(nominal, f, scene.albedo[3], scene.dem_true, look=frame_look(k)).image
        n, inliers, hom = match_direct(image, ref.data[0])
        assert n <= 20 and inliers <= 6
        if hom is not None:
            p = bs.project(nominal, f.take(np.zeros(lat.size, dtype=int)), lat, lon, h)
            q = cv2.perspectiveTransform(
                np.stack([cc.ravel(), rr.ravel()], 1).astype(np.float64)[:, None], hom
            )
            inside = (p.u > 0) & (p.u < 640) & (p.v > 0) & (p.v < 480)
            miss = np.hypot(q[inside, 0, 0] - p.u[inside], q[inside, 0, 1] - p.v[inside])
            assert np.median(miss) > 100.0


# --- conventions, pinned on synthetic scenes (no external data) --------------------------------------------


def _flat_scene(h=500.0):
    from affine import Affine
    from pyproj import Transformer

    from boresight.camera import Camera
    from boresight.register import reference_from_array
    from boresight.terrain import dem_from_array

    dem = dem_from_array(np.full((60, 60), h), 33.9, 107.9, 0.004, 0.004)
    rng = np.random.default_rng(3)
    data = rng.uniform(0, 100, (200, 200)).astype(np.float32)
    xc, yc = Transformer.from_crs("EPSG:4326", "EPSG:32649", always_xy=True).transform(108.0, 34.0)
    ref = reference_from_array(data, Affine.translation(xc - 2000, yc + 2000) @ Affine.scale(20, -20),
                               "EPSG:32649")  # fmt: skip
    sensor = SensorModel(Camera.from_focal_mm(64, 48, 50.0, 10.0))
    frame = Frames.from_degrees(34.0, 108.0, 5000.0, 0, 0, 0, [0, 0], 31.5, 23.5)
    return dem, ref, sensor, frame


def test_render_pixels_are_located_as_locate_does():
    """A rendered pixel's ground is `locate`'s for that pixel (to the bit), and its value the reference
    sampled there."""
    import boresight as bs
    from boresight.register import render

    dem, ref, sensor, frame = _flat_scene()
    view = render(sensor, frame, ref, dem)
    v, u = np.mgrid[0:48, 0:64]
    loc = bs.locate(
        sensor, frame.take(np.zeros(u.size, dtype=int)).with_pixels(u.ravel(), v.ravel()), dem=dem
    )
    # the same rays through the same code: bounded in physical units all the same (1e-12 rad ≈ 6 µm, 1 µm)
    assert (
        np.max(np.abs(view.lat.ravel() - loc.lat)) < 1e-12
        and np.max(np.abs(view.lon.ravel() - loc.lon)) < 1e-12
    )
    assert np.max(np.abs(view.h.ravel() - loc.h)) < 1e-6
    assert np.allclose(
        view.image[view.ground], ref.sample(view.lat, view.lon)[view.ground], rtol=0, atol=1e-4
    )
    assert view.ground.all()


def test_reference_is_sampled_at_pixel_centres_in_its_own_crs():
    """A pixel centre's geodetic point (through the raster's own CRS, UTM 49N here) samples that pixel's value;
    a point beyond the raster is NaN."""
    from pyproj import Transformer

    _, ref, _, _ = _flat_scene()
    r, c = np.array([0, 17, 199]), np.array([0, 101, 199])
    x, y = ref.transform @ (c + 0.5, r + 0.5)
    lon, lat = Transformer.from_crs(ref.crs, "EPSG:4326", always_xy=True).transform(x, y)
    got = ref.sample(np.radians(lat), np.radians(lon))
    assert np.allclose(got, ref.data[0, r, c], atol=1e-3)
    assert np.isnan(ref.sample(np.radians([35.0]), np.radians([108.0])))[0]


def test_lambert_shading_and_haze_follow_their_formulas():
    """Flat ground under any sun keeps its value; haze is I·τ + A·(1 − τ), τ = exp(−range/haze)."""
    from boresight.register import Look, render

    dem, ref, sensor, frame = _flat_scene()
    plain = render(sensor, frame, ref, dem)
    lit = render(sensor, frame, ref, dem, look=Look(sun_az_deg=135, sun_el_deg=40))
    assert np.allclose(lit.image, plain.image, rtol=1e-6)
    hazy = render(sensor, frame, ref, dem, look=Look(haze_km=3.0, airlight=200.0))
    tau = np.exp(-plain.slant_range / 3000.0)
    assert np.allclose(hazy.image, plain.image * tau + 200.0 * (1 - tau), rtol=1e-5)


def test_slope_facing_the_sun_is_brighter_by_its_cosine():
    """A plane tilted 20° towards the sun (az 90°, el 40°): factor ambient + (1 − ambient)·cos(30°)/sin(40°)."""
    from boresight.register.render import Look, lambert
    from boresight.terrain import dem_from_array

    lon = 107.9 + 0.001 * np.arange(80)
    east_m = (lon - lon[0]) * math.radians(1) * 6_378_137 * math.cos(math.radians(34.0))
    h = np.tile(
        1000.0 - math.tan(math.radians(20)) * east_m, (80, 1)
    )  # falls to the east: faces east
    dem = dem_from_array(h, 33.96, 107.9, 0.001, 0.001)
    f = lambert(
        dem,
        np.radians([34.0]),
        np.radians([107.94]),
        Look(sun_az_deg=90, sun_el_deg=40, ambient=0.3),
    )
    want = 0.3 + 0.7 * math.cos(math.radians(30)) / math.sin(math.radians(40))
    assert f[0] == pytest.approx(want, rel=2e-3)


def test_observation_weights_enter_the_covariance():
    """A row's own σ_px replaces [noise].pixel_px; its ground σ adds J_g diag(σ_h², σ_h², σ_v²) J_gᵀ.  J_g
    against central differences of `project` over ±10 m."""
    import boresight as bs
    from boresight.calibrate.nonlinear import ground_jacobian, noise_whitening
    from boresight.calibrate.observations import Observations, ObservationWeights
    from boresight.jacobian import projection_jacobian

    dem, _, sensor, frame = _flat_scene()
    sensor = SensorModel(sensor.camera, noise=Noise(attitude_rad=(1e-4, 1e-4, 1e-4)))
    f = frame.take([0, 0]).with_pixels(np.array([10.0, 40.0]), np.array([5.0, 30.0]))
    loc = bs.locate(sensor, f, dem=dem, refraction=None)
    w = ObservationWeights(
        np.array([0.7, np.nan]), np.array([2.0, 0.0]), np.array([9.0, 0.0]), np.array([0, 0])
    )
    obs = Observations(f, loc.lat, loc.lon, loc.h, weights=w)
    jg = ground_jacobian(sensor, obs, ["boresight"])
    up = [
        bs.project(sensor, f, loc.lat, loc.lon, loc.h + s, refraction=None) for s in (10.0, -10.0)
    ]
    assert np.allclose(jg[:, 0, 2], (up[0].u - up[1].u) / 20.0, atol=1e-6)
    assert np.allclose(jg[:, 1, 2], (up[0].v - up[1].v) / 20.0, atol=1e-6)
    jac = projection_jacobian(sensor, f, loc.lat, loc.lon, loc.h, ["boresight"], engine="numba")
    l11, l21, l22 = noise_whitening(sensor, jac.d_meas, w, jg)
    nz = sensor.noise
    sig = np.array(list(nz.attitude_rad) + list(nz.gimbal_rad) + list(nz.position_m))
    jm = jac.d_meas * sig
    s = (
        jg
        * np.stack([w.gcp_sigma_horizontal_m, w.gcp_sigma_horizontal_m, w.gcp_sigma_vertical_m], 1)[
            :, None
        ]
    )
    want = jm[0] @ jm[0].T + 0.49 * np.eye(2) + s[0] @ s[0].T
    got = np.array([[l11[0] ** 2, l11[0] * l21[0]], [l11[0] * l21[0], l21[0] ** 2 + l22[0] ** 2]])
    assert np.allclose(got, want, rtol=1e-9)
    want1 = jm[1] @ jm[1].T + nz.pixel_px**2 * np.eye(2)
    got1 = np.array([[l11[1] ** 2, l11[1] * l21[1]], [l11[1] * l21[1], l21[1] ** 2 + l22[1] ** 2]])
    assert np.allclose(got1, want1, rtol=1e-9)


def test_weight_columns_are_read_and_checked(tmp_path):
    """sigma_px / gcp_sigma_*_m / pose_group are read; a negative σ is a row error naming the field."""
    from boresight.io.observations_csv import read_observations_csv

    dem, _, sensor, frame = _flat_scene()
    rows = []
    for k, s in enumerate(["0.5", "-1", ""]):
        rows.append(dict(lat_deg=34.0, lon_deg=108.0, h_m=5000.0, yaw_deg=0, pitch_deg=0, roll_deg=0,
                         alpha_deg=0, beta_deg=0, u_px=31.5, v_px=23.5, gcp_lat_deg=34.0, gcp_lon_deg=108.0,
                         gcp_h_m=500.0, sigma_px=s, gcp_sigma_vertical_m="8", pose_group="a"))  # fmt: skip
    pd.DataFrame(rows).to_csv(tmp_path / "obs.csv", index=False)
    obs, errors, _ = read_observations_csv(tmp_path / "obs.csv", sensor)
    assert [(e.row, e.field) for e in errors] == [(2, "sigma_px")]
    assert obs.n == 2
    assert np.allclose(obs.weights.sigma_px, [0.5, np.nan], equal_nan=True)
    assert obs.weights.group_size.tolist() == [2, 2]
    assert np.all(np.isnan(obs.weights.gcp_sigma_horizontal_m))


def test_register_refuses_a_dem_without_a_stated_sigma(tmp_path):
    """A GeoTIFF DEM has no σ of its own: register asks for --dem-sigma-m rather than weight its pseudo-GCPs as
    the truth (exit 2, the option named)."""
    from click.testing import CliRunner

    from boresight.cli import main
    from boresight.io import write_sensor
    from boresight.terrain.dem import write_dem_geotiff

    dem, ref, sensor, frame = _flat_scene()
    write_dem_geotiff(tmp_path / "dem.tif", dem.h, 33.9, 107.9, 0.004, 0.004)
    import rasterio

    with rasterio.open(tmp_path / "ref.tif", "w", driver="GTiff", width=200, height=200, count=1,
                       dtype="float32", crs=ref.crs, transform=ref.transform) as dst:  # fmt: skip
        dst.write(ref.data[:1])
    write_sensor(sensor, tmp_path / "s.toml")
    img = np.zeros((48, 64), np.float32)
    from boresight.pipeline.register import write_image

    write_image(tmp_path / "f.tif", img)
    pd.DataFrame([dict(image="f.tif", lat_deg=34.0, lon_deg=108.0, h_m=5000.0, yaw_deg=0, pitch_deg=0,
                       roll_deg=0, alpha_deg=0, beta_deg=0)]).to_csv(tmp_path / "frames.csv", index=False)  # fmt: skip
    args = ["register", "--sensor", str(tmp_path / "s.toml"), "--frames", str(tmp_path / "frames.csv"),
            "--reference", str(tmp_path / "ref.tif"), "--dem", str(tmp_path / "dem.tif"), "--dem-datum",
            "ellipsoid", "--reference-ce90-m", "10", "-o", str(tmp_path / "obs.csv")]  # fmt: skip
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2 and "--dem-sigma-m" in r.output
    # with the σ said, the blank frame is refused for what it is, and nothing is written: exit 2
    r = CliRunner().invoke(main, args + ["--dem-sigma-m", "5"])
    assert r.exit_code == 2, r.output
    assert "refused (too_few_matches)" in r.output and "no frame registered" in r.output
    assert not (tmp_path / "obs.csv").exists()


def test_sample_kit_ground_video_registers_through_its_klv(tmp_path):
    """`sample --ground` → `register --video ground.ts` (each frame posed by its own KLV) → `calibrate`: the
    sample's true boresight error (0.02, −0.015, 0.01)° from the video alone.  Measured (all 50 frames): every
    frame registered, errors (0.0021, −0.0008, −0.0006)° with σ (0.0057, 0.021, 0.0052)° — σ dominated by the
    sensor file's 0.008° of attitude noise a frame, which one heading cannot average away; every other frame
    here (25): (0.0206, −0.0098, 0.0079)°, σ (0.0079, 0.029, 0.0071)°, asserted within 1σ.  `--frames-at` picks
    frames by their video index."""
    import json

    from click.testing import CliRunner

    from boresight.cli import main
    from boresight.simulate.sample import TRUE_BORESIGHT_DEG as SAMPLE_TRUE
    from boresight.simulate.sample import write_sample

    files = write_sample(tmp_path, ground=True)
    assert files["ground.ts"].exists() and files["reference.tif"].exists()
    d = str(tmp_path)
    common = ["--sensor", f"{d}/sensor.toml", "--video", f"{d}/ground.ts", "--reference", f"{d}/reference.tif",
              "--dem", f"{d}/dem.tif", "--dem-datum", "egm96", "--dem-sigma-m", "0", "--reference-ce90-m", "0"]  # fmt: skip
    run = CliRunner().invoke
    r = run(main, ["register", *common, "--frames-at", "0,25,49", "-o", f"{d}/three.csv"])
    assert r.exit_code == 0, r.output
    three = pd.read_csv(tmp_path / "three.csv")
    assert sorted(three["frame_index"].unique()) == [0, 25, 49]
    r = run(
        main,
        ["register", *common, "--every", "2", "--report", f"{d}/rep.csv", "-o", f"{d}/obs.csv"],
    )
    assert r.exit_code == 0, r.output
    rep = pd.read_csv(tmp_path / "rep.csv")
    assert len(rep) == 25 and (rep["status"] == "registered").all()
    r = run(main, ["calibrate", "--sensor", f"{d}/sensor.toml", "--gcps", f"{d}/obs.csv", "--free", "boresight",
                   "--json", "-o", f"{d}/cal.toml"])  # fmt: skip
    assert r.exit_code == 0, r.output
    out = json.loads(r.output[r.output.index("{") :])
    err = np.array(out["estimate"]) - np.array(SAMPLE_TRUE)
    assert np.all(np.abs(err) <= np.array(out["sigma"])), (err, out["sigma"])


def test_a_frame_whose_image_is_missing_is_said_and_the_others_registered(tmp_path):
    """One frame's image missing (or of another size): that frame `bad_input` with the reason, the rest go on
    (here a blank frame, refused for what it is), nothing thrown."""
    from boresight.register import register_frames
    from boresight.sensor import concat_frames

    dem, ref, sensor, frame = _flat_scene()
    frames = concat_frames([frame, frame])

    def images(k):
        if k == 0:
            raise InputError("--image f.tif: not an image rasterio can read")
        return np.zeros((48, 64))

    from boresight.errors import InputError

    reg = register_frames(sensor, frames, images, ref, dem, keep_views=True)
    assert reg.report["status"].tolist() == ["bad_input", "too_few_matches"]
    assert "not an image" in reg.report["reason"].iloc[0] and reg.views[0] is None
    wrong = register_frames(sensor, frames.take([0]), [np.zeros((10, 10))], ref, dem)
    assert (
        wrong.report["status"].tolist() == ["bad_input"]
        and "≠ the camera's" in wrong.report["reason"].iloc[0]
    )


def test_a_geographic_reference_on_0_to_360_longitudes_is_sampled_across_the_antimeridian():
    """A reference in degrees spanning 179.9°…180.1° E as 0–360° longitudes: the points at 179.95° and
    −179.95° (= 180.05°) sample its pixels, not NaN."""
    from affine import Affine

    from boresight.register import reference_from_array

    data = np.arange(20 * 20, dtype=np.float32).reshape(20, 20)
    ref = reference_from_array(
        data, Affine.translation(179.9, 0.1) @ Affine.scale(0.01, -0.01), "EPSG:4326"
    )
    got = ref.sample(np.radians([0.095, 0.095]), np.radians([179.905, -179.905]))
    assert np.allclose(got, [data[0, 0], data[0, 19]], atol=1e-3)
