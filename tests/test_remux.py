"""``boresight remux``: the corrected geolocation written back into the video (docs/video.md, "Corrected video
out").  Streams copied packet for packet, each ST 0601 packet rewritten by the same code as ``klv`` + ``locate``
(compared here against the command line's own output: a regression test of the rewriting, not a validation of
the geolocation), the other tags byte for byte, checksums verifying, klvdata reading the output."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from _factories import run
from _media import encode_0601, make_ts, split_klv, synthetic_flight, write_sync_klv_ts
from boresight.io.video import klv_units, list_streams
from boresight.klv.edit import (
    _items,
    encode_value,
    imapb,
    imapb_inverse,
    location_pack,
    rewrite_packet,
)
from boresight.klv.st0601 import TAGS, decode_stream
from boresight.pipeline.remux import REWRITTEN_TAGS

#: one least significant bit of ST 0601's 4-byte latitude (±90° over 2³² − 2) and 2-byte corner offsets
LAT_LSB = 180.0 / (2**32 - 2)
OFFSET_LSB = 0.15 / (2**16 - 2)
#: the CSV's 12 significant digits on top of half a bit (1e-9° ≈ 0.1 mm)
CSV_DEG = 1e-9


def _packets(path, index=None):
    streams = list_streams(path)
    k = index if index is not None else next(s.index for s in streams if s.klv)
    return [u for u in klv_units(path, k)]


def _all_packets(path):
    """(stream index, bytes, pts, dts) of every packet of every stream, in file order."""
    import av

    out = []
    with av.open(str(path)) as c:
        for pkt in c.demux():
            if pkt.size:
                out.append((pkt.stream.type, bytes(pkt), pkt.pts, pkt.dts))
    return out


def _sensor_with_error(src: Path, dst: Path) -> Path:
    text = src.read_text().replace(
        "boresight_deg = [0.0, 0.0, 0.0]", "boresight_deg = [0.05, -0.08, 0.03]"
    )
    assert "0.05, -0.08" in text
    dst.write_text(text)
    return dst


@pytest.fixture(scope="module")
def sample_remux(tmp_path_factory):
    """The sample kit's video remuxed with a sensor whose boresight is off by (0.05, −0.08, 0.03)° on the DEM,
    and the command line's `klv --points all` + `locate` of the same frames with the same sensor."""
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("remux")
    write_sample(d / "sample")
    video, dem = d / "sample" / "flight.ts", d / "sample" / "dem.tif"
    assert run("klv", video, "--sensor-out", d / "vs.toml", "-o", d / "in.csv").exit_code == 0
    cal = _sensor_with_error(d / "vs.toml", d / "cal.toml")
    surface = ["--dem", dem, "--dem-datum", "egm96"]
    r = run("remux", video, "--sensor", cal, *surface, "-o", d / "out.ts")
    assert r.exit_code == 0, r.output
    assert run("klv", video, "--points", "all", "-o", d / "in_all.csv").exit_code == 0
    r = run("locate", "--sensor", cal, "--frames", d / "in_all.csv", *surface, "--uncertainty",
            "-o", d / "located.csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    return {"dir": d, "video": video, "out": d / "out.ts", "cal": cal, "surface": surface,
            "located": pd.read_csv(d / "located.csv"), "said": r.output}  # fmt: skip


def test_every_stream_is_copied_packet_for_packet(sample_remux):
    """Video packets equal byte for byte, in number, PTS and DTS; one KLV packet per input packet at its PTS."""
    before, after = _all_packets(sample_remux["video"]), _all_packets(sample_remux["out"])
    video_in = [p for p in before if p[0] == "video"]
    video_out = [p for p in after if p[0] == "video"]
    assert len(video_in) == len(video_out) > 200
    assert video_in == video_out
    klv_in = [p for p in before if p[0] == "data"]
    klv_out = [p for p in after if p[0] == "data"]
    assert len(klv_in) == len(klv_out) == 50
    assert [p[2:] for p in klv_in] == [p[2:] for p in klv_out]
    assert any(a[1] != b[1] for a, b in zip(klv_in, klv_out))  # and the KLV was rewritten


