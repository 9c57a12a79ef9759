"""Where located packets go: CoT destinations (``udp://``, ``tcp://``, ``tls://``), each on its own thread behind
a bounded queue that drops the oldest event when the destination cannot keep up (counted), retried with backoff
and jitter while the others keep receiving; and the log, appended and made durable every ≤ 0.5 s.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
import contextlib
import ipaddress
import itertools
import os
from pathlib import Path
import random
import re
import socket
import ssl
import threading
import time
from urllib.parse import urlsplit

import numpy as np
import pandas as pd

from boresight.errors import OptionError

__all__ = ["Destination", "parse_destination", "LiveLog", "LogProcess", "LOG_FORMATS"]

LOG_FORMATS = (".csv", ".gpkg", ".parquet")


def parse_destination(url: str) -> tuple[str, str, int]:
    """(scheme, host, port) of ``udp://HOST:PORT``, ``tcp://HOST:PORT`` or ``tls://HOST:PORT``."""
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in ("udp", "tcp", "tls") or not parts.hostname or not parts.port:
        raise OptionError(
            f"{url!r}: expected udp://HOST:PORT (e.g. the SA mesh udp://239.2.3.1:6969), tcp://HOST:8087 "
            "or tls://HOST:8089",
            "--cot",
        )
    return scheme, parts.hostname, parts.port


