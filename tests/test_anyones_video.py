"""Issue 43: anyone's video, end to end — legacy EG 0104 as archives are, streams as other encoders write them,
a workbench that always opens, honest numbers, a newcomer's API.  Each test writes its file the way other
encoders do and failed before the fix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _factories import run


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("kit")
    write_sample(d)
    return d


def test_a_newcomers_api(kit, tmp_path):
    """Item 14: `dir(boresight.pipeline)` listed nothing, `from boresight.pipeline import KlvConversion` failed
    though the docs name it, there was no one-call "video → frames", and `write_sensor(path, sensor)` swapped
    raised an AttributeError from deep inside."""
    import boresight as bs
    import boresight.pipeline as pipeline
    from boresight.pipeline import KlvConversion, KlvOptions, remux, video_frames  # noqa: F401

    assert {"KlvConversion", "LocateJob", "surface_from", "video_frames", "remux"} <= set(
        dir(pipeline)
    )
    assert "video_frames" in dir(bs)
    frames = bs.video_frames(kit / "flight.ts")
    assert len(frames) == 246 and {"frame_index", "lat_deg", "az_deg", "u_px"} <= set(
        frames.columns
    )
    sensor = bs.read_sensor(kit / "sensor.toml")
    with pytest.raises(TypeError, match="the sensor comes first"):
        bs.write_sensor(tmp_path / "s.toml", sensor)
    bs.write_sensor(sensor, tmp_path / "s.toml")
    assert bs.read_sensor(tmp_path / "s.toml").camera.width_px == sensor.camera.width_px


POSIX_2008_US = 1_212_321_600_000_000  # 2008-06-01T12:00:00Z


def _legacy(tmp_path, drop=(), k0=0, n=4):
    """An EG 0104 archive as real ones are: the test's geometry (tests/test_eg0104.py), its time stamp a 2008
    POSIX one, the elements in *drop* left out."""
    from boresight.klv.eg0104 import encode_eg0104
    from test_eg0104 import geometry

    sets = []
    for k in range(k0, k0 + n):
        v = geometry(k)
        v["precision_time_us"] = POSIX_2008_US + 200_000 * k
        sets.append(encode_eg0104({x: y for x, y in v.items() if x not in drop}))
    path = tmp_path / f"legacy-{'-'.join(drop) or 'whole'}.klv"
    path.write_bytes(b"".join(sets))
    return path


def test_eg0104_time_is_utc_by_its_own_definition(tmp_path):
    """Item 1: EG 0104's User Defined Time Stamp is UTC (POSIX µs), not MISP time: read on the MISP scale a
    2008 flight was 33 s off, and the warning talked of ST 0601 tag 136. Now the time is the stamp's, and no
    such warning."""
    import pandas as pd

    path = _legacy(tmp_path)
    r = run("klv", path, "-o", tmp_path / "f.csv")
    assert r.exit_code == 0, r.output
    assert "tag 136" not in r.output
    f = pd.read_csv(tmp_path / "f.csv")
    assert f.time[0] == "2008-06-01T12:00:00.000000+00:00"
    assert f.klv_time_scale[0] == "eg0104_utc"
    # --klv-time does not apply to it
    assert run("klv", path, "--klv-time", "misp", "-o", tmp_path / "g.csv").exit_code == 0
    assert pd.read_csv(tmp_path / "g.csv").time[0] == f.time[0]


def test_eg0104_without_the_frame_centre_elevation_is_located(tmp_path):
    """Item 2: real archives often carry no Frame Center Elevation: every row was `invalid_input` with "tag 18
    (az_deg) missing" — a tag EG 0104 does not have — and nothing could be located. Now the ray to the
    frame centre takes its height from the Slant Range (the same line of sight to 1e-4°); with neither, the
    problem is said in EG 0104's terms, and `klv --list` says EG 0104."""
    import pandas as pd

    from test_eg0104 import AZ, EL

    path = _legacy(tmp_path, drop=("frame_center_elev_m_msl",))
    r = run(
        "klv",
        path,
        "--hfov-deg",
        "4",
        "-o",
        tmp_path / "f.csv",
        "--sensor-out",
        tmp_path / "s.toml",
    )
    assert r.exit_code == 0, r.output
    f = pd.read_csv(tmp_path / "f.csv")
    assert (f.klv_status == "ok").all()
    # measured 1e-6° and 2.2e-5° (the float32 slant range's 2 mm, and the CSV's digits)
    assert np.abs(f.az_deg - AZ).max() < 1e-5 and np.abs(f.el_deg - EL).max() < 5e-5
    r = run("locate", "--sensor", tmp_path / "s.toml", "--frames", tmp_path / "f.csv", "--height", "800",
            "--refraction", "none", "-o", tmp_path / "l.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    located = pd.read_csv(tmp_path / "l.csv")
    assert (located.status == "ok").all()
    d = np.hypot(located.target_lat_deg - f.klv_frame_center_lat_deg,
                 (located.target_lon_deg - f.klv_frame_center_lon_deg) * np.cos(np.radians(34.0)))  # fmt: skip
    assert (
        d.max() * 111e3 < 0.2
    )  # the encoder's own frame centre again, at its own height: 0.10 m measured
    none = _legacy(tmp_path, drop=("frame_center_elev_m_msl", "slant_range_m"))
    r = run("klv", none, "-o", tmp_path / "n.csv")
    n = pd.read_csv(tmp_path / "n.csv")
    assert (n.klv_status == "invalid_input").all()
    assert n.klv_problem[0] == (
        "EG 0104: no line of sight: neither Frame Center Elevation nor Slant Range in the set (the ray to "
        "the frame centre needs one of them for the centre's height)"
    )
    assert "az_deg" not in r.output and "tag 18" not in r.output
    from _media import make_ts

    video = make_ts(tmp_path / "legacy.ts", [[(s, 0.2 * k) for k, s in enumerate(_sets(none))]])
    assert "(asynchronous metadata, EG 0104)" in run("klv", video, "--list").output


def _sets(path: Path) -> list[bytes]:
    from boresight.klv.eg0104 import EG0104_KEY

    data = path.read_bytes()
    starts = [i for i in range(len(data)) if data.startswith(EG0104_KEY, i)]
    return [data[a:b] for a, b in zip(starts, starts[1:] + [len(data)])]


def test_live_sends_the_platform_where_the_pointing_is_unknown(tmp_path):
    """Item 3: an EG 0104 stream without a line of sight gave 0 CoT events, not even the platform's. Now the
    platform event goes whenever its position is known (no sensor cone claimed), and no SPI."""
    import xml.etree.ElementTree as ET

    from boresight.live.cot import packet_events
    from boresight.live.locator import PacketLocator
    from boresight.pipeline.surface import surface_from

    none = _legacy(tmp_path, drop=("frame_center_elev_m_msl", "slant_range_m"))
    loc = PacketLocator(surface_from(height_m=800.0), width_px=1280, height_px=720, hfov_deg=4.0)
    got = loc.locate_many([(s, None, 0.0) for s in _sets(none)])
    assert len(got) == 4
    events = [ET.fromstring(e) for e in packet_events(got[0].columns, "legacy")]
    assert [e.get("type") for e in events] == ["a-f-A-M-F-Q"]
    point = events[0].find("point")
    assert abs(float(point.get("lat")) - 34.0) < 1e-9 and events[0].find("detail/sensor") is None
    assert events[0].get("time").startswith("2008-06-01T12:00:00")


def test_several_klv_streams_are_picked_the_same_way_everywhere(tmp_path):
    """Item 6: with several KLV streams `klv` read the ST 0601 one and `live` mixed all three (581 problems).
    Now `live` picks as `klv` does — the first stream that holds ST 0601, standalone ST 0903 sets from any —
    and `--stream` chooses another in both."""
    import pandas as pd

    from _media import make_ts, synthetic_flight
    from boresight.klv.ber import bcc16, encode_length
    from boresight.klv.st0903 import VMTI_KEY, encode_vmti

    a, vals = synthetic_flight(10)
    b, _ = synthetic_flight(
        10, heading0=10.0, t0_us=1_600_000_000_500_000
    )  # another ST 0601 stream
    sets = []
    for k in range(9):
        value = encode_vmti([(5, 320, 240, None, 80)], 640, 480,
                            precision_time_us=vals[k]["precision_time_us"] + 100_000)  # fmt: skip
        body = VMTI_KEY + encode_length(len(value) + 4) + value + b"\x01\x02"
        sets.append((body + bcc16(body).to_bytes(2, "big"), k / 5.0 + 0.1))
    ts = make_ts(tmp_path / "three.ts", [a, b, sets], fps=10.0, width=640, height=480)
    assert (
        run("klv", ts, "-o", tmp_path / "k.csv", "--sensor-out", tmp_path / "s.toml").exit_code == 0
    )
    batch = pd.read_csv(tmp_path / "k.csv")
    r = run("live", ts, "--sensor", tmp_path / "s.toml", "--height", "0", "--log", tmp_path / "l.csv",
            "--locate-process", "off")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "problems 0" in r.output and "reading KLV stream 1 of 3" in r.output
    log = pd.read_csv(tmp_path / "l.csv")
    centre = log[log.point == "centre"].reset_index(drop=True)
    assert len(centre) == len(batch) == 10
    np.testing.assert_allclose(
        centre.yaw_deg, batch.yaw_deg, atol=1e-9
    )  # stream 1's, not stream 2's
    assert (log.point == "vmti_5").sum() == 9  # the standalone sets still placed
    # --stream picks the other in both
    assert run("klv", ts, "--stream", "2", "-o", tmp_path / "k2.csv").exit_code == 0
    r = run("live", ts, "--stream", "2", "--sensor", tmp_path / "s.toml", "--height", "0",
            "--log", tmp_path / "l2.csv", "--locate-process", "off")  # fmt: skip
    assert r.exit_code == 0, r.output
    c2 = pd.read_csv(tmp_path / "l2.csv")
    c2 = c2[c2.point == "centre"].reset_index(drop=True)
    np.testing.assert_allclose(c2.yaw_deg, pd.read_csv(tmp_path / "k2.csv").yaw_deg, atol=1e-9)


def test_a_raw_klv_file_replayed_live_by_its_time_stamps(tmp_path):
    """Item 7: a raw `.klv` file (as `klv` reads) could not be a `live` source, and CoT always carried the
    packet's time (2008, 2012 for old flights). Now it is replayed by its time stamps with `--realtime`, its
    rows are batch's, and `--event-time now` stamps the events with the moment they are sent."""
    import datetime as dt
    import time
    import xml.etree.ElementTree as ET

    import pandas as pd

    from _media import synthetic_flight
    from test_live import Receiver

    packets, _ = synthetic_flight(10, rate_hz=5.0)  # 1.8 s from the first to the last
    raw = tmp_path / "flight.klv"
    raw.write_bytes(b"".join(p for p, _ in packets))
    assert run("klv", raw, "--klv-time", "misp", "-o", tmp_path / "b.csv").exit_code == 0
    rx = Receiver()
    try:
        t0 = time.monotonic()
        r = run("live", raw, "--height", "0", "--realtime", "--klv-time", "misp", "--event-time", "now",
                "--width-px", "1920", "--height-px", "1080", "--cot", f"udp://127.0.0.1:{rx.port}",
                "--log", tmp_path / "l.csv", "--locate-process", "off")  # fmt: skip
        took = time.monotonic() - t0
        time.sleep(0.3)
    finally:
        rx.close()
    assert r.exit_code == 0, r.output
    assert took >= 1.7  # paced by the time stamps
    log = pd.read_csv(tmp_path / "l.csv")
    batch = pd.read_csv(tmp_path / "b.csv")
    centre = log[log.point == "centre"].reset_index(drop=True)
    assert len(centre) == 10 and list(centre.time) == list(batch.time)
    stamps = [ET.fromstring(e).get("time") for e in rx.events]
    assert stamps
    now = dt.datetime.now(dt.UTC)
    for s in stamps:  # sent now, not in 2020 (the packets' time)
        when = dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
        assert abs((now - when).total_seconds()) < 60


def test_a_rank_deficient_calibration_reads_undetermined(kit, tmp_path):
    """Item 12: `--free boresight,attitude_bias` on level-flight GCPs (condition number 8.5e15) printed a 1σ of
    0.0008° for the two yaws the geometry cannot separate, and exited 0. Now their σ is infinite —
    "undetermined" in the table —, the other parameters keep theirs, and the command writes no sensor file
    (exit 2); the library's result says which (`Calibration.undetermined`)."""
    from boresight.calibrate import estimate_nonlinear
    from boresight.pipeline.inputs import read_observations

    out = tmp_path / "cal.toml"
    r = run("calibrate", "--sensor", kit / "sensor.toml", "--gcps", kit / "gcps.csv",
            "--free", "boresight,attitude_bias", "-o", out)  # fmt: skip
    assert r.exit_code == 2 and not out.exists()
    assert "boresight.yaw, attitude_bias.yaw: not determined by these observations" in r.output
    table = {
        line.split()[0]: line.split()[3]
        for line in r.output.splitlines()
        if line.startswith(("boresight.", "attitude_bias."))
    }
    assert table["boresight.yaw"] == table["attitude_bias.yaw"] == "undetermined"
    assert float(table["boresight.roll"]) > 0 and float(table["attitude_bias.pitch"]) > 0
    import boresight as bs

    sensor = bs.read_sensor(kit / "sensor.toml")
    with open(kit / "gcps.csv") as f:
        obs, _ = read_observations(sensor, f, "gcps")
    cal = estimate_nonlinear(sensor, obs, free=["boresight", "attitude_bias"])
    assert cal.undetermined() == ["boresight.yaw", "attitude_bias.yaw"]
    assert np.isfinite(cal.fit.sigma).sum() == 4
    # one of them fixed: determined again, written
    r = run("calibrate", "--sensor", kit / "sensor.toml", "--gcps", kit / "gcps.csv", "--free", "boresight",
            "-o", out)  # fmt: skip
    assert r.exit_code == 0 and out.exists() and "undetermined" not in r.output


def test_looks_that_do_not_meet_are_refused_with_their_miss(tmp_path):
    """Item 11: two looks at different points triangulated to a point 5 km up with status `ok` (CLI and
    workbench alike). Now every target reports the solution's RMS distance from its looks' rays (`miss_m`) and
    their χ² with its degrees of freedom, and looks that fit no one point get `looks_disagree` and no number."""
    import pandas as pd

    assert run("simulate", "multilook", "-o", tmp_path / "ml").exit_code == 0
    looks = pd.read_csv(tmp_path / "ml" / "looks.csv")
    first = looks.groupby("target_id").head(1)
    wrong = first.iloc[[0, 7]].assign(
        target_id="MIXED"
    )  # two targets' looks under one id (two frames)
    pd.concat([looks[looks.target_id.isin(first.target_id.iloc[:20])], wrong]).to_csv(
        tmp_path / "looks.csv", index=False
    )
    r = run("triangulate", "--sensor", tmp_path / "ml" / "sensor.toml", "--frames", tmp_path / "looks.csv",
            "--uncertainty", "-o", tmp_path / "t.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    t = pd.read_csv(tmp_path / "t.csv").set_index("target_id")
    assert t.status["MIXED"] == "looks_disagree" and np.isnan(t.target_h_m["MIXED"])
    # near the aircraft, where the two rays pass close (the whitening's position noise lets any pixel residual
    # through there): the pixel residual against the angular noise says they do not meet
    assert t.residual_rms_px["MIXED"] > 1000 and t.chi2_dof["MIXED"] == 1  # measured 1839 px
    good = t.drop("MIXED")
    assert (good.status == "ok").all() and (good.chi2_dof == 21).all()
    # one target's looks meet within their noise (12 looks at 50 km): measured miss_m ≤ 9.5 m, RMS ≤ 22.6 px —
    # the angular noise is 20.4 px at this focal length (133 333 px); looks_disagree starts at 3.72 × that
    assert good.miss_m.max() < 12.0 and good.residual_rms_px.max() < 30.0
    assert (good.chi2 / good.chi2_dof).max() < 3.0  # measured 2.05


def _without_pts(video: Path) -> Path:
    """*video* with its KLV PES written without PTS, as some encoders send asynchronous KLV."""
    from _media import strip_pes_pts
    from boresight.io.video import _ts_stream_types

    pid = next(p for p, kind in _ts_stream_types(video).items() if kind == 0x06)
    out = video.with_name(video.stem.replace("with_", "no_") + ".ts")
    out.write_bytes(strip_pes_pts(video.read_bytes(), pid))
    return out


def test_klv_without_pts_is_said_and_frames_are_refused_with_the_reason(tmp_path):
    """Item 5: KLV packets without PTS gave every row an empty pts_s silently, then `klv_gap: no KLV packets ≤ 1
    s apart` although they are 200 ms apart. Now it is said up front; a row a packet keeps its time from tag 2;
    frame alignment is refused with the real reason (nothing places them on the video's clock)."""
    from _media import make_ts, synthetic_flight

    packets, _ = synthetic_flight(10, rate_hz=5.0)
    video = _without_pts(make_ts(tmp_path / "with_pts.ts", [packets], width=320, height=180))
    r = run("klv", video, "--klv-time", "misp", "-o", tmp_path / "p.csv")
    assert r.exit_code == 0 and "none of the 10 KLV packets carries a PTS" in r.output, r.output
    r = run("klv", video, "--at", "frames", "--klv-time", "misp", "-o", tmp_path / "f.csv")
    assert r.exit_code == 2 and "frames cannot be aligned with them" in r.output
    assert "≤ 1 s apart" not in r.output and not (tmp_path / "f.csv").exists()


def _outside_videos(tmp_path) -> dict:
    """Videos written as other encoders write them, none of which gives a pose: no KLV stream at all; KLV
    without a turret azimuth (tag 18); KLV packets without PTS; EG 0104 without a line of sight."""
    from _media import make_ts, synthetic_flight

    packets, vals = synthetic_flight(10, rate_hz=5.0)
    from _media import encode_0601

    no_az = [(encode_0601({k: v for k, v in x.items() if k != "sensor_rel_az_deg"}), t)
             for x, (_, t) in zip(vals, packets)]  # fmt: skip
    legacy = _legacy(tmp_path, drop=("frame_center_elev_m_msl", "slant_range_m"))
    return {
        "no KLV": make_ts(tmp_path / "no_klv.ts", [], duration_s=2.0, width=320, height=180),
        "no azimuth": make_ts(tmp_path / "no_az.ts", [no_az], width=320, height=180),
        "no PTS": _without_pts(make_ts(tmp_path / "with_pts.ts", [packets], width=320, height=180)),
        "EG 0104": make_ts(
            tmp_path / "eg0104.ts",
            [[(s, 0.2 * k) for k, s in enumerate(_sets(legacy))]],
            width=320,
            height=180,
        ),  # fmt: skip
    }


WHY = {
    "no KLV": "no KLV data stream",
    "no azimuth": "tag 18 (az_deg) missing",
    "no PTS": "none of the 10 KLV packets carries a PTS",
    "EG 0104": "EG 0104: no line of sight",
}


def test_the_workbench_opens_videos_that_give_no_pose(tmp_path):
    """Item 8: `boresight view` crashed (AttributeError) when no frame had a pose — the case of all four outside
    videos. Now it opens each, shows the frames, and says why nothing can be located (in its notices, and as
    the answer to a click); the σ_h warning is among the notices too."""
    from boresight.errors import InputError
    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    for name, video in _outside_videos(tmp_path).items():
        bench = Workbench(video, surface_from(height_m=0.0))
        meta = bench.meta()
        assert meta["n_frames"] > 10 and meta["has_pictures"], name
        assert (
            meta["notices"][0].startswith("nothing can be located")
            and WHY[name] in meta["notices"][0]
        ), (
            name,
            meta["notices"],
        )
        assert any("σ_h = 0" in n for n in meta["notices"])
        assert len(bench.pictures.jpeg(3)) > 1000  # the frames are shown
        try:
            got = bench.locate(3, 100.0, 50.0)
        except InputError as exc:
            assert WHY[name] in str(exc) or "nothing can be located" in str(exc), (name, exc)
        else:
            assert got["status"] != "ok" and WHY[name] in got.get("reason", ""), (name, got)


@pytest.mark.slow
def test_the_workbench_page_says_why_in_the_browser(tmp_path):
    """Item 8, in the browser: each outside video opens, the banner says why nothing can be located, and a
    click on the frame answers with the reason."""
    import shutil

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Chromium not installed (Debian package `chromium`; .ci/run installs it)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="Playwright for Python (the test extra)"
    )
    pytest.importorskip("starlette", reason="boresight view needs the [view] extra")
    from test_view import FLAGS, Server

    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=FLAGS)
        try:
            for name, video in _outside_videos(tmp_path).items():
                server = Server([video, "--height", "0"])
                try:
                    page = browser.new_page(viewport={"width": 1400, "height": 1000})
                    page.goto(server.url)
                    page.wait_for_selector("body[data-ready='1']")
                    banner = page.get_by_test_id("banner")
                    assert banner.is_visible(), name
                    assert (
                        WHY[name] in banner.text_content()
                        or "nothing can be located" in banner.text_content()
                    )
                    page.wait_for_selector("img[data-frame='0']")
                    box = page.get_by_test_id("frame").bounding_box()
                    page.get_by_test_id("frame").click(
                        position={"x": box["width"] / 2, "y": box["height"] / 2}
                    )
                    page.wait_for_selector("[data-testid=message]:not(:empty)")
                    message = page.get_by_test_id("message").text_content()
                    assert WHY[name] in message or "nothing can be located" in message, (
                        name,
                        message,
                    )
                    page.close()
                finally:
                    err = server.close()
                assert "Traceback" not in err, (name, err)
        finally:
            browser.close()