def test_frame_centre_and_corners_are_locate_of_the_image_centre_and_corners(sample_remux):
    """Tags 23/24 and 82–89 equal `boresight locate` of the image centre and corners within half a bit of
    their 4-byte encoding; the offsets 26–33 agree with them within half a bit each; 78 (HAE) and 25 (MSL)
    within half a bit of their 2-byte encoding; slant range 21 within half a bit (1.2 mm)."""
    loc = sample_remux["located"]
    out = [decode_stream(u.data)[0][0] for u in _packets(sample_remux["out"])]
    assert all(p.checksum_ok for p in out)
    centre = loc[loc.point == "centre"].reset_index(drop=True)
    v = {k: np.array([p.values.get(k, np.nan) for p in out], float) for k in out[0].values}
    assert np.abs(v["frame_center_lat_deg"] - centre.target_lat_deg).max() <= LAT_LSB / 2 + CSV_DEG
    assert np.abs(v["frame_center_lon_deg"] - centre.target_lon_deg).max() <= LAT_LSB + CSV_DEG
    h_lsb = 19900.0 / 65535
    assert np.abs(v["frame_center_hae_m"] - centre.target_h_m).max() <= h_lsb / 2 + 1e-6
    assert np.abs(v["frame_center_elev_m_msl"] - centre.target_h_msl_m).max() <= h_lsb / 2 + 1e-6
    assert np.abs(v["slant_range_m"] - centre.slant_range_m).max() <= 5e6 / (2**32 - 1) / 2 + 1e-6
    for c, name in enumerate(("upper_left", "upper_right", "lower_right", "lower_left"), start=1):
        corner = loc[loc.point == name].reset_index(drop=True)
        lat, lon = v[f"corner{c}_lat_deg"], v[f"corner{c}_lon_deg"]
        assert np.abs(lat - corner.target_lat_deg).max() <= LAT_LSB / 2 + CSV_DEG
        assert np.abs(lon - corner.target_lon_deg).max() <= LAT_LSB + CSV_DEG
        # the offsets from the rewritten centre: the same corner within half a bit of each
        d_lat = v["frame_center_lat_deg"] + v[f"corner{c}_dlat_deg"] - corner.target_lat_deg
        assert np.abs(d_lat).max() <= LAT_LSB / 2 + OFFSET_LSB / 2 + CSV_DEG
    # the calibration moved them: this is not the encoder's frame centre passed on
    original = [decode_stream(u.data)[0][0] for u in _packets(sample_remux["video"])]
    moved = (
        np.array([p.values["frame_center_lat_deg"] for p in original]) - v["frame_center_lat_deg"]
    )
    assert np.abs(moved).max() * 111e3 > 100.0


def test_target_width_and_ground_range(sample_remux):
    """Tag 22: the geodesic between `locate` of the left and right edges through the image centre (within half a
    bit: 7.6 cm); tag 57: the geodesic from the sensor's nadir to the frame centre (pyproj's Geod)."""
    from pyproj import Geod

    d = sample_remux["dir"]
    frames = pd.read_csv(d / "in_all.csv")
    centre = frames[frames.point == "centre"]
    edges = pd.concat([centre.assign(u_px=-0.5), centre.assign(u_px=centre.u_px * 2 + 0.5)])
    edges.sort_index(kind="stable").to_csv(d / "edges.csv", index=False)
    r = run("locate", "--sensor", sample_remux["cal"], "--frames", d / "edges.csv",
            *sample_remux["surface"], "-o", d / "edges_located.csv")  # fmt: skip
    assert r.exit_code == 0
    e = pd.read_csv(d / "edges_located.csv")
    geod = Geod(ellps="WGS84")
    _, _, width = geod.inv(e.target_lon_deg[0::2].to_numpy(), e.target_lat_deg[0::2].to_numpy(),
                           e.target_lon_deg[1::2].to_numpy(), e.target_lat_deg[1::2].to_numpy())  # fmt: skip
    out = [decode_stream(u.data)[0][0].values for u in _packets(sample_remux["out"])]
    tag22 = np.array([p["target_width_m"] for p in out])
    assert np.abs(tag22 - width).max() <= 10000.0 / 65535 / 2 + 1e-3
    for p in out:
        _, _, ground = geod.inv(p["sensor_lon_deg"], p["sensor_lat_deg"],
                                p["frame_center_lon_deg"], p["frame_center_lat_deg"])  # fmt: skip
        assert abs(p["ground_range_m"] - ground) <= 5e6 / (2**32 - 1) / 2 + 0.01


