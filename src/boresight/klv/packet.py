"""The decoded packet and the problem of a KLV stream: what every KLV reader of this package gives
(:mod:`boresight.klv.st0601`, :mod:`boresight.klv.eg0104`)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Packet", "Problem"]


@dataclass
class Packet:
    """One decoded packet: byte offset in the stream, values by tag name (engineering units), checksum."""

    offset: int
    values: dict = field(default_factory=dict)
    checksum_ok: bool = False
    rekeyed: bool = False
    unknown_tags: list = field(default_factory=list)
    vmti: bytes | None = None  # the value of tag 74 (a nested ST 0903 VMTI local set), undecoded
    #: where its local set's items lie in the stream decoded: ``data[value_start:end]`` (0, 0 for sets
    #: decoded by other readers: EG 0104's) — what :mod:`boresight.klv.edit` rewrites
    value_start: int = 0
    end: int = 0


@dataclass(frozen=True)
class Problem:
    """A packet that could not be used: where it starts and why."""

    offset: int
    reason: str

    def __str__(self) -> str:
        return f"byte {self.offset}: {self.reason}"
