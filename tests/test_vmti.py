"""ST 0903 VTarget packs: the inline item reader of ``decode_vtarget`` against the generic one (``_items``)."""

from __future__ import annotations

from dataclasses import asdict

from hypothesis import given, settings
from hypothesis import strategies as hs

from boresight.klv.st0601 import ber_oid
from boresight.klv.st0903 import (
    _VTARGET,
    _detection,
    _items,
    _uint,
    decode_vmti,
    decode_vtarget,
    encode_item,
)


def _reference(raw: bytes, width):
    """A VTarget pack read through the generic item reader (the reading ``decode_vtarget`` had before)."""
    tid, pos = ber_oid(raw, 0, len(raw))
    items = {_VTARGET[t]: _uint(v) for t, v in _items(raw, pos, len(raw)) if t in _VTARGET}
    return _detection(tid, items, width)


def _outcome(read, raw, width):
    try:
        return asdict(read(raw, width))
    except ValueError as exc:
        return ("ValueError", str(exc))


_ITEM = hs.tuples(
    hs.sampled_from([1, 2, 3, 4, 5, 6, 7, 19, 20, 8, 21, 127, 128, 300, 20000]),
    hs.binary(min_size=0, max_size=6) | hs.binary(min_size=127, max_size=200),
)


@settings(max_examples=1500, deadline=None)
@given(
    tid=hs.integers(0, 2**20),
    items=hs.lists(_ITEM, max_size=8),
    cut=hs.integers(0, 40),
    flips=hs.lists(hs.tuples(hs.integers(0, 500), hs.integers(0, 255)), max_size=3),
    width=hs.sampled_from([None, 0, 1, 640, 4096]),
)
def test_vtarget_reads_what_the_generic_item_reader_reads(tid, items, cut, flips, width):
    """Well-formed packs (any tags, one- and two-byte tags, short and long lengths), then cut short and with
    bytes overwritten: the same detection, or the same error, as reading them through ``_items``."""
    head = bytearray()
    t = tid
    groups = [t & 0x7F]
    while t > 0x7F:
        t >>= 7
        groups.append(0x80 | (t & 0x7F))
    head = bytes(reversed(groups))
    raw = bytearray(head + b"".join(encode_item(tag, value) for tag, value in items))
    for at, value in flips:
        if at < len(raw):
            raw[at] = value
    raw = bytes(raw[: max(1, len(raw) - cut)])
    assert _outcome(decode_vtarget, raw, width) == _outcome(_reference, raw, width)


@settings(max_examples=800, deadline=None)
@given(raw=hs.binary(min_size=1, max_size=60), width=hs.sampled_from([None, 640]))
def test_vtarget_on_garbage_is_the_generic_reading(raw, width):
    """Any bytes at all: the same detection or the same error."""
    assert _outcome(decode_vtarget, raw, width) == _outcome(_reference, raw, width)


def test_a_pixel_number_past_any_image_is_a_damaged_pack_not_an_overflow():
    """A centroid (or row/column) item of 130 bytes — a number no float holds — made ``float()`` raise
    OverflowError out of ``decode_vmti`` (and out of a live packet's locating); found by the test above. Now
    the pack is said malformed and the set's other detections stay."""
    good = bytes([1]) + encode_item(1, (5).to_bytes(4, "big"))
    for tag in (1, 19):
        huge = bytes([2]) + encode_item(tag, b"\x01" + bytes(129)) + encode_item(20, b"\x05")
        series = bytes([len(good)]) + good + bytes([0x81, len(huge)]) + huge
        vs = decode_vmti(encode_item(8, (640).to_bytes(2, "big")) + encode_item(101, series))
        assert [d.target_id for d in vs.detections] == [1] and vs.detections[0].u_px == 4.0
        assert vs.problems and "past any image" in vs.problems[0], vs.problems


def _damaged_vmti_packets():
    """Three ST 0601 packets with a nested VMTI set of two detections; the second packet's second pack holds a
    pixel number past any image (the first pack stays)."""
    from boresight.klv.st0601 import encode_packet

    def vmti(huge: bool) -> bytes:
        packs = []
        for tid, number in ((1, 1000), (2, 2000)):
            value = b"\x01" + bytes(129) if huge and tid == 2 else number.to_bytes(4, "big")
            pack = bytes([tid]) + encode_item(1, value)
            packs.append(
                (bytes([len(pack)]) if len(pack) < 128 else bytes([0x81, len(pack)])) + pack
            )
        return encode_item(8, (640).to_bytes(2, "big")) + encode_item(101, b"".join(packs))

    values = {
        "leap_seconds": 37, "sensor_lat_deg": 34.0, "sensor_lon_deg": 108.0, "sensor_true_alt_m_msl": 4000.0,
        "platform_heading_deg": 10.0, "platform_pitch_deg": 0.0, "platform_roll_deg": 0.0,
        "sensor_rel_az_deg": 0.0, "sensor_rel_el_deg": -60.0, "sensor_rel_roll_deg": 0.0,
        "sensor_hfov_deg": 5.0, "sensor_vfov_deg": 3.0,
    }  # fmt: skip
    return b"".join(
        encode_packet(
            values | {"precision_time_us": 1_800_000_000_000_000 + k * 33_333}, vmti=vmti(k == 1)
        )
        for k in range(3)
    )


def test_a_damaged_nested_vmti_set_is_said_by_klv_and_live(tmp_path):
    """What a damaged nested set loses (its packs from the bad one on) was dropped silently, in batch and live:
    now `klv` says it (an ERROR line naming the packet, exit 1, the other detections written) and a live
    locator counts it in its problems, locating the rest."""
    from click.testing import CliRunner
    import pandas as pd

    from boresight.cli import main
    from boresight.live.locator import PacketLocator
    from boresight.pipeline import surface_from

    raw = tmp_path / "damaged.klv"
    raw.write_bytes(_damaged_vmti_packets())
    out = tmp_path / "vmti.csv"
    r = CliRunner().invoke(main, ["klv", str(raw), "--points", "vmti", "--width-px", "640", "--height-px",
                                  "360", "-o", str(out)])  # fmt: skip
    assert r.exit_code == 1, r.output
    said = [x for x in r.output.splitlines() if "nested VMTI set (tag 74)" in x]
    assert len(said) == 1 and "P00001" in said[0] and "past any image" in said[0], r.output
    rows = pd.read_csv(out)
    assert rows["frame_id"].tolist() == ["P00000", "P00000", "P00001", "P00002", "P00002"]
    loc = PacketLocator(surface_from([], height_m=400.0), width_px=640, height_px=360)
    packets = loc.locate_many([(raw.read_bytes(), None, 0.0)])
    assert len(packets) == 3
    assert [x for x in loc.problems if "nested VMTI set" in x] == [said[0].split(": ", 2)[2]]
    assert sum(1 for p in packets for x in p.columns["point"] if str(x).startswith("vmti_")) == 5
