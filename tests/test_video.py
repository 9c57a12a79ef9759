"""Video in (issue 11): MPEG-TS built here with PyAV from the shared Truck.klv packets and from synthetic ST 0601
streams; rows from a video equal rows from the raw KLV; time alignment, gaps, latency; stills; targets and VMTI;
layers; damaged and hostile inputs."""

from __future__ import annotations

import io

from click.testing import CliRunner
import numpy as np
import pandas as pd
import pytest

from _media import encode_0601, frame_number, make_ts, mutate, split_klv, synthetic_flight
from boresight.cli import main

av = pytest.importorskip("av")


def run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=True)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r


@pytest.fixture(scope="module")
def truck(shared_data, tmp_path_factory):
    """Truck.klv's 711 packets, each at the PTS of its precision time stamp, in a 29.97 fps MPEG-2 TS."""
    d = tmp_path_factory.mktemp("truck")
    data = (shared_data / "misb0601_sitrec/Truck.klv").read_bytes()
    pk = split_klv(data)
    t0 = pk[0][1]
    ts = make_ts(d / "truck.ts", [[(b, t - t0) for b, t in pk]])
    return d, ts, shared_data / "misb0601_sitrec/Truck.klv", t0


def _csv(r):
    return pd.read_csv(io.StringIO(r.stdout), dtype=str, keep_default_na=False)


def test_ts_rows_equal_raw_rows_tag_for_tag(truck):
    d, ts, raw, _ = truck
    a = run("klv", ts, "--width-px", 1920, "--height-px", 1080)
    b = run("klv", raw)
    assert a.exit_code == 0 and b.exit_code == 0, a.stderr + b.stderr
    ta, tb = _csv(a), _csv(b)
    assert len(ta) == len(tb) == 711
    same = [c for c in tb.columns if c not in ("klv_offset", "pts_s", "pts_source")]
    for c in same:
        assert ta[c].tolist() == tb[c].tolist(), c
    assert (ta.pts_source == "pts").all() and (tb.pts_source == "time").all()
    # the PTS are the time stamps (90 kHz clock: ≤ 5.6 µs of rounding, plus the float text)
    assert np.abs(ta.pts_s.astype(float) - tb.pts_s.astype(float)).max() < 1e-5


def test_list_and_detection_by_content(truck, tmp_path):
    d, ts, raw, _ = truck
    r = run("klv", ts, "--list")
    assert r.exit_code == 0
    assert r.stdout.splitlines() == [
        "stream 0: video mpeg2video  160×90, 29.97 fps",
        "stream 1: data klv (asynchronous metadata, ST 0601)",
    ]
    # content, not extension: the TS named .klv and the raw KLV named .ts
    (tmp_path / "video.klv").write_bytes(ts.read_bytes())
    (tmp_path / "raw.ts").write_bytes(raw.read_bytes())
    assert len(_csv(run("klv", tmp_path / "video.klv"))) == 711
    assert len(_csv(run("klv", tmp_path / "raw.ts"))) == 711
    assert run("klv", tmp_path / "raw.ts", "--list").stdout.startswith(
        f"{tmp_path / 'raw.ts'}: a raw KLV byte stream"
    )


