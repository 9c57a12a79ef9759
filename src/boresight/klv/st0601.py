"""MISB ST 0601 (UAS Datalink Local Set) KLV decoder.

A stream is a sequence of packets: the 16-byte universal key
``06 0E 2B 34 02 0B 01 01 0E 01 03 01 01 00 00 00``, a BER length, and a
local set of (BER-OID tag, BER length, value) items ending with tag 1, the
BCC-16 checksum over everything from the key to the checksum's own length
byte.  Values are mapped to engineering units with the standard's linear
mappings; the "reserved/error" value of the signed mappings (0x8000…) is a
missing value, never a number.

Defects tolerated (seen in real files, the real flights' decoding notes, docs/klv.md):
keys that lost their first bytes (the packet is re-keyed before the checksum
is checked), and non-canonical value lengths (the integer is read with the
length it has and mapped over that length's range).  A truncated or corrupt
packet is reported with its byte offset and skipped; the stream continues.
"""

from __future__ import annotations

import math

from boresight.klv.ber import bcc16, ber_length, ber_oid, encode_item, encode_length
from boresight.klv.misp_time import MAX_TIME_US, MIN_TIME_US
from boresight.klv.packet import Packet, Problem

__all__ = [
    "UNIVERSAL_KEY",
    "TAGS",
    "Packet",
    "Problem",
    "decode_stream",
    "encode_packet",
    "bcc16",
    "ber_length",
    "ber_oid",
    "time_problem",
]

UNIVERSAL_KEY = bytes.fromhex("060E2B34020B01010E01030101000000")
_KEY_TAIL = UNIVERSAL_KEY[5:]  # what survives when the first bytes were cut off

# tag → (name, kind, parameter): kinds "str"; "raw" (unsigned integer as is); "int" (signed integer as is);
# "u" (unsigned, mapped to [lo, hi]); "s" (signed, mapped to ±range, error value = most negative)
TAGS: dict[int, tuple[str, str, object]] = {
    2: ("precision_time_us", "raw", None),
    3: ("mission_id", "str", None),
    4: ("platform_tail_number", "str", None),
    5: ("platform_heading_deg", "u", (0.0, 360.0)),
    6: ("platform_pitch_deg", "s", 20.0),
    7: ("platform_roll_deg", "s", 50.0),
    8: ("platform_true_airspeed_mps", "raw", None),
    9: ("platform_indicated_airspeed_mps", "raw", None),
    10: ("platform_designation", "str", None),
    11: ("image_source_sensor", "str", None),
    12: ("image_coordinate_system", "str", None),
    13: ("sensor_lat_deg", "s", 90.0),
    14: ("sensor_lon_deg", "s", 180.0),
    15: ("sensor_true_alt_m_msl", "u", (-900.0, 19000.0)),
    16: ("sensor_hfov_deg", "u", (0.0, 180.0)),
    17: ("sensor_vfov_deg", "u", (0.0, 180.0)),
    18: ("sensor_rel_az_deg", "u", (0.0, 360.0)),
    19: ("sensor_rel_el_deg", "s", 180.0),
    20: ("sensor_rel_roll_deg", "u", (0.0, 360.0)),
    21: ("slant_range_m", "u", (0.0, 5_000_000.0)),
    22: ("target_width_m", "u", (0.0, 10_000.0)),
    23: ("frame_center_lat_deg", "s", 90.0),
    24: ("frame_center_lon_deg", "s", 180.0),
    25: ("frame_center_elev_m_msl", "u", (-900.0, 19000.0)),
    26: ("corner1_dlat_deg", "s", 0.075),
    27: ("corner1_dlon_deg", "s", 0.075),
    28: ("corner2_dlat_deg", "s", 0.075),
    29: ("corner2_dlon_deg", "s", 0.075),
    30: ("corner3_dlat_deg", "s", 0.075),
    31: ("corner3_dlon_deg", "s", 0.075),
    32: ("corner4_dlat_deg", "s", 0.075),
    33: ("corner4_dlon_deg", "s", 0.075),
    40: ("target_lat_deg", "s", 90.0),
    41: ("target_lon_deg", "s", 180.0),
    42: ("target_elev_m_msl", "u", (-900.0, 19000.0)),
    45: ("target_ce90_m", "u", (0.0, 4095.0)),
    46: ("target_le90_m", "u", (0.0, 4095.0)),
    47: ("generic_flag", "raw", None),
    56: ("platform_ground_speed_mps", "raw", None),
    57: ("ground_range_m", "u", (0.0, 5_000_000.0)),
    65: ("uas_ls_version", "raw", None),
    75: ("sensor_ellipsoid_height_m", "u", (-900.0, 19000.0)),
    78: ("frame_center_hae_m", "u", (-900.0, 19000.0)),
    82: ("corner1_lat_deg", "s", 90.0),
    83: ("corner1_lon_deg", "s", 180.0),
    84: ("corner2_lat_deg", "s", 90.0),
    85: ("corner2_lon_deg", "s", 180.0),
    86: ("corner3_lat_deg", "s", 90.0),
    87: ("corner3_lon_deg", "s", 180.0),
    88: ("corner4_lat_deg", "s", 90.0),
    89: ("corner4_lon_deg", "s", 180.0),
    90: ("platform_pitch_full_deg", "s", 90.0),
    91: ("platform_roll_full_deg", "s", 90.0),
    136: ("leap_seconds", "int", None),
    137: ("correction_offset_us", "int", None),
}


