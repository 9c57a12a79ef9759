"""Issue 42, the third correctness review: one bad packet costs one packet, nothing is lost, nothing leaks.
Each test reproduces what the review found (it failed before the fix)."""

from __future__ import annotations

from pathlib import Path
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from _factories import run
from _media import encode_0601, synthetic_flight
from boresight.klv.edit import ST0601_LENGTHS
from boresight.klv.st0601 import TAGS, UNIVERSAL_KEY, bcc16, decode_stream
from boresight.klv.st0903 import encode_item, encode_length


def _packet(items) -> bytes:
    """An ST 0601 packet of raw (tag, value bytes) items, its checksum right."""
    body = b"".join(encode_item(t, r) for t, r in items)
    partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
    return partial + bcc16(partial).to_bytes(2, "big")


def _extremes():
    """(label, raw item) for every tag the decoder maps: all zeros, all ones, the error value (0x80…)."""
    out = []
    for tag, (name, kind, _) in TAGS.items():
        n = ST0601_LENGTHS.get(tag, 8 if kind == "str" else 4)
        for label, raw in (
            ("zeros", b"\x00" * n),
            ("ones", b"\xff" * n),
            ("error", b"\x80" + b"\x00" * (n - 1)),
        ):
            out.append((f"tag {tag} {label}", (tag, raw)))
    return out


def _items_of(packet: bytes):
    from boresight.klv.edit import _items

    p = decode_stream(packet)[0][0]
    return [(t, it) for t, it in _items(packet, p.value_start, p.end) if t != 1]


def _with_item(values: dict, tag: int, raw: bytes) -> bytes:
    """The packet of *values* with *tag*'s item replaced (or added) by *raw*, its checksum right."""
    from boresight.klv.st0601 import ber_length, ber_oid

    items = []
    for t, it in _items_of(encode_0601(values)):
        if t != tag:
            _, p = ber_oid(it, 0, len(it))
            _, p = ber_length(it, p)
            items.append((t, it[p:]))
    return _packet(items + [(tag, raw)])


def _stream_of(cases) -> tuple[bytes, list[bytes], int]:
    """A good packet, then the case's packet, for each case: (bytes, the units, how many decode)."""
    flight = synthetic_flight(2 * len(cases))
    units, decoded = [], 0
    for k, (_, (tag, raw)) in enumerate(cases):
        units.append(flight[0][2 * k][0])
        units.append(_with_item(flight[1][2 * k + 1], tag, raw))
        decoded += 1 + len(decode_stream(units[-1])[0])
    return b"".join(units), units, decoded


def test_every_tags_extremes_cost_at_most_their_own_packet(tmp_path):
    """Every tag at all zeros, all ones and its error value, each in a packet of its own between good ones,
    through `klv`, the live locator and the workbench: nothing raises, every good packet gives its row, and a
    packet whose time stamp cannot be a date (tag 2 all ones or 0x80…, tag 136 or 137 at −2³¹/−2⁶³) is refused and said like a
    bad checksum (before: `ValueError: year 586524 is out of range` stopped all three)."""
    import pandas as pd

    from boresight.live.locator import PacketLocator
    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    cases = _extremes()
    data, units, decoded = _stream_of(cases)
    refused = [label for label, (tag, raw) in cases if not decode_stream(_packet([(tag, raw)]))[0]]
    assert refused == ["tag 2 ones", "tag 2 error", "tag 136 error", "tag 137 error"]
    assert decoded == 2 * len(cases) - len(refused)
    path = tmp_path / "extremes.klv"
    path.write_bytes(data)
    r = run("klv", path, "--klv-time", "misp", "-o", tmp_path / "rows.csv")
    assert r.exit_code == 1, r.output  # the refused packets said, every other row written
    assert "tag 2 (precision time stamp) = 18446744073709551615 µs" in r.output
    rows = pd.read_csv(tmp_path / "rows.csv")
    assert len(rows) == decoded
    good = rows.klv_offset.isin([data.find(u) for u in units[0::2]])
    assert good.sum() == len(cases) and (rows.klv_status[good] == "ok").all()
    locator = PacketLocator(
        surface_from(height_m=0.0), width_px=640, height_px=480, klv_time="misp"
    )
    located = locator.locate_many([(u, None, 0.0) for u in units])
    assert len(located) == decoded
    assert sum(str(lp.columns["status"][0]) == "ok" for lp in located) >= len(cases)
    bench = Workbench(path, surface_from(height_m=0.0))
    assert bench.meta()["n_frames"] == decoded


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.sampled_from(sorted(TAGS) + [48, 74]), st.binary(min_size=0, max_size=12)),
        min_size=1,
        max_size=4,
    )
)
def test_random_items_never_stop_the_decoder_the_rows_or_the_locator(items):
    """Random values for random tags in a verified packet (hypothesis): the decoder, the rows and the live
    locator never raise; the good packets around it give their rows."""
    from boresight.klv.frames import packet_poses
    from boresight.live.locator import PacketLocator
    from boresight.pipeline.surface import surface_from

    flight = synthetic_flight(3)
    values = flight[1][1]
    bad = _packet(
        [(t, it) for t, it in _raw_items(encode_0601(values)) if t not in {x for x, _ in items}]
        + list(items)
    )
    units = [flight[0][0][0], bad, flight[0][2][0]]
    packets, _ = decode_stream(b"".join(units))
    assert len(packets) >= 2
    packet_poses(packets, time_scale="misp")
    locator = PacketLocator(
        surface_from(height_m=0.0), width_px=640, height_px=480, klv_time="misp"
    )
    assert len(locator.locate_many([(u, None, 0.0) for u in units])) == len(packets)


