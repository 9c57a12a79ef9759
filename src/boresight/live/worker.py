"""The locating of a live service in a process of its own: :func:`~boresight.pipeline.locate.locate_columns` on
the other core.

A service's thread does everything a packet needs but the reading (its readers' threads): decoding, rows,
locating, events, sends — under one interpreter lock, so one core at most.  With 8 streams that core was busy
all the time (docs/live.md, "Speed").  The locating is a pure function of the job and the rows it reads, so it
can run anywhere: :class:`LocateProcess` sends each group's rows (only the columns the locating reads) to a
child process and gets their located columns back, while the service's thread prepares the next turn and
sends the last one's events.  The numbers are those of the service's own thread: the same function, the same
inputs (tested).

The child ignores SIGINT and SIGTERM (the service stops it) and ends when its pipe closes (its parent ended or
:meth:`LocateProcess.close`).  A child that dies is said once by the service, which then locates in its own
thread again.
"""

from __future__ import annotations

from collections import deque
import threading
import time

from boresight._numba import MATMUL_MIN_ROWS, PARALLEL_MIN_ROWS
from boresight.io.columns import ColumnTable
from boresight.pipeline.locate import LocatedColumns, columns_read, locate_columns

__all__ = ["LocateProcess", "WorkerGone", "ANSWER_S"]

#: the default :attr:`LocateProcess.answer_s`
ANSWER_S = 30.0


class WorkerGone(RuntimeError):
    """The locating process ended (or never started); what it held is located in the caller's thread."""


class LocateProcess:
    """A child process locating rows for the caller: :meth:`submit` a job's table (returns at once),
    :meth:`result` the located columns of the oldest submitted (in order); *on_result* is called, on the
    receiving thread, when one arrives (the service wakes its loop with it)."""

    def __init__(self, on_result=None):
        import multiprocessing

        # spawn: a fork of a process with threads (numba's, the readers) is not safe
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_locate_child, args=(child,), name="boresight live locate",
                                 daemon=True)  # fmt: skip
        self._proc.start()
        child.close()
        # id(job) → (job, the columns it reads), id(surface) → surface (kept alive: an id stays its object's)
        self._sent_jobs: dict = {}
        self._sent_surfaces: dict = {}
        self._results: deque = deque()
        self._ready = threading.Condition(threading.RLock())
        self.on_result = on_result
        self._pending = 0
        self.gone: BaseException | None = None
        self.said: list = []  # (ours, text) of the child's warnings, for the caller to say
        self._send_lock = threading.Lock()
        self._warmed = threading.Event()
        #: how long :meth:`result` waits for the child's answer before taking it as gone (its kernels are loaded
        #: by the warm-up: a turn takes milliseconds; a child that says nothing this long is stuck)
        self.answer_s = ANSWER_S
        self._receiver = threading.Thread(
            target=self._receive, name="live locate results", daemon=True
        )
        self._receiver.start()
        # a program that ends without close(): the pipe closed first (the child, which ignores SIGTERM, then
        # ends on its own) — before multiprocessing's own exit handler, which would wait for it
        import atexit

        self._closed = False
        atexit.register(self.close)

    def warm_up(self, locator) -> None:
        """Load the kernels in the child (:func:`~boresight.live.locator.warm_up` there) with *locator*'s
        settings; returns at once."""
        settings = dict(
            sensor=locator.sensor, refraction=locator.refraction, width_px=locator.width_px,
            height_px=locator.height_px, hfov_deg=locator.hfov_deg,
        )  # fmt: skip
        self._send(("warm", self._surface(locator.surface), settings))

    def wait_warm(self, timeout_s: float = 120.0) -> bool:
        """Wait until the child has loaded its kernels (:meth:`warm_up`); False if it did not in time or is
        gone (its first tables then wait for them, or are located here)."""
        end = time.monotonic() + timeout_s
        while not self._warmed.wait(0.1):
            if self.gone is not None or time.monotonic() > end:
                return False
        return True

    def _surface(self, surface) -> int:
        """The key of *surface* in the child, sent once (a DEM held in memory is copied once, not once a
        job)."""
        key = id(surface)
        if key not in self._sent_surfaces:
            self._send(("surface", key, surface))
            self._sent_surfaces[key] = surface
        return key

    def submit(self, job, table) -> None:
        """Locate *table*'s rows (a :class:`~boresight.io.columns.ColumnTable`) for *job* in the child."""
        if self.gone is not None:
            raise WorkerGone(str(self.gone))
        key = id(job)
        if key not in self._sent_jobs:
            fields = dict(
                sensor=job.sensor, refraction=job.refraction, with_uncertainty=job.with_uncertainty,
                with_mgrs=job.with_mgrs, label=job.label,
            )  # fmt: skip
            self._send(("job", key, self._surface(job.surface), fields))
            self._sent_jobs[key] = (job, columns_read(job))
        read = self._sent_jobs[key][1]
        arrays = {c: table.array(c) for c in table.columns if c in read}
        with self._ready:
            self._pending += 1
        self._send(("locate", key, arrays, len(table)))

    def _send(self, message) -> None:
        try:
            with self._send_lock:
                self._conn.send(message)
        except (OSError, EOFError, ValueError) as exc:
            self.give_up(exc)
            raise WorkerGone(str(exc)) from None

    @property
    def pending(self) -> int:
        """Tables submitted whose result has not been taken."""
        return self._pending

    def ready(self) -> bool:
        """Whether the oldest submitted table's result is in (or the child is gone)."""
        return bool(self._results) or self.gone is not None

    def result(self, table_columns) -> LocatedColumns:
        """The oldest submitted table's located columns (waits for them); *table_columns* the columns of the
        whole table it was cut from (what the located columns replace).  Raises :class:`WorkerGone` when the
        child ended before giving them."""
        end = time.monotonic() + self.answer_s
        with self._ready:
            while not self._results and self.gone is None and time.monotonic() < end:
                self._ready.wait(0.5)
            if (
                not self._results and self.gone is None
            ):  # alive but silent: given up (and ended), so that
                # the service locates on its own thread rather than wait for ever (the lock is re-entrant)
                self.give_up(TimeoutError(f"no answer in {self.answer_s:g} s"))
                self._proc.kill()
            if not self._results:
                raise WorkerGone(str(self.gone))
            kind, value = self._results.popleft()
            self._pending -= 1
        if kind == "error":
            raise value
        got = value
        names = set(table_columns)
        located = [c for c in got.columns if c not in ("status", "refraction")]
        return got._replace(replaced=[c for c in located if c in names])

    def _receive(self) -> None:
        while True:
            try:
                kind, value, said = self._conn.recv()
            except (EOFError, OSError) as exc:
                self.give_up(exc or EOFError("the locating process ended"))
                return
            if kind == "warmed":
                self._warmed.set()
                continue
            with self._ready:
                self.said += said
                self._results.append((kind, value))
                self._ready.notify_all()
            if self.on_result is not None:
                self.on_result()

    def give_up(self, why) -> None:
        """Take the child as gone (it ended, or a table could not be sent to it): later calls raise
        :class:`WorkerGone`."""
        with self._ready:
            if self.gone is None:
                self.gone = why if isinstance(why, BaseException) else RuntimeError(str(why))
            self._ready.notify_all()
        if self.on_result is not None:
            self.on_result()

    def close(self, wait_s: float = 5.0) -> None:
        """Stop the child (what it holds is dropped: a service takes what it waits for first)."""
        if self._closed:
            return
        self._closed = True
        import atexit

        atexit.unregister(self.close)
        try:
            self._conn.close()
        except OSError:
            pass
        self._proc.join(wait_s)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)


