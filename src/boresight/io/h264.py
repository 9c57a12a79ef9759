"""Just enough H.264 (ITU-T H.264 §7.3) to tell a field from a frame: a field-coded (PAFF) stream carries each
field of an interlaced picture in a packet of its own, and a picture is a pair of them (issue 43 item 4).

:class:`FieldPairs` reads the sequence parameter sets it meets in band and each packet's first slice header —
``frame_num``, ``field_pic_flag``, ``bottom_field_flag`` — and says whether a packet is the second field of
the picture the packet before began.
"""

from __future__ import annotations

__all__ = ["FieldPairs", "nal_units", "HEAD_BYTES"]

#: how much of a packet is read for its parameter sets and first slice header
HEAD_BYTES = 65536

#: profiles whose SPS carries chroma_format_idc … (H.264 §7.3.2.1.1)
_HIGH = {100, 110, 122, 244, 44, 83, 86, 118, 128, 138, 139, 134, 135}


def nal_units(data: bytes, most: int = 256):
    """(nal_unit_type, RBSP bytes — emulation prevention removed) of each NAL unit of an Annex B packet, found
    one after the other (a caller that stops at the first slice scans no further): its first *most* bytes (a
    header is at the start; a slice's data is not read)."""
    n = len(data)
    i = data.find(b"\x00\x00\x01")
    while 0 <= i:
        s = i + 3
        nxt = data.find(b"\x00\x00\x01", s, s + most + 4)
        end = min(nxt if nxt >= 0 else n, s + 1 + most)
        if s < n:
            yield data[s] & 0x1F, data[s + 1 : end].replace(b"\x00\x00\x03", b"\x00\x00")
        i = nxt if nxt >= 0 else data.find(b"\x00\x00\x01", s + most)


class _Bits:
    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def u(self, n: int) -> int:
        v = 0
        for _ in range(n):
            byte = self.data[self.pos >> 3]  # IndexError past the end: the caller's "cannot tell"
            v = (v << 1) | ((byte >> (7 - (self.pos & 7))) & 1)
            self.pos += 1
        return v

    def ue(self) -> int:
        zeros = 0
        while self.u(1) == 0:
            zeros += 1
            if zeros > 31:
                raise ValueError("exp-Golomb code too long")
        return (1 << zeros) - 1 + self.u(zeros)

    def se(self) -> int:
        k = self.ue()
        return (k + 1) // 2 if k & 1 else -(k // 2)


def _sps(rbsp: bytes) -> tuple[int, int, bool, bool]:
    """(sps id, log2_max_frame_num, frame_mbs_only_flag, separate_colour_plane_flag) of an SPS."""
    b = _Bits(rbsp)
    profile = b.u(8)
    b.u(16)  # constraint flags, level
    sps_id = b.ue()
    separate = False
    if profile in _HIGH:
        chroma = b.ue()
        if chroma == 3:
            separate = bool(b.u(1))
        b.ue()  # bit_depth_luma_minus8
        b.ue()  # bit_depth_chroma_minus8
        b.u(1)  # qpprime_y_zero_transform_bypass
        if b.u(1):  # seq_scaling_matrix_present
            for i in range(8 if chroma != 3 else 12):
                if b.u(1):
                    last, nxt = 8, 8
                    for _ in range(16 if i < 6 else 64):
                        if nxt:
                            nxt = (last + b.se() + 256) % 256
                        last = nxt or last
    log2_frame_num = b.ue() + 4
    poc_type = b.ue()
    if poc_type == 0:
        b.ue()
    elif poc_type == 1:
        b.u(1)
        b.se()
        b.se()
        for _ in range(b.ue()):
            b.se()
    b.ue()  # max_num_ref_frames
    b.u(1)  # gaps_in_frame_num_value_allowed
    b.ue()  # pic_width_in_mbs_minus1
    b.ue()  # pic_height_in_map_units_minus1
    return sps_id, log2_frame_num, bool(b.u(1)), separate


class FieldPairs:
    """Fed the packets of one H.264 stream in decoding order: :meth:`second_field` is True for a packet that
    completes the field pair the previous packet began (its PTS is not a picture of its own)."""

    def __init__(self):
        self.sps: dict = {}
        self.pps_sps: dict = {}
        self._open = None  # (frame_num, bottom) of a first field waiting for its pair

    def second_field(self, packet) -> bool:
        """*packet*: its bytes, or anything with the buffer protocol (a PyAV packet): only its first
        :data:`HEAD_BYTES` are read (parameter sets and the first slice header are at its start)."""
        try:
            field = self._field_of(bytes(memoryview(packet)[:HEAD_BYTES]))
        except (IndexError, ValueError):  # a truncated or damaged header: counted as a picture
            field = None
        if field is None:  # a frame picture, or a packet without a slice
            self._open = None
            return False
        frame_num, bottom = field
        if self._open is not None and self._open[0] == frame_num and self._open[1] != bottom:
            self._open = None
            return True
        self._open = (frame_num, bottom)
        return False

    def _field_of(self, data: bytes):
        """(frame_num, bottom_field_flag) of the packet's first slice if it is a field, else None."""
        for typ, rbsp in nal_units(data):
            if typ == 7:
                sps_id, log2_fn, frame_only, separate = _sps(rbsp)
                self.sps[sps_id] = (log2_fn, frame_only, separate)
            elif typ == 8:
                b = _Bits(rbsp)
                pps_id = b.ue()
                self.pps_sps[pps_id] = b.ue()
            elif typ in (1, 5):
                b = _Bits(rbsp)
                b.ue()  # first_mb_in_slice
                b.ue()  # slice_type
                sps = self.sps.get(self.pps_sps.get(b.ue()))
                if sps is None:
                    return None
                log2_fn, frame_only, separate = sps
                if separate:
                    b.u(2)
                frame_num = b.u(log2_fn)
                if frame_only or not b.u(1):
                    return None
                return frame_num, bool(b.u(1))
        return None