def test_every_other_item_is_byte_for_byte_the_input(sample_remux):
    """Items of the tags not rewritten — and their order — are the input's bytes; the checksum verifies."""
    rewritten = set(REWRITTEN_TAGS) | {1, 74, 40, 41, 42, 45, 46}
    for a, b in zip(_packets(sample_remux["video"]), _packets(sample_remux["out"])):
        pa, pb = decode_stream(a.data)[0][0], decode_stream(b.data)[0][0]
        assert pb.checksum_ok
        keep_a = [it for t, it in _items(a.data, pa.value_start, pa.end) if t not in rewritten]
        keep_b = [it for t, it in _items(b.data, pb.value_start, pb.end) if t not in rewritten]
        assert keep_a == keep_b and len(keep_a) >= 10


def test_klvdata_reads_the_output(tmp_path):
    """An independent decoder (klvdata, the test extras) reads every rewritten packet and our values (on a
    stream without nested VMTI sets, which klvdata does not read)."""
    klvdata = pytest.importorskip("klvdata")
    packets, _ = synthetic_flight(20)
    video = make_ts(tmp_path / "k.ts", [packets], width=640, height=480)
    assert (
        run("klv", video, "--sensor-out", tmp_path / "s.toml", "-o", tmp_path / "f.csv").exit_code
        == 0
    )
    cal = _sensor_with_error(tmp_path / "s.toml", tmp_path / "cal.toml")
    r = run("remux", video, "--sensor", cal, "--height", "300", "-o", tmp_path / "o.ts")
    assert r.exit_code == 0, r.output
    units = _packets(tmp_path / "o.ts")
    theirs = [
        p.MetadataList() for p in klvdata.StreamParser(io.BytesIO(b"".join(u.data for u in units)))
    ]
    assert len(theirs) == len(units) == 20
    compared = 0
    for u, t in zip(units, theirs):
        ours = decode_stream(u.data)[0][0].values
        for tag in (21, 22, 23, 24, 25, 26, 33, 57, 78, 82, 83, 89):
            if tag in t:
                assert math.isclose(
                    float(t[tag][3]), ours[TAGS[tag][0]], rel_tol=1e-9, abs_tol=1e-9
                )
                compared += 1
    assert compared >= 20 * 8


def test_klv_then_locate_on_the_output_is_consistent(sample_remux):
    """`boresight klv` of the output gives the corrected frame centre, and `locate` of its frames with the same
    sensor and surface gives it again (the poses were not touched): a remux → klv → locate round trip."""
    d = sample_remux["dir"]
    assert run("klv", sample_remux["out"], "-o", d / "out.csv").exit_code == 0
    r = run("locate", "--sensor", sample_remux["cal"], "--frames", d / "out.csv",
            *sample_remux["surface"], "-o", d / "out_located.csv")  # fmt: skip
    assert r.exit_code == 0
    again = pd.read_csv(d / "out_located.csv")
    assert (
        np.abs(again.target_lat_deg - again.klv_frame_center_lat_deg).max() <= LAT_LSB / 2 + CSV_DEG
    )
    assert np.abs(again.target_lon_deg - again.klv_frame_center_lon_deg).max() <= LAT_LSB + CSV_DEG