def _raw_items(packet: bytes):
    from boresight.klv.st0601 import ber_length, ber_oid

    out = []
    for t, it in _items_of(packet):
        _, p = ber_oid(it, 0, len(it))
        _, p = ber_length(it, p)
        out.append((t, it[p:]))
    return out


def test_a_height_no_aircraft_flies_is_a_row_status_naming_the_field(tmp_path):
    """Item 2: an EG 0104 Device Altitude of 10⁶ m (float32: any number) was located `ok` 999 km away; now
    the row is `invalid_input` naming h_m and ST 0601's range, as a tag out of range is; its neighbours ok."""
    from boresight.klv.eg0104 import encode_eg0104
    from test_eg0104 import geometry

    sets = [geometry(k) for k in range(3)]
    sets[1]["sensor_true_alt_m_msl"] = 1.0e6
    path = tmp_path / "legacy.klv"
    path.write_bytes(b"".join(encode_eg0104(v) for v in sets))
    r = run("klv", path, "--klv-time", "posix", "-o", tmp_path / "f.csv")
    assert r.exit_code == 0, r.output
    import pandas as pd

    f = pd.read_csv(tmp_path / "f.csv")
    assert list(f.klv_status) == ["ok", "invalid_input", "ok"]
    # the height above the ellipsoid (N under the aircraft taken off the MSL value), ST 0601's range widened by N
    # (in EG 0104's own terms: issue 43)
    assert (
        f.klv_problem[1]
        == "EG 0104 Device Altitude (h_m) = 999965: expected a number in [-1100, 19200]"
    )


def test_a_damaged_security_set_costs_that_field_not_the_packet():
    """Item 3: a malformed ST 0102 set in tag 48 dropped the whole ST 0601 packet; now the packet is kept (its
    geolocation), the set left out with a problem said."""
    from boresight.klv.st0601 import encode_packet

    v = synthetic_flight(1)[1][0]
    good = encode_packet(v)
    broken = _with_item(v, 48, b"\x01\x7f\x55")  # item 1 announces 127 bytes, 1 follows
    packets, problems = decode_stream(good + broken)
    assert len(packets) == 2 and packets[1].checksum_ok
    assert packets[1].values["sensor_lat_deg"] == pytest.approx(v["sensor_lat_deg"], abs=1e-7)
    assert not any(k.startswith("security_") for k in packets[1].values)
    assert len(problems) == 1 and "tag 48 (ST 0102 security set) damaged" in problems[0].reason


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("kit")
    write_sample(d)
    return d