def test_batch_commands_compare_with_the_encoders_frame_centre(tmp_path):
    """Item 9: frame centres 8 km to 11 566 km from the encoder's were `ok` with no word in `klv`, `locate` and
    `footprints` (only `live` warned). Now `klv` says when the packets' own poses do not point at their own
    frame centre, and `locate` and `footprints` compare our centre with it: columns (klv_consistency_m, _pct)
    and a warning with the figures."""
    import pandas as pd
    import pyogrio

    from _media import encode_0601, synthetic_flight

    packets, vals = synthetic_flight(10, rate_hz=5.0)
    far = [
        encode_0601(
            dict(
                v,
                frame_center_lat_deg=v["sensor_lat_deg"] + 0.1,
                frame_center_lon_deg=v["sensor_lon_deg"],
                frame_center_elev_m_msl=0.0,
            )
        )
        for v in vals
    ]  # fmt: skip  (11 km from where the pose points)
    raw = tmp_path / "far.klv"
    raw.write_bytes(b"".join(far))
    r = run("klv", raw, "--klv-time", "misp", "--width-px", "640", "--height-px", "480", "-o",
            tmp_path / "f.csv", "--sensor-out", tmp_path / "s.toml")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "consistency: 10 of 10 packets' own poses" in r.output
    r = run("locate", "--sensor", tmp_path / "s.toml", "--frames", tmp_path / "f.csv", "--height-from",
            "klv_frame_center_h_msl_m", "-o", tmp_path / "l.csv")  # fmt: skip
    assert r.exit_code == 0 and "consistency: 10 of 10 frame centres" in r.output, r.output
    located = pd.read_csv(tmp_path / "l.csv")
    assert located.klv_consistency_m.min() > 5_000 and (located.klv_consistency_pct > 2).all()
    r = run("footprints", tmp_path / "f.csv", "--sensor", tmp_path / "s.toml", "--height", "0",
            "-o", tmp_path / "fp.gpkg")  # fmt: skip
    assert r.exit_code == 0 and "consistency: 10 of 10 frame centres" in r.output, r.output
    fp = pyogrio.read_dataframe(tmp_path / "fp.gpkg", layer="footprints")
    assert (fp.klv_consistency_m > 5_000).all()
    # the encoder's own centre, where it is where its pose points: no word
    good = tmp_path / "good.klv"
    good.write_bytes(b"".join(p for p, _ in packets))
    r = run("klv", good, "--klv-time", "misp", "-o", tmp_path / "g.csv")
    assert r.exit_code == 0 and "consistency" not in r.output


