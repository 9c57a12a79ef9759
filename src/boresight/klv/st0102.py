"""MISB ST 0102 — the security metadata local set nested in ST 0601 tag 48: decoded and passed through as
``security_*`` values (``klv_security_*`` columns), never interpreted.

Tags 1–14 and 22–24 (ST 0102.12); the deprecated 19–21 as hex.  Classification (tag 1) is written as its
name; the coding methods (2, 12) as their numbers; object country codes (13) are UTF-16 (big-endian) in ST
0102.5 and later, read as UTF-8 where the bytes are not UTF-16.
"""

from __future__ import annotations

__all__ = ["SECURITY_TAGS", "CLASSIFICATIONS", "decode_security", "encode_security"]

#: tag → value name (without the ``security_`` prefix) and kind
SECURITY_TAGS = {
    1: ("classification", "class"),
    2: ("cc_coding_method", "uint"),
    3: ("classifying_country", "text"),
    4: ("sci_shi", "text"),
    5: ("caveats", "text"),
    6: ("releasing_instructions", "text"),
    7: ("classified_by", "text"),
    8: ("derived_from", "text"),
    9: ("classification_reason", "text"),
    10: ("declassification_date", "text"),
    11: ("marking_system", "text"),
    12: ("oc_coding_method", "uint"),
    13: ("object_country_codes", "utf16"),
    14: ("classification_comments", "text"),
    19: ("stream_id", "hex"),
    20: ("transport_stream_id", "hex"),
    21: ("item_designator_id", "hex"),
    22: ("version", "uint"),
    23: ("cc_coding_method_date", "text"),
    24: ("oc_coding_method_date", "text"),
}

CLASSIFICATIONS = {
    1: "UNCLASSIFIED",
    2: "RESTRICTED",
    3: "CONFIDENTIAL",
    4: "SECRET",
    5: "TOP SECRET",
}


def _text(raw: bytes, utf16: bool = False) -> str:
    if utf16 and len(raw) % 2 == 0 and b"\x00" in raw:
        try:
            return raw.decode("utf-16-be")
        except UnicodeDecodeError:
            pass
    return raw.decode("utf-8", errors="replace")


def decode_security(raw: bytes) -> dict:
    """{``security_<name>``: value} of an ST 0102 local set (the value of ST 0601 tag 48).  Raises ValueError
    on a malformed set (the packet is then reported malformed, as any other)."""
    from boresight.klv.ber import ber_length, ber_oid

    out: dict = {}
    p = 0
    while p < len(raw):
        tag, p = ber_oid(raw, p, len(raw))
        n, p = ber_length(raw, p)
        if p + n > len(raw):
            raise ValueError(f"security item {tag} runs past the set's end")
        value = raw[p : p + n]
        p += n
        if tag not in SECURITY_TAGS:
            continue
        name, kind = SECURITY_TAGS[tag]
        if kind == "class":
            code = int.from_bytes(value, "big")
            out[f"security_{name}"] = CLASSIFICATIONS.get(code, f"unknown ({code})")
        elif kind == "uint":
            out[f"security_{name}"] = int.from_bytes(value, "big")
        elif kind == "hex":
            out[f"security_{name}"] = value.hex()
        else:
            out[f"security_{name}"] = _text(value, kind == "utf16")
    return out


def encode_security(values: dict) -> bytes:
    """The value of ST 0601 tag 48 from {name: value} (names without the prefix) — for tests."""
    from boresight.klv.ber import encode_item

    by_name = {name: (tag, kind) for tag, (name, kind) in SECURITY_TAGS.items()}
    body = b""
    for name, value in values.items():
        tag, kind = by_name[name]
        if kind == "class":
            code = {v: k for k, v in CLASSIFICATIONS.items()}[value]
            raw = bytes([code])
        elif kind == "uint":
            raw = int(value).to_bytes(2 if tag == 22 else 1, "big")
        elif kind == "hex":
            raw = bytes.fromhex(value)
        elif kind == "utf16":
            raw = str(value).encode("utf-16-be")
        else:
            raw = str(value).encode("utf-8")
        body += encode_item(tag, raw)
    return body
