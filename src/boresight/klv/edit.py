"""Rewriting MISB ST 0601 packets in place: some items replaced, the others byte for byte as they were.

A packet is rewritten item by item: each item of the local set is kept as its bytes (tag, length, value)
unless it is one of the tags given, in which case it is replaced where it stands (or removed: ``None``); the
tags given that the packet lacks are added before the checksum; the packet's BER length and its BCC-16
checksum (tag 1) are recomputed.  Values are encoded with ST 0601's own lengths and mappings
(:func:`encode_value`), "cannot be located" with the standard's error value where the tag has one
(:func:`error_value`) — ST 0601's "N/A (Off-Earth)" of tags 23/24, 26–33, 40/41 and 82–89 — and by leaving the
item out where it has none.

ST 0903 VMTI sets nested in tag 74 get each VTarget pack's Target Location (VTarget tag 17, a Location pack:
latitude, longitude and height above the ellipsoid in ST 1201 IMAPB) set from the located detection, the
pack's other items untouched (:func:`rewrite_vmti`).
"""

from __future__ import annotations

import math

from boresight.klv.ber import bcc16, ber_length, ber_oid, encode_item, encode_length
from boresight.klv.st0601 import TAGS, UNIVERSAL_KEY

__all__ = [
    "ST0601_LENGTHS",
    "encode_value",
    "error_value",
    "rewrite_packet",
    "imapb",
    "imapb_inverse",
    "location_pack",
    "rewrite_vmti",
]

#: ST 0601's value length (bytes) of every mapped tag this module writes
ST0601_LENGTHS = {
    2: 8, 5: 2, 6: 2, 7: 2, 13: 4, 14: 4, 15: 2, 16: 2, 17: 2, 18: 4, 19: 4, 20: 4, 21: 4, 22: 2, 23: 4,
    24: 4, 25: 2, 26: 2, 27: 2, 28: 2, 29: 2, 30: 2, 31: 2, 32: 2, 33: 2, 40: 4, 41: 4, 42: 2, 45: 2, 46: 2,
    57: 4, 65: 1, 75: 2, 78: 2, 82: 4, 83: 4, 84: 4, 85: 4, 86: 4, 87: 4, 88: 4, 89: 4, 90: 4, 91: 4,
    136: 4, 137: 8,
}  # fmt: skip


def error_value(tag: int) -> bytes | None:
    """The tag's "reserved / N/A" value (its most negative integer: signed mappings only), or None where
    ST 0601 defines none (the item is then left out: absent means unknown)."""
    kind = TAGS[tag][1]
    if kind != "s":
        return None
    n = ST0601_LENGTHS[tag]
    return (1 << (8 * n - 1)).to_bytes(n, "big")


def encode_value(tag: int, value) -> bytes | None:
    """*value* (engineering units: degrees, metres) as ST 0601 encodes *tag*: its length and mapping, the
    nearest integer.  A value that is not a finite number or lies outside the tag's range gives the tag's
    error value (:func:`error_value`), or None where it has none."""
    _, kind, par = TAGS[tag]
    n = ST0601_LENGTHS[tag]
    if kind in ("raw", "int"):
        return int(value).to_bytes(n, "big", signed=kind == "int")
    if kind == "str":
        return str(value).encode("utf-8")
    if value is None or not math.isfinite(float(value)):
        return error_value(tag)
    x = float(value)
    if kind == "u":
        lo, hi = par
        if not lo <= x <= hi:
            return None
        return int(round((x - lo) / (hi - lo) * (2 ** (8 * n) - 1))).to_bytes(n, "big")
    if not -par <= x <= par:
        return error_value(tag)
    return int(round(x / (2.0 * par) * (2 ** (8 * n) - 2))).to_bytes(n, "big", signed=True)


def _items(data: bytes, pos: int, end: int):
    """(tag, item bytes) of the local set items in data[pos:end]; raises ValueError where malformed."""
    out = []
    while pos < end:
        start = pos
        tag, pos = ber_oid(data, pos, end)
        n, pos = ber_length(data, pos)
        if pos + n > end:
            raise ValueError(f"item tag {tag} runs past the set's end")
        pos += n
        out.append((tag, data[start:pos]))
    return out


