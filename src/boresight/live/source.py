"""The live stream: a URL or file demuxed by PyAV, KLV packets handed on as they arrive.

FFmpeg options follow what was measured for issue 24: ``probesize`` 64 kB and ``analyzeduration`` 200 ms (a KLV
packet leaves the demuxer ≈ 0.1 ms after its last datagram), no ``fflags nobuffer`` (it lost 30 frames and 10
KLV packets at start-up), a read timeout that ends a silent open or a stalled stream, after which the source is
opened again with exponential backoff and jitter.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
import random
import time
from urllib.parse import urlsplit

from boresight.errors import OptionError

__all__ = ["LiveUnit", "Source", "parse_source", "NETWORK_SCHEMES"]

NETWORK_SCHEMES = ("udp", "tcp", "rtp", "srt")

#: how long the first KLV units wait for every KLV stream to show what it holds (s), and how many at most
PICK_S = 1.0
PICK_MAX = 256

_ST0601_KEY = bytes.fromhex("060E2B34020B01010E01030101000000")
_EG0104_KEY = bytes.fromhex("060E2B34020101010E01010201010000")
_VMTI_KEY = bytes.fromhex("060E2B34020B01010E01030306000000")


def _holds_0601(data: bytes) -> bool:
    return _ST0601_KEY[5:] in data or _EG0104_KEY in data


def _is_vmti(data: bytes) -> bool:
    return _VMTI_KEY in data


#: a network stream whose listing has no KLV stream is probed again after this long of packets (s)
REPROBE_S = 0.25

#: the 33-bit MPEG-TS PTS wraps every 2³³ / 90 kHz s (≈ 26.5 h)
PTS_WRAP_S = 2**33 / 90_000.0

#: a KLV PTS that moves back by more than the first (s), or forward by more than the second, is a discontinuity
#: (a sender restarted or switched): a network source is opened again
DISCONTINUITY_S = (1.0, 10.0)


@dataclass(frozen=True)
class LiveUnit:
    """One KLV data packet as it left the demuxer: bytes, PTS (s, unwrapped across the 33-bit wrap), when it
    arrived (``time.perf_counter()``) and which opening of the source it came from."""

    data: bytes
    pts_s: float | None
    arrived: float
    session: int
    stream_index: int


def parse_source(source: str, interface: str | None = None, timeout_s: float = 2.0):
    """(URL or path for PyAV, FFmpeg options, whether it is a network source).  ``udp://@GROUP:PORT`` joins a
    multicast group (on *interface*'s address when given); ``-`` is standard input."""
    if source == "-":
        return "pipe:0", {}, False
    scheme = urlsplit(source).scheme.lower()
    if scheme not in NETWORK_SCHEMES:
        if "://" in source:
            raise OptionError(
                f"{source!r}: expected udp://HOST:PORT, udp://@GROUP:PORT, tcp://HOST:PORT, rtp://HOST:PORT, "
                "srt://…, a file or -",
                "SOURCE",
            )
        return source, {}, False
    options = {"probesize": "65536", "analyzeduration": "200000"}
    url = source
    if scheme == "udp":
        extra = f"timeout={int(timeout_s * 1e6)}&fifo_size=1000000&overrun_nonfatal=1&buffer_size=4194304"
        if interface:
            extra += f"&localaddr={interface}"
        url += ("&" if "?" in source else "?") + extra
    return url, options, True


class Source:
    """Iterate :class:`LiveUnit` s of every KLV stream of *source* until :meth:`stop`.

    A network source is opened again after a timeout, an end of stream or a demuxer error (a sender restart),
    waiting 0.5 s, 1 s, 2 s … up to *max_backoff_s* with ±25 % jitter; a file ends at its end.  *realtime*
    replays a file at the pace of its PTS (rehearsal, tests).  *on_event* receives ``(kind, text)`` for the
    status: ``open``, ``reopen``, ``timeout``, ``error``, ``corrupt`` (a damaged video packet)."""

    def __init__(
        self,
        source: str,
        *,
        interface: str | None = None,
        timeout_s: float = 2.0,
        realtime: bool = False,
        max_backoff_s: float = 8.0,
        on_event: Callable[[str, str], None] | None = None,
        seed: int | None = None,
        stream_index: int | None = None,
    ):
        self.url, self.options, self.network = parse_source(source, interface, timeout_s)
        #: the KLV stream to read (``--stream``), else the first one that holds ST 0601 (or EG 0104), as
        #: ``boresight klv`` picks it; standalone ST 0903 sets are taken from every KLV stream
        self.stream_index = stream_index
        self.klv_stream: int | None = None
        self.other_klv = 0
        self.source, self.timeout_s, self.realtime = source, timeout_s, realtime
        self.max_backoff_s = max_backoff_s
        self.on_event = on_event or (lambda kind, text: None)
        self._stop = False
        self._rng = random.Random(seed)
        self.video_size: tuple[int, int] | None = None
        #: the stream has a video whose size is not known yet (:attr:`video_size` None until it is)
        self.size_pending = False
        self._sizer = None
        self.video_packets = self.corrupt_packets = 0
        self._said_no_klv: set[int] = set()
        self._held_units: list = []
        self._holders: set = set()
        self._seen_streams: set = set()
        self._pick_until: float | None = None
        self._reprobe = False
        self.reprobes = 0
        #: a :class:`~boresight.live.restream.Restream` every demuxed packet is handed to (``--restream``), or None
        self.tee = None

    def stop(self) -> None:
        self._stop = True

    def _open(self):
        from boresight.io.video import pyav

        av = pyav()
        timeout = (self.timeout_s + 3.0, self.timeout_s) if self.network else None
        try:
            # STANAG 4609 over UDP, TCP and SRT is MPEG-TS: said, not guessed — a guess made on junk datagrams
            # that came first never opened (the demuxer itself resyncs on the 0x47 sync bytes)
            scheme = urlsplit(self.source).scheme.lower()
            fmt = "mpegts" if scheme in ("udp", "tcp", "srt") else None
            return av.open(self.url, mode="r", format=fmt, options=self.options, timeout=timeout,
                           metadata_errors="ignore")  # fmt: skip
        except av.error.ProtocolNotFoundError:
            scheme = urlsplit(self.source).scheme
            raise OptionError(
                f"{scheme}://: this FFmpeg build has no {scheme} protocol (the PyAV wheel's FFmpeg is built "
                f"without libsrt). Relay the stream to UDP (srt-live-transmit {self.source} "
                "udp://127.0.0.1:PORT) and give udp://127.0.0.1:PORT",
                "SOURCE",
            ) from None

    def _raw_klv(self) -> bool:
        """Whether the source is a raw KLV file (as `boresight klv` reads), not a container."""
        if self.network or self.source == "-":
            return False
        from boresight.errors import FileFormatError
        from boresight.io.video import detect

        try:
            return detect(self.source) == "klv"
        except (FileFormatError, OSError):
            return False

    def _raw_units(self) -> Iterator[LiveUnit]:
        """A raw KLV file's packets as units, in order; their PTS the time stamps (tag 2, s from the first), so
        that ``--realtime`` replays the file at the pace it was recorded."""
        from boresight.klv.st0601 import decode_stream

        data = open(self.source, "rb").read()  # noqa: SIM115 - a file read whole, as `boresight klv` reads it
        packets, problems = decode_stream(data)
        starts = sorted({p.offset for p in packets} | {q.offset for q in problems})
        stamps = {p.offset: p.values.get("precision_time_us") for p in packets}
        self.on_event("open", f"{self.source}: opened (raw KLV, {len(starts)} packets)")
        t0 = next((t for t in stamps.values() if t is not None), None)
        wall0 = None
        for a, b in zip(starts, starts[1:] + [len(data)]):
            if self._stop:
                return
            t = stamps.get(a)
            pts = None if t is None or t0 is None else (t - t0) / 1e6
            if self.realtime and pts is not None:
                if wall0 is None:
                    wall0 = time.monotonic() - pts
                while not self._stop and time.monotonic() < wall0 + pts:
                    time.sleep(min(0.05, max(0.0, wall0 + pts - time.monotonic())))
            yield LiveUnit(data[a:b], pts, time.perf_counter(), 1, 0)

    def units(self) -> Iterator[LiveUnit]:
        from boresight.io.video import pyav

        if (
            self._raw_klv()
        ):  # a raw .klv file: its packets, paced by their time stamps with --realtime
            yield from self._raw_units()
            return
        av = pyav()
        session, backoff = 0, 0.5
        while not self._stop:
            if self.network:
                if not self._reprobe:  # a probe again is said once, by its own event
                    self.on_event("listening" if session == 0 else "waiting", self.source)
            try:
                container = self._open()
            except (av.error.FFmpegError, OSError) as exc:
                if self._stop:
                    return
                if not self.network:
                    from boresight.errors import InputError

                    raise InputError(
                        f"{self.source}: not a stream FFmpeg can demux (MPEG-TS with KLV, or any container "
                        f"`boresight klv` reads): {exc}"
                    ) from None
                self.on_event("timeout", f"{self.source}: nothing received ({exc}); retrying")
                self._sleep(backoff)
                backoff = min(2 * backoff, self.max_backoff_s)
                continue
            session += 1
            if not self._reprobe:
                self.on_event("open" if session == 1 else "reopen", f"{self.source}: opened")
            self._reprobe = False
            got = 0
            try:
                for unit in self._demux(container, session):
                    got += 1
                    backoff = 0.5
                    yield unit
                    if self._stop:
                        break
            except (av.error.FFmpegError, OSError) as exc:
                if not self._stop:  # a read the stop itself interrupted is not news
                    # the source as it was given: never FFmpeg's URL options (timeout=…&fifo_size=…)
                    text = str(exc).replace(self.url, self.source)
                    self.on_event("timeout" if "exit" in text.lower() else "error", text)
            finally:
                if self.tee is not None:
                    self.tee.end()  # what this opening queued sent, its output closed
                container.close()
            if not self.network or self._stop:
                return
            if self._reprobe:  # bytes flowing, no KLV stream in them: probed again at once
                continue
            if not got:
                self._sleep(backoff)
                backoff = min(2 * backoff, self.max_backoff_s)

    def _picked(self, unit: LiveUnit, klv) -> Iterator[LiveUnit]:
        """The units of the KLV stream read, as ``boresight klv`` picks it: ``--stream``, else the lowest-index
        KLV stream whose packets hold ST 0601 (EG 0104) — decided once every KLV stream has given a packet or
        after :data:`PICK_S`, the units before then held, not lost; standalone ST 0903 sets from any stream.
        Another stream's ST 0601 packets are not mixed in (counted, said once)."""
        if self.stream_index is not None:
            self.klv_stream = self.stream_index
        if self.klv_stream is None:
            self._held_units.append(unit)
            holds = _holds_0601(unit.data)
            if holds:
                self._holders.add(unit.stream_index)
            self._seen_streams.add(unit.stream_index)
            if self._pick_until is None:
                self._pick_until = time.monotonic() + PICK_S
            indices = {s.index for s in klv}
            if self._holders and (
                self._seen_streams >= indices or time.monotonic() > self._pick_until
            ):
                self.klv_stream = min(self._holders)
                if len(indices) > 1:
                    self.on_event(
                        "stream",
                        f"{self.source}: reading KLV stream {self.klv_stream} of {len(indices)} (the first "
                        "that holds ST 0601; --stream picks another)",
                    )
                held, self._held_units = self._held_units, []
                for u in held:
                    yield from self._picked(u, klv)
            elif (
                len(self._held_units) > PICK_MAX
            ):  # no ST 0601 anywhere yet: the standalone sets go on
                for u in self._held_units:
                    if _is_vmti(u.data):
                        yield u
                self._held_units = []
            return
        if unit.stream_index == self.klv_stream or (
            _is_vmti(unit.data) and not _holds_0601(unit.data)
        ):
            yield unit
            return
        self.other_klv += 1
        if self.other_klv == 1:
            self.on_event(
                "warning",
                f"{self.source}: KLV stream {unit.stream_index} is not the one read "
                f"({self.klv_stream}): its packets are left out (--stream picks another)",
            )

    def _size_from(self, pkt) -> None:
        """Decode *pkt* with the size-finding decoder: its first picture gives the video's size."""
        try:
            frames = self._sizer.decode(pkt)
        except Exception:  # noqa: BLE001 - a picture without its references: the next key frame will do
            return
        for frame in frames:
            if frame.width and frame.height:
                self.video_size, self.size_pending, self._sizer = (
                    (frame.width, frame.height),
                    False,
                    None,
                )
                self.on_event("size", f"{self.source}: the video is {frame.width} × {frame.height}")
                return

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds * self._rng.uniform(0.75, 1.25)
        while not self._stop and time.monotonic() < end:
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))

    def _demux(self, container, session: int) -> Iterator[LiveUnit]:
        klv = [s for s in container.streams if s.type == "data"]
        videos = [s for s in container.streams if s.type == "video"]
        if not klv:
            listing = ", ".join(f"{s.index}: {s.type}" for s in container.streams) or "none"
            why = f"{self.source}: no KLV data stream (MISB ST 0601 metadata) in it; streams: {listing}"
            if not self.network:
                from boresight.errors import InputError

                raise InputError(why)
            if not self._said_no_klv:  # said once until one comes (it is probed again meanwhile)
                self._said_no_klv.add(session)
                self.on_event(
                    "warning",
                    why
                    + " (waiting for one, probing again while data comes; is the encoder's KLV on?)",
                )
        else:
            self._said_no_klv.clear()
        self._sizer = None
        if videos:
            cc = videos[0].codec_context
            if cc is not None and cc.width and cc.height:
                self.video_size, self.size_pending = (cc.width, cc.height), False
            elif self.video_size is None:
                # joined between key frames: the probe saw no sequence header (0 × 0). The size comes with the
                # first picture a decoder of our own gives (the next key frame); until then the packets wait
                self.size_pending = True
                self._sizer = _sizer(videos[0])
                self.on_event(
                    "waiting",
                    f"{self.source}: the video's size is not known yet (joined between key frames?): "
                    "waiting for its first picture (--width-px/--height-px give it)",
                )
        from boresight.io.video import container_start_s

        start = container_start_s(container)  # PTS counted from it, as the batch readers count them
        last_pts: dict[int, float] = {}
        wraps: dict[int, int] = {}
        t0_wall = t0_pts = None
        tee = self.tee
        if tee is not None:
            tee.begin(container)
        # a network stream opened without a KLV stream in its listing (its KLV starts later, junk came first):
        # the listing is made once an opening, so it is probed again while packets keep coming
        probe_again_at = time.monotonic() + REPROBE_S if (self.network and not klv) else None
        # without a KLV stream every stream is demuxed: PyAV raises IndexError at the first packet of a stream
        # that appears (a PMT listing the KLV now), which is probed again at once — one packet lost, not seconds
        every = tee is not None or (self.network and not klv)
        packets = container.demux(list(container.streams) if every else klv + videos)
        while True:
            try:
                pkt = next(packets)
            except StopIteration:
                return
            except (
                IndexError
            ):  # PyAV, when a stream appears mid-stream (a PMT that lists the KLV now)
                if not self.network:
                    raise
                self._reprobe = True
                self.on_event(
                    "reprobe", f"{self.source}: a new stream appeared: probing the stream again"
                )
                return
            if not pkt.size:
                continue
            if probe_again_at is not None and time.monotonic() > probe_again_at:
                self._reprobe = True
                self.reprobes += 1
                if self.reprobes == 1:  # said once: it goes on every REPROBE_S while there is none
                    self.on_event(
                        "reprobe",
                        f"{self.source}: no KLV stream yet: probing the stream again every "
                        f"{REPROBE_S:g} s while data comes",
                    )
                return
            if tee is not None:
                tee.put(pkt)
            if pkt.stream.type not in ("video", "data"):
                continue
            if pkt.stream.type == "video":
                self.video_packets += 1
                if self._sizer is not None:
                    self._size_from(pkt)
                if getattr(pkt, "is_corrupt", False):
                    self.corrupt_packets += 1
                continue
            pts = None
            if pkt.pts is not None and pkt.time_base is not None:
                raw = float(pkt.pts * pkt.time_base)
                k = pkt.stream.index
                # the 33-bit wrap: a jump back of more than half the period is a wrap, not a restart
                if k in last_pts and raw < last_pts[k] - PTS_WRAP_S / 2:
                    wraps[k] = wraps.get(k, 0) + 1
                elif (
                    self.network
                    and k in last_pts
                    and not (-DISCONTINUITY_S[0] < raw - last_pts[k] < DISCONTINUITY_S[1])
                ):
                    # a sender restarted (or switched) without a pause: open again, so that the demuxer's
                    # clock and the stream's start are the new stream's
                    self.on_event(
                        "discontinuity",
                        f"{self.source}: PTS jumped {raw - last_pts[k]:+.1f} s; opening the stream again",
                    )
                    return
                last_pts[k] = raw
                pts = raw + wraps.get(k, 0) * PTS_WRAP_S - start
            if self.realtime and pts is not None:
                if t0_wall is None:
                    t0_wall, t0_pts = time.monotonic(), pts
                delay = (pts - t0_pts) - (time.monotonic() - t0_wall)
                while delay > 0 and not self._stop:
                    time.sleep(min(delay, 0.05))
                    delay = (pts - t0_pts) - (time.monotonic() - t0_wall)
            unit = LiveUnit(bytes(pkt), pts, time.perf_counter(), session, pkt.stream.index)
            yield from self._picked(unit, klv)


def _sizer(stream):
    """A decoder of *stream*'s codec (its extradata, if any), to learn the picture size from the first picture."""
    import av

    try:
        cc = stream.codec_context
        dec = av.CodecContext.create(cc.name, "r")
        if cc.extradata:
            dec.extradata = cc.extradata
        return dec
    except Exception:  # noqa: BLE001 - no decoder for it: the size stays unknown, said by the status line
        return None