def test_at_frames_lies_on_the_interpolated_trajectory(truck):
    """A row per video frame: position on the ECEF chord between the bracketing packets, attitude on the
    rotation arc, frames beyond the last packet klv_gap; the frames locate."""
    from scipy.spatial.transform import Rotation, Slerp

    from boresight.geodesy import geodetic2ecef

    d, ts, raw, _ = truck
    r = run("klv", ts, "--at", "frames", "--sensor-out", d / "s.toml")
    assert r.exit_code == 0, r.stderr
    fr = _csv(r)
    pk = _csv(run("klv", ts))
    assert len(fr) == 4460 and fr.frame_index.tolist() == [str(k) for k in range(4460)]
    ok = fr.klv_status == "ok"
    assert ok.sum() == 4430 and (fr.klv_status[~ok] == "klv_gap").all()
    assert (fr.lat_deg[~ok] == "").all()  # no invented pose
    tp = pk.pts_s.astype(float).to_numpy()
    f = fr[ok]
    t = f.pts_s.astype(float).to_numpy()
    j = np.clip(np.searchsorted(tp, t, side="right") - 1, 0, len(tp) - 2)
    w = (t - tp[j]) / (tp[j + 1] - tp[j])
    r_ = np.radians

    def ecef(tab, idx):
        return geodetic2ecef(
            r_(tab.lat_deg.astype(float).to_numpy()[idx]),
            r_(tab.lon_deg.astype(float).to_numpy()[idx]),
            tab.h_m.astype(float).to_numpy()[idx],
        )

    chord = ecef(pk, j) + w[:, None] * (ecef(pk, j + 1) - ecef(pk, j))
    got = ecef(f, np.arange(len(f)))
    assert np.linalg.norm(got - chord, axis=1).max() < 1e-3  # on the chord (CSV rounding)
    rot = Rotation.from_euler(
        "ZYX", pk[["yaw_deg", "pitch_deg", "roll_deg"]].astype(float).to_numpy(), degrees=True
    )
    expected = Slerp(tp, rot)(t)
    have = Rotation.from_euler(
        "ZYX", f[["yaw_deg", "pitch_deg", "roll_deg"]].astype(float).to_numpy(), degrees=True
    )
    assert np.degrees((expected.inv() * have).magnitude()).max() < 1e-6
    loc = run(
        "locate",
        "--sensor",
        d / "s.toml",
        "--frames",
        "-",
        "--height-from",
        "klv_frame_center_h_msl_m",
    )
    assert loc.exit_code == 2  # stdin is empty here: a usage check only
    (d / "fr.csv").write_text(r.stdout)
    loc = run(
        "locate",
        "--sensor",
        d / "s.toml",
        "--frames",
        d / "fr.csv",
        "--height-from",
        "klv_frame_center_h_msl_m",
    )
    assert loc.exit_code == 0, loc.stderr
    out = _csv(loc)
    assert out.status.value_counts().to_dict() == {"ok": 4430, "klv_gap": 30}


def test_heading_across_north_is_interpolated_on_the_rotation_group(tmp_path):
    """Heading 359.x → 0.x between two packets: the frame between them looks north, not south."""
    pk, vals = synthetic_flight(40, rate_hz=2.0, heading0=355.0, turn_deg_s=4.0)
    ts = make_ts(tmp_path / "wrap.ts", [pk], fps=10.0)
    fr = _csv(run("klv", ts, "--at", "frames"))
    ok = fr.klv_status == "ok"
    yaw = fr.yaw_deg[ok].astype(float).to_numpy()
    step = np.abs((np.diff(yaw) + 180.0) % 360.0 - 180.0)
    assert step.max() < 0.41  # 0.4° per 0.1 s, never a 180° excursion
    cross = (yaw > 359.0) | (yaw < 1.0)
    assert cross.sum() >= 4


def test_gap_latency_and_max_gap(tmp_path):
    pk, _ = synthetic_flight(20, rate_hz=5.0)
    pk = pk[:8] + pk[14:]  # 1.4 s without metadata
    ts = make_ts(tmp_path / "gap.ts", [pk], fps=10.0)
    fr = _csv(run("klv", ts, "--at", "frames"))
    t = fr.pts_s.astype(float)
    inside = (t > 1.4 + 1e-6) & (t < 2.8 - 1e-6)
    assert (fr.klv_status[inside] == "klv_gap").all() and inside.sum() == 13
    assert (fr.klv_status[(t <= 1.4) & (t >= 0)] == "ok").all()
    loose = _csv(run("klv", ts, "--at", "frames", "--max-gap-s", "2"))
    assert (loose.klv_status[inside] == "ok").all()
    lag = _csv(run("klv", ts, "--klv-latency-ms", "250"))
    base = _csv(run("klv", ts))
    assert np.allclose(lag.pts_s.astype(float), base.pts_s.astype(float) - 0.25, atol=1e-9)


