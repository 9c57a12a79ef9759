"""``boresight live``: STANAG 4609 (MPEG-TS + MISB ST 0601 KLV) from the network as it flies → located targets
with their error → TAK (CoT) and a durable log.  The work is :mod:`boresight.live`'s and the pipeline's."""

from __future__ import annotations

import sys

import click

from boresight.cli._common import (
    atmosphere_from,
    fail_on_input_errors,
    refraction_options,
    surface_cli_options,
    surface_options,
)


@click.command("live")
@click.argument("sources", metavar="SOURCE...", nargs=-1, required=True)
@click.option("--sensor", "sensor_path", default=None, type=click.Path(exists=True, dir_okay=False),
              help="Sensor TOML; default: an az-el sensor from the stream's field of view and the video's size.")  # fmt: skip
@surface_cli_options("packet")
@refraction_options
@click.option("--cot", "cot_urls", multiple=True,
              help="CoT destination, repeatable: udp://HOST:PORT (SA mesh udp://239.2.3.1:6969), "
              "tcp://HOST:8087, tls://HOST:8089.")  # fmt: skip
@click.option("--cot-ttl", type=click.IntRange(0, 255), default=1, show_default=True,
              help="Multicast TTL of udp:// destinations.")  # fmt: skip
@click.option(
    "--cot-interface", default=None, help="Send multicast CoT from this interface address."
)
@click.option("--cot-protocol", type=click.Choice(["xml", "tak"]), default="xml", show_default=True,
              help="xml: CoT XML; tak: TAK Protocol v1 (protobuf: mesh framing on udp://, streaming on "
              "tcp:// and tls://; needs the [live] extra).")  # fmt: skip
@click.option("--cert", "tls_cert", default=None, help="tls://: client certificate (PEM).")
@click.option("--key", "tls_key", default=None, help="tls://: its private key (PEM).")
@click.option("--ca", "tls_ca", default=None, help="tls://: the CA that signed the server (PEM).")
@click.option("--p12", "tls_p12", default=None, help="tls://: certificate and key as PKCS#12.")
@click.option("--p12-password", default=None, envvar="BORESIGHT_P12_PASSWORD",
              help="The PKCS#12 password (or BORESIGHT_P12_PASSWORD).")  # fmt: skip
@click.option(
    "--log",
    "log_path",
    default=None,
    help="Append every located row to this .csv, .gpkg or .parquet (a dataset directory).",
)
@click.option("--name", "names", multiple=True,
              help="Callsign and uid prefix of the events [default: boresight]; with several SOURCEs one "
              "--name each, or one NAME for NAME-1, NAME-2, …")  # fmt: skip
@click.option("--stale-s", type=click.FloatRange(min=0.1), default=5.0, show_default=True,
              help="Events go stale this long after their packet's time.")  # fmt: skip
@click.option("--realtime", is_flag=True,
              help="Replay a file at the pace of its PTS (a raw .klv file: of its time stamps).")  # fmt: skip
@click.option("--track", "track", is_flag=True,
              help="Also run each stream's VMTI detections through a tracker (boresight track's defaults; "
              "pip install 'boresight[track]') and send its tracks: uid <name>-track-T0001, <track course "
              "speed> (docs/track.md).")  # fmt: skip
@click.option("--track-extra-sigma-m", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="With --track: white noise added to each detection, 1σ per axis, m.")  # fmt: skip
@click.option("--event-time", type=click.Choice(["packet", "now"]), default="packet", show_default=True,
              help="Stamp CoT events with the packet's time, or now (rehearsals, replays of old flights).")  # fmt: skip