class Destination:
    """One CoT destination.  :meth:`put` never blocks: the queue holds *queue_size* events (4096: ≈ 5 s of a
    30 Hz stream with 20 VMTI targets, so the backlog of the first packet's kernel loading fits) and drops the
    oldest (:attr:`dropped`).  TCP/TLS connect (and reconnect after an error) with backoff 0.5 s → 8 s ±25 %;
    events queued meanwhile are sent once connected.  UDP (CoT XML) events go out from the caller's thread while
    nothing is queued, by a non-blocking ``sendto`` (what a full socket buffer refuses is queued for the
    thread).  *tls*: a dict of ``cert``, ``key``, ``ca`` (PEM), or ``p12`` and ``password`` (PKCS#12, through
    ``cryptography``)."""

    def __init__(
        self,
        url: str,
        *,
        queue_size: int = 4096,
        ttl: int = 1,
        interface: str | None = None,
        tls: dict | None = None,
        protocol: str = "xml",
        on_event: Callable[[str, str], None] | None = None,
    ):
        if protocol not in ("xml", "tak"):
            raise OptionError(f"{protocol!r}: expected xml or tak", "--cot-protocol")
        self.protocol = protocol
        if protocol == "tak":
            try:
                from takproto import xml2proto  # noqa: F401
            except ImportError:
                raise OptionError(
                    'TAK Protocol (protobuf) needs takproto: pip install "boresight[live]"',
                    "--cot-protocol",
                ) from None
        self.url = url
        self.scheme, self.host, self.port = parse_destination(url)
        self.ttl, self.interface, self.tls = ttl, interface, tls or {}
        self.on_event = on_event or (lambda kind, text: None)
        self.queue: deque = deque(maxlen=queue_size)
        self.sent = self.failures = 0
        # pushed out of a full queue (the caller's thread counts), and of those, sent all the same (this
        # destination's thread: it was sending them) — each counter written by one thread
        self._pushed_out = self._sent_anyway = 0
        #: ms from a packet's arrival at the demuxer to its event on the wire, the latest ones
        self.latency_ms: deque = deque(maxlen=2000)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._sock = self._direct = None
        self._context = self._tls_context() if self.scheme == "tls" else None
        self._rng = random.Random()
        self.thread = threading.Thread(target=self._run, name=f"cot {url}", daemon=True)

    def start(self) -> Destination:
        if self.scheme == "udp" and self.protocol == "xml":
            # UDP CoT sent from the caller's thread while nothing is queued: a non-blocking sendto never
            # waits (a full socket buffer queues the rest for this destination's thread), and the packet's
            # events leave without a thread taking the GIL 23 times from the locating
            self._direct = self._connect()
            self._direct.setblocking(False)
        self.thread.start()
        return self

    def put(self, payload: bytes, arrived: float | None = None) -> None:
        """Queue one event; *arrived* (``time.perf_counter()``) is when its packet left the demuxer."""
        self.put_many([payload], arrived)

    def put_many(self, payloads, arrived: float | None = None) -> None:
        """Queue a packet's events, in order, and wake the sender once (not once an event: each wake made the
        sender ask for the GIL while the packet was still being turned into events)."""
        if self._direct is not None and not self.queue:
            payloads = payloads[self._send_now(payloads, arrived) :]
            if not payloads:
                return
        self._pushed_out += max(
            0, len(self.queue) + len(payloads) - self.queue.maxlen
        )  # the oldest go
        self.queue.extend((p, arrived) for p in payloads)
        self._wake.set()

    def _send_now(self, payloads, arrived) -> int:
        """How many of *payloads* went out on the direct socket (the first that would block, or fails, and
        those after it are left to the thread: its retries and reports)."""
        n = 0
        for payload in payloads:
            try:
                self._direct.sendto(payload, self._address)
            except OSError:
                break
            n += 1
        if n:
            self.sent += n
            if arrived is not None:
                self.latency_ms.extend([(time.perf_counter() - arrived) * 1e3] * n)
        return n

    def close(self, timeout_s: float = 1.0) -> None:
        """Send what is queued (within *timeout_s*), then stop."""
        end = time.monotonic() + timeout_s
        while self.queue and time.monotonic() < end and self.thread.is_alive():
            time.sleep(0.01)
        self._stop.set()
        self._wake.set()
        self.thread.join(timeout=max(0.1, end - time.monotonic()))
        for sock in (self._sock, self._direct):
            if sock is not None:
                sock.close()

    @property
    def dropped(self) -> int:
        """Events a full queue pushed out before they were sent."""
        return self._pushed_out - self._sent_anyway

    def _wire(self, payload: bytes) -> bytes:
        """An event as this destination sends it (TAK Protocol converted here, on its thread)."""
        return self._tak(payload) if self.protocol == "tak" else payload

    def _tak(self, xml: bytes) -> bytes:
        """TAK Protocol version 1: the mesh framing on UDP, the streaming framing on TCP/TLS (takproto)."""
        from takproto import xml2proto
        from takproto.constants import TAKProtoVer

        version = TAKProtoVer.MESH if self.scheme == "udp" else TAKProtoVer.STREAM
        return bytes(xml2proto(xml.decode("utf-8"), version))

    def _tls_context(self) -> ssl.SSLContext:
        t = self.tls
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=t.get("ca"))
        if t.get("p12"):
            cert, key = _pem_from_p12(t["p12"], t.get("password"))
            ctx.load_cert_chain(cert, key)
        elif t.get("cert"):
            ctx.load_cert_chain(t["cert"], t.get("key"), password=t.get("password"))
        if t.get("insecure_hostname"):
            ctx.check_hostname = False
        return ctx

    def _connect(self):
        if self.scheme == "udp":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if ipaddress.ip_address(socket.gethostbyname(self.host)).is_multicast:
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, int(self.ttl))
                if self.interface:
                    s.setsockopt(
                        socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.interface)
                    )
            self._address = (socket.gethostbyname(self.host), self.port)
            return s
        s = socket.create_connection((self.host, self.port), timeout=3.0)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._context is not None:
            s = self._context.wrap_socket(s, server_hostname=self.host)
        s.settimeout(3.0)
        return s

    def _run(self) -> None:
        backoff = 0.5
        while not self._stop.is_set():
            if not self.queue:
                self._wake.wait(0.2)
                self._wake.clear()
                continue
            try:
                if self._sock is None:
                    self._sock = self._connect()
                    if self.scheme != "udp" or self.failures:
                        self.on_event("connected", self.url)
                if self.scheme == "udp":  # one datagram an event
                    batch = [self.queue[0]]
                    self._sock.sendto(self._wire(batch[0][0]), self._address)
                else:  # a stream: what is queued (up to 256 events) in one sendall — one GIL hand-off, not one
                    # an event, while the locating thread holds it
                    batch = list(itertools.islice(self.queue, 256))
                    self._sock.sendall(b"".join(self._wire(payload) for payload, _ in batch))
                now = time.perf_counter()
                for item in batch:
                    if item[1] is not None:
                        self.latency_ms.append((now - item[1]) * 1e3)
                    # counted before the event leaves the queue: the caller's direct sends start after it
                    self.sent += 1
                    if self.queue and self.queue[0] is item:
                        self.queue.popleft()
                    else:  # a full queue pushed it out while it was being sent: delivered, not dropped
                        self._sent_anyway += 1
                backoff = 0.5
            except (OSError, ssl.SSLError) as exc:
                self.failures += 1
                if self.failures == 1 or self.failures % 20 == 0:
                    hint = ""
                    if isinstance(exc, ssl.SSLCertVerificationError):
                        hint = "; give --ca the CA that signed the server's certificate"
                    elif isinstance(exc, ssl.SSLError):
                        hint = "; check --cert/--key (or --p12) against what the server accepts"
                    self.on_event(
                        "down", f"{self.url}: {exc}{hint} (retrying; other destinations go on)"
                    )
                if self._sock is not None:
                    self._sock.close()
                    self._sock = None
                self._stop.wait(backoff * self._rng.uniform(0.75, 1.25))
                backoff = min(2 * backoff, 8.0)


