"""The encoding every KLV standard here shares (SMPTE 336): BER lengths, BER-OID tags, local-set items and
MISB's BCC-16 checksum — one module, imported by each standard's reader and writer."""

from __future__ import annotations

__all__ = ["bcc16", "ber_length", "ber_oid", "encode_length", "encode_item"]


def bcc16(data: bytes) -> int:
    """MISB ST 0601 checksum: the 16-bit sum of the bytes, even-indexed bytes in the high octet."""
    hi = sum(data[0::2])
    lo = sum(data[1::2])
    return ((hi << 8) + lo) & 0xFFFF


def ber_length(buf: bytes, pos: int):
    """(length, next position); raises ValueError on a malformed or truncated length."""
    if pos >= len(buf):
        raise ValueError("truncated length")
    first = buf[pos]
    if first < 0x80:
        return first, pos + 1
    n = first & 0x7F
    if n == 0 or n > 8 or pos + 1 + n > len(buf):
        raise ValueError(f"malformed BER length byte 0x{first:02X}")
    return int.from_bytes(buf[pos + 1 : pos + 1 + n], "big"), pos + 1 + n


def ber_oid(buf: bytes, pos: int, end: int):
    tag = 0
    for _ in range(5):
        if pos >= end:
            raise ValueError("truncated tag")
        b = buf[pos]
        pos += 1
        tag = (tag << 7) | (b & 0x7F)
        if b < 0x80:
            return tag, pos
    raise ValueError("tag longer than 5 bytes")


def encode_length(n: int) -> bytes:
    """A BER length."""
    if n < 128:
        return bytes([n])
    b = n.to_bytes((n.bit_length() + 7) // 8, "big")
    return bytes([0x80 | len(b)]) + b


def encode_item(tag: int, value: bytes) -> bytes:
    """A local-set item: BER-OID tag, BER length, value."""
    return (
        bytes([tag]) + encode_length(len(value)) + value
        if tag < 128
        else bytes([0x80 | (tag >> 7), tag & 0x7F]) + encode_length(len(value)) + value
    )