def _live(kit, *sources, log):
    return run("live", *[kit / s for s in sources], "--height-from", "klv_frame_center_h_msl_m",
               "--log", log, "--locate-process", "off")  # fmt: skip


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".gpkg"])
def test_a_log_of_another_layout_is_refused_never_corrupted(kit, tmp_path, suffix):
    """Item 8: a second run with two SOURCEs (a first column `stream`) appended to a one-source log made the
    CSV unreadable (82 vs 83 fields), killed the GeoPackage run, and silently dropped the column from Parquet.
    Now it is refused, saying what to do, and the log is untouched."""
    import hashlib

    log = tmp_path / f"log{suffix}"
    r = _live(kit, "flight.ts", log=log)
    assert r.exit_code == 0, r.output

    def digest():
        files = sorted(log.rglob("*")) if log.is_dir() else [log]
        return hashlib.sha1(b"".join(f.read_bytes() for f in files if f.is_file())).hexdigest()

    before = digest()
    r = _live(kit, "flight.ts", "flight.ts", log=log)
    assert r.exit_code == 2
    assert "holds a log of another column layout" in r.output and "this run adds stream" in r.output
    assert "give a new --log" in r.output
    assert digest() == before
    r = _live(kit, "flight.ts", log=log)  # the same layout appends
    assert r.exit_code == 0, r.output


def test_parquet_log_parts_never_collide(kit, tmp_path):
    """Item 9: parts were numbered by counting them: with one removed, the next run overwrote the last one
    (11 rows lost). Now a run starts after the highest part there is."""
    import pandas as pd

    log = tmp_path / "log.parquet"
    number = lambda p: int(p.stem.split("-")[1])  # noqa: E731
    assert _live(kit, "flight.ts", log=log).exit_code == 0
    one_run = len(pd.read_parquet(log))
    assert _live(kit, "flight.ts", log=log).exit_code == 0
    parts = sorted(log.glob("part-*.parquet"))  # a part each flush (0.5 s): one or more a run
    assert len(parts) >= 2 and len(pd.read_parquet(log)) == 2 * one_run
    lost = len(pd.read_parquet(parts[0]))
    highest = max(map(number, parts))
    parts[0].unlink()
    kept = {p.name for p in parts[1:]}
    assert _live(kit, "flight.ts", log=log).exit_code == 0
    new = [p for p in log.glob("part-*.parquet") if p.name not in kept]
    assert new and min(map(number, new)) > highest  # after the highest, none overwritten
    assert len(pd.read_parquet(log)) == 3 * one_run - lost


def test_an_unknown_height_error_is_said_everywhere_and_cot_says_unknown(kit, tmp_path):
    """Item 7: with σ_h unknown (`--height`/`--height-from` without `--height-sigma-m`; a GeoTIFF DEM) every SPI
    event said le="0.0" and live and view never warned. Now live warns as `locate --uncertainty` does, the view
    returns the warning for the page, and CoT (live, `locate --format cot`, the view's export) says ce/le
    9999999 — unknown; with the σ given, numbers again."""
    import warnings
    import xml.etree.ElementTree as ET

    from boresight.errors import BoresightWarning
    from boresight.live.cot import packet_events
    from boresight.live.locator import PacketLocator
    from boresight.pipeline.surface import surface_from
    from boresight.view.workbench import Workbench

    units = [(u.data, u.pts_s, 0.0) for u in klv_units_of(kit / "flight.ts")][:5]
    for sigma, unknown in ((None, True), (4.0, False)):
        surface = surface_from(height_m=1500.0, height_sigma_m=sigma)
        loc = PacketLocator(surface, width_px=320, height_px=180, klv_time="misp")
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            located = loc.locate_many(units)
        ours = [
            w
            for w in said
            if issubclass(w.category, BoresightWarning) and "σ_h = 0" in str(w.message)
        ]
        assert len(ours) == (1 if unknown else 0)
        assert located[0].height_error_unknown is unknown
        events = packet_events(
            located[0].columns, height_error_unknown=located[0].height_error_unknown
        )
        spi = [ET.fromstring(e) for e in events if "-spi" in e]
        point = spi[0].find("point")
        if unknown:
            assert (point.get("ce"), point.get("le")) == ("9999999.0", "9999999.0")
        else:
            assert 0 < float(point.get("le")) < 9999999 and 0 < float(point.get("ce")) < 9999999
    frames = tmp_path / "f.csv"
    assert run("klv", kit / "flight.klv", "-o", frames).exit_code == 0
    for extra, unknown in (((), True), (("--height-sigma-m", "4"), False)):
        r = run("locate", "--sensor", kit / "sensor.toml", "--frames", frames, "--height", "1500",
                "--uncertainty", *extra, "--format", "cot", "-o", tmp_path / "o.cot")  # fmt: skip
        assert r.exit_code == 0, r.output
        first = ET.fromstring((tmp_path / "o.cot").read_text().splitlines()[0]).find("point")
        assert (first.get("le") == "9999999.0") is unknown
    bench = Workbench(kit / "flight.ts", surface_from(height_m=1500.0))
    got = bench.locate(0, 160.0, 90.0)
    assert "σ_h = 0" in got["warning"]
    bench = Workbench(kit / "flight.ts", surface_from(height_m=1500.0, height_sigma_m=4.0))
    assert "warning" not in bench.locate(0, 160.0, 90.0)


