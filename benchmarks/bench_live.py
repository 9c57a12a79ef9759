"""Benchmark: `boresight live` latency — from the last datagram of a KLV packet on the wire to its CoT SPI event
received — at 30 Hz with 20 VMTI targets a packet, located on a DEM (first hit, refraction, CE90/LE90).

The stream is synthetic: the sample kit's flight (its DEM and ST 0601 geometry, `boresight sample`) resampled
to 30 packets/s, each with a nested ST 0903 set of 20 detections, muxed with a 30 fps video into MPEG-TS and
sent over loopback UDP (7 × 188-byte datagrams, paced uniformly over the stream's duration); the video 2 Mbit/s of
noise by default (--video-kbps; 0: a flat grey frame, whose few bytes let one packet in five share a datagram
with the one before).  Everything goes to 127.0.0.1 only.  Goal (issue 24): p95 ≤ 20 ms, p99 ≤ 33 ms (one frame).

With --streams N, N such streams at once (N senders, each a frame's N-th later than the one before, to N
ports), one `boresight live` reading them all: how many streams one process holds (goal ≥ 8).

With --per-call, instead: one packet's locating call (`locate_columns` on its 25 rows — centre, corners, 20
targets — in the process, as the locating process runs it), ms a call, best and median of 10 rounds of 50
packets, and its Python function calls (cProfile): the per-call cost that a packet pays.

With --rss-minutes M, also: M minutes of that stream replayed as fast as it is located (a file, not paced), the
process's RSS sampled every second — is it flat?

Run:  python benchmarks/bench_live.py [--seconds 20] [--video-kbps 2000] [--streams N] [--rss-minutes 5] [--keep DIR]
      python benchmarks/bench_live.py --per-call
"""

from __future__ import annotations

import argparse
from pathlib import Path
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pandas as pd

RATE_HZ = 30.0
#: Linux's SO_TIMESTAMPNS (not in Python's socket module)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
N_TARGETS = 20
WIDTH, HEIGHT = 640, 360


def make_stream(d: Path, seconds: float, video_kbps: float = 0.0) -> tuple[Path, list[str]]:
    """(TS path, every KLV packet's UTC as the CoT ``time`` attribute writes it, in order); *video_kbps* 0: a
    flat grey video (a few hundred bytes a frame), else noise at about that rate."""
    import av

    from boresight.klv.st0601 import decode_stream, encode_packet
    from boresight.klv.st0903 import encode_vmti
    from boresight.simulate.sample import write_sample

    write_sample(d)
    base, _ = decode_stream((d / "flight.klv").read_bytes())
    t_base = np.array([p.values["precision_time_us"] for p in base], float)
    keys = [k for k, v in base[0].values.items() if isinstance(v, float)]
    n = int(seconds * RATE_HZ)
    span = t_base[-1] - t_base[0]
    rng = np.random.default_rng(1)
    packets = []
    for k in range(n):
        t = t_base[0] + (k / RATE_HZ * 1e6) % span  # the 10 s flight looped
        values = {key: float(np.interp(t, t_base, [p.values[key] for p in base])) for key in keys}
        values["sensor_rel_az_deg"] %= 360.0
        values["platform_heading_deg"] %= 360.0
        stamp = int(t_base[0] + k / RATE_HZ * 1e6)
        values.update(precision_time_us=stamp, leap_seconds=base[0].values.get("leap_seconds", 37),
                      uas_ls_version=base[0].values.get("uas_ls_version", 17))  # fmt: skip
        dets = [(j + 1, int(rng.integers(40, WIDTH - 40)), int(rng.integers(30, HEIGHT - 30)), None, 90)
                for j in range(N_TARGETS)]  # fmt: skip
        packets.append(
            encode_packet(values, vmti=encode_vmti(dets, WIDTH, HEIGHT, precision_time_us=stamp))
        )
    from boresight.klv.frames import packet_poses

    decoded = [decode_stream(p)[0][0] for p in packets]
    utc = pd.to_datetime(
        packet_poses(decoded, time_scale="misp")["time"], utc=True, format="ISO8601"
    )
    stamps = list(utc.dt.strftime("%Y-%m-%dT%H:%M:%S.%f").str[:-3] + "Z")
    path = d / "live30.ts"
    with av.open(str(path), "w", format="mpegts") as out:
        vs = out.add_stream("mpeg2video", rate=int(RATE_HZ))
        vs.width, vs.height, vs.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        if (
            video_kbps
        ):  # a video of that rate: each frame noise, so the encoder spends its whole budget
            vs.bit_rate = int(video_kbps * 1000)
            vs.codec_context.options = {"maxrate": f"{video_kbps}k", "bufsize": f"{video_kbps}k"}
        ds = out.add_data_stream(codec_name="klv")
        frame = av.VideoFrame(WIDTH, HEIGHT, "yuv420p")
        for plane in frame.planes:
            plane.update(bytes(plane.buffer_size))
        noise = [rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8) for _ in range(8)]
        from fractions import Fraction

        for k, data in enumerate(packets):
            if video_kbps:
                frame = av.VideoFrame.from_ndarray(noise[k % len(noise)], format="rgb24").reformat(
                    format="yuv420p"
                )
            frame.pts = k
            frame.time_base = Fraction(1, int(RATE_HZ))
            for pkt in vs.encode(frame):
                out.mux(pkt)
            pkt = av.Packet(data)
            pkt.stream = ds
            pkt.time_base = Fraction(1, 90_000)
            pkt.pts = pkt.dts = int(round(k / RATE_HZ * 90_000))
            out.mux(pkt)
        for pkt in vs.encode(None):
            out.mux(pkt)
    return path, stamps