def test_vmti_detections_get_their_located_target_location(sample_remux):
    """Each nested VMTI detection's VTarget Location (tag 17) = `klv --points vmti` + `locate` of it, within
    the IMAPB bit (2⁻²³° in latitude and longitude ≈ 1.3 cm, 1 m in height; IMAPB truncates)."""
    from boresight.klv.edit import VTARGET_LOCATION
    from boresight.klv.st0601 import ber_length, ber_oid

    d = sample_remux["dir"]
    assert (
        run("klv", sample_remux["video"], "--points", "vmti", "-o", d / "vmti.csv").exit_code == 0
    )
    r = run("locate", "--sensor", sample_remux["cal"], "--frames", d / "vmti.csv",
            *sample_remux["surface"], "-o", d / "vmti_located.csv")  # fmt: skip
    assert r.exit_code == 0
    located = pd.read_csv(d / "vmti_located.csv")
    got = []
    for u in _packets(sample_remux["out"]):
        p = decode_stream(u.data)[0][0]
        if p.vmti is None:
            continue
        for tag, item in _items(p.vmti, 0, len(p.vmti)):
            if tag != 101:
                continue
            _, pos = ber_oid(item, 0, len(item))
            n, pos = ber_length(item, pos)
            series, q = item[pos : pos + n], 0
            while q < len(series):
                m, q = ber_length(series, q)
                pack = series[q : q + m]
                q += m
                tid_end = ber_oid(pack, 0, len(pack))[1]
                loc = [it for t, it in _items(pack, tid_end, len(pack)) if t == VTARGET_LOCATION]
                assert len(loc) == 1
                raw = loc[0][2:]
                got.append((imapb_inverse(raw[:4], -90, 90), imapb_inverse(raw[4:8], -180, 180),
                            imapb_inverse(raw[8:10], -900, 19000)))  # fmt: skip
    assert len(got) == len(located) > 20
    got = np.array(got)
    assert np.all(
        (located.target_lat_deg - got[:, 0] >= -CSV_DEG)
        & (located.target_lat_deg - got[:, 0] < 2**-23 + CSV_DEG)
    )
    assert np.all(
        (located.target_lon_deg - got[:, 1] >= -CSV_DEG)
        & (located.target_lon_deg - got[:, 1] < 2**-22 + CSV_DEG)
    )
    assert np.all(
        (located.target_h_m - got[:, 2] >= -1e-6) & (located.target_h_m - got[:, 2] < 1.0 + 1e-6)
    )


def test_imapb_is_st1201s_mapping():
    """ST 1201 IMAPB against jmisb's Target Location test vector (ST 0903 VTarget tag 17: −10.5423886331461°,
    29.157890122923°, 3216.03736548837 m → 27BA9302 344A1ADF 1014)."""
    got = location_pack(-10.5423886331461, 29.157890122923, 3216.03736548837)
    assert got.hex() == "27ba9302344a1adf1014"
    rng = np.random.default_rng(7)
    for x in rng.uniform(-90, 90, 200):
        back = imapb_inverse(imapb(x, -90, 90, 4), -90, 90)
        assert 0 <= x - back < 2**-23
    assert location_pack(float("nan"), 0, 0) is None and location_pack(0, 0, 20000) is None