def klv_units_of(path):
    from boresight.io.video import klv_units, list_streams

    index = next(s.index for s in list_streams(path) if s.klv)
    return list(klv_units(path, index))


@pytest.fixture(scope="module")
def view_server(kit):
    pytest.importorskip("starlette", reason="boresight view needs the [view] extra")
    pytest.importorskip("uvicorn", reason="boresight view needs the [view] extra")
    from test_view import Server

    s = Server([kit / "flight.ts", "--height", "1500"])
    yield s
    err = s.close()
    assert "Traceback" not in err, err


NASTY = [5, "5", None, True, [], {}, [1, 2], 10**400, -(10**400), 1e308, float("nan"), float("inf"),
         "__class__", "²", "١", {"frame": 1}, [{"frame": "1", "u": 1, "v": 1}]]  # fmt: skip
GOOD = {
    "/api/locate": {"frame": 1, "u": 100.0, "v": 50.0},
    "/api/project": {"frame": 1, "lat": 34.0, "lon": 108.0, "h": 1500.0},
    "/api/distance": {"points": [{"frame": 1, "u": 1, "v": 1}, {"frame": 2, "u": 2, "v": 2}]},
    "/api/triangulate": {"looks": [{"frame": 1, "u": 1, "v": 1}, {"frame": 40, "u": 2, "v": 2}]},
    "/api/export/csv": {"points": [{"frame": 1, "u": 1, "v": 1}]},
    "/api/calibrate": {"gcps": [{"frame": 1, "u": 1, "v": 1, "lat": 34.0, "lon": 108.0}], "free": "boresight"},
    "/api/observations.csv": {"gcps": [{"frame": 1, "u": 1, "v": 1, "lat": 34.0, "lon": 108.0}]},
}  # fmt: skip


def test_every_route_answers_malformed_parameters_with_a_4xx(view_server):
    """Item 13: non-ASCII digits in frame numbers (`²` → 500, `١` served as frame 1), a 400-digit integer,
    wrong JSON types (`{"points": 5}`), `{"free": "__class__"}` answered 500. Now every route's every parameter
    (and every nested pick's), each of 17 malformed values, gets a 4xx with a message; the server lives on."""
    import json
    from urllib.parse import quote

    s = view_server
    for n in ("²", "١", "１", "1" * 400, "-1", "0x1", "1.5", "%00", "%C2%B2", "+1"):
        for tail in (".jpg", "/info", "/ortho.png"):
            r, payload = s.request("GET", f"/api/frame/{quote(n, safe='%+')}{tail}")
            assert 400 <= r.status < 500, (n, tail, r.status, payload)
    bodies = 0
    for path, good in GOOD.items():
        cases = [dict(good, **{key: bad}) for key in good for bad in NASTY]
        for key, value in good.items():  # inside the first pick or GCP
            if isinstance(value, list):
                for inner in value[0]:
                    for bad in NASTY:
                        first = dict(value[0], **{inner: bad})
                        cases.append(dict(good, **{key: [first, *value[1:]]}))
        for body in cases:
            r, payload = s.request("POST", path, json.dumps(body).encode())
            assert r.status < 500, (path, body, r.status, payload)
            if r.status >= 400:
                assert json.loads(payload)["error"], (path, body)
            bodies += 1
    assert bodies > 500
    r, _ = s.request("GET", "/api/frame/1/info")
    assert r.status == 200 and s.proc.poll() is None


