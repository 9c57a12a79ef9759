"""From detections to tracks (issue 46, docs/track.md): the tracker on a simulated long-range scene, its
products, and the real Sitrec truck track end to end."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("stonesoup")

from click.testing import CliRunner  # noqa: E402

from boresight.cli import main  # noqa: E402


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def scene_run():
    from boresight.pipeline.surface import surface_from
    from boresight.pipeline.track import track_table
    from boresight.simulate.tracks import track_scene

    sc = track_scene(seed=1)
    tracks, located, errors = track_table(
        sc.sensor, sc.detections, surface_from(height_m=300.0, height_sigma_m=0.0)
    )
    assert not errors
    return sc, tracks, located


def test_vehicles_are_followed_better_than_single_looks(scene_run):
    """Six vehicles at 5–20 m/s seen from 40 km for 60 s at 2 Hz: a pointing error of 0.003° per axis drawn per
    frame (shared by its detections), 0.7 px of pixel noise, 90 % detection, 2 false detections a frame.
    Measured over seeds 1–4: each vehicle followed by one track for 96.7–99.2 % of the frames it is seen in;
    track position RMS 5.1–5.9 m where single detections are 11.1–11.7 m off; speed RMS 1.0–1.6 m/s; course RMS
    4.8–9.8°; no false track, no identity switch (seed 1 asserted)."""
    from boresight.simulate.tracks import score_tracks

    sc, tracks, located = scene_run
    s = score_tracks(sc, tracks, located)
    assert min(s["coverage_by_one_track"]) >= 0.96
    assert s["track_rms_m"] <= 0.55 * s["single_rms_m"]
    assert 10.5 <= s["single_rms_m"] <= 12.5
    assert s["speed_rms_mps"] <= 1.7 and s["course_rms_deg"] <= 10.5
    assert s["false_tracks"] == 0 and s["id_switches"] == 0 and s["tracks"] == 6


def test_the_track_covariance_is_honest(scene_run):
    """The normalised error of the confirmed positions, dᵀ C⁻¹ d (2 degrees of freedom: mean 2 if C is the
    error's covariance): measured 1.59–1.87 over seeds 1–4 — slightly conservative, never overconfident."""
    from boresight.simulate.tracks import _en_of, _seconds

    sc, tracks, _ = scene_run
    live = tracks[tracks["status"] == "confirmed"]
    en = _en_of(sc, live["lat_deg"].to_numpy(), live["lon_deg"].to_numpy(), live["h_m"].to_numpy())
    truth = np.stack([sc.truth_en(t) for t in _seconds(live["time"])])
    d = truth - en[:, None, :]
    d = d[np.arange(len(d)), np.argmin(np.linalg.norm(d, axis=2), axis=1)]
    c = np.stack(
        [[live["cov_ee_m2"], live["cov_en_m2"]], [live["cov_en_m2"], live["cov_nn_m2"]]]
    ).transpose(2, 0, 1)
    nees = np.einsum("ni,nij,nj->n", d, np.linalg.inv(c), d)
    assert 1.4 <= float(np.mean(nees)) <= 2.2


def test_association_is_stone_soups():
    """The vectorised gate + assignment gives the tracks Stone Soup's GNNWith2DAssignment over a
    DistanceHypothesiser (Mahalanobis) gives, row for row, on 20 s of the scene (7–11× faster at 40 targets:
    benchmarks/bench_track.py)."""
    from boresight.pipeline.surface import surface_from
    from boresight.pipeline.track import locate_detections
    from boresight.simulate.tracks import track_scene
    from boresight.track import run_tracker

    sc = track_scene(seed=3, duration_s=20.0)
    det, _, _ = locate_detections(
        sc.sensor, sc.detections, surface_from(height_m=300.0, height_sigma_m=0.0)
    )
    ours = run_tracker(det)
    theirs = run_tracker(det, association="stonesoup")
    assert len(ours) == len(theirs) > 100
    assert (ours["track_id"] == theirs["track_id"]).all() and (
        ours["status"] == theirs["status"]
    ).all()
    assert np.allclose(
        ours[["lat_deg", "lon_deg", "speed_mps"]], theirs[["lat_deg", "lon_deg", "speed_mps"]]
    )


def test_what_does_not_average_away_stays_in_the_covariance():
    """With a DEM-like height error of 10 m (the same under a vehicle for many frames), each track's reported
    covariance is its filter's plus that bias: never below the bias of its last detection, however many
    detections were fused."""
    from boresight.pipeline.surface import surface_from
    from boresight.pipeline.track import track_table
    from boresight.simulate.tracks import track_scene

    sc = track_scene(seed=2, duration_s=20.0)
    tracks, located, _ = track_table(
        sc.sensor, sc.detections, surface_from(height_m=300.0, height_sigma_m=10.0)
    )
    live = tracks[tracks["status"] == "confirmed"]
    by_row = located.set_index("row")
    b = by_row.loc[live["detection_row"].to_numpy()]
    total = np.stack(
        [[live["cov_ee_m2"], live["cov_en_m2"]], [live["cov_en_m2"], live["cov_nn_m2"]]]
    )
    bias = np.stack(
        [[b["bias_cov_ee_m2"], b["bias_cov_en_m2"]], [b["bias_cov_en_m2"], b["bias_cov_nn_m2"]]]
    )
    diff = (total - bias.astype(float)).transpose(2, 0, 1)
    assert np.all(
        np.linalg.eigvalsh(diff) > -1e-3
    )  # total − bias is positive semi-definite (4-digit columns)
    assert (
        float(np.median(b["bias_cov_nn_m2"] + b["bias_cov_ee_m2"])) > 50.0
    )  # the 10 m does reach the ground


def test_track_command_writes_csv_geopackage_and_cot(scene_run, tmp_path):
    """`boresight track`: TRACKS.csv with the documented columns, one GeoPackage LineString per track and a
    point per update, CoT events with a stable uid per track and <track course speed>."""
    from pyogrio import read_dataframe

    from boresight.io import write_sensor
    from boresight.track import TRACK_COLUMNS

    sc, tracks, _ = scene_run
    sc.detections.to_csv(tmp_path / "det.csv", index=False)
    write_sensor(sc.sensor, tmp_path / "s.toml")
    r = run("track", "--sensor", tmp_path / "s.toml", "--frames", tmp_path / "det.csv", "--height", "300",
            "--height-sigma-m", "0", "--gpkg", tmp_path / "t.gpkg", "--cot", tmp_path / "t.cot",
            "-o", tmp_path / "tracks.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "905 of 905 detections located → 6 track(s)" in r.output
    out = pd.read_csv(tmp_path / "tracks.csv")
    assert tuple(out.columns) == TRACK_COLUMNS
    assert {"confirmed", "coasting"} <= set(out["status"]) <= {"confirmed", "coasting", "deleted"}
    # the command line's rows are the library's (its tentative rows left out)
    lib = tracks[tracks["status"] != "tentative"].reset_index(drop=True)
    assert (
        np.allclose(out["lat_deg"], lib["lat_deg"]) and (out["track_id"] == lib["track_id"]).all()
    )
    lines = read_dataframe(tmp_path / "t.gpkg", layer="tracks")
    assert sorted(lines["track_id"]) == sorted(out["track_id"].unique())
    points = read_dataframe(tmp_path / "t.gpkg", layer="track_points")
    assert len(points) == int(out["status"].isin(["confirmed", "coasting"]).sum())
    import xml.etree.ElementTree as ET

    events = [ET.fromstring(x) for x in (tmp_path / "t.cot").read_text().splitlines()]
    assert len(events) == len(points)
    assert {e.get("uid") for e in events} == {
        f"boresight-track-{t}" for t in out["track_id"].unique()
    }
    first = events[0]
    assert first.get("type") == "a-u-G" and first.get("how") == "m-f"
    trk = first.find("detail/track")
    row = out[out["status"].isin(["confirmed", "coasting"])].iloc[0]
    assert float(trk.get("course")) == pytest.approx(row["course_deg"], abs=0.01)
    assert float(trk.get("speed")) == pytest.approx(row["speed_mps"], abs=1e-3)
    assert float(first.find("point").get("ce")) == pytest.approx(row["ce90_m"] / 2.1460, abs=0.06)


def test_the_sitrec_truck_track_end_to_end(shared_data, tmp_path):
    """The real truck track (146 pixel rows of a Sitrec video) on the real Truck.klv flight: `klv --targets`
    then `track`.  The last row has no pose (after the last packet): a row error, said, exit 1, the rest
    tracked.  The KLV's poses, interpolated at 30 fps between 5 Hz packets while the turret slews, move the
    located truck by up to 300 m/s between frames; with --extra-sigma-m 5 the tracker keeps it in 4 tracks, the
    longest 91 of 145 detections, at a median 28.1 m/s (101 km/h: a truck on the interstate), course 200°."""
    from _media import make_ts, split_klv

    pk = split_klv((shared_data / "misb0601_sitrec/Truck.klv").read_bytes())
    ts = make_ts(tmp_path / "truck.ts", [[(b, t - pk[0][1]) for b, t in pk]])
    r = run("klv", ts, "--targets", shared_data / "misb0601_sitrec/truck-track.csv", "--target-columns",
            "frame_index=Frame,u_px=X pixels,v_px=Y pixels", "--frame-index-base", "1", "--width-px", "1280",
            "--height-px", "720", "--sensor-out", tmp_path / "s720.toml", "-o", tmp_path / "det.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    r = run("track", "--sensor", tmp_path / "s720.toml", "--frames", tmp_path / "det.csv", "--height-from",
            "klv_frame_center_h_msl_m", "--height-sigma-m", "5", "--extra-sigma-m", "5", "-o",
            tmp_path / "tracks.csv")  # fmt: skip
    assert (
        r.exit_code == 1 and "row 146" in r.output and "145 of 146 detections located" in r.output
    )
    t = pd.read_csv(tmp_path / "tracks.csv")
    counts = t["track_id"].value_counts()
    assert len(counts) <= 4 and counts.iloc[0] >= 85
    confirmed = t[t["status"] == "confirmed"]
    assert 25.0 <= float(confirmed["speed_mps"].median()) <= 32.0
    json.dumps(t.head(1).to_dict("records"))  # a plain table


def test_the_report_draws_tracks_with_their_ids(scene_run, tmp_path):
    """`boresight report --tracks`: a line per track and its last position, labelled with its id."""
    _, tracks, _ = scene_run
    tracks[tracks["status"] != "tentative"].to_csv(tmp_path / "t.csv", index=False)
    r = run("report", "--tracks", tmp_path / "t.csv", "-o", tmp_path / "r.html")
    assert r.exit_code == 0, r.output
    assert "tracks 6, track heads 6" in r.output
    html = (tmp_path / "r.html").read_text()
    assert all(f'"label":"T000{k}"' in html for k in range(1, 7))


def test_a_track_across_the_antimeridian(tmp_path):
    """A vehicle driving east at 10 m/s across 180°: one track (the tangent plane is ECEF's, longitudes never
    subtracted), speed 10 m/s and course 90° within the noise, its GeoPackage line cut at ±180° into two parts
    inside [−180°, 180°]."""
    import math

    from pyogrio import read_dataframe

    from boresight.track import Detections, run_tracker
    from boresight.track.products import write_track_layers

    rng = np.random.default_rng(4)
    t = np.arange(0.0, 60.0, 1.0)
    east_m = -300.0 + 10.0 * t + rng.normal(0.0, 2.0, t.size)
    lon = np.radians(180.0) + east_m / 6_378_137.0
    lon = np.where(lon > math.pi, lon - 2 * math.pi, lon)  # as a locator writes them: (−180°, 180°]
    cov = np.repeat((4.0 * np.eye(2))[None], t.size, axis=0)
    det = Detections(1.8e9 + t, np.full(t.size, 0.001), lon, np.zeros(t.size), cov, np.zeros_like(cov),
                     np.arange(1, t.size + 1))  # fmt: skip
    tracks = run_tracker(det)
    live = tracks[tracks["status"] == "confirmed"]
    assert live["track_id"].nunique() == 1
    late = live.iloc[-20:]
    assert abs(float(late["speed_mps"].median()) - 10.0) < 0.5
    assert abs(float(late["course_deg"].median()) - 90.0) < 3.0
    write_track_layers(tracks, tmp_path / "t.gpkg")
    line = read_dataframe(tmp_path / "t.gpkg", layer="tracks").geometry.iloc[0]
    assert line.geom_type == "MultiLineString" and len(line.geoms) == 2
    x0, _, x1, _ = line.bounds
    assert -180.0 <= x0 and x1 <= 180.0
