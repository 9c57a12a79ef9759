"""The KLV standards of STANAG 4609 metadata, one module each, and what turns their packets into frames.

- :mod:`~boresight.klv.ber` — SMPTE 336 encoding: BER lengths, BER-OID tags, local-set items, BCC-16;
- :mod:`~boresight.klv.packet` — the decoded :class:`Packet` and the :class:`Problem` every reader gives;
- :mod:`~boresight.klv.st0601` — MISB ST 0601, the UAS Datalink Local Set (decoder and a test encoder);
- :mod:`~boresight.klv.st0903` — MISB ST 0903 VMTI (nested in tag 74 or standalone);
- :mod:`~boresight.klv.st0102` — MISB ST 0102 security metadata (tag 48), passed through;
- :mod:`~boresight.klv.eg0104` — the legacy EG 0104 universal set, read as ST 0601 values;
- :mod:`~boresight.klv.misp_time` — MISP time (ST 0603) → UTC;
- :mod:`~boresight.klv.frames` — packets → the frames tables ``locate`` reads;
- :mod:`~boresight.klv.edit` — ST 0601 packets rewritten in place (``boresight remux``).

The modules import downwards only (``ber``, ``packet``, ``misp_time`` at the bottom; ``frames`` and ``edit`` at
the top): no import circle.  The old names under ``boresight.io`` (``boresight.io.klv``, ``.vmti``, ``.st0102``,
``.eg0104``, ``.misp_time``, ``.klv_frames``, ``.klv_edit``) keep working for a release.
"""

from boresight.klv.packet import Packet, Problem
from boresight.klv.st0601 import TAGS, UNIVERSAL_KEY, decode_stream, encode_packet
from boresight.klv.st0903 import VMTI_KEY, decode_vmti, decode_vmti_stream

__all__ = [
    "Packet",
    "Problem",
    "TAGS",
    "UNIVERSAL_KEY",
    "decode_stream",
    "encode_packet",
    "VMTI_KEY",
    "decode_vmti",
    "decode_vmti_stream",
]