def test_a_post_needs_the_token_header_and_this_servers_origin(view_server):
    """Item 12: the token cookie is sent to every server on 127.0.0.1 (cookies ignore ports) and POSTs carried
    no Origin check. Now the cookie is named for its port, a POST needs the X-Boresight-Token header (the
    cookie alone is refused) and, from a browser, this server's own Origin."""
    import json

    s = view_server
    r, _ = s.request("GET", f"/?token={s.token}", token=False)
    cookie = r.getheader("set-cookie").split(";")[0]
    assert cookie.startswith(f"boresight_view_{s.port}=")
    body = json.dumps(GOOD["/api/locate"]).encode()
    assert s.request("GET", "/api/meta", token=False, headers={"Cookie": cookie})[0].status == 200
    r, payload = s.request("POST", "/api/locate", body, token=False, headers={"Cookie": cookie})
    assert r.status == 403 and b"X-Boresight-Token" in payload
    own = f"http://127.0.0.1:{s.port}"
    for origin, site, want in (
        ("http://evil.example", None, 403),
        (f"http://127.0.0.1:{s.port + 1}", None, 403),
        ("null", None, 403),
        (own, "cross-site", 403),
        (own, "same-origin", 200),
        (None, None, 200),  # not a browser (curl, a script): the token header is enough
    ):
        headers = {k: v for k, v in (("Origin", origin), ("Sec-Fetch-Site", site)) if v}
        r, payload = s.request("POST", "/api/locate", body, headers=headers)
        assert r.status == want, (origin, site, r.status, payload)


def test_the_frame_cache_is_bounded_in_bytes(tmp_path):
    """Item 14: the workbench's decoded pictures were bounded in frames (4 GOPs): a video with one key frame in
    400 took it from 251 to 820 MB. Now they are bounded in bytes too (`--cache-mb`): a 640 × 360 video with one
    key frame in 300, stepped through and sought at random, never holds more than its 20 MB, and every frame
    shown is the right one."""
    from fractions import Fraction

    import av

    from _media import frame_image, frame_number
    from boresight.view.frames import VideoFrames

    path = tmp_path / "long_gop.ts"
    with av.open(str(path), "w", format="mpegts") as c:
        vs = c.add_stream("mpeg2video", rate=Fraction(25, 1))
        vs.width, vs.height, vs.pix_fmt = 640, 360, "yuv420p"
        vs.codec_context.gop_size = 300
        for k in range(300):
            f = av.VideoFrame.from_ndarray(frame_image(k, 640, 360), format="rgb24")
            f.pts, f.time_base = k * 3600, Fraction(1, 90000)
            for pkt in vs.encode(f):
                c.mux(pkt)
        for pkt in vs.encode():
            c.mux(pkt)
    frames = VideoFrames(path, cache_mb=20)
    assert len(frames) == 300 and frames.gop_starts.tolist() == [0]
    most = 0
    rng = np.random.default_rng(3)
    for k in [*range(0, 300, 3), *rng.integers(0, 300, 12)]:
        assert frame_number(frames.rgb(int(k))) == k
        most = max(most, frames._pictures.bytes)
    assert most <= 20e6 and most > 15e6  # the budget used, not exceeded
    frames.close()