def _value(kind: str, param, raw: bytes):
    if kind == "str":
        return raw.decode("utf-8", errors="replace").rstrip("\x00")
    if not raw:
        return None
    n = len(raw)
    if kind == "raw":
        return int.from_bytes(raw, "big")
    if kind == "int":
        return int.from_bytes(raw, "big", signed=True)
    if kind == "u":
        lo, hi = param
        return lo + int.from_bytes(raw, "big") * (hi - lo) / (2 ** (8 * n) - 1)
    v = int.from_bytes(raw, "big", signed=True)
    if v == -(2 ** (8 * n - 1)):
        return None  # the standard's "reserved / out of range" value
    return v * (2.0 * param) / (2 ** (8 * n) - 2)


def _find_key(data: bytes, start: int):
    """(key start, value-length position, re-keyed) of the next packet at or after *start*, or None."""
    i = data.find(_KEY_TAIL, start)
    while i >= 0:
        full = i - 5
        if full >= 0 and data[full:i] == UNIVERSAL_KEY[:5]:
            return full, i + len(_KEY_TAIL), False
        # a key that lost (some of) its first five bytes: accept if what precedes is a suffix of them
        matched = 0
        for cut in range(1, 6):
            if i - (5 - cut) >= start and data[i - (5 - cut) : i] == UNIVERSAL_KEY[cut:5]:
                matched = cut
                break
        if matched:
            return i - (5 - matched), i + len(_KEY_TAIL), True
        i = data.find(_KEY_TAIL, i + 1)
    return None


def decode_stream(data: bytes):
    """Decode every ST 0601 packet in *data* (and every legacy EG 0104 set, as packets with ST 0601's value
    names: :mod:`boresight.klv.eg0104`).

    Returns
    -------
    packets : list of Packet
        Packets whose structure parsed (``checksum_ok`` says whether the BCC-16 verified).
    problems : list of Problem
        Truncated, malformed or checksum-less packets, each with its byte offset; none of them stops
        the stream.
    """
    packets: list[Packet] = []
    problems: list[Problem] = []
    pos = 0
    while True:
        found = _find_key(data, pos)
        if found is None:
            break
        key_start, len_pos, rekeyed = found
        try:
            length, vpos = ber_length(data, len_pos)
        except ValueError as exc:
            problems.append(Problem(key_start, str(exc)))
            pos = len_pos
            continue
        end = vpos + length
        if end > len(data):
            problems.append(
                Problem(
                    key_start,
                    f"truncated packet: {length} bytes announced, {len(data) - vpos} left",
                )
            )
            pos = len_pos
            continue
        pkt = Packet(key_start, rekeyed=rekeyed, value_start=vpos, end=end)
        p = vpos
        ok = True
        checksum_seen = False
        try:
            while p < end:
                tag, p = ber_oid(data, p, end)
                n, p = ber_length(data, p)
                if p + n > end:
                    raise ValueError(f"item tag {tag} runs past the packet end")
                raw = data[p : p + n]
                if tag == 1:
                    if n != 2:
                        raise ValueError(f"checksum item of length {n}")
                    # checksum over the whole packet up to and including the checksum's length byte,
                    # with the full 16-byte key (put back when it lost bytes)
                    covered = UNIVERSAL_KEY + data[len_pos:p]
                    pkt.checksum_ok = bcc16(covered) == int.from_bytes(raw, "big")
                    checksum_seen = True
                elif tag == 74:
                    pkt.vmti = raw
                elif tag == 48:  # ST 0102 security local set: passed through (boresight.klv.st0102)
                    from boresight.klv.st0102 import decode_security

                    try:
                        pkt.values.update(decode_security(raw))
                    except ValueError as exc:  # a damaged pass-through field costs that field only
                        problems.append(
                            Problem(
                                key_start,
                                f"tag 48 (ST 0102 security set) damaged ({exc}): left out, the "
                                "packet kept",
                            )
                        )
                elif tag in TAGS:
                    name, kind, param = TAGS[tag]
                    pkt.values[name] = _value(kind, param, raw)
                else:
                    pkt.unknown_tags.append(tag)
                p += n
        except ValueError as exc:
            problems.append(Problem(key_start, f"malformed packet: {exc}"))
            ok = False
        if ok and (why := time_problem(pkt.values)) is not None:
            # a verified packet whose time cannot be a date: refused like a damaged one, the stream goes on
            problems.append(Problem(key_start, why))
            ok = False
        if ok:
            if not checksum_seen:
                problems.append(Problem(key_start, "packet without a checksum (tag 1)"))
            elif not pkt.checksum_ok:
                problems.append(Problem(key_start, "checksum (BCC-16) does not verify"))
            packets.append(pkt)
            pos = end
        else:
            pos = len_pos
    if (
        _EG0104_TAIL in data
    ):  # legacy sets (EG 0104, 16-byte keys): the same values, ST 0601's names
        from boresight.klv.eg0104 import decode_eg0104_stream

        legacy, legacy_problems = decode_eg0104_stream(data)
        for pk in [pk for pk in legacy if time_problem(pk.values) is not None]:
            legacy.remove(pk)
            legacy_problems.append(Problem(pk.offset, time_problem(pk.values)))
        packets = sorted(packets + legacy, key=lambda pk: pk.offset)
        problems = sorted(problems + legacy_problems, key=lambda pr: pr.offset)
    return packets, problems


