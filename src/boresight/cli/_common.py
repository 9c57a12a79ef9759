"""Helpers shared by the subcommands: file-level errors, row-error reporting, output streams."""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Iterable

import click

from boresight.errors import BoresightError

__all__ = ["EXIT_ROW_ERRORS", "EXIT_FAILURE", "fail_on_input_errors", "report_row_errors", "output_stream", "input_source"]

EXIT_ROW_ERRORS = 1
EXIT_FAILURE = 2


@contextlib.contextmanager
def fail_on_input_errors():
    """Turn boundary exceptions into one ``ERROR: …`` line and exit code 2."""
    try:
        yield
    except BrokenPipeError:
        # the reader of our stdout went away (`| head`): stop quietly, as Unix filters do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        sys.exit(0)
    except (BoresightError, OSError) as exc:
        click.echo(f"ERROR: {exc}", err=True)
        sys.exit(EXIT_FAILURE)


def report_row_errors(errors: Iterable) -> int:
    """Print each row error as ``ERROR: row N: field=value: expected``; return how many."""
    count = 0
    for e in errors:
        click.echo(f"ERROR: {e}", err=True)
        count += 1
    return count


def input_source(path: str | None):
    """A path, or stdin for ``-`` / None."""
    return sys.stdin if path in (None, "-") else path


@contextlib.contextmanager
def output_stream(path: str | None):
    """An open text stream for *path*, stdout for ``-`` / None."""
    if path in (None, "-"):
        yield sys.stdout
        sys.stdout.flush()
    else:
        with open(path, "w", encoding="utf-8", newline="") as f:
            yield f