def _missing(x) -> bool:
    return x is None or x is pd.NA or (isinstance(x, float) and x != x)


def _pem_from_p12(path, password):
    """A PKCS#12 bundle → (cert PEM path, key PEM path) in a private temporary directory."""
    import tempfile

    from cryptography.hazmat.primitives.serialization import (
        Encoding,
        NoEncryption,
        PrivateFormat,
        pkcs12,
    )

    key, cert, extra = pkcs12.load_key_and_certificates(
        Path(path).read_bytes(), password.encode() if password else None
    )
    d = Path(tempfile.mkdtemp(prefix="boresight-tls-"))
    cert_path, key_path = d / "cert.pem", d / "key.pem"
    cert_path.write_bytes(
        cert.public_bytes(Encoding.PEM)
        + b"".join(c.public_bytes(Encoding.PEM) for c in extra or [])
    )
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption()))
    os.close(fd)
    return str(cert_path), str(key_path)


class LiveLog:
    """Every located row appended to *path* as it goes; :meth:`flush` (called every ≤ 0.5 s) makes what was
    appended durable (``os.write`` of whole lines + ``fsync``), so after a SIGKILL the file is readable and
    holds every row older than the last flush.  ``.csv``: the batch columns (``boresight klv --points all``
    + ``locate --uncertainty``), with the VMTI columns; ``.gpkg``: a ``located`` point layer, one transaction
    a flush; ``.parquet``: a Parquet dataset directory, one part file a flush written whole under its name
    (a killed Parquet writer leaves no footer, so the log never keeps one open) — read it as one table
    (``pandas.read_parquet(DIR)``), each column one type throughout."""

    def __init__(self, path):
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in LOG_FORMATS:
            raise OptionError(f"{path}: expected a .csv, .gpkg or .parquet log", "--log")
        self.columns: list[str] | None = None
        self.pending: list[pd.DataFrame] = []
        self.rows = 0
        self._fd = None
        self._lock = threading.Lock()

    def append(self, rows, stream: str | None = None) -> None:
        """Rows to log at the next flush: a frame, or a :class:`~boresight.live.locator.LocatedPacket` (its full
        rows built then, with the other packets', in one frame); *stream*: the name of the stream they came
        from, written in a first column ``stream`` (a service reading several streams gives it)."""
        with self._lock:
            self.pending.append((rows, stream))

    def _header(self, table: pd.DataFrame) -> list[str]:
        """The first rows' columns, with the VMTI and ST 0102 security columns whether or not they came yet
        (a later packet's are then not lost); other pass-through columns a stream starts without are said."""
        from boresight.klv.frames import passthrough_columns
        from boresight.live.locator import VMTI_COLUMNS

        # always in one order, whichever packets came first: the VMTI then the security columns just before
        # the located ones (a run of packets built together holds its VMTI columns last)
        extra = (*VMTI_COLUMNS, *passthrough_columns("security"))
        cols = [c for c in table.columns if c not in extra]
        at = cols.index("target_lat_deg") if "target_lat_deg" in cols else len(cols)
        return cols[:at] + list(extra) + cols[at:]

    def flush(self) -> None:
        with self._lock:
            pending, self.pending = self.pending, []
        if not pending:
            return
        table = _flush_table(pending)
        if self.columns is None:
            columns = self._header(table)
            try:
                self._check_existing(columns)  # refused: nothing written, now or at any later flush
            except OptionError:
                self.pending = []
                raise
            self.columns = columns
            # a column's type is fixed by the first rows that carry it: numbers where they are numbers
            text = ("klv_security_", "vmti_system", "vmti_time")
            self._numeric = {
                c: not c.startswith(text)
                and (
                    pd.api.types.is_numeric_dtype(table[c])
                    if c in table.columns
                    else c.startswith("vmti_")
                )
                for c in self.columns
            }
        new = [c for c in table.columns if c not in self.columns]
        if new and not getattr(self, "_said_new", False):
            import warnings

            from boresight.errors import BoresightWarning

            self._said_new = True
            warnings.warn(
                f"--log {self.path}: column(s) {', '.join(new)} appeared after the log's header was written: "
                "not in the log (start a new log to keep them)",
                BoresightWarning,
                stacklevel=2,
            )
        table = table.reindex(columns=self.columns)
        if self.suffix == ".csv":
            self._csv(table)
        elif self.suffix == ".parquet":
            self._parquet(table)
        else:
            self._gpkg(table)
        self.rows += len(table)

    def existing_columns(self) -> list[str] | None:
        """The column layout of the log already at :attr:`path` (None where there is none yet)."""
        p = self.path
        if self.suffix == ".csv":
            if not p.is_file() or p.stat().st_size == 0:
                return None
            import csv

            with open(p, newline="", encoding="utf-8") as f:
                return next(csv.reader(f), None)
        if self.suffix == ".parquet":
            parts = sorted(p.glob("part-*.parquet")) if p.is_dir() else []
            if not parts:
                return None
            import pyarrow.parquet as pq

            return list(pq.read_schema(parts[-1]).names)
        if not p.exists():
            return None
        import pyogrio

        try:
            return list(pyogrio.read_info(str(p), layer="located")["fields"])
        except Exception:  # noqa: BLE001 - a GeoPackage without our layer: we add it
            return None

    def _check_existing(self, columns: list[str]) -> None:
        """A log is appended to only in its own layout: another one (a second run with two SOURCEs adds a
        first column ``stream``; another stream carries other pass-through columns) is refused, saying what to
        do — never a file with rows of two layouts (a CSV no reader can read, a layer whose append fails, a
        dataset whose parts drop a column)."""
        have = self.existing_columns()
        if have is None or have == list(columns):
            return
        gone, extra = [c for c in have if c not in columns], [c for c in columns if c not in have]
        what = "; ".join(
            x
            for x in (
                f"this run adds {', '.join(extra[:5])}" if extra else "",
                f"lacks {', '.join(gone[:5])}" if gone else "",
                "the same columns in another order" if not extra and not gone else "",
            )
            if x
        )
        raise OptionError(
            f"{self.path} holds a log of another column layout ({len(have)} columns; {what}): it was not "
            "touched — give a new --log (or move this one aside) to log this run",
            "--log",
        )

    def _parquet(self, table: pd.DataFrame) -> None:
        """One part: part-NNNNNN.parquet (temporary file, fsync, rename), the schema fixed by the first flush."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not hasattr(self, "_schema"):
            if self.path.exists() and not self.path.is_dir():
                raise OptionError(
                    f"{self.path}: exists and is not a Parquet log directory", "--log"
                )
            self.path.mkdir(parents=True, exist_ok=True)
            # after the highest part there is, never a count of them: a part removed by hand must not make the
            # next run overwrite the last one
            numbers = [int(m.group(1)) for f in self.path.glob("part-*.parquet")
                       if (m := re.fullmatch(r"part-(\d+)\.parquet", f.name))]  # fmt: skip
            self._part = max(numbers, default=-1) + 1
            fields = []
            for c in self.columns:
                if self._numeric[c] and c in table and pd.api.types.is_bool_dtype(table[c]):
                    fields.append(pa.field(c, pa.bool_()))
                elif self._numeric[c]:
                    fields.append(pa.field(c, pa.float64()))
                else:
                    fields.append(pa.field(c, pa.string()))
            self._schema = pa.schema(fields)
        data = {}
        for f in self._schema:
            col = table[f.name]
            if pa.types.is_float64(f.type):
                data[f.name] = pd.to_numeric(col, errors="coerce").to_numpy(float)
            else:  # text or flags: missing cells are nulls, never the string "nan"
                cast = bool if pa.types.is_boolean(f.type) else str
                data[f.name] = [None if _missing(x) else cast(x) for x in col.tolist()]
        at = pa.Table.from_pydict(data, schema=self._schema)
        final = self.path / f"part-{self._part:06d}.parquet"
        while final.exists():  # another writer's part: never overwritten
            self._part += 1
            final = self.path / f"part-{self._part:06d}.parquet"
        tmp = self.path / f".{final.name}.partial"
        pq.write_table(at, tmp)
        fd = os.open(tmp, os.O_RDONLY)
        os.fsync(fd)
        os.close(fd)
        os.replace(tmp, final)
        self._part += 1

    def _csv(self, table: pd.DataFrame) -> None:
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            header = os.fstat(self._fd).st_size == 0
        else:
            header = False
        # the batch commands' own CSV writer (Arrow kernels; numbers in their shortest round-trip form, as
        # `klv` and `locate` write them): pandas' to_csv took longer than the locating (6.6 of 16.5 s)
        import io

        from boresight.io.targets_csv import write_table

        text = io.StringIO()
        write_table(table, text, header)
        os.write(self._fd, text.getvalue().encode("utf-8"))
        os.fsync(self._fd)

    def _gpkg(self, table: pd.DataFrame) -> None:
        """One append (one transaction) to the ``located`` Point Z layer, EPSG:4979; the column types are
        fixed by the first flush (numbers stay numbers, the rest text)."""
        import numpy as np
        from pyogrio.raw import write
        import shapely

        num = lambda c: pd.to_numeric(table[c], errors="coerce").to_numpy(float)  # noqa: E731
        lat, lon, h = num("target_lat_deg"), num("target_lon_deg"), num("target_h_m")
        points = shapely.points(lon, lat, np.nan_to_num(h))
        points = np.where(np.isfinite(lat) & np.isfinite(lon), points, None)
        fields = [
            num(c)
            if self._numeric[c]
            else table[c].astype(object).where(table[c].notna(), "").astype(str).to_numpy(object)
            for c in self.columns
        ]
        write(
            str(self.path),
            shapely.to_wkb(points, output_dimension=3, flavor="iso"),
            fields,
            list(self.columns),
            layer="located",
            driver="GPKG",
            geometry_type="Point Z",
            crs="EPSG:4979",
            append=self.path.exists(),
        )

    def close(self) -> None:
        self.flush()
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _flush_table(pending) -> pd.DataFrame:
    """A flush's rows in the order they were appended, each stream's packets built together: its runs of
    consecutive packets one frame each (:func:`~boresight.live.locator.packet_tables`), its name in a first
    column ``stream``; the streams' rows then put back in the appended order.  (Several streams' packets
    arrive interleaved: built run by run as they stand, every packet was a frame of its own — a flush of 8
    streams' 120 packets took 0.5 s of a core.)"""
    from boresight.live.locator import packet_tables, row_count

    sizes = np.array([row_count(rows) for rows, _ in pending], dtype=np.int64)
    by_stream: dict = {}
    for k, (_, stream) in enumerate(pending):
        by_stream.setdefault(stream, []).append(k)
    parts, start, at, whole = [], np.empty(len(pending), dtype=np.int64), 0, True
    for stream, items in by_stream.items():
        part = packet_tables([pending[k][0] for k in items])
        if stream is not None:  # a copy: the packets' own frames stay as they are
            part = part.copy(deep=False)
            part.insert(0, "stream", stream)
        whole &= int(sizes[items].sum()) == len(part)
        start[items] = at + np.cumsum(sizes[items]) - sizes[items]
        at += len(part)
        parts.append(part)
    table = pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]
    # one stream: already in the appended order (and were a packet's rows miscounted: left stream by stream)
    if len(parts) == 1 or not whole:
        return table
    order = np.repeat(start - (np.cumsum(sizes) - sizes), sizes) + np.arange(int(sizes.sum()))
    return table.take(order).reset_index(drop=True)


