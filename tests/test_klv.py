"""MISB ST 0601 KLV: decoding against reference decodings, defects, fuzzing, and geolocation on the Truck flight."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from boresight.klv.st0601 import TAGS, bcc16, decode_stream

FILES = [
    ("misb0601_sitrec/Truck.klv", "misb0601_sitrec/truck_0601_decoded.csv", 711),
    ("misb0601_sitrec/day.klv", "misb0601_sitrec/dayflight_0601_decoded.csv", 6),
    ("misb0601_sitrec/night.klv", "misb0601_sitrec/nightflight_0601_decoded.csv", 18),
    (
        "misb0601_klvdata_example/DynamicConstantMISMMSPacketData.bin",
        "misb0601_klvdata_example/DynamicConstant_decoded.csv",
        1,
    ),
    (
        "misb0601_klvdata_example/DynamicOnlyMISMMSPacketData.bin",
        "misb0601_klvdata_example/DynamicOnly_decoded.csv",
        1,
    ),
]


@pytest.mark.parametrize("klv, ref, count", FILES)
def test_decoding_matches_reference(shared_data, klv, ref, count):
    packets, problems = decode_stream((shared_data / klv).read_bytes())
    table = pd.read_csv(shared_data / ref, keep_default_na=False)
    assert len(packets) == len(table) == count
    assert [p.checksum_ok for p in packets] == [str(x) == "True" for x in table.checksum_ok]
    for col in table.columns:
        if col in ("packet_index", "byte_offset", "checksum_ok"):
            continue
        ours = [p.values.get(col) for p in packets]
        ref_values = table[col].tolist()
        if isinstance(ref_values[0], str) and not _is_float(ref_values[0]):
            assert [str(x) for x in ours] == [str(x) for x in ref_values], col
        else:
            a = np.array([np.nan if x is None else x for x in ours], float)
            b = np.array([np.nan if x == "" else float(x) for x in ref_values])
            # the reference prints 9 decimals; the tags' quantisation is coarser than that
            assert np.array_equal(np.isnan(a), np.isnan(b)), col
            assert np.nanmax(np.abs(a - b), initial=0.0) < 2e-9 * max(
                1.0, np.nanmax(np.abs(b), initial=1.0)
            ), col


def _is_float(s) -> bool:
    try:
        float(s)
        return True
    except (TypeError, ValueError):
        return False


def test_truck_checksums_and_known_values(shared_data):
    packets, problems = decode_stream((shared_data / "misb0601_sitrec/Truck.klv").read_bytes())
    assert problems == [] and all(p.checksum_ok for p in packets)
    v = packets[0].values
    assert v["mission_id"] == "ESRI_Metadata_Collect" and v["platform_tail_number"] == "N97826"
    assert abs(v["sensor_lat_deg"] - 41.095740032) < 1e-9


def test_klvdata_example_values(shared_data):
    """The MISB example values (klvdata's own tests): frame centre −10.5423886331461 N; the DynamicConstant
    packet's checksum does not verify (0x3E1E computed, 0xAA43 stored) and is reported, not dropped."""
    packets, problems = decode_stream(
        (shared_data / "misb0601_klvdata_example/DynamicConstantMISMMSPacketData.bin").read_bytes()
    )
    assert abs(packets[0].values["frame_center_lat_deg"] - (-10.5423886331461)) < 1e-12
    assert (
        packets[0].values["mission_id"] == "Mission 12"
        and packets[0].values["platform_designation"] == "Predator"
    )
    assert (
        not packets[0].checksum_ok and "checksum" in problems[0].reason and problems[0].offset == 0
    )


def test_defects_are_tolerated_and_reported(shared_data):
    data = (shared_data / "misb0601_sitrec/Truck.klv").read_bytes()
    # day/night files lost the first 5 key bytes; the decoder re-keys them (checksums verify)
    packets, problems = decode_stream((shared_data / "misb0601_sitrec/day.klv").read_bytes())
    assert all(p.rekeyed and p.checksum_ok for p in packets) and problems == []
    # a truncated packet in the middle: reported with its offset, the rest decoded
    cut = data[: 259 + 100] + data[259 * 3 :]
    packets, problems = decode_stream(cut)
    assert any(p.offset == 259 for p in problems)
    assert len(packets) >= 708
    # a flipped byte: the checksum catches it
    bad = bytearray(data)
    bad[300] ^= 0x40
    packets, problems = decode_stream(bytes(bad))
    assert any(p.offset == 259 and "checksum" in p.reason for p in problems)
    # the error value of a signed mapping (0x8000…) is missing, not a number
    from boresight.klv.st0601 import _value

    assert _value("s", 20.0, bytes.fromhex("8000")) is None
    assert _value("s", 90.0, bytes.fromhex("80000000")) is None


def test_bcc16_pin():
    assert bcc16(bytes([0x01, 0x02, 0x03])) == 0x0402
    assert bcc16(b"") == 0


@pytest.mark.slow
def test_fuzz_mutated_packets(shared_data):
    """3000 mutated streams here (a documented run of 10⁵ is in docs/klv.md): no exception, no hang, every
    rejected packet reported with a byte offset inside the stream."""
    pytest.importorskip("hypothesis")
    from hypothesis import given, settings
    from hypothesis import strategies as st_

    base = (shared_data / "misb0601_sitrec/Truck.klv").read_bytes()[: 259 * 4]

    @settings(max_examples=3000, deadline=None, derandomize=True)
    @given(
        st_.lists(st_.tuples(st_.integers(0, len(base) - 1), st_.integers(0, 255)), max_size=8),
        st_.integers(0, len(base)),
        st_.integers(0, len(base)),
    )
    def run(flips, cut_a, cut_b):
        data = bytearray(base)
        for pos, val in flips:
            data[pos] = val
        lo, hi = sorted((cut_a, cut_b))
        data = bytes(data[:lo] + data[hi:])
        packets, problems = decode_stream(data)
        for p in problems:
            assert 0 <= p.offset < max(len(data), 1)
        for p in packets:
            assert 0 <= p.offset < len(data)

    run()


def test_truck_frame_centre_and_corners(shared_data):
    """Locating the image centre from pose + gimbal on the surface of the frame-centre elevation (MSL, N at the target)
    lands near the sensor's own frame centre; the four corners near the reported corners, in order."""
    from boresight.accuracy import position_errors
    from boresight.geolocate import locate_msl
    from boresight.io import frames_from_table
    from boresight.klv.frames import frames_from_packets, sensor_for_klv

    packets, _ = decode_stream((shared_data / "misb0601_sitrec/Truck.klv").read_bytes())
    table = frames_from_packets(packets, 1920, 1080, points="all")
    sensor = sensor_for_klv(1920, 1080, packets[0].values["sensor_hfov_deg"])
    frames, errors = frames_from_table(table.astype(str), sensor, 1)
    assert errors == []
    r = np.radians
    # the frame-centre elevation is MSL at the target: N is taken where each ray lands (issue 10 item 1)
    loc = locate_msl(sensor, frames, table.klv_frame_center_h_msl_m.to_numpy(float))
    assert loc.ok.all()
    centre = (table.point == "centre").to_numpy()
    e, _ = position_errors(
        r(table.klv_frame_center_lat_deg[centre]),
        r(table.klv_frame_center_lon_deg[centre]),
        loc.h[centre],
        loc.lat[centre],
        loc.lon[centre],
        loc.h[centre],
    )
    assert np.median(e) <= 4.6 and np.percentile(e, 90) <= 13.9  # measured 4.57 m, 13.87 m
    for k, name in enumerate(("upper_left", "upper_right", "lower_right", "lower_left"), start=1):
        sel = (table.point == name).to_numpy()
        e, _ = position_errors(
            r(table[f"klv_corner{k}_lat_deg"][sel]),
            r(table[f"klv_corner{k}_lon_deg"][sel]),
            loc.h[sel],
            loc.lat[sel],
            loc.lon[sel],
            loc.h[sel],
        )
        assert 10.0 <= np.median(e) <= 12.4, name  # measured 10.2–12.3 m


def _rekeyed(data: bytes) -> bytes:
    """The stream with every packet's lost key bytes put back (klvdata cannot resync on a cut key)."""
    from boresight.klv.st0601 import UNIVERSAL_KEY

    packets, _ = decode_stream(data)
    out = b""
    for k, p in enumerate(packets):
        end = packets[k + 1].offset if k + 1 < len(packets) else len(data)
        chunk = data[p.offset : end]
        if p.rekeyed:
            cut = len(UNIVERSAL_KEY) - len(chunk[: chunk.find(UNIVERSAL_KEY[5:]) + 11])
            chunk = UNIVERSAL_KEY[:cut] + chunk
        out += chunk
    return out


@pytest.mark.parametrize(
    "name, packets, values, tag22",
    [
        ("misb0601_sitrec/Truck.klv", 711, 23463, 0),
        ("misb0601_sitrec/day.klv", 6, 150, 6),
        ("misb0601_sitrec/night.klv", 18, 450, 18),
        ("misb0601_klvdata_example/DynamicOnlyMISMMSPacketData.bin", 1, 18, 0),
        ("misb0601_klvdata_example/DynamicConstantMISMMSPacketData.bin", 1, 22, 0),
    ],
)
def test_independent_decoder_klvdata_agrees_tag_for_tag(shared_data, name, packets, values, tag22):
    """klvdata (PyPI, an independent ST 0601 decoder) decodes the same packets: every tag both decode agrees
    (numbers to 1e-9, strings exactly, the time stamp as its UTC datetime) — but tag 22 of the Day/Night Flight
    files, stored in 4 bytes instead of ST 0601's 2: klvdata scales the 4-byte integer as if it had 2 (69.7 m),
    we map it over the length it has (0.00106 m), as the shared reference decodings do."""
    import datetime as dt
    import io as _io
    import math

    klvdata = pytest.importorskip("klvdata")
    data = (shared_data / name).read_bytes()
    ours, _ = decode_stream(data)
    theirs = [p.MetadataList() for p in klvdata.StreamParser(_io.BytesIO(_rekeyed(data)))]
    assert len(ours) == len(theirs) == packets
    compared, bad = 0, []
    for o, t in zip(ours, theirs):
        for tag, (field, kind, _) in TAGS.items():
            if tag not in t or field not in o.values:
                continue
            tv, ov = t[tag][3], o.values[field]
            compared += 1
            if kind == "str":
                ok = str(tv) == ov
            elif tag == 2:
                ok = str(tv) == str(dt.datetime.fromtimestamp(ov / 1e6, dt.UTC))
            elif ov is None:
                ok = tv in ("None", "nan", None)
            else:
                ok = math.isclose(float(tv), ov, rel_tol=1e-9, abs_tol=1e-9)
            if not ok:
                bad.append((tag, tv, ov))
    assert compared == values
    assert [b for b in bad if b[0] != 22] == [] and len(bad) == tag22


def test_packet_rows_equal_expand_points_then_vmti_rows():
    """What a live packet gives (``packet_rows``: one take, one frame) is ``expand_points(…, "all")`` followed by
    ``vmti_rows`` as ``pd.concat`` gives them: the same columns, order, dtypes, values and Python types of each
    cell — from the poses' frame or from their columns (``pose_columns``, what ``live`` gives it), with and
    without PTS, packets without a VMTI set, detections with and without boxes, ST 0102 pass-through."""
    from boresight.io.columns import column_numpy
    from boresight.klv.frames import (
        expand_points,
        packet_poses,
        packet_rows,
        pose_columns,
        vmti_rows,
    )
    from boresight.klv.st0601 import encode_packet
    from boresight.klv.st0903 import encode_vmti

    base = {
        "precision_time_us": 1_800_000_000_000_000, "leap_seconds": 37, "sensor_lat_deg": 34.0,
        "sensor_lon_deg": 108.0, "sensor_true_alt_m_msl": 5000.0, "platform_heading_deg": 90.0,
        "platform_pitch_deg": 1.0, "platform_roll_deg": -2.0, "sensor_rel_az_deg": 270.0,
        "sensor_rel_el_deg": -20.0, "sensor_rel_roll_deg": 0.0, "sensor_hfov_deg": 5.0,
        "sensor_vfov_deg": 2.8, "frame_center_lat_deg": 34.01, "frame_center_lon_deg": 107.9,
    }  # fmt: skip
    raw = b""
    for k in range(5):
        dets = [(j + 1, 100 + 7 * j, 50 + 3 * j, (90 + j, 40, 110 + j, 60) if j % 2 else None, 80)
                for j in range(k + 1)] if k != 1 else None  # fmt: skip
        t = base["precision_time_us"] + 33_333 * k
        vm = encode_vmti(dets, 640, 360, precision_time_us=t) if dets else None
        raw += encode_packet({**base, "precision_time_us": t}, vmti=vm)
    packets = decode_stream(raw)[0]
    assert len(packets) == 5
    from boresight.klv.st0102 import encode_security

    secure = decode_stream(encode_packet(base, vmti=packets[0].vmti, security=encode_security(
        {"classification": "UNCLASSIFIED", "version": 12})))[0]  # fmt: skip
    assert any(k.startswith("security_") for k in secure[0].values)
    # the detections' columns taken straight from their values (no frame of them built): every detection
    # boxed, or some (a box column of numbers and missing values), none (packets: of missing values only)
    boxed_dets = [(j + 1, 100 + 7 * j, 50 + 3 * j, (90 + j, 40, 110 + j, 60), 80) for j in range(3)]
    boxed = decode_stream(encode_packet(base, vmti=encode_vmti(boxed_dets, 640, 360,
                                                               precision_time_us=t)))[0]  # fmt: skip
    from boresight.klv.frames import _detection_rows, _objects_for_int64, _plain_columns

    assert _plain_columns(_detection_rows(boxed, packet_poses(boxed), 640)[1]) is not None
    assert _plain_columns(_detection_rows(packets, packet_poses(packets), 640)[1]) is not None
    # text with a missing value (a str column whose missing cell reads back as NaN): the frame is built
    row = ("vmti_1", 1.0, 2.0, 1, None, None, None, None, 90, None, "2026-06-01T10:00:00+00:00", "")
    assert _plain_columns([row, row[:10] + (None, "")]) is None
    for group in (packets[:1], packets[1:2], packets, secure, boxed, boxed + packets[1:2]):
        for pts in (None, np.arange(len(group)) * 0.033):
            kw = (
                {}
                if pts is None
                else {"pts_s": pts, "pts_source": np.array(["pts"] * len(group), object)}
            )
            poses = packet_poses(group, **kw)
            parts = [expand_points(poses, 640, 360, "all"), vmti_rows(group, poses, 640)]
            want = pd.concat([p for p in parts if len(p)], ignore_index=True)
            for got in (
                packet_rows(group, poses, 640, 360),
                packet_rows(group, pose_columns(group, **kw), 640, 360),
            ):
                pd.testing.assert_frame_equal(got, want, check_exact=True)
                assert list(got.dtypes.astype(str)) == list(want.dtypes.astype(str))
                for c in got.columns:
                    assert [type(x) for x in got[c]] == [type(x) for x in want[c]], c
            # the same rows as arrays, no frame (what live locates): the arrays that frame holds
            # (Int64 columns as Python ints, as rows with detections hold them, also where there are none)
            light = packet_rows(group, pose_columns(group, **kw), 640, 360, frame=False)
            want = _objects_for_int64(want.copy())
            assert light.columns == tuple(want.columns) and len(light) == len(want)
            pd.testing.assert_frame_equal(light.frame(), want, check_exact=True)
            for c in want.columns:
                held = column_numpy(want, c)
                assert light.array(c).dtype == held.dtype, c
                assert [type(x) for x in light.array(c)] == [type(x) for x in held], c


def test_check_poses_names_each_rows_first_bad_tag(rng):
    """check_poses (every column in one comparison) gives what a column-by-column check gives: a row's status
    and problem are those of its first bad column in POSE_FIELDS's order — out of range (the value shown) or,
    for a required tag, missing (NaN or None) — over 2000 random rows with ~5 % of the cells bad."""
    from boresight.klv.frames import (
        _REQUIRED,
        KLV_INVALID,
        KLV_STATUS_OK,
        POSE_FIELDS,
        check_poses,
    )

    n = 2000
    table = {}
    for col, (f, _) in POSE_FIELDS.items():
        lo, hi = max(f.lo, -1e3), min(f.hi, 1e4)
        x = rng.uniform(lo, hi, n).astype(object)
        pick = rng.random(n)
        x[pick < 0.02] = np.nan
        x[(pick >= 0.02) & (pick < 0.03)] = None
        x[(pick >= 0.03) & (pick < 0.05)] = hi + 1.0 if np.isfinite(f.hi) else -1e9
        table[col] = list(x)
    status, problem = check_poses(table)
    want_status = np.full(n, KLV_STATUS_OK, dtype=object)
    want_problem = np.full(n, "", dtype=object)
    for col, (f, tag) in POSE_FIELDS.items():
        x = np.asarray(table[col], dtype=float)
        with np.errstate(invalid="ignore"):
            bad = np.isfinite(x) & ~((x >= f.lo) & (x <= f.hi))
        missing = ~np.isfinite(x) & (col in _REQUIRED)
        for i in np.flatnonzero((bad | missing) & (want_problem == "")):
            want_status[i] = KLV_INVALID
            want_problem[i] = (
                f"tag {tag} ({col}) missing"
                if missing[i]
                else f"tag {tag} ({col}) = {x[i]:g}: {f.expected()}"
            )
    assert list(status) == list(want_status) and list(problem) == list(want_problem)
    assert 0.3 < np.mean(status == KLV_INVALID) < 0.6
    assert any("missing" in p for p in problem) and any("expected" in p for p in problem)


def test_int64_column_is_what_pandas_builds():
    """The packets' raw time stamps as an Int64 array built from values and mask: the same array (values, mask,
    dtype) as ``pd.array(…, dtype="Int64")`` for random lists with missing values, and the same refusal of a
    value past int64."""
    from boresight.klv.frames import _int64_array

    rng = np.random.default_rng(4)
    for n in (0, 1, 2, 25, 300):
        values = [
            None if rng.random() < 0.2 else int(rng.integers(-(2**62), 2**62)) for _ in range(n)
        ]
        got, ref = _int64_array(values), pd.array(values, dtype="Int64")
        assert type(got) is type(ref) and got.dtype == ref.dtype
        assert got.equals(ref) and list(got.isna()) == list(ref.isna())
    with pytest.raises(TypeError):
        pd.array([2**63], dtype="Int64")
    with pytest.raises(TypeError):
        _int64_array([2**63])