def klv_pes_ends(ts: bytes) -> list[int]:
    """The index of the 188-byte TS packet that ends each KLV PES (in order): the last TS packet of the KLV
    PID before its next payload-unit start."""
    n = len(ts) // 188
    pmt_pids, klv_pid = set(), None
    for i in range(n):  # PAT → PMT → the stream of type 0x15 (metadata in PES)
        p = ts[i * 188 : (i + 1) * 188]
        pid = ((p[1] & 0x1F) << 8) | p[2]
        if pid == 0 and p[1] & 0x40:
            sec = p[5:]
            pmt_pids = {
                ((sec[8 + 4 * j + 2] & 0x1F) << 8) | sec[8 + 4 * j + 3]
                for j in range(((((sec[1] & 0x0F) << 8) | sec[2]) - 9) // 4)
            }
        elif pid in pmt_pids and p[1] & 0x40:
            sec = p[5:]
            length = ((sec[1] & 0x0F) << 8) | sec[2]
            info = ((sec[10] & 0x0F) << 8) | sec[11]
            j = 12 + info
            while j < 3 + length - 4:
                st, epid = sec[j], ((sec[j + 1] & 0x1F) << 8) | sec[j + 2]
                if st in (0x15, 0x06):
                    klv_pid = epid
                j += 5 + (((sec[j + 3] & 0x0F) << 8) | sec[j + 4])
            if klv_pid is not None:
                break
    starts = [i for i in range(n) if (((ts[i * 188 + 1] & 0x1F) << 8) | ts[i * 188 + 2]) == klv_pid
              and ts[i * 188 + 1] & 0x40]  # fmt: skip
    ends = []
    for a, b in zip(starts, starts[1:] + [n]):
        last = a
        for i in range(a, b):
            if (((ts[i * 188 + 1] & 0x1F) << 8) | ts[i * 188 + 2]) == klv_pid:
                last = i
        ends.append(last)
    return ends


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--keep", type=Path, default=None)
    ap.add_argument("--rss-minutes", type=float, default=0.0)
    ap.add_argument(
        "--log", action="store_true", help="with --log live.csv (the contract command's log)"
    )
    ap.add_argument("--video-kbps", type=float, default=2000.0,
                    help="the video's rate (noise frames; 0: a flat grey frame, the runs before 2026-12-17's last "
                    "session: a few hundred bytes a frame, so the KLV packets were most of the bytes and one "
                    "in five arrived in the same datagram as the one before)")  # fmt: skip
    ap.add_argument("--streams", type=int, default=1,
                    help="this many senders at once, to as many ports, one `boresight live` reading them all")  # fmt: skip
    ap.add_argument("--locate-process", choices=["auto", "on", "off"], default="auto",
                    help="`boresight live --locate-process` (auto: on with several streams)")  # fmt: skip
    ap.add_argument("--one-sender", action=argparse.BooleanOptionalAction, default=True,
                    help="all streams' datagrams from one paced thread (the default since 2026-12-18); "
                    "--no-one-sender: a thread a stream, as the runs before")  # fmt: skip
    ap.add_argument("--per-call", action="store_true",
                    help="time one packet's locating call in the process instead (no network)")  # fmt: skip
    a = ap.parse_args()
    if a.per_call:
        per_call(a.keep)
        return
    if a.rss_minutes:
        rss(a.rss_minutes, a.keep)
        return
    d = a.keep or Path(tempfile.mkdtemp(prefix="bench_live_"))
    d.mkdir(parents=True, exist_ok=True)
    ts_path, stamps = make_stream(d, a.seconds, a.video_kbps)
    ts = ts_path.read_bytes()
    ends = klv_pes_ends(ts)
    assert len(ends) == len(stamps), (len(ends), len(stamps))
    per = 7
    chunks = [ts[i : i + per * 188] for i in range(0, len(ts), per * 188)]
    end_datagram = [e // per for e in ends]
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    ports = []
    for _ in range(a.streams):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            ports.append(probe.getsockname()[1])
    names = ["bench"] if a.streams == 1 else [f"bench-{k + 1}" for k in range(a.streams)]
    # (stream name, packet time stamp) → arrival of its SPI / of its last event, events counted
    received: dict[tuple, float] = {}
    last: dict[tuple, float] = {}
    count: dict[tuple, int] = {}
    stop = False

    # the kernel's arrival time of each datagram (SO_TIMESTAMPNS, CLOCK_REALTIME): no GIL or scheduling delay
    # of this process in the figure
    rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)

    prefixes = {n.encode() + b"-": n for n in names}

    def stream_of(uid: bytes) -> str:
        """The stream an event's uid belongs to (``bench-K-…``)."""
        head = uid[: uid.index(b"-", uid.index(b"-") + 1) + 1]
        return prefixes[head]

    def receive():
        while not stop:
            try:
                data, anc, _, _ = rx.recvmsg(65536, 256)
            except TimeoutError:
                continue
            t = time.time()
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, ns = struct.unpack("qq", raw[:16])
                    t = sec + ns * 1e-9
            # the uid's stream and the time stamp by slicing (no regex, no decode: this process shares the
            # two cores with the service, and 8 streams send it 5 500 events/s)
            u = data.index(b'uid="') + 5
            uid = data[u : data.index(b'"', u)]
            t0 = data.index(b'time="') + 6
            stamp = data[t0 : data.index(b'"', t0)].decode()
            key = (stream_of(uid) if a.streams > 1 else "bench", stamp)
            if b'type="b-m-p-s-p-i"' in data:
                received.setdefault(key, t)
            last[key] = t  # every event of a packet carries its time stamp: the packet's last one
            count[key] = count.get(key, 0) + 1

    threading.Thread(target=receive, daemon=True).start()
    live = subprocess.Popen(
        [sys.executable, "-m", "boresight", "live", *(f"udp://127.0.0.1:{p}" for p in ports), "--dem",
         str(d / "dem.tif"), "--dem-datum", "egm96", "--cot", f"udp://127.0.0.1:{rx.getsockname()[1]}",
         "--name", "bench", "--status-every-s", "5",
         *(["--locate-process", a.locate_process] if a.locate_process != "auto" else []),
         *(["--log", str(d / "live.csv")] if a.log else [])],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(live.stderr), daemon=True).start()
    while not any("listening" in x for x in lines):
        time.sleep(0.05)
    time.sleep(0.5)
    sent_at = np.zeros((a.streams, len(chunks)))
    duration = len(stamps) / RATE_HZ

    def sender_each(j):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            t0 = (
                time.perf_counter() + j / RATE_HZ / a.streams
            )  # the streams' packets spread over a frame
            for k, c in enumerate(chunks):
                ahead = t0 + k * duration / len(chunks) - time.perf_counter()
                if ahead > 0:
                    time.sleep(
                        ahead
                    )  # paced by sleeping: a busy loop would take a core from the service
                tx.sendto(c, ("127.0.0.1", ports[j]))
                sent_at[j, k] = time.time()

    def sender():
        """Every stream's datagrams from one thread, in time order: stream j's k-th at t0 + j/(30·N) s + k·dt,
        paced by sleeping (a busy loop would take a core from the service).  One thread, not one a stream: with
        eight threads each waking ~850 times a second this process took 34–35 % of a core from the service it
        measures, with one 23–27 % (2026-12-18, 8 streams; its receiver included).  The time each datagram was
        sent is taken just before its ``sendto``: a latency is never shortened by this process waiting for its
        own lock after the send."""
        dt = duration / len(chunks)
        when = np.array([[j / RATE_HZ / a.streams + k * dt for k in range(len(chunks))]
                         for j in range(a.streams)]).ravel()  # fmt: skip
        order = np.argsort(when, kind="stable")
        streams, ks = np.divmod(order, len(chunks))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            t0 = time.perf_counter()
            clock = time.time
            for at, j, k in zip(when[order].tolist(), streams.tolist(), ks.tolist()):
                ahead = t0 + at - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)
                sent_at[j, k] = clock()
                tx.sendto(chunks[k], ("127.0.0.1", ports[j]))

    if a.one_sender:
        senders = [threading.Thread(target=sender)]
    else:
        senders = [threading.Thread(target=sender_each, args=(j,)) for j in range(a.streams)]
    for t in senders:
        t.start()
    for t in senders:
        t.join()
    time.sleep(2.0)
    live.send_signal(2)
    live.wait(30)
    stop = True

    warmup = int(RATE_HZ * 2)  # the first 2 s: the demuxer's probe and the kernels' first call
    spi, every, first = [], [], []
    for j, name in enumerate(names):
        keys = [(name, s) for s in stamps]
        lat = [
            (k, received[x] - sent_at[j, end_datagram[k]])
            for k, x in enumerate(keys)
            if x in received
        ]
        spi += [x for k, x in lat if k >= warmup]
        first += [x for k, x in lat if k < warmup]
        every += [
            last[x] - sent_at[j, end_datagram[k]]
            for k, x in enumerate(keys)
            if x in last and k >= warmup
        ]
    total = a.streams * len(stamps)
    p = np.percentile(np.array(spi) * 1e3, [50, 95, 99])
    print(f"{a.streams} stream(s): {a.seconds:g} s at {RATE_HZ:g} Hz each, {N_TARGETS} VMTI targets a packet, "
          f"DEM first hit, refraction, CE90/LE90; {len(chunks)} datagrams a stream "
          f"(video {a.video_kbps:g} kbit/s; {np.mean(np.diff(end_datagram) == 0):.0%} of the KLV packets end in "
          "the datagram that ends the one before)")  # fmt: skip
    print(f"SPI events received: {sum(1 for x in received)}/{total}")
    print(f"latency last datagram → CoT received (after the first 2 s): p50 {p[0]:.1f} ms, p95 {p[1]:.1f} ms, "
          f"p99 {p[2]:.1f} ms (goal p95 ≤ 20, p99 ≤ 33)")  # fmt: skip
    q = np.percentile(np.array(every) * 1e3, [50, 95, 99])
    complete = sum(1 for x in count.values() if x == 3 + N_TARGETS)
    print(f"latency to a packet's last event (platform, SPI, footprint, {N_TARGETS} VMTI targets; "
          f"{complete}/{total} packets complete): p50 {q[0]:.1f} ms, p95 {q[1]:.1f} ms, p99 {q[2]:.1f} ms")  # fmt: skip
    print(f"first 2 s: max {max(first) * 1e3:.0f} ms")
    print("".join(lines[-1:]).strip())


