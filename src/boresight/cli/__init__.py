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


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A library warning is one ``warning: …`` line on stderr, without the source line."""
    click.echo(f"warning: {message}", err=True)


def _quiet_numerics(ctx: click.Context) -> None:
    """Per-ray results carry statuses (never a silent NaN), so numpy's floating-point RuntimeWarnings from rays
    that miss are noise on a command line: off for the command's run.  BoresightWarnings are printed as
    ``warning:`` lines."""
    ctx.with_resource(np.errstate(all="ignore"))
    ctx.with_resource(warnings.catch_warnings())
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    warnings.filterwarnings("always", category=BoresightWarning)
    warnings.showwarning = _show_warning
