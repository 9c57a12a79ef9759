"""The live service: a reader thread demuxing the source, the caller's thread locating each packet, writing the
log and handing CoT events to the destinations' own threads — so the reader never waits on a destination and a
destination never waits on another.  :meth:`LiveService.stop` (SIGINT, SIGTERM) drains what was read, flushes the
log and returns."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
import math
import threading
import time

import numpy as np

__all__ = ["LiveService", "LiveStats", "BATCH"]

#: the most queued packets located as one chunk
BATCH = 32


@dataclass
class LiveStats:
    """What the status line reports (docs/live.md, "Status")."""

    packets: int = 0
    located: int = 0
    events: int = 0
    queue_dropped: int = 0
    problems: int = 0
    started: float = field(default_factory=time.monotonic)
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=2000))
    klv_times_us: deque = field(default_factory=lambda: deque(maxlen=20000))

    def loss(self) -> float:
        """Estimated fraction of KLV packets lost: the packets the time stamps' median period says were sent
        between the first and the last received, against those received (NaN before 3 packets)."""
        t = np.array(sorted(set(self.klv_times_us)), dtype=float)
        if t.size < 3:
            return math.nan
        period = np.median(np.diff(t))
        if not period > 0:
            return math.nan
        expected = (t[-1] - t[0]) / period + 1
        return float(max(0.0, 1.0 - t.size / expected))

    def latency(self, destinations=()) -> tuple[float, float, float]:
        """p50/p95/p99 ms from a packet's arrival to its events on the wire (to the log without
        destinations)."""
        # each deque copied in one C call (its thread appends meanwhile: a Python-level loop over it could
        # see it change — "deque mutated during iteration", seen once in CI)
        values = [x for d in destinations for x in tuple(d.latency_ms)] or list(self.latency_ms)
        if not values:
            return math.nan, math.nan, math.nan
        p = np.percentile(np.asarray(values, float), [50, 95, 99])
        return float(p[0]), float(p[1]), float(p[2])


class LiveService:
    """Run *source* (a :class:`~boresight.live.source.Source`) through *locator* (a
    :class:`~boresight.live.locator.PacketLocator`) to *destinations* and *log*."""

    def __init__(
        self,
        source,
        locator,
        *,
        destinations=(),
        log=None,
        name: str = "boresight",
        stale_s: float = 5.0,
        queue_size: int = 256,
        status: Callable[[str], None] | None = None,
        status_every_s: float = 10.0,
        say: Callable[[str], None] | None = None,
        freeze_gc: bool = False,
    ):
        self.source, self.locator = source, locator
        #: after the first located packet, gc.freeze() what the process holds (the command does; a program that
        #: embeds the service decides for its own process)
        self.freeze_gc = freeze_gc
        self.destinations, self.log = list(destinations), log
        self.name, self.stale_s = name, stale_s
        self.queue: deque = deque(maxlen=queue_size)
        self.stats = LiveStats()
        self.status, self.status_every_s = status, status_every_s
        self.say = say or (lambda text: None)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._reader_done = threading.Event()
        self._reader_error: BaseException | None = None
        self._said_problems = 0

    def stop(self) -> None:
        self._stop.set()
        self.source.stop()
        self._wake.set()

    def _read(self) -> None:
        # a file read as fast as it can be waits for the locating (no packet of it is lost); a stream as it
        # arrives, or a file replayed in real time, never waits: the oldest queued packet is dropped, counted
        wait = not self.source.network and not self.source.realtime
        try:
            for unit in self.source.units():
                while wait and len(self.queue) == self.queue.maxlen and not self._stop.is_set():
                    time.sleep(0.002)
                if len(self.queue) == self.queue.maxlen:
                    self.stats.queue_dropped += 1
                self.queue.append(unit)
                self._wake.set()
                if self._stop.is_set():
                    break
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            self._reader_error = exc
        finally:
            self._reader_done.set()
            self._wake.set()

    def run(self) -> LiveStats:
        """Until the source ends (a file) or :meth:`stop`; returns the figures."""
        import gc
        import sys

        from boresight.live.cot import packet_events

        # the locating holds the GIL for milliseconds at a time; each datagram a destination sends releases and
        # re-takes it, which under the default 5 ms switch interval let ~200 events/s out — a short interval
        # lets the senders in between (measured: dropped events 86 → 0, latency p50 100 → see docs/live.md)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0002)
        # a packet's few dozen rays on this thread's own core: a parallel kernel region waits for every worker
        # thread, and with the reader and the senders (or another process) on the other core that wait was
        # milliseconds a kernel — a packet took 64 ms instead of 11 (measured beside a busy process; the same
        # numbers: rays are independent).  Thread-local, restored at the end.
        import numba

        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        frozen = not self.freeze_gc
        reader = threading.Thread(target=self._read, name="live reader", daemon=True)
        reader.start()
        last_flush = last_status = time.monotonic()
        try:
            while True:
                if not self.queue:
                    if self._reader_done.is_set() or self._stop.is_set():
                        break
                    self._wake.wait(0.1)
                    self._wake.clear()
                else:  # what has queued up is located as one chunk: the service never falls behind
                    units = [self.queue.popleft() for _ in range(min(len(self.queue), BATCH))]
                    self._many(units, packet_events)
                    if not frozen and self.stats.located:
                        # everything the first packet loaded (modules, kernels, tables) set aside for good: a
                        # full collection then walks only what the stream makes, not the libraries (one took
                        # 74 ms here, a frame and more of latency)
                        gc.collect()
                        gc.freeze()
                        frozen = True
                now = time.monotonic()
                if self.log is not None and now - last_flush >= 0.5:
                    self.log.flush()
                    last_flush = now
                if self.status is not None and now - last_status >= self.status_every_s:
                    self.status(self.status_line())
                    last_status = now
            if self._reader_error is not None and not self._stop.is_set():
                raise self._reader_error
        finally:
            if self.log is not None:
                self.log.close()
            for d in self.destinations:
                d.close()
            sys.setswitchinterval(switch)
            numba.set_num_threads(threads)
            if self.freeze_gc:
                gc.unfreeze()  # a frozen heap at exit crashed the interpreter's teardown 1 time in 10
        return self.stats

    def _many(self, units, packet_events) -> None:
        s = self.stats
        s.packets += len(units)
        loc = self.locator
        if loc.job is None and not loc.size_given and self.source.video_size:
            loc.width_px, loc.height_px = self.source.video_size
        located = loc.locate_many([(u.data, u.pts_s, u.arrived) for u in units])
        new = loc.problems[self._said_problems :]
        for text in new[:5] if self._said_problems < 20 else []:
            self.say(f"ERROR: {text}")
        self._said_problems = s.problems = len(loc.problems)
        for packet in located:
            self._send(packet, packet_events)

    def _send(self, packet, packet_events) -> None:
        s, t = self.stats, packet.rows
        s.located += 1
        events = [e.encode("utf-8") for e in packet_events(t, self.name, self.stale_s)]
        for d in self.destinations:
            d.put_many(events, packet.arrived)
        s.events += len(events)
        s.latency_ms.append((time.perf_counter() - packet.arrived) * 1e3)
        # after the events are away: the log takes the packet (its full rows are built at the flush, many
        # packets in one frame)
        if self.log is not None:
            self.log.append(packet)
        if "klv_precision_time_us" in t.columns and len(t):
            from boresight.io.columns import column_numpy

            try:
                s.klv_times_us.append(float(column_numpy(t, "klv_precision_time_us", object)[0]))
            except (TypeError, ValueError):
                pass

    def status_line(self) -> str:
        s = self.stats
        elapsed = max(1e-9, time.monotonic() - s.started)
        p50, p95, _ = s.latency(self.destinations)
        dropped = s.queue_dropped + sum(d.dropped for d in self.destinations)
        c = self.locator.consistency
        consistency = (
            f"{c.last_pct:.2f} % ({c.last_m:.0f} m)" if math.isfinite(c.last_pct) else "n/a"
        )
        down = [
            f"{d.url} ({len(d.queue)} events undelivered)"
            for d in self.destinations
            if d.failures and d.queue
        ]
        loss = s.loss()
        return (
            f"live: {s.packets} packets ({s.packets / elapsed:.1f}/s), loss ≈ "
            f"{'n/a' if math.isnan(loss) else f'{loss:.1%}'}, latency p50 {p50:.1f} ms p95 {p95:.1f} ms, "
            f"dropped {dropped}, problems {s.problems}, corrupt video {self.source.corrupt_packets}, "
            f"consistency {consistency}" + (f", down: {', '.join(down)}" if down else "")
        )