def test_encode_value_is_the_decoders_inverse_within_half_a_bit():
    """Every mapped tag the rewriter writes, 500 random values each through a packet and the decoder: within
    half a bit; out of range → the error value (decoded as missing) where the tag has one, else no item."""
    from boresight.klv.st0601 import UNIVERSAL_KEY, bcc16
    from boresight.klv.st0903 import encode_item, encode_length

    rng = np.random.default_rng(11)
    for tag in REWRITTEN_TAGS + (40, 41, 42, 45, 46):
        name, kind, par = TAGS[tag]
        lo, hi = par if kind == "u" else (-par, par)
        n = {21: 4, 57: 4}.get(tag, len(encode_value(tag, lo)))
        lsb = (hi - lo) / (2 ** (8 * n) - (1 if kind == "u" else 2))
        xs = rng.uniform(lo, hi, 500)
        for x in xs:
            body = encode_item(tag, encode_value(tag, x))
            partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
            p = decode_stream(partial + bcc16(partial).to_bytes(2, "big"))[0][0]
            assert p.checksum_ok and abs(p.values[name] - x) <= lsb / 2 * (1 + 1e-9), (tag, x)
        beyond = hi + (hi - lo)
        if kind == "s":
            body = encode_item(tag, encode_value(tag, beyond))
            partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
            p = decode_stream(partial + bcc16(partial).to_bytes(2, "big"))[0][0]
            assert p.values[name] is None
            assert encode_value(tag, float("nan")) == encode_value(tag, beyond)
        else:
            assert encode_value(tag, beyond) is None and encode_value(tag, float("nan")) is None


def test_rewrite_packet_replaces_removes_adds_and_keeps_the_rest():
    """An item replaced where it stands, one removed, one added before the checksum; unknown tags and their
    order kept byte for byte; a packet that lost the key's first bytes gets the whole key back."""
    v = synthetic_flight(1)[1][0]
    data = encode_0601(v)
    data = data[:-4]  # drop the checksum to append an unknown tag (tag 120) and close it again
    from boresight.klv.st0601 import UNIVERSAL_KEY, bcc16, ber_length
    from boresight.klv.st0903 import encode_item, encode_length

    _, vpos = ber_length(data, 16)
    body = data[vpos:] + encode_item(120, b"\x01\x02\x03") + encode_item(25, b"\x00\x10")
    partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
    data = partial + bcc16(partial).to_bytes(2, "big")
    p = decode_stream(data)[0][0]
    assert p.checksum_ok and 120 in p.unknown_tags
    new = rewrite_packet(
        data, p, {25: encode_value(25, 100.0), 13: None, 23: encode_value(23, 1.5)}
    )
    q = decode_stream(new)[0][0]
    assert q.checksum_ok
    assert "sensor_lat_deg" not in q.values and abs(q.values["frame_center_lat_deg"] - 1.5) < 1e-7
    assert abs(q.values["frame_center_elev_m_msl"] - 100.0) < 0.2
    tags_in = [t for t, _ in _items(data, p.value_start, p.end)]
    tags_out = [t for t, _ in _items(new, q.value_start, q.end)]
    assert tags_out == [t for t in tags_in if t not in (13, 1)] + [23, 1]
    # re-keyed: the first 3 bytes of the key lost
    cut = data[3:]
    pc = decode_stream(cut)[0][0]
    assert pc.rekeyed and pc.checksum_ok
    assert rewrite_packet(cut, pc, {}) == data


def _target_packet(v, lat, lon, elev):
    from boresight.klv.st0601 import UNIVERSAL_KEY, bcc16, ber_length
    from boresight.klv.st0903 import encode_item, encode_length

    data = encode_0601(v)[:-4]
    _, vpos = ber_length(data, 16)
    body = data[vpos:] + b"".join(
        encode_item(t, encode_value(t, x))
        for t, x in ((40, lat), (41, lon), (42, elev), (45, 10.0), (46, 20.0))
    )
    partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
    return partial + bcc16(partial).to_bytes(2, "big")