def rewrite_packet(data: bytes, packet, values: dict) -> bytes:
    """The ST 0601 packet *packet* (decoded from *data* by :func:`~boresight.klv.st0601.decode_stream`) with
    *values* ({tag: encoded value bytes, or None to leave the item out}) in place of its own; every other item
    byte for byte, the universal key whole (a packet that had lost the key's first bytes gets it back), the
    BER length and the checksum recomputed."""
    kept = []
    seen = set()
    for tag, item in _items(data, packet.value_start, packet.end):
        if tag == 1:
            continue
        if tag in values:
            if tag not in seen and values[tag] is not None:
                kept.append(encode_item(tag, values[tag]))
            seen.add(tag)
        else:
            kept.append(item)
    kept += [encode_item(t, v) for t, v in values.items() if t not in seen and v is not None]
    body = b"".join(kept)
    partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
    return partial + bcc16(partial).to_bytes(2, "big")


# --- ST 1201 IMAPB (the VMTI Location pack's numbers) ---


def _imapb_scale(a: float, b: float, length: int):
    b_pow = math.ceil(math.log2(b - a))
    d_pow = 8 * length - 1
    s_f = 2.0 ** (d_pow - b_pow)
    z = s_f * a - math.floor(s_f * a) if a < 0 < b else 0.0
    return s_f, z


def imapb(x: float, a: float, b: float, length: int) -> bytes:
    """ST 1201's IMAPB forward mapping of *x* in [a, b] to *length* bytes (x must be finite and in range)."""
    s_f, z = _imapb_scale(a, b, length)
    return int(math.floor(s_f * (x - a) + z)).to_bytes(length, "big")


def imapb_inverse(raw: bytes, a: float, b: float) -> float:
    """ST 1201's IMAPB reverse mapping (the normal range only; the special values are not produced here)."""
    s_f, z = _imapb_scale(a, b, len(raw))
    return (int.from_bytes(raw, "big") - z) / s_f + a


def location_pack(lat_deg: float, lon_deg: float, h_m: float) -> bytes | None:
    """ST 0903's Location pack (latitude, longitude, height above the ellipsoid; no σ): IMAPB(−90, 90, 4),
    IMAPB(−180, 180, 4), IMAPB(−900, 19000, 2); None when a value is not finite or out of range (the
    VTarget then carries no location)."""
    vals = (lat_deg, lon_deg, h_m)
    ranges = ((-90.0, 90.0, 4), (-180.0, 180.0, 4), (-900.0, 19000.0, 2))
    if not all(math.isfinite(v) and a <= v <= b for v, (a, b, _) in zip(vals, ranges)):
        return None
    return b"".join(imapb(v, a, b, n) for v, (a, b, n) in zip(vals, ranges))


#: ST 0903 VTarget pack: Target Location
VTARGET_LOCATION = 17


def rewrite_vmti(value: bytes, width_px: int | None, locations) -> bytes:
    """The value of a VMTI local set nested in ST 0601 tag 74 with the Target Location of each VTarget pack
    that has a pixel replaced by *locations*: an iterator giving, in order, for each pack the decoder gives a
    pixel (:func:`~boresight.klv.st0903.decode_vmti` with *width_px*, the video's width, where the set has no
    frame width), the Location pack bytes or None (no location: the item left out).  Raises ValueError on a
    set or pack that does not parse (the caller then passes the set on untouched)."""
    from boresight.klv.st0903 import decode_vmti, decode_vtarget

    decoded = decode_vmti(value, width_px)
    if decoded.problems:
        raise ValueError("; ".join(decoded.problems))
    width = decoded.frame_width_px or width_px
    out = []
    for tag, item in _items(value, 0, len(value)):
        if tag != 101:
            out.append(item)
            continue
        # the series: re-read the item's value, pack by pack
        _, p = ber_oid(item, 0, len(item))
        n, p = ber_length(item, p)
        series = item[p : p + n]
        packs, pos = [], 0
        while pos < len(series):
            m, pos = ber_length(series, pos)
            if pos + m > len(series):
                raise ValueError("VTarget pack runs past the series' end")
            pack = series[pos : pos + m]
            pos += m
            if decode_vtarget(pack, width).u_px is not None:
                pack = _with_location(pack, next(locations))
            packs.append(encode_length(len(pack)) + pack)
        out.append(encode_item(101, b"".join(packs)))
    return b"".join(out)


def _with_location(pack: bytes, location: bytes | None) -> bytes:
    """One VTarget pack (its id, then items) with item 17 replaced, added (at the end) or removed."""
    tid_end = ber_oid(pack, 0, len(pack))[1]
    items = [it for tag, it in _items(pack, tid_end, len(pack)) if tag != VTARGET_LOCATION]
    if location is not None:
        items.append(encode_item(VTARGET_LOCATION, location))
    return pack[:tid_end] + b"".join(items)