def test_missing_repeated_and_out_of_order_pts_fall_back_to_the_time_stamp(tmp_path):
    pk, vals = synthetic_flight(30, rate_hz=5.0)
    from _media import write_sync_klv_ts

    bad = list(pk)
    bad[5] = (bad[5][0], None)  # no PTS
    bad[10] = (bad[10][0], bad[9][1])  # repeated
    bad[20] = (bad[20][0], 1.0)  # out of order (4.0 s expected)
    ts = write_sync_klv_ts(
        tmp_path / "pts.ts", bad, sync=False
    )  # PTS the FFmpeg muxer would refuse
    r = run("klv", ts)
    t = _csv(r)
    src = t.pts_source.tolist()
    assert [k for k, s in enumerate(src) if s != "pts"] == [5, 10, 20]
    assert all(src[k] == "time" for k in (5, 10, 20))
    assert np.allclose(t.pts_s.astype(float), np.arange(30) / 5.0, atol=2e-5)


def test_sroll_357_flows_and_missing_hfov_is_flagged_not_invented(tmp_path):
    pk, vals = synthetic_flight(6, sensor_rel_roll_deg=357.0)
    no_hfov = [dict(v) for v in vals]
    del no_hfov[2]["sensor_hfov_deg"]
    packets = [(encode_0601(v), k / 5.0) for k, v in enumerate(no_hfov)]
    ts = make_ts(tmp_path / "h.ts", [packets], fps=10.0)
    fr = _csv(run("klv", ts, "--sensor-out", tmp_path / "s.toml"))
    assert float(fr.sroll_deg[0]) == pytest.approx(357.0, abs=1e-6)
    assert fr.klv_status.tolist() == ["ok", "ok", "invalid_input", "ok", "ok", "ok"]
    assert fr.klv_problem[2] == "tag 16 (hfov_deg) missing" and fr.hfov_deg[2] == ""
    (tmp_path / "f.csv").write_text(fr.to_csv(index=False))
    loc = run(
        "locate", "--sensor", tmp_path / "s.toml", "--frames", tmp_path / "f.csv", "--height", "500"
    )
    assert loc.exit_code == 1
    assert loc.stderr.strip().splitlines() == [
        "ERROR: row 3: klv_status='invalid_input': tag 16 (hfov_deg) missing"
    ]
    assert _csv(loc).status.tolist() == [
        "ok",
        "ok",
        "invalid_input",
        "ok",
        "ok",
        "ok",
    ]  # 357° located
    given = _csv(run("klv", ts, "--hfov-deg", "4.5"))
    assert given.klv_status.tolist() == ["ok"] * 6 and float(given.hfov_deg[2]) == 4.5
    assert given.klv_hfov_source[2] == "--hfov-deg" and given.klv_hfov_source[1] == "tag16"


def test_klv_writer_and_frames_reader_share_one_range_table():
    """Every value ST 0601 can carry for a pose tag lies in the frames reader's range for that column (HFOV/VFOV:
    all but the degenerate 0° and 180°)."""
    from boresight.klv.frames import POSE_FIELDS
    from boresight.klv.st0601 import TAGS

    by_name = {name: (kind, par) for _, (name, kind, par) in TAGS.items()}
    source = {
        "lat_deg": "sensor_lat_deg",
        "lon_deg": "sensor_lon_deg",
        "h_m": "sensor_ellipsoid_height_m",
        "yaw_deg": "platform_heading_deg",
        "pitch_deg": "platform_pitch_full_deg",
        "roll_deg": "platform_roll_full_deg",
        "az_deg": "sensor_rel_az_deg",
        "el_deg": "sensor_rel_el_deg",
        "sroll_deg": "sensor_rel_roll_deg",
        "hfov_deg": "sensor_hfov_deg",
        "vfov_deg": "sensor_vfov_deg",
    }
    for col, (f, _) in POSE_FIELDS.items():
        kind, par = by_name[source[col]]
        lo, hi = par if kind == "u" else (-par, par)
        if col in ("hfov_deg", "vfov_deg"):
            lo, hi = lo + 1e-6, hi - 1e-3
        if col == "h_m":
            lo, hi = lo - 110.0, hi + 110.0  # tag 15 (MSL) + N
        assert f.lo <= lo and hi <= f.hi, (col, (lo, hi), (f.lo, f.hi))