def test_default_noise_figures_are_never_presented_as_measured(kit, tmp_path):
    """Item 10: a sensor file written by `klv --sensor-out` carried noise values nobody chose (attitude 0.008°,
    gimbal 0.002°, pixel 0.5), and the workbench then showed a CE90 of 1.08 m with no word. Now the file says
    so (`source = "defaults"` and a comment), `locate --uncertainty` and the workbench say so, and a file
    whose [noise] is stated stays as it was."""
    import boresight as bs
    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    out = tmp_path / "vs.toml"
    assert (
        run("klv", kit / "flight.ts", "-o", tmp_path / "f.csv", "--sensor-out", out).exit_code == 0
    )
    text = out.read_text()
    assert 'source = "defaults"' in text and "not measured for this camera" in text
    assert bs.read_sensor(out).noise.source == "defaults"
    r = run("locate", "--sensor", out, "--frames", tmp_path / "f.csv", "--height", "1500", "--uncertainty",
            "-o", tmp_path / "l.csv")  # fmt: skip
    assert r.exit_code == 0 and "[noise] figures are boresight's defaults" in r.output
    bench = Workbench(kit / "flight.ts", surface_from(height_m=1500.0, height_sigma_m=5.0))
    assert any("boresight's defaults" in n for n in bench.meta()["notices"])
    # stated figures: no word, and the file as it was written before
    stated = kit / "sensor.toml"
    assert bs.read_sensor(stated).noise.source == "stated" and "source" not in stated.read_text()
    r = run("locate", "--sensor", stated, "--frames", kit / "frames.csv", "--height", "1500",
            "--uncertainty", "-o", tmp_path / "m.csv")  # fmt: skip
    assert r.exit_code == 0 and "defaults" not in r.output
    bs.write_sensor(bs.read_sensor(stated), tmp_path / "again.toml")
    assert (tmp_path / "again.toml").read_text() == stated.read_text()