class LogProcess:
    """A :class:`LiveLog` written by a process of its own: the same file, rows and durability (every ≤ 0.5 s
    flush waits until the child has written and fsync'ed them), but building the rows (pandas) and writing them
    run on the other core, off the interpreter that locates the packets — a flush of 15 packets' rows held
    that interpreter 27–41 ms, which is what ``--log`` added to the latency's tail (docs/live.md, "Speed").

    The child ignores SIGINT and SIGTERM (the service's own stop flushes and closes it: a terminal's Ctrl-C
    reaches the whole process group) and ends when its parent does (after a SIGKILL of the parent it holds
    what the last flush wrote).  A child that cannot write (a disk full) makes :meth:`flush` raise its error;
    its warnings are the parent's."""

    def __init__(self, path):
        import multiprocessing

        LiveLog(path)  # the path checked here, where the command can say so
        self.path = Path(path)
        self.rows = 0
        self.pending: list = []
        self._lock = threading.Lock()
        # spawn: a fork of a process with threads (numba's, the readers) is not safe
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_log_child, args=(str(path), child), name="boresight live log",
                                 daemon=True)  # fmt: skip
        self._proc.start()
        child.close()
        self._closed = False
        # a program that ends without close(): the pipe closed first (the child, which ignores SIGTERM, then
        # ends on its own) — before multiprocessing's own exit handler, which would wait for it
        import atexit

        self._at_exit = lambda: self._end(5.0)
        atexit.register(self._at_exit)

    def append(self, rows, stream: str | None = None) -> None:
        """As :meth:`LiveLog.append`: rows to log at the next flush."""
        if not isinstance(rows, pd.DataFrame) and rows.origin is not None:
            rows = _portable(rows)
        with self._lock:
            self.pending.append((rows, stream))

    def flush(self) -> None:
        """Send what was appended; return when the child has written it (durable), raising its error."""
        with self._lock:
            pending, self.pending = self.pending, []
        self._ask("flush", pending)

    def _ask(self, what: str, pending: list) -> None:
        import warnings

        from boresight.errors import BoresightWarning

        try:
            # a few packets a message: small pickles (a flush's packets in one, megabytes when a file is
            # replayed fast, grew both processes' heaps by steps)
            for at in range(0, len(pending), _PER_MESSAGE):
                self._conn.send(("add", pending[at : at + _PER_MESSAGE]))
            self._conn.send((what, []))
            kind, value, said = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise OSError(
                f"--log {self.path}: the log's process ended ({exc or 'no reply'})"
            ) from None
        for ours, text in said:
            warnings.warn(text, BoresightWarning if ours else UserWarning, stacklevel=3)
        if kind == "error":
            raise value
        self.rows = value

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            with self._lock:
                pending, self.pending = self.pending, []
            self._ask("close", pending)
        finally:
            import atexit

            atexit.unregister(self._at_exit)
            self._end(10.0)

    def _end(self, wait_s: float) -> None:
        self._conn.close()
        self._proc.join(wait_s)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)