@click.option(
    "--interface", default=None, help="udp://@GROUP:PORT: join on this interface address."
)
@click.option("--timeout-s", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Silence after which a network source is opened again.")  # fmt: skip
@click.option(
    "--hfov-deg", type=float, default=None, help="Horizontal FOV for packets without tag 16."
)
@click.option(
    "--width-px",
    type=click.IntRange(min=1),
    default=None,
    help="Image width (default: the video's).",
)
@click.option(
    "--height-px",
    type=click.IntRange(min=1),
    default=None,
    help="Image height (default: the video's).",
)
@click.option(
    "--klv-time", type=click.Choice(["misp", "posix"]), default=None, help="What tag 2 holds."
)
@click.option(
    "--accept-bad-checksum", is_flag=True, help="Keep packets whose checksum does not verify."
)
@click.option("--consistency-warn-pct", type=float, default=2.0, show_default=True,
              help="Warn when our frame centre is farther than this % of the slant range from the KLV's.")  # fmt: skip
@click.option("--status-every-s", type=float, default=10.0, show_default=True,
              help="Status line period on stderr when it is not a terminal.")  # fmt: skip
@click.option("--stream", "stream_index", type=int, default=None,
              help="The KLV stream to read (default: the first that holds ST 0601, as `klv` picks it).")  # fmt: skip
@click.option("--restream", "restream_urls", multiple=True,
              help="Send the stream on with its ST 0601 geolocation corrected (as `boresight remux` writes "
              "it): udp://HOST:PORT or a file; with several SOURCEs one each.")  # fmt: skip
@click.option("--locate-process", type=click.Choice(["auto", "on", "off"]), default="auto",
              show_default=True,
              help="Locate in a process of its own (the other core); auto: with several SOURCEs on a "
              "machine of 2 cores or more.")  # fmt: skip
def command(**o):
    """Locate a live STANAG 4609 stream as it arrives and send the points to TAK.

    SOURCE is udp://HOST:PORT, udp://@GROUP:PORT (multicast), tcp://HOST:PORT, rtp://…, a file — a video, or
    a raw .klv file as `klv` reads (--realtime replays it at its own pace) — or - (stdin).  Each KLV packet's frame centre, four corners and VMTI
    detections are located with CE90/LE90 as `klv` + `locate` would; CoT events (platform, SPI, footprint,
    targets) go to every --cot destination, the rows to --log.  Several SOURCEs: each read and located on
    its own (its own sensor from its own stream unless --sensor), under its own --name, the rows of all in one
    log with a first column `stream`.  SIGINT/SIGTERM: flush and exit 0.
    """
    from boresight.live.outputs import Destination, LogProcess
    from boresight.live.service import LiveService, Stream
    from boresight.live.source import Source

    with fail_on_input_errors():
        names = _names(o["names"], o["sources"])
        if o["sources"].count("-") > 1:
            raise click.UsageError("standard input (-) can be one SOURCE only")
        tls = {k: o[f"tls_{k}"] for k in ("cert", "key", "ca", "p12")} | {
            "password": o["p12_password"]
        }
        say = lambda text: click.echo(text, err=True)  # noqa: E731
        on_event = lambda kind, text: say(f"live: {kind}: {text}")  # noqa: E731
        dests = [Destination(u, ttl=o["cot_ttl"], interface=o["cot_interface"], tls=tls,
                             protocol=o["cot_protocol"], on_event=on_event) for u in o["cot_urls"]]  # fmt: skip
        # the log built and written by a process of its own, off the interpreter that locates (docs/live.md)
        log = LogProcess(o["log_path"]) if o["log_path"] else None
        streams, surface = [], surface_options(o)  # one surface (one DEM held) for every stream
        # one sensor, one atmosphere and one pool of jobs for every stream: streams of one camera share a job,
        # and their packets are located together (docs/live.md, "Several streams")
        shared = _shared(o)
        restreams = _restream_urls(o["restream_urls"], o["sources"])
        tees = []
        for url, name, out_url in zip(o["sources"], names, restreams):
            said = (
                (lambda kind, text, n=name: say(f"live: {n}: {kind}: {text}"))
                if len(names) > 1
                else on_event
            )
            source = Source(url, interface=o["interface"], timeout_s=o["timeout_s"],
                            realtime=o["realtime"], on_event=said, stream_index=o["stream_index"])  # fmt: skip
            if out_url is not None:
                wait = not source.network and not source.realtime
                source.tee = _restream(o, out_url, surface, shared, said, wait)
                tees.append(source.tee)
            streams.append(Stream(source, _locator(o, surface, shared), name))
        tty = sys.stderr.isatty()
        status = (lambda line: click.echo("\r" + line, err=True, nl=False)) if tty else say
        worker = None
        if _locate_process(o["locate_process"], len(streams)):
            from boresight.live.worker import LocateProcess

            worker = LocateProcess()
            worker.warm_up(streams[0].locator)  # in the child, while this process warms up its own
        track = None
        if o["track"]:
            from boresight.track import TrackOptions, stonesoup_or_fail

            stonesoup_or_fail()
            track = TrackOptions(extra_sigma_m=o["track_extra_sigma_m"])
        service = LiveService(streams=streams, destinations=[d.start() for d in dests], log=log,
                              stale_s=o["stale_s"], event_time=o["event_time"], status=status,
                              status_every_s=1.0 if tty else o["status_every_s"], say=say,
                              freeze_gc=True, locate_process=worker, track=track)  # fmt: skip
        from boresight.live.locator import warm_up

        # the kernels loaded before the sources open: the first packets do not wait for them
        warm_up(streams[0].locator)
        if worker is not None:
            worker.wait_warm()
        try:
            with _stopping(service):
                service.run()
        finally:
            for tee in tees:
                tee.close()
        say(("\n" if tty else "") + service.status_line())
        for tee in tees:
            say(f"live: {tee.summary()}")


def _restream_urls(given, sources) -> list:
    """One ``--restream`` destination (or None) a source."""
    if not given:
        return [None] * len(sources)
    if len(given) != len(sources):
        raise click.BadParameter(
            f"{len(given)} destinations for {len(sources)} sources: give one --restream a SOURCE",
            param_hint="--restream",
        )
    from boresight.live.restream import restream_target

    for url in given:
        restream_target(url)  # a scheme it cannot send to refused before anything opens
    return list(given)


def _restream(o, url, surface, shared, on_event, wait: bool):
    """The :class:`~boresight.live.restream.Restream` of one source: the live command's sensor (or the az-el
    sensor of the stream's field of view), surface and atmosphere."""
    from boresight.live.restream import Restream
    from boresight.pipeline.remux import PacketRewriter

    def make(width, height, units):
        sensor = shared["sensor"]
        if sensor is None:
            from boresight.klv.frames import sensor_for_klv
            from boresight.klv.st0601 import decode_stream

            hfov = o["hfov_deg"] or next(
                (p.values["sensor_hfov_deg"] for u in units for p in decode_stream(u)[0]
                 if p.values.get("sensor_hfov_deg")),
                None,
            )  # fmt: skip
            if hfov is None:
                return None
            sensor = sensor_for_klv(width, height, hfov)
        atm = shared["refraction"]
        return PacketRewriter(sensor, surface, atm if atm is not None else "none", width_px=width,
                              height_px=height, hfov_deg=o["hfov_deg"], klv_time=o["klv_time"])  # fmt: skip

    size = (o["width_px"], o["height_px"]) if o["width_px"] and o["height_px"] else None
    return Restream(url, make, size=size, on_event=on_event, wait_when_full=wait)


def _locate_process(choice: str, streams: int) -> bool:
    """Whether the packets are located by a process of their own (``--locate-process``)."""
    import os

    if choice != "auto":
        return choice == "on"
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )
    return streams > 1 and cores >= 2


