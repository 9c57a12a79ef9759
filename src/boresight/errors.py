"""Exception classes raised at the boundary for bad input.

Per-ray failures are never exceptions: they are statuses (see
:mod:`boresight.status`).  Exceptions are for input that cannot be used at
all: a malformed file, a wrong shape, a NaN attitude passed to a scalar API.
Every class also derives from the builtin a caller would expect.
"""

from __future__ import annotations


class BoresightError(Exception):
    """Base class of every exception boresight raises on purpose."""


class InputError(BoresightError, ValueError):
    """A value, shape, column or key that cannot be used.

    The message names the field, the value received and what was expected.
    """


class FileFormatError(InputError):
    """A file that is not in the format it claims to be (or is empty)."""


def extra_or_fail(module: str, purpose: str, name: str, extra: str, package: str):
    """*module*, imported, or an InputError saying which extra installs it: "*purpose* needs *name*: pip install
    'boresight[*extra*]' (*package*)"."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:  # pragma: no cover - the extras are in the test extras
        raise InputError(
            f"{purpose} needs {name}: pip install 'boresight[{extra}]' ({package})"
        ) from None


def shape_error(name: str, expected: str, got: tuple[int, ...]) -> InputError:
    """Build the standard shape complaint: ``expected `los` of shape (..., 3), got (4, 2)``."""
    return InputError(f"expected `{name}` of shape {expected}, got {tuple(got)}")


class BoresightWarning(UserWarning):
    """Something the user should know about a result that is still right: a unit converted, a height taken as
    exact, posts dropped as implausible.  The command line prints each as one ``warning: …`` line."""


class OptionError(InputError):
    """A job's option (or a combination of options) that cannot be used.

    ``option`` names the option as a command line spells it (``"--height"``), or is None when the complaint is
    about a combination; the command line shows it as a usage error naming that option, other front-ends as
    their own kind of message.
    """

    def __init__(self, message: str, option: str | None = None):
        super().__init__(message)
        self.option = option
