"""MISB ST 0903 VMTI (Video Moving Target Indicator) local sets: detections in pixels, ready for ``locate``.

A VMTI local set arrives nested in ST 0601 tag 74 or standalone (16-byte key
``06 0E 2B 34 02 0B 01 01 0E 01 03 03 06 00 00 00``, with a BCC-16 checksum in tag 1).  Items are
(BER-OID tag, BER length, value).  Decoded here: precision time (2), system name (3), version (4),
targets detected / reported (5, 6), frame number (7), frame width and height (8, 9), source sensor (10),
HFOV/VFOV (11, 12) and the VTarget series (101): one VTarget pack per target — a BER-OID target id,
then its own local set, of which the pixel items are read: centroid (1), bounding box top-left (2) and
bottom-right (3) as ST 0903 pixel numbers ``column + (row − 1)·frame width`` (1-based, the top-left pixel
is 1), or centroid row/column (19/20); priority (4), confidence (5, %), history (6), percentage of
target pixels (7).  Pixel outputs follow this project's convention: 0-based, pixel centres at integers
(``u_px = column − 1``, ``v_px = row − 1``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from boresight.klv.ber import bcc16, ber_length, ber_oid, encode_item, encode_length
from boresight.klv.misp_time import MAX_TIME_US, MIN_TIME_US

__all__ = [
    "VMTI_KEY",
    "Detection",
    "VmtiSet",
    "decode_vmti",
    "decode_vtarget",
    "decode_vmti_stream",
    "encode_vmti",
]

VMTI_KEY = bytes.fromhex("060E2B34020B01010E01030306000000")


@dataclass
class Detection:
    """One VTarget pack: the target id and its pixel items (0-based pixel centres; None where absent)."""

    target_id: int
    u_px: float | None = None
    v_px: float | None = None
    box_u0_px: float | None = None
    box_v0_px: float | None = None
    box_u1_px: float | None = None
    box_v1_px: float | None = None
    priority: int | None = None
    confidence_pct: int | None = None
    history: int | None = None
    target_pixels_pct: int | None = None


@dataclass
class VmtiSet:
    """A decoded VMTI local set."""

    precision_time_us: int | None = None
    system_name: str | None = None
    version: int | None = None
    targets_detected: int | None = None
    targets_reported: int | None = None
    frame_number: int | None = None
    frame_width_px: int | None = None
    frame_height_px: int | None = None
    source_sensor: str | None = None
    detections: list = field(default_factory=list)
    problems: list = field(default_factory=list)


def _uint(raw: bytes) -> int | None:
    return int.from_bytes(raw, "big") if raw else None


#: above this a pixel number, row or column is no image's (and no float holds it exactly)
_MAX_PIXEL = 2**53


def _pixel(number: int | None, width: int | None):
    """ST 0903 pixel number → (u, v) 0-based, or (None, None); ValueError past any image (a damaged pack)."""
    if number is None or not width or number < 1:
        return None, None
    if number > _MAX_PIXEL:
        raise ValueError(f"a pixel number of {number.bit_length()} bits is past any image")
    k = number - 1
    return float(k % width), float(k // width)


def _items(buf: bytes, pos: int, end: int):
    while pos < end:
        tag, pos = ber_oid(buf, pos, end)
        n, pos = ber_length(buf, pos)
        if pos + n > end:
            raise ValueError(f"item tag {tag} runs past the set's end")
        yield tag, buf[pos : pos + n]
        pos += n


def _text(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace")


#: VTarget pack items read (tag → name); pixel numbers and row/column are turned into pixels afterwards
_VTARGET = {
    1: "centroid",
    2: "top_left",
    3: "bottom_right",
    4: "priority",
    5: "confidence_pct",
    6: "history",
    7: "target_pixels_pct",
    19: "row",
    20: "column",
}
#: VMTI local set items read (tag → (VmtiSet attribute, decoder)); 101 is the VTarget series
_VMTI = {
    2: ("precision_time_us", _uint),
    3: ("system_name", _text),
    4: ("version", _uint),
    5: ("targets_detected", _uint),
    6: ("targets_reported", _uint),
    7: ("frame_number", _uint),
    8: ("frame_width_px", _uint),
    9: ("frame_height_px", _uint),
    10: ("source_sensor", _text),
}


def decode_vtarget(raw: bytes, width: int | None) -> Detection:
    """One VTarget pack (its target id, then its items) as a detection.  The items read inline — one-byte tags and lengths
    without a call, the others through :func:`ber_oid`/:func:`ber_length` — what :func:`_items` reads, with
    its errors (tests/test_vmti.py): a live packet's 20 targets cost ~0.3 ms through the generator."""
    end = len(raw)
    tid, pos = ber_oid(raw, 0, end)
    items: dict = {}
    while pos < end:
        tag = raw[pos]
        if tag < 0x80:
            pos += 1
        else:
            tag, pos = ber_oid(raw, pos, end)
        n = raw[pos] if pos < end else 0x80  # 0x80: ber_length says what is wrong
        if n < 0x80:
            pos += 1
        else:
            n, pos = ber_length(raw, pos)
        if pos + n > end:
            raise ValueError(f"item tag {tag} runs past the set's end")
        name = _VTARGET.get(tag)
        if name is not None:
            items[name] = int.from_bytes(raw[pos : pos + n], "big") if n else None
        pos += n
    return _detection(tid, items, width)


