"""The live service: a reader thread demuxing each source, the caller's thread locating each packet and handing
its CoT events to the destinations (a UDP one sends them at once, non-blocking; the others, and what a full
socket buffer refuses, on their own threads), a thread flushing the log every 0.5 s (``boresight live``'s log
is written by a process of its own: :class:`~boresight.live.outputs.LogProcess`) — so the reader never waits on
a destination and a destination never waits on another.  :meth:`LiveService.stop` (SIGINT, SIGTERM) drains what was read, flushes the
log and returns."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
import math
import threading
import time

import numpy as np

__all__ = ["LiveService", "LiveStats", "Stream", "BATCH"]

#: the most queued packets of a stream located as one chunk (a service reading N streams takes up to N × BATCH
#: queued packets a turn, each stream's located as one chunk) …
BATCH = 32
#: … and at most this many a turn over all streams: ~1600 rows, below the 2048 where the kernels switch to their
#: builds for big jobs (the same bits, but a first use compiles or loads one: a stall of up to 1.5 s, after which a
#: service behind on 8 streams took ever bigger turns and fell further behind)
TURN_MAX = 64
#: the most packets of a stream held while its video's size is not known (≈ a minute of 30 Hz KLV)
HELD_MAX = 2048


@dataclass
class LiveStats:
    """What the status line reports (docs/live.md, "Status")."""

    packets: int = 0
    located: int = 0
    events: int = 0
    queue_dropped: int = 0
    problems: int = 0
    #: track updates sent (``--track``: confirmed rows), and packets whose detections the tracker could not take
    track_updates: int = 0
    track_failures: int = 0
    started: float = field(default_factory=time.monotonic)
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=2000))
    klv_times_us: deque = field(default_factory=lambda: deque(maxlen=20000))
    #: the other streams' time stamps (stream index → deque), when a service reads several
    stream_times_us: dict = field(default_factory=dict)

    def times_of(self, k: int) -> deque:
        """Stream *k*'s latest KLV time stamps (µs)."""
        if k == 0:
            return self.klv_times_us
        return self.stream_times_us.setdefault(k, deque(maxlen=20000))

    def loss(self) -> float:
        """Estimated fraction of KLV packets lost: the packets the time stamps' median period says were sent
        between the first and the last received, against those received (NaN before 3 packets), over every
        stream."""
        received = expected = 0.0
        for times in (self.klv_times_us, *self.stream_times_us.values()):
            t = np.array(sorted(set(times)), dtype=float)
            if t.size < 3:
                continue
            period = np.median(np.diff(t))
            if period > 0:
                received += t.size
                expected += (t[-1] - t[0]) / period + 1
        if not expected:
            return math.nan
        return float(max(0.0, 1.0 - received / expected))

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


@dataclass
class Stream:
    """One source of a service: a :class:`~boresight.live.source.Source`, the
    :class:`~boresight.live.locator.PacketLocator` of its packets, and the name (callsign, uid prefix) its
    events carry."""

    source: object
    locator: object
    name: str = "boresight"