def test_several_klv_streams_and_stream_choice(tmp_path):
    a, _ = synthetic_flight(10)
    b, _ = synthetic_flight(10, heading0=90.0)
    junk = [(b"\x00\x01\x02 not klv", k / 5.0) for k in range(10)]
    ts = make_ts(tmp_path / "multi.ts", [junk, a, b], fps=10.0)
    listing = run("klv", ts, "--list").stdout.splitlines()
    assert listing[1:] == [
        "stream 1: data klv (asynchronous metadata)",
        "stream 2: data klv (asynchronous metadata, ST 0601)",
        "stream 3: data klv (asynchronous metadata, ST 0601)",
    ]
    first = _csv(run("klv", ts))
    third = _csv(run("klv", ts, "--stream", "3"))
    assert float(first.yaw_deg[0]) == pytest.approx(350.0, abs=0.01)
    assert float(third.yaw_deg[0]) == pytest.approx(90.0, abs=0.01)
    r = run("klv", ts, "--stream", "0")
    assert r.exit_code == 2 and "--stream 0 is not a KLV data stream" in r.stderr


def test_sync_and_async_metadata(tmp_path):
    """Asynchronous KLV (stream type 0x06, KLVA registration) is what PyAV muxes; synchronous metadata (0x15,
    a metadata descriptor and AU cells) is written by a small TS writer in tests/_media.py."""
    from _media import write_sync_klv_ts

    pk, vals = synthetic_flight(12)
    ts = write_sync_klv_ts(tmp_path / "sync.ts", pk)
    listing = run("klv", ts, "--list").stdout
    assert "synchronous metadata, ST 0601" in listing, listing
    t = _csv(run("klv", ts))
    assert len(t) == 12 and (t.klv_status == "ok").all()
    assert np.allclose(t.pts_s.astype(float), np.arange(12) / 5.0, atol=2e-5)
    asy = make_ts(tmp_path / "async.ts", [pk], fps=10.0)
    assert "stream 1: data klv (asynchronous metadata, ST 0601)" in run("klv", asy, "--list").stdout
    ta = _csv(run("klv", asy, "--width-px", 1920, "--height-px", 1080))
    cols = [c for c in t.columns if c not in ("klv_offset",)]
    assert ta[cols].equals(t[cols])  # the same rows from either kind of stream


def test_stills_are_the_frames_asked_for(truck, tmp_path):
    from PIL import Image

    d, ts, _, _ = truck
    for k in (0, 1, 100, 2997, 4459):
        r = run("frame", ts, "--frame-index", k, "-o", tmp_path / "f.png")
        assert r.exit_code == 0, r.stderr
        assert frame_number(np.asarray(Image.open(tmp_path / "f.png"))) == k
    r = run(
        "frame",
        ts,
        "--pts-s",
        "100.0",
        "-o",
        tmp_path / "p.png",
        "--frames-out",
        tmp_path / "p.csv",
    )
    assert r.exit_code == 0
    assert frame_number(np.asarray(Image.open(tmp_path / "p.png"))) == 2997  # 100 s × 29.97 fps
    row = pd.read_csv(tmp_path / "p.csv", dtype=str, keep_default_na=False)
    fr = _csv(run("klv", ts, "--at", "frames"))
    assert row.to_dict("records") == fr[fr.frame_index == "2997"].to_dict("records")
    assert run("frame", ts, "--frame-index", "99999", "-o", tmp_path / "x.png").exit_code == 2
    assert run("frame", ts, "-o", tmp_path / "x.png").exit_code == 2