def _detection(tid: int, items: dict, width: int | None) -> Detection:
    """A VTarget pack's detection from its items (name → value)."""
    d = Detection(
        tid,
        priority=items.get("priority"),
        confidence_pct=items.get("confidence_pct"),
        history=items.get("history"),
        target_pixels_pct=items.get("target_pixels_pct"),
    )
    centroid, tl, br = items.get("centroid"), items.get("top_left"), items.get("bottom_right")
    row, col = items.get("row"), items.get("column")
    d.u_px, d.v_px = _pixel(centroid, width)
    if d.u_px is None and row is not None and col is not None and row >= 1 and col >= 1:
        if max(row, col) > _MAX_PIXEL:
            raise ValueError(f"a row/column of {max(row, col).bit_length()} bits is past any image")
        d.u_px, d.v_px = float(col - 1), float(row - 1)
    d.box_u0_px, d.box_v0_px = _pixel(tl, width)
    d.box_u1_px, d.box_v1_px = _pixel(br, width)
    return d


def decode_vmti(value: bytes, frame_width_px: int | None = None) -> VmtiSet:
    """Decode the *value* of a VMTI local set (what follows the key and length, or ST 0601 tag 74's value).

    *frame_width_px* is used when the set carries no frame width (tag 8): ST 0903 then takes the width of
    the underlying Motion Imagery.  Structural problems are collected in ``problems``, never raised.
    """
    out = VmtiSet()
    series = None
    try:
        for tag, val in _items(value, 0, len(value)):
            if tag in _VMTI:
                name, decode = _VMTI[tag]
                setattr(out, name, decode(val))
            elif tag == 101:
                series = val
    except ValueError as exc:
        out.problems.append(f"malformed VMTI set: {exc}")
    t = out.precision_time_us
    if t is not None and not MIN_TIME_US + 40_000_000 <= t <= MAX_TIME_US:
        out.problems.append(
            f"VMTI tag 2 (precision time stamp) = {t} µs: not an instant between the years 1 and 9999: "
            "the set's time left empty"
        )
        out.precision_time_us = None
    if series is not None:
        width = out.frame_width_px or frame_width_px
        if not width:
            out.problems.append(
                "VTarget pixel numbers without a frame width (tag 8) or a video width"
            )
        pos = 0
        while pos < len(series):
            try:
                n, pos = ber_length(series, pos)
                if pos + n > len(series):
                    raise ValueError("VTarget pack runs past the series' end")
                out.detections.append(decode_vtarget(series[pos : pos + n], width))
            except ValueError as exc:
                out.problems.append(f"malformed VTarget pack: {exc}")
                break
            pos += n
    return out


def decode_vmti_stream(data: bytes):
    """Standalone VMTI local sets in a byte stream → (list of (offset, VmtiSet, checksum_ok), problems)."""
    sets, problems = [], []
    pos = 0
    while True:
        i = data.find(VMTI_KEY, pos)
        if i < 0:
            break
        try:
            n, vpos = ber_length(data, i + 16)
        except ValueError as exc:
            problems.append(f"byte {i}: {exc}")
            pos = i + 16
            continue
        if vpos + n > len(data):
            problems.append(f"byte {i}: truncated VMTI set")
            break
        value = data[vpos : vpos + n]
        ok = None
        if len(value) >= 4 and value[-4:-2] == b"\x01\x02":
            ok = bcc16(data[i : vpos + n - 2]) == int.from_bytes(value[-2:], "big")
        vs = decode_vmti(value)
        sets.append((i, vs, ok))
        pos = vpos + n
    return sets, problems


def encode_vmti(
    detections,
    frame_width_px: int,
    frame_height_px: int,
    precision_time_us: int | None = None,
    frame_number: int | None = None,
) -> bytes:
    """The value of a VMTI local set for (target_id, column, row, (c0, r0, c1, r1) box, confidence) tuples
    with 1-based columns/rows — for tests and synthetic streams (what a VMTI system would send)."""
    body = b""
    if precision_time_us is not None:
        body += encode_item(2, precision_time_us.to_bytes(8, "big"))
    body += encode_item(5, bytes([len(detections)])) + encode_item(6, bytes([len(detections)]))
    if frame_number is not None:
        body += encode_item(7, frame_number.to_bytes(4, "big"))
    body += encode_item(8, frame_width_px.to_bytes(2, "big")) + encode_item(
        9, frame_height_px.to_bytes(2, "big")
    )
    series = b""
    for tid, col, row, box, conf in detections:
        num = lambda c, r: (c + (r - 1) * frame_width_px).to_bytes(4, "big")
        pack = bytes([tid]) + encode_item(1, num(col, row))
        if box is not None:
            pack += encode_item(2, num(box[0], box[1])) + encode_item(3, num(box[2], box[3]))
        if conf is not None:
            pack += encode_item(5, bytes([conf]))
        series += encode_length(len(pack)) + pack
    return body + encode_item(101, series)