#: the most packets a message to the log's process carries
_PER_MESSAGE = 8


#: how much nicer than the service the log's process runs
LOG_NICENESS = 10


def _portable(packet):
    """A located packet as its full rows are built from (what pickles cheaply): its origin and its located
    columns — the pose and KLV columns the events read are built again from the origin with the rest."""
    from boresight.live.locator import LocatedPacket

    columns = {name: packet.columns[name] for name in packet.origin.located}
    return LocatedPacket(columns, packet.arrived, origin=packet.origin)


def _log_child(path: str, conn) -> None:
    """The log's process: append, flush and answer until told to close or the parent ends."""
    import signal
    import warnings

    from boresight.errors import BoresightWarning

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # below the service and its locating process: a flush's rows are due within a second, a packet's events
    # within a frame (a flush's burst of building and writing, on a core they share, was the latency's tail)
    with contextlib.suppress(OSError, AttributeError):
        os.nice(LOG_NICENESS)
    log = LiveLog(path)
    while True:
        try:
            kind, pending = conn.recv()
        except (EOFError, OSError):  # the parent ended: what was flushed is on disk
            return
        for rows, stream in pending:
            log.append(rows, stream)
        if kind == "add":
            continue
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            try:
                log.close() if kind == "close" else log.flush()
                reply = ("ok", log.rows)
            except BaseException as exc:  # noqa: BLE001 - the parent raises it
                reply = ("error", exc)
        said = [(issubclass(w.category, BoresightWarning), str(w.message)) for w in said]
        try:
            conn.send((*reply, said))
        except Exception:  # noqa: BLE001 - an error that does not pickle: said as text
            conn.send(("error", OSError(str(reply[1])), said))
        if kind == "close":
            return