def test_truck_track_to_the_ground(truck):
    """The real truck track (Frame 1-based at 29.97 fps, 'X pixels', 'Y pixels') joined to the poses, located."""
    d, ts, raw, _ = truck
    track = raw.parent / "truck-track.csv"
    r = run(
        "klv",
        ts,
        "--targets",
        track,
        "--target-columns",
        "frame_index=Frame,u_px=X pixels,v_px=Y pixels",
        "--frame-index-base",
        "1",
        "--width-px",
        "1280",
        "--height-px",
        "720",
        "--sensor-out",
        d / "s720.toml",
    )
    assert r.exit_code == 0, r.stderr
    t = _csv(r)
    src = pd.read_csv(track, encoding="utf-8-sig")
    assert len(t) == len(src) == 146
    # the last tracked frame (4438, 148.05 s) lies after the last packet (147.8 s): no pose invented
    assert (t.klv_status[:-1] == "ok").all() and t.klv_status.iloc[-1] == "klv_gap"
    assert t.frame_index.astype(int).tolist() == (src.Frame - 1).tolist()
    assert np.allclose(t.u_px.astype(float), src["X pixels"]) and np.allclose(
        t.v_px.astype(float), src["Y pixels"]
    )
    (d / "targets.csv").write_text(r.stdout)
    loc = run(
        "locate",
        "--sensor",
        d / "s720.toml",
        "--frames",
        d / "targets.csv",
        "--height-from",
        "klv_frame_center_h_msl_m",
        "--uncertainty",
        "--height-sigma-m",
        "5",
    )
    assert loc.exit_code == 0, loc.stderr
    out = _csv(loc)
    assert out.status.value_counts().to_dict() == {"ok": 145, "klv_gap": 1}
    out = out[out.status == "ok"]
    lat, lon = out.target_lat_deg.astype(float), out.target_lon_deg.astype(float)
    assert lat.between(41.05, 41.15).all() and lon.between(-104.9, -104.8).all()
    (d / "located.csv").write_text(loc.stdout)


def test_vmti_detections_to_rows(tmp_path):
    from boresight.klv.st0903 import decode_vmti, encode_vmti

    pk, vals = synthetic_flight(5)
    packets = []
    for k, v in enumerate(vals):
        vm = encode_vmti(
            [(1, 100 + k, 50, (95 + k, 45, 105 + k, 55), 90), (7, 300, 200 + k, None, None)],
            640,
            480,
            precision_time_us=v["precision_time_us"],
            frame_number=k,
        )
        packets.append((encode_0601(v, vmti=vm), k / 5.0))
    vs = decode_vmti(encode_vmti([(3, 1, 1, None, None), (4, 640, 480, None, 55)], 640, 480))
    assert [(d.target_id, d.u_px, d.v_px, d.confidence_pct) for d in vs.detections] == [
        (3, 0.0, 0.0, None),
        (4, 639.0, 479.0, 55),
    ]
    ts = make_ts(tmp_path / "vmti.ts", [packets], fps=10.0, width=640, height=480)
    r = run("klv", ts, "--points", "vmti", "--sensor-out", tmp_path / "s.toml")
    assert r.exit_code == 0, r.stderr
    t = _csv(r)
    assert len(t) == 10 and t.point.tolist()[:2] == ["vmti_1", "vmti_7"]
    assert t.u_px.astype(float).tolist()[:4] == [99.0, 299.0, 100.0, 299.0]
    assert t.v_px.astype(float).tolist()[:4] == [49.0, 199.0, 49.0, 200.0]
    assert t.vmti_box_u0_px[0] == "94" and t.vmti_confidence_pct[0] == "90"
    (tmp_path / "v.csv").write_text(r.stdout)
    loc = run(
        "locate", "--sensor", tmp_path / "s.toml", "--frames", tmp_path / "v.csv", "--height", "0"
    )
    assert loc.exit_code == 0 and (_csv(loc).status == "ok").all()


