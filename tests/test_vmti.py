"""ST 0903 VTarget packs: the inline item reader of ``_vtarget`` against the generic one (``_items``)."""

from __future__ import annotations

from dataclasses import asdict

from hypothesis import given, settings
from hypothesis import strategies as hs

from boresight.io.klv import ber_oid
from boresight.io.vmti import (
    _VTARGET,
    _detection,
    _items,
    _uint,
    _vtarget,
    decode_vmti,
    encode_item,
)


def _reference(raw: bytes, width):
    """A VTarget pack read through the generic item reader (the reading ``_vtarget`` had before)."""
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
    assert _outcome(_vtarget, raw, width) == _outcome(_reference, raw, width)


@settings(max_examples=800, deadline=None)
@given(raw=hs.binary(min_size=1, max_size=60), width=hs.sampled_from([None, 640]))
def test_vtarget_on_garbage_is_the_generic_reading(raw, width):
    """Any bytes at all: the same detection or the same error."""
    assert _outcome(_vtarget, raw, width) == _outcome(_reference, raw, width)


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
