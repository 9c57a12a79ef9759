"""The ``boresight`` command line: one module per subcommand (the only layer that imports click).

Exit codes: 0 all rows processed; 1 some rows were malformed (each printed as
``ERROR: row N: field=value: expected`` on stderr; the other rows are still
written); 2 the command could not run (bad option, unreadable or malformed
file, missing column).
"""

from __future__ import annotations

import warnings

import click
import numpy as np

from boresight import __version__
from boresight.errors import BoresightWarning

#: subcommand → module (imported when the command is used: `boresight klv` does not load the estimator)
COMMANDS = {
    "locate": "locate",
    "project": "project",
    "demo": "demo",
    "calibrate": "calibrate",
    "simulate": "simulate",
    "geoid": "geoid",
    "klv": "klv",
    "evaluate": "evaluate",
    "frame": "frame",
    "footprints": "footprints",
    "report": "report",
    "ortho": "ortho",
    "triangulate": "triangulate",
    "sample": "sample",
    "live": "live",
    "view": "view",
    "remux": "remux",
    "render": "render",
    "register": "register",
    "track": "track",
}

#: each subcommand's first help paragraph, for the listing of `boresight --help` without importing the
#: subcommands (tests/test_cli.py keeps it equal to theirs)
SUMMARIES = {
    "locate": "Locate each row's pixel on the ground.",
    "project": "Project ground points into the frames' images.",
    "demo": "Simulate a long-range oblique flight over mountains, calibrate from GCPs, locate, print the accuracy table.",
    "calibrate": "Estimate installation errors from images of ground control points.",
    "simulate": "Run a reference scenario of docs/model.md §11.",
    "geoid": "Print the geoid undulation N in metres at LAT_DEG LON_DEG (h = H + N).",
    "klv": "Decode MISB ST 0601 KLV into frames: a raw KLV stream, or the KLV data stream of a video.",
    "evaluate": "Locate every check point's pixel and compare with its known coordinates.",
    "frame": "Write one decoded frame of VIDEO_PATH as PNG.",
    "footprints": "Platform track, frame-centre track, frame footprints and located targets of FRAMES_PATH.",
    "report": "Write one self-contained HTML map: switchable layers with a legend, every feature's row on click.",
    "ortho": "Orthorectify frames: every output pixel's ground point → the exact inverse model → the image.",
    "triangulate": "Intersect the looks of each target in space: no DEM needed.",
    "sample": "Write the sample data the README's Quick start uses into DIRECTORY (default ./sample), offline.",
    "live": "Locate a live STANAG 4609 stream as it arrives and send the points to TAK.",
    "view": "Open the analyst's workbench: scrub the video, click a pixel, see the point and its error on the map.",
    "remux": "Write VIDEO_PATH again with its ST 0601 geolocation recomputed by this sensor on this surface.",
    "render": "Render each frame's view of a reference orthoimage draped over a DEM, through the full sensor model.",
    "register": "Register frames against a reference orthoimage and DEM: pseudo-GCPs for `calibrate`, without GCPs.",
    "track": "Turn detections into tracks: where each vehicle is, how fast and where it is going, with one id.",
}


class _LazyGroup(click.Group):
    """A click group whose subcommands live in ``boresight.cli.<module>`` and load on first use."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        import importlib

        return importlib.import_module(f"boresight.cli.{COMMANDS[name]}").command

    def resolve_command(self, ctx, args):
        """The subcommand, and — on a first run — the helper that compiles its kernels on a second core
        (:mod:`boresight._compile_ahead`)."""
        name, cmd, rest = super().resolve_command(ctx, args)
        help_asked = "--help" in rest or "-h" in rest
        if cmd is not None and name is not None and not ctx.resilient_parsing and not help_asked:
            from boresight._compile_ahead import start
            from boresight._kernel_cache import command_line

            command_line()
            start(name, rest)
        return name, cmd, rest

    def format_commands(self, ctx, formatter):
        """The command list from :data:`SUMMARIES`, truncated as click truncates a command's own help."""
        from click.utils import make_default_short_help

        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(len(n) for n in names)
        rows = [(n, make_default_short_help(SUMMARIES[n], limit)) for n in names]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(
    cls=_LazyGroup,
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)
@click.version_option(__version__, prog_name="boresight")
@click.pass_context
def main(ctx: click.Context) -> None:
    """Geolocation for long-range, high-obliquity airborne cameras.

    Pixel → ground and ground → pixel with the full installation-error model
    (principal point, lever arm, boresight, attitude bias, gimbal axes).
    Angles in degrees, lengths in metres, heights above the WGS-84 ellipsoid.
    """
    _quiet_numerics(ctx)
    _terminate_cleanly(ctx)


def _terminate_cleanly(ctx: click.Context) -> None:
    """SIGTERM ends a command as Ctrl-C does — through its ``finally`` blocks: a partial output removed, a staged
    upload removed and its multipart upload aborted (the default action kills the process on the spot, leaving
    them).  Restored when the command ends; ``live`` and ``view`` install their own (a clean stop)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return

    def stop(signum, frame):
        raise SystemExit(128 + signal.SIGTERM)

    signal.signal(signal.SIGTERM, stop)
    ctx.call_on_close(lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A library warning is one ``warning: …`` line on stderr, without the source line (URLs without their
    credentials: :func:`~boresight.io.remote.redact_text`)."""
    from boresight.io.remote import redact_text

    click.echo(f"warning: {redact_text(message)}", err=True)


def _quiet_numerics(ctx: click.Context) -> None:
    """Per-ray results carry statuses (never a silent NaN), so numpy's floating-point RuntimeWarnings from rays
    that miss are noise on a command line: off for the command's run.  BoresightWarnings are printed as
    ``warning:`` lines."""
    ctx.with_resource(np.errstate(all="ignore"))
    ctx.with_resource(warnings.catch_warnings())
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    warnings.filterwarnings("always", category=BoresightWarning)
    warnings.showwarning = _show_warning
