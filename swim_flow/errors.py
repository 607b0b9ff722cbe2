"""User-facing errors: problems the user can fix, shown as one line instead of a traceback.

Raise :class:`UserError` (or subclass it: a library's ``ConfigError``, ``CheckpointError`` ...)
for bad input files, wrong paths and bad option values. ``swim-flow`` (``swim_flow.cli.main``)
prints ``swim-flow <command>: error: <message>`` for it and exits 2; anything else is a bug and
keeps its traceback. ``--debug`` or ``SWIM_FLOW_DEBUG=1`` shows the traceback of user errors too.
"""

from __future__ import annotations

EXIT_USER_ERROR = 2

#: OS errors about a path the user named are user errors too (``swim-flow x --data nope``).
PATH_ERRORS = (FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError)


class UserError(Exception):
    """A problem with the user's input (file, path, option): one line, exit 2, no traceback."""


def is_user_error(exc: BaseException) -> bool:
    return isinstance(exc, (UserError, *PATH_ERRORS))


def message(exc: BaseException) -> str:
    """The text shown after ``error:`` (an OS error names its file first)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc) or type(exc).__name__


def error_line(prog: str, exc: BaseException | str) -> str:
    """``<prog>: error: <message>``, the format argparse uses for bad options."""
    return f"{prog}: error: {exc if isinstance(exc, str) else message(exc)}"