def test_live_problems_name_the_packet_itself_and_garbage_is_counted():
    """Item 6: a chunk's problems were named after its first (or last) packet, and a KLV unit of garbage was
    not counted at all. Now each names its own unit's number, as batch `klv` does."""
    from boresight.live.locator import PacketLocator
    from boresight.pipeline.surface import surface_from

    flight = synthetic_flight(6)
    units = [flight[0][k][0] for k in range(6)]
    units[2] = encode_0601(flight[1][2], break_checksum=True)
    units[4] = b"\x00garbage, no key in it\xff" * 3
    loc = PacketLocator(surface_from(height_m=0.0), width_px=640, height_px=480, klv_time="misp")
    got = loc.locate_many([(u, None, 0.0) for u in units])
    assert len(got) == 4
    assert loc.problems == [
        "KLV packet 2: checksum (BCC-16) does not verify",
        "KLV packet 4: no ST 0601 local set in it (69 bytes)",
    ]
    # one at a time, the same names
    loc = PacketLocator(surface_from(height_m=0.0), width_px=640, height_px=480, klv_time="misp")
    for u in units:
        loc.locate(u, None, 0.0)
    assert loc.problems == [
        "KLV packet 2: checksum (BCC-16) does not verify",
        "KLV packet 4: no ST 0601 local set in it (69 bytes)",
    ]


def _h264_ts(path: Path, seconds: float = 10.0, gop: int = 50) -> Path:
    """An H.264 MPEG-TS (320 × 180, 25 fps, a key frame every *gop* frames) with 5 Hz ST 0601 KLV."""
    from _media import frame_image
    from boresight.simulate.media import write_klv_ts

    packets, _ = synthetic_flight(int(seconds * 5), rate_hz=5.0)
    write_klv_ts(path, [(t, data) for data, t in packets], 320, 180, 25,
                 picture=lambda k: frame_image(k, 320, 180), codec="libx264", gop=gop,
                 options={"preset": "ultrafast", "tune": "zerolatency"})  # fmt: skip
    return path