# --- item 4: field-coded (interlaced) H.264 counts pictures, not fields ---------------------------------------


def test_field_coded_h264_counts_pictures_not_fields(tmp_path):
    """A PAFF H.264 stream (each field a picture and a PES packet of its own, written bit by bit in
    tests/_media.py: no encoder here writes field pictures) of 48 interlaced pictures at 25 fps — 96 fields.
    Before: 96 frames, odd indices "no decodable frame".  Now: 48 frames at 0.04 s, every index decodes to its own
    picture (the workbench's too), `klv --at frames` gives 48 rows, and a tracker's frame numbers land on the
    times of their pictures."""
    import av

    from _media import make_paff_ts, synthetic_flight
    from boresight.io.video import decode_frame, video_frame_times
    from boresight.view.frames import VideoFrames

    pictures = [np.full((64, 64), 30 + 4 * k, np.uint8) for k in range(48)]
    packets, _ = synthetic_flight(10, rate_hz=5.0)
    ts = make_paff_ts(tmp_path / "paff.ts", pictures, packets)
    with av.open(str(ts)) as c:
        assert (
            sum(1 for p in c.demux(video=0) if p.size) == 96
        )  # fields, as the stream carries them
    times = video_frame_times(ts)
    assert len(times) == 48 and np.allclose(np.diff(times), 0.04)
    for k in (0, 1, 17, 46, 47):  # odd ones too
        rgb, idx, pts = decode_frame(ts, frame_index=k)
        assert idx == k and abs(pts - 0.04 * k) < 1e-6
        assert (
            abs(float(rgb[..., 0].mean()) - (30 + 4 * k - 16) * 255 / 219) < 1.5
        )  # its own picture
    vf = VideoFrames(ts)
    assert (
        len(vf) == 48
        and abs(float(vf.rgb(33)[..., 0].mean()) - (30 + 4 * 33 - 16) * 255 / 219) < 1.5
    )
    r = run("klv", ts, "--at", "frames", "-o", tmp_path / "f.csv")
    assert r.exit_code == 0, r.output
    import pandas as pd

    frames = pd.read_csv(tmp_path / "f.csv")
    assert len(frames) == 48 and frames["frame_index"].tolist() == list(range(48))
    assert np.allclose(frames["pts_s"], 0.04 * np.arange(48), atol=1e-6)
    # a tracker's rows by frame number: frame 25 is 1.0 s into the video, not 0.5 s
    (tmp_path / "t.csv").write_text("frame,u,v\n25,10,10\n47,20,20\n")
    r = run("klv", ts, "--targets", tmp_path / "t.csv", "--target-columns", "frame_index=frame,u_px=u,v_px=v",
            "-o", tmp_path / "targets.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    t = pd.read_csv(tmp_path / "targets.csv")
    assert np.allclose(t["pts_s"], [1.0, 1.88], atol=1e-6)


def test_frame_coded_h264_is_counted_as_before(tmp_path):
    """Progressive H.264 (libx264) and MBAFF-free frame pictures: every packet a frame, as before."""
    from _media import make_ts, synthetic_flight
    from boresight.io.video import video_frame_times

    packets, _ = synthetic_flight(5, rate_hz=5.0)
    ts = make_ts(tmp_path / "p.ts", [packets], fps=25, duration_s=1.2, codec="libx264")
    assert len(video_frame_times(ts)) == 30


def test_the_field_reader_never_raises_on_any_bytes():
    """FieldPairs on arbitrary packets (start codes, SPS/PPS/slice types, truncated headers): a bool, never an
    exception — a damaged packet counts as a picture."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from boresight.io.h264 import FieldPairs

    nal = st.tuples(st.sampled_from([1, 5, 7, 8, 9, 6]), st.binary(max_size=40)).map(
        lambda t: b"\x00\x00\x01" + bytes([0x60 | t[0]]) + t[1]
    )

    @settings(max_examples=300, deadline=None)
    @given(
        st.lists(
            st.one_of(st.binary(max_size=60), st.lists(nal, max_size=4).map(b"".join)), max_size=12
        )
    )
    def check(packets):
        fp = FieldPairs()
        for p in packets:
            assert fp.second_field(p) in (True, False)

    check()