def rss(minutes: float, keep: Path | None) -> None:
    """RSS of `boresight live FILE --dem … --log …` over *minutes* of the 30 Hz stream, sampled every second."""
    d = keep or Path(tempfile.mkdtemp(prefix="bench_live_rss_"))
    d.mkdir(parents=True, exist_ok=True)
    ts_path, stamps = make_stream(d, minutes * 60.0)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "boresight", "live", str(ts_path), "--dem", str(d / "dem.tif"), "--dem-datum",
         "egm96", "--log", str(d / "rss.csv")],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    samples, child_mib = [], []
    while proc.poll() is None:
        try:  # the command's RSS and its children's (the log's process)
            kids = [int(x) for t in Path(f"/proc/{proc.pid}/task").iterdir()
                    for x in (t / "children").read_text().split()]  # fmt: skip
            own, *theirs = [_rss_mib(pid) for pid in (proc.pid, *kids)]
            samples.append((time.perf_counter() - t0, own + sum(theirs)))
            child_mib.append(sum(theirs))
        except (OSError, StopIteration):
            pass
        time.sleep(1.0)
    err = proc.stderr.read()
    took = time.perf_counter() - t0
    mib = np.array([m for _, m in samples])
    k = max(1, len(mib) // 10)
    print(f"{len(stamps)} packets ({minutes:g} min at 30 Hz, 20 VMTI targets each) located in {took:.0f} s "
          f"({len(stamps) / took:.0f} packets/s)")  # fmt: skip
    print(f"RSS (the command and its log's process): after the first 10 % {np.median(mib[k : 2 * k]):.0f} MiB, "
          f"last 10 % {np.median(mib[-k:]):.0f} MiB, peak {mib.max():.0f} MiB over {len(mib)} samples "
          f"(of which the log's process: last 10 % {np.median(child_mib[-k:]):.0f} MiB)")  # fmt: skip
    tenths = [np.median(x[j * k : (j + 1) * k]) for j in range(10) for x in (mib,)]
    kids = [np.median(np.array(child_mib)[j * k : (j + 1) * k]) for j in range(10)]
    print("RSS by tenth of the run (MiB): " + ", ".join(f"{a:.0f}" for a in tenths)
          + "; the log's process: " + ", ".join(f"{b:.0f}" for b in kids))  # fmt: skip
    print(err.strip().splitlines()[-1])


def per_call(keep: Path | None) -> None:
    """ms a call of ``locate_columns`` on one packet's rows, as the locating process runs it."""
    import cProfile
    import pstats
    import warnings

    from boresight.klv.st0601 import decode_stream, encode_packet
    from boresight.klv.st0903 import encode_vmti
    from boresight.live.locator import PacketLocator
    from boresight.pipeline.locate import locate_columns
    from boresight.pipeline.surface import surface_from
    from boresight.refraction import Atmosphere
    from boresight.simulate.sample import write_sample

    d = keep or Path(tempfile.mkdtemp(prefix="bench_live_call_"))
    d.mkdir(parents=True, exist_ok=True)
    write_sample(d)
    base, _ = decode_stream((d / "flight.klv").read_bytes())
    rng = np.random.default_rng(1)
    packets = []
    for k in range(50):
        values = dict(base[k % len(base)].values)
        dets = [(j + 1, int(rng.integers(40, WIDTH - 40)), int(rng.integers(30, HEIGHT - 30)), None, 90)
                for j in range(N_TARGETS)]  # fmt: skip
        vmti = encode_vmti(dets, WIDTH, HEIGHT, precision_time_us=values["precision_time_us"])
        packets.append(encode_packet(values, vmti=vmti))
    surface = surface_from([str(d / "dem.tif")], height_m=None, height_column=None, dem_datum="egm96",
                           dem_memory_mb=2048, height_sigma_m=None)  # fmt: skip
    locator = PacketLocator(surface, refraction=Atmosphere(1013.25, 288.15), width_px=WIDTH,
                            height_px=HEIGHT, hfov_deg=None, klv_time="misp", jobs={})  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prepared = [locator.prepare([(p, None, 0.0)]) for p in packets]
        job = prepared[0].job

        def one_round():
            for p in prepared:
                locate_columns(job, p.table)

        one_round()  # the kernels loaded (or compiled) outside the timing
        took = []
        for _ in range(10):
            t0 = time.perf_counter()
            one_round()
            took.append((time.perf_counter() - t0) / len(prepared) * 1e3)
        prof = cProfile.Profile()
        prof.enable()
        one_round()
        prof.disable()
    calls = pstats.Stats(prof).total_calls // len(prepared)
    print(f"one packet's locating call ({len(prepared[0].table)} rows; DEM, refraction, CE90/LE90): "
          f"best {min(took):.2f} ms, median {np.median(took):.2f} ms; {calls} Python calls a call")  # fmt: skip


def _rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        return next(int(x.split()[1]) for x in f if x.startswith("VmRSS")) / 1024


if __name__ == "__main__":
    main()