#: the EG 0104 universal set key (boresight.klv.eg0104.EG0104_KEY), looked for in every stream
_EG0104_TAIL = bytes.fromhex("060E2B34020101010E01010201010000")


#: the most a leap-second count (tag 136, s) or a correction offset (tag 137, µs) may be in magnitude: ST 0601
#: defines them for TAI − UTC (tens of seconds) and an encoder's clock correction — a day is generous
MAX_LEAP_S = 86_400
MAX_CORRECTION_US = 86_400 * 1_000_000


def time_problem(values: dict) -> str | None:
    """Why a packet's time stamp (tag 2) with its leap seconds (136) and correction (137) cannot be a UTC
    instant between the years 1 and 9999 — or None.  Such a packet is refused by the decoder (a problem, as a bad
    checksum is), never let through to fail a formatter downstream."""
    t = values.get("precision_time_us")
    leap, corr = values.get("leap_seconds"), values.get("correction_offset_us")
    if leap is not None and abs(leap) > MAX_LEAP_S:
        return f"tag 136 (leap seconds) = {leap}: expected |value| ≤ {MAX_LEAP_S} s"
    if corr is not None and abs(corr) > MAX_CORRECTION_US:
        return f"tag 137 (correction offset) = {corr} µs: expected |value| ≤ {MAX_CORRECTION_US} µs (a day)"
    if t is None:
        return None
    lo = t + (corr or 0) + min(0, (leap or 0)) * 1_000_000 - 40_000_000
    hi = t + (corr or 0) + max(0, (leap or 0)) * 1_000_000
    if lo < MIN_TIME_US or hi > MAX_TIME_US:
        return (
            f"tag 2 (precision time stamp) = {t} µs: not an instant between the years 1 and 9999 "
            f"(with tags 136/137)"
        )
    return None


def is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


#: value lengths (bytes) the encoder writes, ST 0601's own for each tag it writes
ENCODE_LENGTHS = {
    2: 8, 5: 2, 6: 2, 7: 2, 13: 4, 14: 4, 15: 2, 16: 2, 17: 2, 18: 4, 19: 4, 20: 4, 21: 4, 23: 4, 24: 4,
    25: 2, 65: 1, 75: 2, 78: 2, 90: 4, 91: 4, 136: 4, 137: 8,
}  # fmt: skip


def encode_packet(values: dict, vmti: bytes | None = None, security: bytes | None = None) -> bytes:
    """An ST 0601 packet (universal key, BER length, BCC-16 checksum) from {tag name: value} in the names and
    engineering units of :data:`TAGS` — the inverse of the decoder's mappings, for synthetic streams (the
    sample kit, tests); *vmti*: the value of tag 74 (:func:`boresight.klv.st0903.encode_vmti`); *security*: the
    value of tag 48 (:func:`boresight.klv.st0102.encode_security`)."""
    by_name = {name: (tag, kind, par) for tag, (name, kind, par) in TAGS.items()}
    body = b""
    for name, value in values.items():
        tag, kind, par = by_name[name]
        n = ENCODE_LENGTHS[tag]
        if kind in ("raw", "int"):
            raw = int(value).to_bytes(n, "big", signed=kind == "int")
        elif kind == "u":
            lo, hi = par
            raw = int(round((value - lo) / (hi - lo) * (2 ** (8 * n) - 1))).to_bytes(n, "big")
        elif kind == "s":
            raw = int(round(value / (2.0 * par) * (2 ** (8 * n) - 2))).to_bytes(
                n, "big", signed=True
            )
        else:
            raw = str(value).encode("utf-8")
        body += encode_item(tag, raw)
    if security is not None:
        body += encode_item(48, security)
    if vmti is not None:
        body += encode_item(74, vmti)
    partial = UNIVERSAL_KEY + encode_length(len(body) + 4) + body + b"\x01\x02"
    return partial + bcc16(partial).to_bytes(2, "big")