def test_target_misses_and_damaged_packets(tmp_path):
    """A packet's own target (tags 40–42): its pixel in the encoder's geometry, located again with the sensor
    given (≤ 0.3 m from `locate` of that pixel: the encoder's 2-byte target elevation moves the point ≤ 0.15 m
    off its ray); a frame looking above the horizon: error values, no items without one; a packet whose
    checksum fails: passed on untouched, counted."""
    import boresight as bs
    from boresight.io.frames_csv import frames_from_table
    from boresight.klv.frames import packet_poses, sensor_for_klv

    W, H = 640, 480
    packets, vals = synthetic_flight(12)
    # the encoder's target: pixel (100, 300) located by its own model (no installation error, no refraction)
    # on the ellipsoid at 500 m
    nominal = sensor_for_klv(W, H, 5.0)
    pose_packets = [decode_stream(d)[0][0] for d, _ in packets]
    poses = packet_poses(pose_packets, time_scale="misp")
    poses["u_px"], poses["v_px"] = 100.0, 300.0
    frames, _ = frames_from_table(poses, nominal, 0)
    enc = bs.locate(nominal, frames, 500.0 + 0.0, refraction=None)
    from boresight.geodesy.geoid import egm96

    geoid = egm96()
    msl = enc.h - geoid.undulation(enc.lat, enc.lon)
    stream = []
    for k, (d, t) in enumerate(packets):
        if k == 3:
            d = encode_0601(vals[k], break_checksum=True)
        elif k == 5:
            d = encode_0601(dict(vals[k], sensor_rel_el_deg=10.0))  # above the horizon
        elif k in (7, 8):
            d = _target_packet(vals[k], enc.lat_deg[k], enc.lon_deg[k], msl[k])
        stream.append((d, t))
    video = make_ts(tmp_path / "t.ts", [stream], width=W, height=H)
    # exit 1: the damaged packet is said (a row error), the others written
    assert (
        run("klv", video, "--sensor-out", tmp_path / "s.toml", "-o", tmp_path / "f.csv").exit_code
        == 1
    )
    cal = _sensor_with_error(tmp_path / "s.toml", tmp_path / "cal.toml")
    r = run("remux", video, "--sensor", cal, "--height", "500", "-o", tmp_path / "o.ts")
    assert r.exit_code == 0, r.output
    assert "1 passed on untouched (checksum does not verify)" in r.output
    assert "1 frame centres not located" in r.output
    units_in, units_out = _packets(video), _packets(tmp_path / "o.ts")
    assert len(units_out) == 12
    assert units_out[3].data == units_in[3].data
    miss = decode_stream(units_out[5].data)[0][0]
    assert miss.checksum_ok
    assert (
        miss.values["frame_center_lat_deg"] is None and miss.values["frame_center_lon_deg"] is None
    )
    for name in (
        "slant_range_m",
        "frame_center_hae_m",
        "frame_center_elev_m_msl",
        "ground_range_m",
    ):
        assert name not in miss.values
    assert miss.values["corner1_lat_deg"] is None and miss.values["corner1_dlat_deg"] is None
    # the target pixel located with the calibrated sensor, as `locate` does it
    cal_sensor = bs.read_sensor(str(cal))
    frames2, _ = frames_from_table(poses, cal_sensor, 0)
    want = bs.locate(cal_sensor, frames2, 500.0)
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    for k in (7, 8):
        p = decode_stream(units_out[k].data)[0][0].values
        _, _, miss_m = geod.inv(
            p["target_lon_deg"], p["target_lat_deg"], want.lon_deg[k], want.lat_deg[k]
        )
        assert miss_m < 0.3
        _, _, moved = geod.inv(
            p["target_lon_deg"], p["target_lat_deg"], enc.lon_deg[k], enc.lat_deg[k]
        )
        assert moved > 2.0  # the calibration moved it (3.8 m here)
        assert p["target_ce90_m"] != 10.0 and p["target_le90_m"] != 20.0
    assert "target_lat_deg" not in decode_stream(units_out[6].data)[0][0].values  # none was added


