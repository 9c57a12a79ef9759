"""``boresight view``: the analyst's workbench, a local web page over a video, KLV or frames table.  The work is
:mod:`boresight.view`'s (the workbench and its server) and the pipeline's."""

from __future__ import annotations

import click

from boresight.cli._common import (
    InputPath,
    atmosphere_from,
    fail_on_input_errors,
    refraction_options,
    surface_cli_options,
    surface_options,
)


@click.command("view")
@click.argument("source", type=InputPath())
@click.option("--sensor", "sensor_path", default=None, type=click.Path(exists=True, dir_okay=False),
              help="Sensor TOML; default for KLV: an az-el sensor from its field of view and the video's size.")  # fmt: skip
@surface_cli_options("row")
@refraction_options
@click.option("--stills", default=None,
              help="A raw KLV file or a frames table: a directory or glob of images, one per row in order.")  # fmt: skip
@click.option("--trajectory", "trajectory_path", default=None, type=click.Path(exists=True, dir_okay=False),
              help="POS trajectory CSV for the GCP mode (free parameter time_offset).")  # fmt: skip
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on; any other than 127.0.0.1 is said, and the token stays mandatory.")  # fmt: skip
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True,
              help="Port; 0 picks a free one.")  # fmt: skip
@click.option("--token", default=None, envvar="BORESIGHT_VIEW_TOKEN",
              help="The access token (default: a random one; or BORESIGHT_VIEW_TOKEN).")  # fmt: skip
@click.option("--tiles", default=None,
              help="An XYZ tile URL for the map's background, e.g. https://tile.example/{z}/{x}/{y}.png.")  # fmt: skip
@click.option("--cache-mb", type=click.FloatRange(min=1.0), default=256.0, show_default=True,
              help="Memory for decoded frames (stepping inside a group of pictures decodes nothing while "
              "it holds them).")  # fmt: skip
@click.option("--reference", "reference_path", default=None, type=click.Path(dir_okay=False),
              help="A reference orthoimage (any raster, any CRS): the GCP panel's 'register this frame' matches "
              "the frame to it over --dem (docs/register.md).")  # fmt: skip
@click.option(
    "--reference-band",
    default="1",
    show_default=True,
    help="The reference's band (number or name).",
)
@click.option("--reference-ce90-m", type=click.FloatRange(min=0), default=None,
              help="With --reference: its stated horizontal accuracy (CE90, m); required with it.")  # fmt: skip
@click.option("--no-browser", is_flag=True, help="Do not open a browser.")
def command(**o):
    """Open the analyst's workbench: scrub the video, click a pixel, see the point and its error on the map.

    SOURCE is a video (any container `klv` reads), a raw KLV file (with --stills) or a frames table (CSV or
    Parquet; images from its 'image' column or --stills).  The first line on stdout is the page's URL with
    its token.  Click the frame: the located point with CE90/LE90 (the numbers of `locate --uncertainty`);
    click the map: where it falls in the frame; pick GCPs and calibrate.  Ctrl-C stops it.
    """
    import socket
    import sys

    from boresight.io import read_sensor
    from boresight.view.server import make_app, new_token
    from boresight.view.workbench import Workbench

    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise click.UsageError(
            f"boresight view needs the [view] extra: pip install 'boresight[view]' ({exc.name} is missing)"
        ) from None
    with fail_on_input_errors():
        if o["token"] is not None and len(o["token"]) < 16:
            raise click.BadParameter("at least 16 characters", param_hint="--token")
        token = o["token"] or new_token()
        reference = None
        if o["reference_path"] is not None:
            from boresight.register import read_reference

            if o["reference_ce90_m"] is None:
                raise click.BadParameter("give the reference's CE90 (m) with --reference",
                                         param_hint="--reference-ce90-m")  # fmt: skip
            reference = read_reference(o["reference_path"], ce90_m=o["reference_ce90_m"])
            reference = _one_band(reference, o["reference_band"])
        wb = Workbench(
            o["source"],
            surface_options(o),
            sensor=read_sensor(o["sensor_path"]) if o["sensor_path"] else None,
            refraction=atmosphere_from(
                o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
            ),
            stills=o["stills"],
            trajectory=o["trajectory_path"],
            cache_mb=o["cache_mb"],
            reference=reference,
        )
        host = o["host"]
        app = make_app(wb, token, hosts=_names_of(host), tiles=o["tiles"])
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, o["port"]))
        except OSError as exc:
            raise click.BadParameter(f"cannot listen on {host}:{o['port']} ({exc.strerror})",
                                     param_hint="--port") from None  # fmt: skip
        port = sock.getsockname()[1]
        sock.listen(128)  # connections wait in the backlog from the moment the URL is printed
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{port}/?token={token}"
    click.echo(url)
    sys.stdout.flush()
    if host != "127.0.0.1":
        click.echo(
            f"warning: listening on {host}, reachable from other machines; anyone with the URL "
            "(its token) can use it",
            err=True,
        )
    if not o["no_browser"]:
        import webbrowser

        webbrowser.open(url)
    _serve(app, sock)
    wb.close()


def _one_band(reference, band):
    """The reference with only *band* (the workbench registers against one)."""
    from boresight.register import reference_from_array

    k = reference.band_index(band)
    return reference_from_array(reference.data[k], reference.transform, reference.crs,
                                [reference.band_names[k]], reference.ce90_m, reference.name)  # fmt: skip


def _names_of(host: str) -> tuple:
    """The Host-header names a server on *host* answers to besides localhost: *host* itself; on all interfaces
    (0.0.0.0, ::) this machine's name and addresses too (the token still guards every request)."""
    import socket

    if host == "127.0.0.1":
        return ()
    names = {host}
    if host in ("0.0.0.0", "::"):
        name = socket.gethostname()
        names |= {name, socket.getfqdn()}
        try:
            names |= {a[4][0] for a in socket.getaddrinfo(name, None)}
        except OSError:
            pass
    return tuple(sorted(names))


def _serve(app, sock) -> None:
    """Serve until SIGINT/SIGTERM, then return (exit 0; uvicorn itself would re-raise the signal)."""
    import contextlib
    import signal
    import threading

    import uvicorn

    class Server(uvicorn.Server):
        @contextlib.contextmanager
        def capture_signals(self):
            saved = {}
            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    saved[sig] = signal.signal(sig, self.handle_exit)
            try:
                yield
            finally:
                for sig, handler in saved.items():
                    signal.signal(sig, handler)

    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                            limit_concurrency=64, timeout_keep_alive=30, server_header=False)  # fmt: skip
    Server(config).run(sockets=[sock])