@pytest.mark.slow
def test_footprint_layers(truck, tmp_path):
    import pyogrio
    import shapely

    d, ts, _, _ = truck
    fr = run("klv", ts, "--at", "frames", "--sensor-out", tmp_path / "s.toml")
    (tmp_path / "f.csv").write_text(fr.stdout)
    r = run(
        "footprints",
        tmp_path / "f.csv",
        "--sensor",
        tmp_path / "s.toml",
        "-o",
        tmp_path / "layers.gpkg",
    )
    assert r.exit_code == 0, r.stderr
    layers = dict(pyogrio.list_layers(tmp_path / "layers.gpkg"))
    assert layers == {
        "platform_track": "LineString Z",
        "frame_center_track": "LineString Z",
        "footprints": "Polygon Z",
        "targets": "Point Z",
    }
    info = pyogrio.read_info(tmp_path / "layers.gpkg", layer="footprints")
    assert info["features"] == 4430 and info["crs"] == "EPSG:4979"
    from pyogrio.raw import read

    _, _, geom, fields = read(tmp_path / "layers.gpkg", layer="footprints")
    polys = shapely.from_wkb(geom)
    assert shapely.is_valid(polys).all() and shapely.is_ccw(shapely.get_exterior_ring(polys)).all()
    # the first footprint's corners are where locate puts the corner pixels of that frame
    fa = _csv(run("klv", ts, "--at", "frames", "--points", "all"))
    (tmp_path / "fa.csv").write_text(fa.to_csv(index=False))
    loc = _csv(
        run(
            "locate",
            "--sensor",
            tmp_path / "s.toml",
            "--frames",
            tmp_path / "fa.csv",
            "--height-from",
            "klv_frame_center_h_msl_m",
        )
    )
    corners = loc[(loc.frame_id == "F000000") & (loc.point != "centre")]
    ring = np.asarray(shapely.get_coordinates(polys[0], include_z=True))[:4]
    want = corners[["target_lon_deg", "target_lat_deg"]].astype(float).to_numpy()
    assert (
        min(
            np.abs(np.roll(ring[:, :2], s, axis=0) - w).max()
            for s in range(4)
            for w in (want, want[::-1])
        )
        < 1e-8
    )
    g = run(
        "footprints",
        tmp_path / "f.csv",
        "--sensor",
        tmp_path / "s.toml",
        "-o",
        tmp_path / "layers.geojson",
    )
    assert g.exit_code == 0
    import json

    doc = json.loads((tmp_path / "layers.geojson").read_text())
    kinds = pd.Series([f["properties"]["layer"] for f in doc["features"]]).value_counts().to_dict()
    assert kinds == {"footprints": 4430, "platform_track": 1, "frame_center_track": 1}


def test_no_klv_stream_and_not_a_video_exit_2(tmp_path):
    ts = make_ts(tmp_path / "plain.ts", [], fps=10.0, duration_s=1.0)
    r = run("klv", ts)
    assert (
        r.exit_code == 2 and "no KLV data stream (MISB ST 0601 metadata) in this file" in r.stderr
    )
    assert "stream 0: video mpeg2video" in r.stderr
    (tmp_path / "notes.ts").write_text("this is not a video at all\n" * 20)
    r = run("klv", tmp_path / "notes.ts")
    assert r.exit_code == 2 and "neither a KLV stream" in r.stderr