def test_refusals(tmp_path, sample_remux):
    """A video without ST 0601: exit 2 and one line; the output path equal to the input: refused."""
    packets = [(b"\x06\x0e\x2b\x34\x02\x0b\x01\x01\x0e\x01\x03\x03\x06\x00\x00\x00\x00", 0.0)]
    video = make_ts(tmp_path / "novmti.ts", [packets])
    r = run(
        "remux", video, "--sensor", sample_remux["cal"], "--height", "0", "-o", tmp_path / "o.ts"
    )
    assert r.exit_code == 2
    assert r.output.count("\n") == 1 and "no MISB ST 0601" in r.output
    assert not (tmp_path / "o.ts").exists()
    r = run("remux", sample_remux["video"], "--sensor", sample_remux["cal"], "--height", "0",
            "-o", sample_remux["video"])  # fmt: skip
    assert r.exit_code == 2 and "the output is the input" in r.output


def test_synchronous_metadata_keeps_its_pts(tmp_path):
    """A synchronous KLV stream (0x15): every packet rewritten at its own PTS (FFmpeg's muxer writes it as
    asynchronous 0x06 metadata, docs/video.md says so)."""
    packets, _ = synthetic_flight(15)
    video = write_sync_klv_ts(tmp_path / "sync.ts", packets)
    assert (
        run("klv", video, "--sensor-out", tmp_path / "s.toml", "-o", tmp_path / "f.csv").exit_code
        == 0
    )
    r = run("remux", video, "--sensor", tmp_path / "s.toml", "--height", "0", "--width-px", "640",
            "--height-px", "480", "-o", tmp_path / "o.ts")  # fmt: skip
    assert r.exit_code == 0, r.output
    a, b = _packets(video), _packets(tmp_path / "o.ts")
    assert [u.pts_s for u in a] == pytest.approx([u.pts_s for u in b], abs=1e-9)
    assert all(decode_stream(u.data)[0][0].checksum_ok for u in b)


@pytest.mark.slow
def test_the_real_truck_flight_muxed_into_a_video(tmp_path, shared_data):
    """The shared Sitrec Truck KLV (711 packets of a real flight) muxed into a TS by this test, remuxed on the
    encoder's own frame-centre heights (--height-from): every packet rewritten and verifying, the other tags
    byte for byte, the centre = `locate` of the same frames."""
    data = (shared_data / "misb0601_sitrec/Truck.klv").read_bytes()
    stream = split_klv(data)
    t0 = stream[0][1]
    stream = [(b, t - t0) for b, t in stream]
    video = make_ts(tmp_path / "truck.ts", [stream], width=320, height=180, fps=5.0)
    assert (
        run("klv", video, "--sensor-out", tmp_path / "s.toml", "-o", tmp_path / "f.csv").exit_code
        == 0
    )
    cal = _sensor_with_error(tmp_path / "s.toml", tmp_path / "cal.toml")
    surface = ["--height-from", "klv_frame_center_h_msl_m"]
    r = run("remux", video, "--sensor", cal, *surface, "-o", tmp_path / "o.ts")
    assert r.exit_code == 0, r.output
    assert "711 of 711 KLV units rewritten" in r.output
    r = run(
        "locate",
        "--sensor",
        cal,
        "--frames",
        tmp_path / "f.csv",
        *surface,
        "-o",
        tmp_path / "l.csv",
    )
    located = pd.read_csv(tmp_path / "l.csv")
    out = [decode_stream(u.data)[0][0] for u in _packets(tmp_path / "o.ts")]
    ins = [decode_stream(u.data)[0][0] for u in _packets(video)]
    assert len(out) == 711 and all(p.checksum_ok for p in out)
    ok = (located.status == "ok").to_numpy()
    assert ok.sum() > 700
    lat = np.array(
        [
            np.nan if p.values["frame_center_lat_deg"] is None else p.values["frame_center_lat_deg"]
            for p in out
        ]
    )
    assert np.abs(lat[ok] - located.target_lat_deg[ok]).max() <= LAT_LSB / 2 + CSV_DEG
    rewritten = set(REWRITTEN_TAGS) | {1, 40, 41, 42, 45, 46}
    for a, b, pa, pb in zip(_packets(video), _packets(tmp_path / "o.ts"), ins, out):
        keep_a = [it for t, it in _items(a.data, pa.value_start, pa.end) if t not in rewritten]
        keep_b = [it for t, it in _items(b.data, pb.value_start, pb.end) if t not in rewritten]
        assert keep_a == keep_b