def test_joining_an_h264_stream_between_key_frames_waits_for_the_size(tmp_path):
    """Item 4: joined between key frames, the probed size was 0 × 0 and every packet was refused for the whole
    session (43/43, no log). Now the source says it waits, learns the size from the first picture its own
    decoder gives, and the packets held until then are located — none lost."""
    import pandas as pd

    from test_live import Live, datagrams, free_port, send

    full = _h264_ts(tmp_path / "full.ts").read_bytes()
    cut = full[
        (len(full) * 3 // 10) // 188 * 188 :
    ]  # 3 s in: between key frames, no sequence header yet
    port = free_port()
    log = tmp_path / "joined.csv"
    live = Live(f"udp://127.0.0.1:{port}", "--height", "0", "--log", log, "--locate-process", "off")
    try:
        live.wait_for("listening")
        time.sleep(0.5)
        send(datagrams(cut), port, 5.0)
        live.wait_for("the video is 320 × 180")
        time.sleep(1.5)
    finally:
        assert live.stop() == 0, live.stderr
    assert "the video's size is not known yet" in live.stderr
    rows = pd.read_csv(log)
    (tmp_path / "cut.ts").write_bytes(cut)
    sent = len(klv_units_of(tmp_path / "cut.ts"))  # ≈ 7 s of 5 Hz packets
    # every packet sent located (centre and corners), none lost while the size was not known
    assert sent > 30 and rows.frame_id.nunique() == sent and (rows.status == "ok").all()
    assert "problems 0" in live.stderr


def _noise_video(path: Path, seconds: float) -> bytes:
    """An MPEG-TS of *seconds* of noise (no KLV stream in its PMT): what a sender sends before its KLV starts."""
    from fractions import Fraction

    import av

    rng = np.random.default_rng(1)
    with av.open(str(path), "w", format="mpegts") as c:
        vs = c.add_stream("mpeg2video", rate=Fraction(25, 1))
        vs.width, vs.height, vs.pix_fmt = 320, 180, "yuv420p"
        for k in range(int(seconds * 25)):
            img = rng.integers(0, 255, (180, 320, 3), dtype=np.uint8)
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts, f.time_base = k * 3600, Fraction(1, 90000)
            for p in vs.encode(f):
                c.mux(p)
        for p in vs.encode():
            c.mux(p)
    return path.read_bytes()


@pytest.mark.parametrize("before", ["video without KLV", "junk datagrams"])
def test_a_klv_stream_that_comes_later_is_found(tmp_path, before):
    """Item 5: a KLV stream that appears after the video, or junk datagrams before the real stream: 0 packets
    read while data kept flowing (the streams are listed once an opening). Now a network stream listed without
    KLV is probed again every 0.25 s while data comes: every packet of the KLV that follows is located."""
    import pandas as pd

    from _media import make_ts
    from test_live import Live, datagrams, free_port, send

    packets, _ = synthetic_flight(25, rate_hz=5.0)
    real = make_ts(tmp_path / "real.ts", [packets], width=320, height=180).read_bytes()
    port = free_port()
    log = tmp_path / "later.csv"
    live = Live(f"udp://127.0.0.1:{port}", "--height", "0", "--log", log, "--locate-process", "off")
    try:
        live.wait_for("listening")
        time.sleep(0.5)
        if before == "junk datagrams":
            rng = np.random.default_rng(5)
            send([rng.bytes(1316) for _ in range(200)], port, 2.0)
        else:
            send(datagrams(_noise_video(tmp_path / "noise.ts", 2.0)), port, 2.0)
        send(datagrams(real), port, 5.0)
        time.sleep(1.5)
    finally:
        assert live.stop() == 0, live.stderr
    rows = pd.read_csv(log)
    assert rows.frame_id.nunique() == 25, live.stderr  # every packet of the 5 s of KLV


SRC = Path(__file__).parent.parent / "src"


def _module_of(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_no_import_circle_anywhere():
    """Item 16: klv ↔ eg0104 ↔ st0102 ↔ vmti, orthorectify geometry ↔ occlusion and terrain dem ↔ _dem_kernel
    imported each other. Now the imports of every module — at the top, inside functions and under
    TYPE_CHECKING alike — form no circle (the old `boresight.io` names are aliases: they stand for the module
    they are)."""
    import ast

    modules = {_module_of(p): p for p in SRC.rglob("*.py")}
    alias = {}  # an old name that *is* another module (sys.modules[__name__] = …)
    for name, p in modules.items():
        text = p.read_text()
        if "sys.modules[__name__] =" in text:
            tree = ast.parse(text)
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.module == "boresight.klv":
                    alias[name] = f"boresight.klv.{node.names[0].name}"
    edges: dict[str, set] = {m: set() for m in modules}
    for name, p in modules.items():
        if name in alias:
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            targets = []
            if (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.module.startswith("boresight")
            ):
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    targets.append(sub if sub in modules else node.module)
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names if a.name.startswith("boresight")]
            for t in targets:
                t = alias.get(t, t)
                if t in modules and t != name:
                    edges[name].add(t)
    # circles: strongly connected components of more than one module (Tarjan)
    index, low, stack, on, circles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    import sys

    sys.setrecursionlimit(10_000)
    for v in edges:
        if v not in index:
            visit(v)
    # a package's __init__ re-exporting its modules, which import each other through it, is not a circle of
    # modules: only circles among modules (not packages' own __init__) count
    circles = [c for c in circles if len([m for m in c if modules[m].name != "__init__.py"]) > 1]
    assert circles == []


def test_the_old_klv_import_paths_keep_working():
    """Item 16: the KLV standards moved to `boresight.klv`; the old `boresight.io` names are the same modules
    (their private helpers and what a test patches included) for a release."""
    import importlib

    pairs = {"klv": "st0601", "vmti": "st0903", "st0102": "st0102", "eg0104": "eg0104",
             "misp_time": "misp_time", "klv_frames": "frames", "klv_edit": "edit"}  # fmt: skip
    for old, new in pairs.items():
        assert importlib.import_module(f"boresight.io.{old}") is importlib.import_module(
            f"boresight.klv.{new}"
        )
    from boresight.io.klv import Packet, _find_key, decode_stream  # noqa: F401
    from boresight.io.klv_frames import packet_poses  # noqa: F401
    from boresight.io.vmti import decode_vmti, encode_item  # noqa: F401
    import boresight.klv as klv

    assert klv.decode_stream is decode_stream and klv.Packet is Packet
    # io/ holds file formats only: no KLV standard is defined there any more
    io = SRC / "boresight" / "io"
    for old in pairs:
        assert "def " not in (io / f"{old}.py").read_text()