def test_damaged_streams_report_and_read_on(tmp_path):
    pk, _ = synthetic_flight(40)
    pk[7] = (encode_0601(synthetic_flight(8)[1][7], break_checksum=True), pk[7][1])
    ts = make_ts(tmp_path / "d.ts", [pk], fps=10.0)
    r = run("klv", ts)
    assert r.exit_code == 1 and "checksum (BCC-16) does not verify" in r.stderr
    assert len(_csv(r)) == 39
    data = bytearray(ts.read_bytes())
    n = len(data) // 188
    for k in range(n // 3, n // 3 + 4):  # four corrupted TS packets mid-file
        data[k * 188 + 4 : k * 188 + 188] = bytes(184)
    (tmp_path / "c.ts").write_bytes(bytes(data))
    c = run("klv", tmp_path / "c.ts")
    # those four TS packets held video: the checksum failure is still the only problem, 39 rows (measured)
    assert c.exit_code == 1 and len(_csv(c)) == 39 and c.stderr.count("ERROR") == 1
    (tmp_path / "t.ts").write_bytes(ts.read_bytes()[: len(data) * 6 // 10])
    t = run("klv", tmp_path / "t.ts")
    assert t.exit_code == 1 and len(_csv(t)) == 24  # measured: 24 packets before the cut
    # three TS packets of the KLV stream (PID 0x101) wiped: FFmpeg drops those PES packets silently, the time
    # stamps say so
    data = bytearray(ts.read_bytes())
    klv_packets = [
        k for k in range(0, len(data), 188) if ((data[k + 1] & 0x1F) << 8 | data[k + 2]) == 0x101
    ]
    for k in klv_packets[10:13]:
        data[k + 4 : k + 188] = bytes(184)
    (tmp_path / "k.ts").write_bytes(bytes(data))
    k = run("klv", tmp_path / "k.ts")
    assert len(_csv(k)) == 36  # 40 − the checksum failure − 3 lost
    assert "1 gap(s) in the metadata: the time stamps jump by up to 0.800 s" in k.stderr
    assert "≈ 3 packet(s) missing from the file" in k.stderr


@pytest.mark.slow
def test_fuzz_mutated_ts_files(tmp_path):
    """300 mutated TS files: no exception escapes, the exit code is 0, 1 or 2, located-ready rows only."""
    rng = np.random.default_rng(11)
    pk, _ = synthetic_flight(15)
    base = make_ts(tmp_path / "base.ts", [pk], fps=5.0, width=64, height=48).read_bytes()
    codes = []
    for i in range(300):
        path = tmp_path / "m.ts"
        path.write_bytes(mutate(base, rng, i))
        r = run("klv", path, "--at", "frames" if i % 2 else "packets")
        codes.append(r.exit_code)
        assert r.exit_code in (0, 1, 2)
        if r.exit_code != 2 and r.stdout:
            t = _csv(r)
            ok = t.klv_status == "ok"
            assert (t.lat_deg[ok] != "").all()
    # measured (PyAV 18.1 / FFmpeg 8.1): 216 exit 0, 72 exit 1, 12 exit 2 — most mutations still read
    assert codes.count(0) >= 190 and codes.count(2) <= 25


def test_standalone_vmti_stream_is_placed_by_its_time(tmp_path):
    """A separate KLV stream of standalone ST 0903 sets (key 06 0E 2B 34 02 0B 01 01 0E 01 03 03 06): each
    detection gets the pose interpolated to its own time stamp."""
    from boresight.klv.st0601 import bcc16
    from boresight.klv.st0903 import VMTI_KEY, encode_vmti
    from boresight.klv.st0903 import encode_length as _ber

    pk, vals = synthetic_flight(10)
    sets = []
    for k in range(0, 9):
        t_us = vals[k]["precision_time_us"] + 100_000  # halfway between two ST 0601 packets
        value = encode_vmti([(5, 320, 240, None, 80)], 640, 480, precision_time_us=t_us)
        body = VMTI_KEY + _ber(len(value) + 4) + value + b"\x01\x02"
        sets.append((body + bcc16(body).to_bytes(2, "big"), k / 5.0 + 0.1))
    ts = make_ts(tmp_path / "sv.ts", [pk, sets], fps=10.0, width=640, height=480)
    t = _csv(run("klv", ts, "--points", "vmti"))
    assert len(t) == 9 and (t.point == "vmti_5").all() and (t.klv_status == "ok").all()
    assert np.allclose(t.pts_s.astype(float), np.arange(9) / 5.0 + 0.1, atol=1e-5)
    lat = t.lat_deg.astype(float).to_numpy()
    assert np.allclose(lat, 34.0 + 1e-4 * (np.arange(9) + 0.5), atol=2e-8)  # on the chord, halfway
    assert t.u_px.astype(float).tolist() == [319.0] * 9