def _locate_child(conn) -> None:
    """The locating process: jobs kept by key, each table located and answered in order, until the pipe
    closes."""
    import signal
    import warnings

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from boresight._numba import load

    # the kernels, whatever a packet's size (a small job in a process without them runs numpy:
    # boresight._numba.for_job); a few dozen rows a call: the serial builds, one thread (as the service's own
    # thread runs them)
    numba = load()
    numba.set_num_threads(1)
    import boresight.uncertainty

    boresight.uncertainty.compiled_radii = True  # as the live locator has it
    import boresight.terrain.dem

    boresight.terrain.dem.compiled_slope = True
    from boresight.pipeline.locate import LocateJob

    jobs: dict = {}
    surfaces: dict = {}
    while True:
        try:
            batch = [conn.recv()]
            # what queued up meanwhile (a service ahead of this process): consecutive tables of one job and
            # one set of columns located in one call — the per-call cost paid once (rows are independent)
            while conn.poll():
                batch.append(conn.recv())
        except (EOFError, OSError):
            return
        i = 0
        while i < len(batch):
            kind = batch[i][0]
            if kind == "surface":
                surfaces[batch[i][1]] = batch[i][2]
                i += 1
                continue
            if kind == "job":
                _, key, surface, fields = batch[i]
                jobs[key] = LocateJob(surface=surfaces[surface], **fields)
                i += 1
                continue
            if kind == "warm":
                from boresight.live.locator import PacketLocator, warm_up

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # a throwaway packet's warnings are nobody's
                    located = warm_up(PacketLocator(surfaces[batch[i][1]], jobs={}, **batch[i][2]))
                if not _reply(conn, ("warmed", located, [])):
                    return
                i += 1
                continue
            j, same, rows = i + 1, _signature(batch[i]), batch[i][3]
            while (
                j < len(batch)
                and batch[j][0] == "locate"
                and _signature(batch[j]) == same
                and rows + batch[j][3] < min(PARALLEL_MIN_ROWS, MATMUL_MIN_ROWS)
            ):  # below where the kernels switch to their big-job builds (as service.TURN_MAX keeps a turn)
                rows += batch[j][3]
                j += 1
            for reply in _locate_run(jobs, batch[i:j]):
                if not _reply(conn, reply):
                    return
            i = j


def _signature(message) -> tuple:
    """What tables located in one call share: the job, the columns and their types."""
    _, key, arrays, _ = message
    return key, tuple((c, a.dtype) for c, a in arrays.items())


def _locate_run(jobs, run) -> list:
    """The replies to consecutive ``locate`` messages of one signature, located in one call."""
    import warnings

    import numpy as np

    from boresight.errors import BoresightWarning
    from boresight.live.locator import split_located

    key = run[0][1]
    sizes = [m[3] for m in run]
    if len(run) == 1:
        arrays = run[0][2]
    else:
        arrays = {c: np.concatenate([m[2][c] for m in run]) for c in run[0][2]}
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        try:
            parts = split_located(locate_columns(jobs[key], ColumnTable(arrays, sum(sizes))), sizes)
            replies = [("ok", part) for part in parts]
        except Exception as exc:  # noqa: BLE001 - the caller raises it
            replies = [("error", exc)] * len(run)
    said = [(issubclass(w.category, BoresightWarning), str(w.message)) for w in said]
    return [(kind, value, said if k == 0 else []) for k, (kind, value) in enumerate(replies)]


def _reply(conn, reply) -> bool:
    """Send *reply*; False when the parent is gone."""
    try:
        conn.send(reply)
    except (EOFError, OSError):
        return False
    except Exception:  # noqa: BLE001 - an error that does not pickle: sent as text
        conn.send(("error", RuntimeError(str(reply[1])), reply[2]))
    return True
