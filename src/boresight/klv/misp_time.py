"""MISP time (MISB ST 0603) → UTC, for ST 0601 tag 2 and ST 0903 time stamps (docs/klv.md, "Time").

ST 0601's Precision Time Stamp (tag 2) is MISP time: microseconds on a scale without leap seconds (ST 0603 —
MISP time = GPS time + 315 964 819 s, i.e. TAI counted from 1970-01-01T00:00:00 TAI), so it runs ahead of
UTC by TAI − UTC (37 s since 2017-01-01).  ST 0601 gives the conversion a packet may carry:

    UTC = tag 2 + tag 137 (Correction Offset, µs) + tag 136 (Leap Seconds, s) × 1 000 000

The three scales a stream's ``time`` can be read on (:data:`TIME_SCALES`):

- ``misp`` (the standard; the default): tag 136 where the packet has it, else −(TAI − UTC) at that instant
  from :data:`TAI_MINUS_UTC`;
- ``posix``: the encoder wrote POSIX (UTC) microseconds in tag 2, as many do: only tag 137 applies.

Without tag 136 nothing in the stream says which an encoder did; the readers then warn once (the two differ
by TAI − UTC, 35–37 s for any flight since 2012).
"""

from __future__ import annotations

import datetime as dt
import math

__all__ = [
    "TIME_SCALES",
    "TAI_MINUS_UTC",
    "MIN_TIME_US",
    "MAX_TIME_US",
    "tai_minus_utc",
    "packet_utc_us",
    "iso_utc",
]

#: the instants a time stamp may give (0001-01-01 to 9999-12-31T23:59:59.999999Z, POSIX µs): what a date holds
MIN_TIME_US = -62_135_596_800_000_000
MAX_TIME_US = 253_402_300_799_999_999

TIME_SCALES = ("misp", "posix")

#: (POSIX second from which it holds, TAI − UTC in s): every leap second since UTC's 1972 definition
#: (IERS Bulletin C; none announced after 2017-01-01 as of this release)
TAI_MINUS_UTC = (
    (63072000, 10),  # 1972-01-01
    (78796800, 11),
    (94694400, 12),
    (126230400, 13),
    (157766400, 14),
    (189302400, 15),
    (220924800, 16),
    (252460800, 17),
    (283996800, 18),
    (315532800, 19),  # 1980-01-01
    (362793600, 20),
    (394329600, 21),
    (425865600, 22),
    (489024000, 23),
    (567993600, 24),
    (631152000, 25),
    (662688000, 26),
    (709948800, 27),
    (741484800, 28),
    (773020800, 29),
    (820454400, 30),
    (867715200, 31),
    (915148800, 32),  # 1999-01-01
    (1136073600, 33),  # 2006-01-01
    (1230768000, 34),
    (1341100800, 35),  # 2012-07-01
    (1435708800, 36),
    (1483228800, 37),  # 2017-01-01
)


def tai_minus_utc(posix_s: float) -> int:
    """TAI − UTC (s) at a UTC instant (POSIX seconds); 10 before 1972 (no leap second table there)."""
    offset = 10
    for start, value in TAI_MINUS_UTC:
        if posix_s >= start:
            offset = value
        else:
            break
    return offset


def packet_utc_us(
    time_us, leap_seconds=None, correction_us=None, scale: str = "misp"
) -> float | None:
    """UTC (POSIX microseconds) of a packet's time stamp *time_us* (tag 2) with its tags 136/137, on
    *scale* (``misp`` or ``posix``, module docstring); None without a time stamp.

    >>> packet_utc_us(1_483_228_837_000_000)          # MISP time of 2017-01-01T00:00:00Z, no tag 136
    1483228800000000
    >>> packet_utc_us(1_483_228_837_000_000, leap_seconds=-37, correction_us=500)
    1483228800000500
    >>> packet_utc_us(1_483_228_800_000_000, scale="posix")
    1483228800000000
    """
    if time_us is None:
        return None
    if scale not in TIME_SCALES:
        raise ValueError(f"time scale {scale!r}: expected one of {', '.join(TIME_SCALES)}")
    t = int(time_us) + int(correction_us or 0)
    if scale == "posix":
        return t
    if leap_seconds is not None:
        return t + int(leap_seconds) * 1_000_000
    # MISP − UTC = TAI − UTC at that instant: look it up at the approximate UTC, then once more at the result
    utc = t - 37_000_000
    for _ in range(2):
        utc = t - tai_minus_utc(math.floor(utc / 1e6)) * 1_000_000
    return utc


def iso_utc(utc_us) -> str:
    """ISO 8601 UTC with microseconds ('' for None)."""
    if utc_us is None:
        return ""
    return dt.datetime.fromtimestamp(utc_us / 1e6, dt.UTC).isoformat(timespec="microseconds")