def _names(given, sources) -> list[str]:
    """One event name a source: the given ones, one each; one NAME for NAME-1, NAME-2, …; else boresight."""
    if len(set(given)) < len(given):
        raise click.BadParameter(f"{', '.join(given)}: one name a stream (they are the events' uids)",
                                 param_hint="--name")  # fmt: skip
    if len(given) == len(sources):
        return list(given)
    if len(given) > 1:
        raise click.BadParameter(
            f"{len(given)} names for {len(sources)} sources: give one --name a SOURCE, or one for all",
            param_hint="--name",
        )
    base = given[0] if given else "boresight"
    return [base] if len(sources) == 1 else [f"{base}-{k + 1}" for k in range(len(sources))]


def _shared(o) -> dict:
    """What every stream's locator shares: the sensor file's model, the atmosphere, the jobs made of them."""
    from boresight.io import read_sensor

    return {
        "sensor": read_sensor(o["sensor_path"]) if o["sensor_path"] else None,
        "refraction": atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        ),
        "jobs": {},
    }


def _locator(o, surface, shared: dict):
    from boresight.live.locator import PacketLocator

    return PacketLocator(
        surface,
        sensor=shared["sensor"],
        refraction=shared["refraction"],
        width_px=o["width_px"],
        height_px=o["height_px"],
        hfov_deg=o["hfov_deg"],
        klv_time=o["klv_time"],
        accept_bad_checksum=o["accept_bad_checksum"],
        warn_pct=o["consistency_warn_pct"],
        jobs=shared["jobs"],
    )


class _stopping:
    """SIGINT and SIGTERM stop the service cleanly (it drains, flushes and returns: exit 0).  The handler only
    asks (:meth:`LiveService.request_stop` takes no lock)."""

    def __init__(self, service):
        self.service = service

    def __enter__(self):
        import signal
        import threading

        self.saved = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.saved[sig] = signal.signal(sig, lambda *_: self.service.request_stop())
        return self

    def __exit__(self, *exc):
        import signal

        for sig, handler in self.saved.items():
            signal.signal(sig, handler)
        return False