class LiveService:
    """Run *source* (a :class:`~boresight.live.source.Source`) through *locator* (a
    :class:`~boresight.live.locator.PacketLocator`) to *destinations* and *log* — or several *streams*
    (:class:`Stream`), each read by a thread of its own and located by its own locator, the events of all of
    them to the same destinations and the rows to the same log (with a ``stream`` column, the stream's name)."""

    def __init__(
        self,
        source=None,
        locator=None,
        *,
        streams=None,
        destinations=(),
        log=None,
        name: str = "boresight",
        stale_s: float = 5.0,
        event_time: str = "packet",
        queue_size: int = 256,
        status: Callable[[str], None] | None = None,
        status_every_s: float = 10.0,
        say: Callable[[str], None] | None = None,
        freeze_gc: bool = False,
        locate_process=None,
        track=None,
    ):
        self.streams = list(streams) if streams else [Stream(source, locator, name)]
        #: a :class:`~boresight.track.TrackOptions`: each stream's VMTI detections through a tracker of its
        #: own, track events sent after each packet's (``live --track``, docs/track.md); None: no tracking
        self.track = track
        self._trackers: dict = {}
        if (
            track is not None
        ):  # Stone Soup's modules loaded now (≈ 1.7 s), not on the first detection
            from boresight.track import Tracker

            Tracker(track)
        self.source, self.locator = self.streams[0].source, self.streams[0].locator
        #: after the first located packet, gc.freeze() what the process holds (the command does; a program that
        #: embeds the service decides for its own process)
        self.freeze_gc = freeze_gc
        self.destinations, self.log = list(destinations), log
        self.name, self.stale_s = name, stale_s
        if event_time not in ("packet", "now"):
            raise ValueError(f"event_time={event_time!r}: expected 'packet' or 'now'")
        #: "packet": events stamped with the packet's time; "now": with the moment they are sent
        self.event_time = event_time
        self.queue: deque = deque(maxlen=queue_size * len(self.streams))
        self.stats = LiveStats()
        self.status, self.status_every_s = status, status_every_s
        self.say = say or (lambda text: None)
        self._stop = threading.Event()
        self._stop_asked = False  # set by :meth:`request_stop` (a signal handler)
        self._wake = threading.Event()
        self._reader_done = threading.Event()
        self._readers_left = len(self.streams)
        self._reader_lock = threading.Lock()
        self._reader_error: BaseException | None = None
        self._log_error: BaseException | None = None
        self._said_problems = 0
        #: a :class:`~boresight.live.worker.LocateProcess` the groups' rows are located by (the other core), or
        #: None: located on the service's thread.  The service closes it when it ends.
        self.locate_process = locate_process
        if locate_process is not None:
            locate_process.on_result = self._wake.set
        self._inflight: deque = deque()  # turns submitted to it, oldest first
        self._said_upto = [0] * len(self.streams)  # each locator's problems said so far
        #: each stream's packets waiting for its video's size (:meth:`_hold_for_size`)
        self._held: dict = {}

    def request_stop(self) -> None:
        """:meth:`stop`, from a signal handler: it sets a flag and takes no lock — a handler runs between two
        bytecodes of the main thread, which may hold the very lock :meth:`stop` takes (an Event's, in
        ``_wake.wait``/``clear``); a SIGINT there deadlocked the service (seen once, in CI).  :meth:`run` acts
        on it within 0.1 s."""
        self._stop_asked = True

    def stop(self) -> None:
        self._stop.set()
        for stream in self.streams:
            stream.source.stop()
        self._wake.set()

    def _read(self, k: int) -> None:
        # a file read as fast as it can be waits for the locating (no packet of it is lost); a stream as it
        # arrives, or a file replayed in real time, never waits: the oldest queued packet is dropped, counted
        source = self.streams[k].source
        wait = not source.network and not source.realtime
        try:
            for unit in source.units():
                while wait and len(self.queue) == self.queue.maxlen and not self._stop.is_set():
                    time.sleep(0.002)
                if len(self.queue) == self.queue.maxlen:
                    self.stats.queue_dropped += 1
                self.queue.append((k, unit))
                self._wake.set()
                if self._stop.is_set():
                    break
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            self._reader_error = exc
        finally:
            with self._reader_lock:
                self._readers_left -= 1
                if self._readers_left == 0:
                    self._reader_done.set()
            self._wake.set()

    def run(self) -> LiveStats:
        """Until the source ends (a file) or :meth:`stop`; returns the figures."""
        import gc
        import sys

        from boresight.live.cot import packet_events

        # the locating holds the GIL for milliseconds at a time; each send of a destination's thread releases and
        # re-takes it, which under the default 5 ms switch interval let ~200 sends/s out.  UDP events now leave
        # from this thread and a stream destination sends what is queued in one call, so 2 ms is short enough
        # for them — and 8 streams' readers (4 500 datagrams/s) no longer take the GIL every 0.2 ms: p95 with 8
        # streams 223–496 → 103–118 ms (docs/live.md, "Speed")
        switch = sys.getswitchinterval()
        sys.setswitchinterval(0.002)
        # a packet's few dozen rays on this thread's own core: a parallel kernel region waits for every worker
        # thread, and with the reader and the senders (or another process) on the other core that wait was
        # milliseconds a kernel — a packet took 64 ms instead of 11 (measured beside a busy process; the same
        # numbers: rays are independent).  Thread-local, restored at the end.
        from boresight._numba import load

        numba = (
            load()
        )  # the kernels for every packet, however few its rows (boresight._numba.for_job)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        frozen = not self.freeze_gc
        for k in range(len(self.streams)):
            name = "live reader" + (f" {k + 1}" if len(self.streams) > 1 else "")
            threading.Thread(target=self._read, args=(k,), name=name, daemon=True).start()
        last_status = time.monotonic()
        # the log written every 0.5 s on a thread of its own: a packet never waits on its rows being built,
        # written and fsync'ed (a flush of 15 packets' rows took 27–41 ms here, an fsync can take more)
        flushing = threading.Event()
        writer = None
        if self.log is not None:
            writer = threading.Thread(target=self._flush_every, args=(0.5, flushing),
                                      name="live log", daemon=True)  # fmt: skip
            writer.start()
        try:
            while True:
                if (
                    self._stop_asked and not self._stop.is_set()
                ):  # a signal's request, acted on here
                    self.stop()
                if not self.queue and not self._inflight:
                    if self._held and any(
                        not getattr(self.streams[k].source, "size_pending", False)
                        for k in self._held
                    ):  # a size came: what waited for it is located now
                        self._many([], packet_events)
                        continue
                    if self._reader_done.is_set() or self._stop.is_set():
                        for k, held in self._held.items():
                            self.say(
                                f"ERROR: {self.streams[k].name}: {len(held)} KLV packets not located: the "
                                "video's size never became known (give --width-px/--height-px)"
                            )
                        break
                    self._wake.wait(0.1)
                    self._wake.clear()
                elif self._inflight and (
                    self.locate_process.ready() or len(self._inflight) >= 2
                ):  # the oldest turn the locating process holds: its events out first
                    self._collect(packet_events)
                elif self.queue:
                    # what has queued up is located as one chunk: the service never falls behind
                    take = min(len(self.queue), BATCH * len(self.streams), TURN_MAX)
                    units = [self.queue.popleft() for _ in range(take)]
                    self._many(units, packet_events)
                    if not frozen and (self.stats.located or self._inflight):
                        # everything the first packet loaded (modules, kernels, tables) set aside for good: a
                        # full collection then walks only what the stream makes, not the libraries (one took
                        # 74 ms here, a frame and more of latency)
                        gc.collect()
                        gc.freeze()
                        frozen = True
                else:  # a turn with the locating process, nothing queued: wait for either
                    self._wake.wait(0.1)
                    self._wake.clear()
                now = time.monotonic()
                if self.status is not None and now - last_status >= self.status_every_s:
                    self.status(self.status_line())
                    last_status = now
            if self._reader_error is not None and not self._stop.is_set():
                raise self._reader_error
            if self._log_error is not None:
                raise self._log_error
        finally:
            if writer is not None:
                flushing.set()
                writer.join()
            if self.log is not None:
                self.log.close()  # what is left, flushed on this thread
            # what the destinations hold: 1 s to send it when stopped, 5 s when the source ended (a file)
            drain_s = 1.0 if self._stop.is_set() else 5.0
            for d in self.destinations:
                d.close(drain_s)
            if self.locate_process is not None:
                self.locate_process.close()
            sys.setswitchinterval(switch)
            numba.set_num_threads(threads)
            if self.freeze_gc:
                gc.unfreeze()  # a frozen heap at exit crashed the interpreter's teardown 1 time in 10
        # the log's thread failed while the loop was ending: said, not lost
        if self._log_error is not None:
            raise self._log_error
        return self.stats

    def _flush_every(self, period_s: float, done: threading.Event) -> None:
        while not done.wait(period_s):
            try:
                self.log.flush()
            except BaseException as exc:  # noqa: BLE001 - a log that cannot be written stops the service
                self._log_error = exc
                self.stop()
                return

    def _many(self, items, packet_events) -> None:
        """Queued ``(stream, unit)`` items: each stream's units located as one chunk, in order — the streams
        that share a job in one call (:func:`~boresight.live.locator.locate_together`); by the locating process
        when there is one (their events then sent when it gives them back: :meth:`_collect`)."""
        from boresight.live.locator import prepare_together

        s = self.stats
        s.packets += len(items)
        items = self._hold_for_size(items)
        if not items:
            return
        order = list(dict.fromkeys(k for k, _ in items))
        for k in order:
            stream = self.streams[k]
            loc, source = stream.locator, stream.source
            if loc.job is None and not loc.size_given and source.video_size:
                loc.width_px, loc.height_px = source.video_size
        together = prepare_together(
            [
                (
                    self.streams[k].locator,
                    [(u.data, u.pts_s, u.arrived) for j, u in items if j == k],
                )
                for k in order
            ]
        )
        worker = self.locate_process
        if worker is not None and worker.gone is None and together.groups:
            try:
                for _, job, table in together.groups:
                    worker.submit(job, table)
                self._inflight.append((order, together, len(together.groups)))
                return
            except Exception as exc:  # noqa: BLE001 - the worker gone: said, located here from now on
                worker.give_up(exc)
                self._worker_gone(exc)
        if worker is not None and worker.gone is not None:
            # what a gone worker held goes first: each stream's packets in order
            self._drain_inflight(packet_events)
        self._finish(order, together, self._locate_here(together), packet_events)

    def _hold_for_size(self, items) -> list:
        """The items that can be located now: a stream whose video's size is not known yet (joined between key
        frames) and not given keeps its packets until it is (at most :data:`HELD_MAX`; beyond, the oldest are
        counted as dropped), then they go first, in order."""
        ready = []
        for k, u in items:
            loc, source = self.streams[k].locator, self.streams[k].source
            if loc.job is None and not loc.size_given and getattr(source, "size_pending", False):
                held = self._held.setdefault(k, deque())
                if len(held) >= HELD_MAX:
                    held.popleft()
                    self.stats.queue_dropped += 1
                held.append(u)
            else:
                ready.append((k, u))
        for k in list(self._held):
            if not getattr(self.streams[k].source, "size_pending", False):
                ready = [(k, u) for u in self._held.pop(k)] + ready
        return ready

    def _locate_here(self, together, done=()) -> list:
        """The located columns of *together*'s groups, on this thread (after the first len(*done*), given)."""
        from boresight.pipeline.locate import locate_columns

        got = list(done)
        got += [locate_columns(job, t) for _, job, t in together.groups[len(got) :]]
        return got

    def _collect(self, packet_events) -> None:
        """The oldest turn the locating process holds: its located columns taken (waited for), its events
        sent; a worker that is gone is said once and the turns it held located here."""
        order, together, groups = self._inflight.popleft()
        worker, got = self.locate_process, []
        try:
            for _, _, table in together.groups[:groups]:
                got.append(worker.result(table.columns))
        except Exception as exc:  # noqa: BLE001 - its error said, the rest located here
            from boresight.live.worker import WorkerGone

            if isinstance(exc, WorkerGone):
                self._worker_gone(exc)
            else:
                raise
        self._say_worker_warnings()
        self._finish(order, together, self._locate_here(together, got), packet_events)
        if worker.gone is not None:
            self._drain_inflight(packet_events)

    def _drain_inflight(self, packet_events) -> None:
        """The turns a gone locating process held, located here, in order."""
        while self._inflight:
            order, together, _ = self._inflight.popleft()
            self._finish(order, together, self._locate_here(together), packet_events)

    def _worker_gone(self, exc) -> None:
        if not getattr(self, "_said_worker", False):
            self._said_worker = True
            self.say(
                f"ERROR: the locating process ended ({exc}): packets are located on the service's own "
                "thread from now on (slower with many streams); nothing was lost"
            )

    def _say_worker_warnings(self) -> None:
        import warnings

        from boresight.errors import BoresightWarning

        worker = self.locate_process
        said, worker.said = worker.said, []
        for ours, text in said:
            warnings.warn(text, BoresightWarning if ours else UserWarning, stacklevel=3)

    def _finish(self, order, together, located, packet_events) -> None:
        """A turn's packets from their located columns: problems said, events sent, rows logged."""
        from boresight.live.locator import finish_together

        out = finish_together(together, located)
        s = self.stats
        for k in order:
            stream = self.streams[k]
            problems = stream.locator.problems
            new = problems[self._said_upto[k] :]
            self._said_upto[k] = len(problems)
            label = f"{stream.name}: " if len(self.streams) > 1 else ""
            for text in new[: max(0, min(5, 20 - self._said_problems))]:
                self.say(f"ERROR: {label}{text}")
            self._said_problems += len(new)
        s.problems = sum(len(x.locator.problems) for x in self.streams)
        for k, packets in zip(order, out):
            for packet in packets:
                self._send(packet, packet_events, k)

    def _track_events(self, packet, k: int, now) -> list[str]:
        """The packet's VMTI detections, located with their covariance, through stream *k*'s tracker: the CoT
        events of its live tracks (uid ``<stream>-track-T0001``, ``<track course speed>``)."""
        cols = packet.columns
        points = cols.get("point")
        if points is None or not any(str(p).startswith("vmti") for p in points):
            return []
        from boresight.pipeline.track import locate_detections
        from boresight.track import Tracker
        from boresight.track.products import tracks_cot

        t = packet.table
        rows = t[
            t["point"].astype(str).str.startswith("vmti") & (t["klv_status"].astype(str) == "ok")
        ]
        if not len(rows):
            return []
        loc = self.streams[k].locator
        sensor = loc.sensor
        if sensor is None:
            from boresight.klv.frames import sensor_for_klv

            hfov = float(rows["hfov_deg"].astype(float).iloc[0])
            sensor = sensor_for_klv(loc.width_px, loc.height_px, hfov)
        det, _, _ = locate_detections(
            sensor, rows.reset_index(drop=True), loc.surface, loc.refraction, "live"
        )
        tracker = self._trackers.get(k)
        if tracker is None:
            tracker = self._trackers[k] = Tracker(self.track)
        out = tracker.scan(det)
        self.stats.track_updates += int((out["status"] == "confirmed").sum()) if len(out) else 0
        stale = max(self.stale_s, 5.0)
        return tracks_cot(
            out, stale, uid_prefix=f"{self.streams[k].name}-track", now=now
        ).splitlines()

    def _send(self, packet, packet_events, k: int) -> None:
        stream = self.streams[k]
        s, t = self.stats, packet.columns
        s.located += 1
        unknown = getattr(packet, "height_error_unknown", False)
        now = None
        if self.event_time == "now":
            import datetime as dt

            now = dt.datetime.now(dt.UTC)
        events = [
            e.encode("utf-8") for e in packet_events(t, stream.name, self.stale_s, unknown, now)
        ]
        if self.track is not None:
            try:
                events += [e.encode("utf-8") for e in self._track_events(packet, k, now)]
            except (
                Exception
            ) as exc:  # one packet's detections: that packet's track events, said; never the stream
                self.stats.problems += 1
                self.stats.track_failures += 1
                if self.stats.track_failures <= 5:
                    self.say(f"ERROR: --track: packet {s.located}: {type(exc).__name__}: {exc}")
        for d in self.destinations:
            d.put_many(events, packet.arrived)
        s.events += len(events)
        s.latency_ms.append((time.perf_counter() - packet.arrived) * 1e3)
        # after the events are away: the log takes the packet (its full rows are built at the flush, many
        # packets in one frame)
        if self.log is not None:
            self.log.append(packet, stream.name if len(self.streams) > 1 else None)
        times = t.get("klv_precision_time_us")
        if times is not None and len(times):
            try:
                s.times_of(k).append(float(times[0]))
            except (TypeError, ValueError):
                pass

    def status_line(self) -> str:
        s = self.stats
        elapsed = max(1e-9, time.monotonic() - s.started)
        p50, p95, _ = s.latency(self.destinations)
        dropped = s.queue_dropped + sum(d.dropped for d in self.destinations)
        several = len(self.streams) > 1
        figures = []
        for x in self.streams:  # each stream's latest (the worst first when there are several)
            c = x.locator.consistency
            if math.isfinite(c.last_pct):
                label = f"{x.name} " if several else ""
                figures.append((c.last_pct, f"{label}{c.last_pct:.2f} % ({c.last_m:.0f} m)"))
        consistency = ", ".join(t for _, t in sorted(figures, reverse=True)) or "n/a"
        corrupt = sum(x.source.corrupt_packets for x in self.streams)
        count = f"{len(self.streams)} streams, " if several else ""
        down = [
            f"{d.url} ({len(d.queue)} events undelivered)"
            for d in self.destinations
            if d.failures and d.queue
        ]
        loss = s.loss()
        return (
            f"live: {count}{s.packets} packets ({s.packets / elapsed:.1f}/s), loss ≈ "
            f"{'n/a' if math.isnan(loss) else f'{loss:.1%}'}, latency p50 {p50:.1f} ms p95 {p95:.1f} ms, "
            f"dropped {dropped}, problems {s.problems}, corrupt video {corrupt}, "
            f"consistency {consistency}"
            + (f", down: {', '.join(down)}" if down else "")
            + (
                f", waiting for the video's size ({sum(map(len, self._held.values()))} packets held)"
                if self._held
                else ""
            )
        )
