"""``boresight live --restream URL``: the stream sent on as it arrives, its ST 0601 geolocation corrected.

The source's reader hands every packet it demuxes to a :class:`Restream` (:attr:`Source.tee
<boresight.live.source.Source>`): video, audio and other packets are muxed at once, the same bytes and
timestamps; a KLV packet is queued for a thread of its own, which rewrites what has queued as one chunk with
:class:`~boresight.pipeline.remux.PacketRewriter` (the code of ``boresight remux``, the numbers of ``klv`` +
``locate``) and muxes it at its own PTS.  The reader of a network stream never waits on the rewriting: a queue
that reaches *max_queue* passes its oldest KLV packet on untouched (counted) rather than fall behind; a file
read as fast as it can be waits instead (*wait_when_full*), so nothing of it goes unrewritten.  Each opening of the
source starts a new output (a new MPEG-TS header: a sender that restarted may have other streams).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
import threading
from urllib.parse import urlsplit

from boresight.errors import OptionError

__all__ = ["Restream", "restream_target"]


def restream_target(url: str) -> tuple[str, dict]:
    """(what PyAV opens, its options) for ``--restream``: ``udp://HOST:PORT`` (MPEG-TS in 1316-byte
    datagrams, seven TS packets each, as STANAG 4609 senders do) or a file path."""
    scheme = urlsplit(url).scheme.lower()
    if scheme == "udp":
        return url + ("&" if "?" in url else "?") + "pkt_size=1316", {}
    if "://" in url:
        raise OptionError(
            f"{url!r}: expected udp://HOST:PORT (udp://@GROUP:PORT is not a destination: give the "
            "group's address) or a file",
            "--restream",
        )
    return url, {}


class Restream:
    """Mux what a source demuxes to *url*, its KLV rewritten by ``make_rewriter(width_px, height_px, units)``
    (a :class:`~boresight.pipeline.remux.PacketRewriter`, or None while *units* — the first KLV units — do not
    say enough to build one: no field of view; its sensor, surface and atmosphere are those of the live
    command).  *size*: the picture size to locate with (given, else the stream's, else 1920 × 1080 with a
    word said)."""

    def __init__(
        self,
        url: str,
        make_rewriter: Callable[[int, int], object],
        *,
        size: tuple[int, int] | None = None,
        on_event: Callable[[str, str], None] | None = None,
        max_queue: int = 512,
        wait_when_full: bool = False,
    ):
        self.url = url
        self.target, self.options = restream_target(url)
        self.make_rewriter, self.size = make_rewriter, size
        self.on_event = on_event or (lambda kind, text: None)
        self.max_queue, self.wait_when_full = max_queue, wait_when_full
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._queue: deque = deque()
        self._out = None
        self._map: dict = {}
        self._rewriter = None
        self._klv_index: int | None = None
        self._closing = False
        self._busy = False
        self.muxed = 0
        self.klv_rewritten = 0
        self.klv_untouched = 0
        self.klv_dropped = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="live restream", daemon=True)
        self._thread.start()

    # --- the reader's side ---

    def begin(self, container) -> None:
        """A new opening of the source: a new output with its streams (the previous one finished)."""
        from boresight.io.video import pyav
        from boresight.pipeline.remux import output_stream

        self.end()
        av = pyav()
        with self._lock:
            try:
                self._out = av.open(self.target, "w", format="mpegts", options=self.options)
                self._map = {s.index: output_stream(self._out, s) for s in container.streams}
            except (av.error.FFmpegError, OSError, ValueError) as exc:
                self._out = None
                self.errors += 1
                self.on_event("error", f"--restream {self.url}: could not open ({exc})")
                return
            klv = [s for s in container.streams if s.type == "data"]
            self._klv_index = klv[0].index if klv else None
            if self._rewriter is None:
                videos = [s for s in container.streams if s.type == "video"]
                size = self.size
                if size is None and videos and videos[0].codec_context is not None:
                    cc = videos[0].codec_context
                    size = (cc.width, cc.height) if cc.width and cc.height else None
                if size is None:
                    size = (1920, 1080)
                    self.on_event(
                        "warning",
                        "--restream: the video's size is not known yet: located as 1920 × 1080 "
                        "(give --width-px/--height-px)",
                    )
                self._size = size

    def put(self, pkt) -> None:
        """One packet as the reader demuxed it: muxed now, or (KLV) queued for rewriting."""
        if self._out is None or pkt.stream.index not in self._map:
            return
        if pkt.stream.index == self._klv_index:
            item = (bytes(pkt), pkt.pts, pkt.dts, pkt.time_base, pkt.stream.index)
            with self._lock:
                if (
                    len(self._queue) >= self.max_queue
                ):  # never fall behind: the oldest goes on untouched
                    self._mux_locked(self._queue.popleft())
                    self.klv_dropped += 1
                self._queue.append(item)
                self._wake.notify()
            return
        with self._lock:
            self._mux_packet_locked(pkt, pkt.stream.index)

    def end(self) -> None:
        """The opening is over: what is queued rewritten and muxed, the output closed."""
        with self._lock:
            while (self._queue or self._busy) and self._thread.is_alive():
                self._wake.wait(0.05)
            if self._out is not None:
                try:
                    self._out.close()
                except Exception as exc:  # noqa: BLE001 - a destination gone is said, never raised
                    self.errors += 1
                    self.on_event("error", f"--restream {self.url}: {exc}")
                self._out = None

    def close(self) -> None:
        self.end()
        with self._lock:
            self._closing = True
            self._wake.notify_all()
        self._thread.join(5.0)

    def summary(self) -> str:
        return (
            f"restream {self.url}: {self.muxed} packets sent, {self.klv_rewritten} KLV rewritten, "
            f"{self.klv_untouched} passed on untouched, {self.klv_dropped} not rewritten (behind)"
        )

    # --- the rewriting thread ---

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._closing:
                    self._wake.wait()
                if self._closing and not self._queue:
                    return
                items = list(self._queue)
                self._queue.clear()
                self._busy = True
            try:
                datas = self._rewrite([it[0] for it in items])
            except Exception as exc:  # noqa: BLE001 - never the stream: the packets go on untouched
                self.errors += 1
                self.on_event("error", f"--restream: rewriting failed ({exc}); passed on untouched")
                datas = [it[0] for it in items]
            with self._lock:
                for it, data in zip(items, datas):
                    self._mux_locked((data, *it[1:]))
                self._busy = False
                self._wake.notify_all()

    def _rewrite(self, datas: list[bytes]) -> list[bytes]:
        if self._rewriter is None:
            self._rewriter = self.make_rewriter(*self._size, datas)
            if (
                self._rewriter is None
            ):  # no sensor yet (no field of view seen): asked again next time
                self.klv_untouched += len(datas)
                return datas
        rep = self._rewriter.report
        before = rep.rewritten
        out = self._rewriter.rewrite(datas)
        self.klv_rewritten += rep.rewritten - before
        self.klv_untouched += len(datas) - (rep.rewritten - before)
        return out

    def _mux_locked(self, item) -> None:
        from boresight.io.video import pyav

        data, pts, dts, time_base, index = item
        pkt = pyav().Packet(data)
        pkt.pts, pkt.dts, pkt.time_base = pts, dts, time_base
        self._mux_packet_locked(pkt, index)

    def _mux_packet_locked(self, pkt, index: int) -> None:
        if self._out is None:
            return
        from boresight.io.video import pyav

        av = pyav()
        pkt.stream = self._map[index]
        try:
            self._out.mux(pkt)
            self.muxed += 1
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            self.errors += 1
            if self.errors <= 3:
                self.on_event("error", f"--restream {self.url}: a packet not sent ({exc})")