def test_live_restream_sends_the_remuxed_stream_over_udp(sample_remux):
    """`boresight live SOURCE --restream udp://127.0.0.1:PORT` sends on every packet as it arrives, the KLV
    rewritten: the datagrams received on the loopback hold the same video packets and the same KLV bytes as
    `boresight remux` writes with the same sensor and surface."""
    import socket
    import threading

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    port = sock.getsockname()[1]
    got, done = [], threading.Event()

    def receive():
        while not done.is_set():
            try:
                got.append(sock.recv(65536))
            except TimeoutError:
                continue

    t = threading.Thread(target=receive, daemon=True)
    t.start()
    try:
        r = run("live", sample_remux["video"], "--sensor", sample_remux["cal"], *sample_remux["surface"],
                "--restream", f"udp://127.0.0.1:{port}")  # fmt: skip
        assert r.exit_code == 0, r.output
        assert "50 KLV rewritten, 0 passed on untouched, 0 not rewritten (behind)" in r.output
        import time

        time.sleep(0.5)
    finally:
        done.set()
        t.join()
        sock.close()
    assert all(len(d) % 188 == 0 for d in got)
    received = sample_remux["dir"] / "received.ts"
    received.write_bytes(b"".join(got))
    assert [u.data for u in _packets(received)] == [u.data for u in _packets(sample_remux["out"])]
    video = [p for p in _all_packets(received) if p[0] == "video"]
    assert video == [p for p in _all_packets(sample_remux["out"]) if p[0] == "video"]


def test_restream_refuses_what_it_cannot_send_to():
    from boresight.errors import OptionError
    from boresight.live.restream import restream_target

    assert restream_target("udp://127.0.0.1:5000")[0] == "udp://127.0.0.1:5000?pkt_size=1316"
    with pytest.raises(OptionError, match="expected udp:"):
        restream_target("rtsp://127.0.0.1/x")


def test_packets_across_the_antimeridian():
    """A platform at 179.98° E looking east: the frame centre falls at about −179.97°. The full corners are
    plain longitudes in ±180°, and each offset is taken across ±180° (the corner = the centre + its offset,
    modulo 360°, within half a bit of each)."""
    from boresight.klv.frames import sensor_for_klv
    from boresight.pipeline.remux import PacketRewriter
    from boresight.pipeline.surface import surface_from

    packets, _ = synthetic_flight(5, heading0=90.0, turn_deg_s=0.0, sensor_lon_deg=179.98,
                                  sensor_rel_az_deg=0.0)  # fmt: skip
    rw = PacketRewriter(sensor_for_klv(640, 480, 5.0), surface_from(height_m=0.0), "none",
                        width_px=640, height_px=480)  # fmt: skip
    out = rw.rewrite([d for d, _ in packets])
    assert rw.report.rewritten == 5
    for d in out:
        v = decode_stream(d)[0][0].values
        assert -180.0 < v["frame_center_lon_deg"] < -179.9  # across the line
        for c in range(1, 5):
            full = v[f"corner{c}_lon_deg"]
            assert -180.0 <= full <= 180.0
            assert abs(v[f"corner{c}_dlon_deg"]) < 0.075
            back = (
                v["frame_center_lon_deg"] + v[f"corner{c}_dlon_deg"] - full + 180.0
            ) % 360.0 - 180.0
            assert abs(back) <= LAT_LSB + OFFSET_LSB
