"""What every needlesim command line shares: verbosity, the progress switch, logging set-up,
and a quiet exit on a closed pipe.

``needlesim <command>``, ``python -m training.<algo>`` and ``python -m training.evaluate`` all
take the options of :func:`common_options` (an argparse *parent* parser):

- ``-v`` / ``--verbose``: debug messages too (repeatable; ``-vv`` also shows other libraries'
  debug messages);
- ``-q`` / ``--quiet``: warnings and errors only, and no progress bars (``-qq``: errors only).
  ``--quiet`` is also the old spelling of the progress switch, so it keeps turning bars off;
- ``--no-progress``: no progress bars, messages unchanged (the one spelling of the switch).
  Bars are drawn only when stderr is a terminal: a log file or a pipe gets the messages alone.

Modules log through ``logging.getLogger(__name__)``; :func:`configure_logging` sends the
``needlesim`` and ``training`` loggers to stderr (results stay on stdout, so
``needlesim ... > out.txt`` holds only results). :func:`run_cli` turns a ``BrokenPipeError``
(``needlesim ... | head``) into exit code 141 without a traceback, like ``cat``.
"""

from __future__ import annotations

import argparse
import difflib
import logging
import os
import sys
from typing import Callable, Sequence

from needlesim.extras import missing_extra_message

__all__ = ["LOGGERS", "apply_common_options", "choice_of", "common_options", "configure_logging", "did_you_mean",
           "run_cli", "show_progress"]

LOGGERS = ("needlesim", "training")
"""Loggers the command line configures (every module logs below one of them)."""

EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for `cat big | head`


def common_options() -> argparse.ArgumentParser:
    """A parent parser (``parents=[common_options()]``) with ``-v``, ``-q`` and ``--no-progress``."""
    parent = argparse.ArgumentParser(add_help=False)
    group = parent.add_argument_group("output")
    group.add_argument("-v", "--verbose", action="count", default=0,
                       help="more messages: -v debug messages of needlesim, -vv of every library")
    group.add_argument("-q", "--quiet", action="count", default=0,
                       help="fewer messages: -q warnings only and no progress bars, -qq errors only")
    group.add_argument("--no-progress", action="store_true", help="no progress bars (messages unchanged)")
    return parent


class _StderrHandler(logging.StreamHandler):
    """A handler writing to the *current* ``sys.stderr`` (which tests and tools may swap)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):  # noqa: D401 - property
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging(verbosity: int) -> None:
    """Send the :data:`LOGGERS` to stderr at the level of ``verbosity`` (``verbose - quiet``):
    <= -2 errors, -1 warnings, 0 info (the default), >= 1 debug; >= 2 also turns on the
    root logger's debug messages (other libraries). Calling it again only changes levels."""
    level = {-2: logging.ERROR, -1: logging.WARNING, 0: logging.INFO}.get(max(verbosity, -2), logging.DEBUG)
    formatter = logging.Formatter("%(levelname)s %(name)s: %(message)s" if verbosity >= 1 else "%(message)s")
    for name in LOGGERS:
        logger = logging.getLogger(name)
        logger.setLevel(level)
        handler = next((h for h in logger.handlers if isinstance(h, _StderrHandler)), None)
        if handler is None:
            handler = _StderrHandler()
            logger.addHandler(handler)
        handler.setFormatter(formatter)
        logger.propagate = False
    if verbosity >= 2:
        logging.basicConfig(level=logging.DEBUG, format="%(levelname)s %(name)s: %(message)s")


def apply_common_options(args: argparse.Namespace) -> argparse.Namespace:
    """Configure logging from ``args.verbose``/``args.quiet`` and fold ``--quiet``, and a stderr
    that is no terminal, into ``args.no_progress`` (so a handler only reads ``args.no_progress``)."""
    verbose, quiet = getattr(args, "verbose", 0), getattr(args, "quiet", 0)
    configure_logging(verbose - quiet)
    # Bars redraw with \r: on a log file or a pipe they are noise, so only a terminal gets them.
    args.no_progress = bool(getattr(args, "no_progress", False) or quiet or not stderr_is_terminal())
    return args


def stderr_is_terminal() -> bool:
    """Whether stderr (where bars and messages go) is a terminal."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def show_progress(args: argparse.Namespace) -> bool:
    """Whether a handler should draw progress bars."""
    return not (getattr(args, "no_progress", False) or getattr(args, "quiet", 0))


def did_you_mean(name: str, choices: Sequence[str]) -> str:
    """``"; did you mean 'rrt'?"`` for the choice closest to a mistyped ``name`` (difflib), or ``""``."""
    guess = difflib.get_close_matches(str(name).lower(), list(choices), n=1, cutoff=0.5)
    return f"; did you mean {guess[0]!r}?" if guess else ""


def choice_of(choices: Sequence[str], what: str) -> Callable[[str], str]:
    """An argparse ``type=`` for a name out of ``choices`` (use with ``choices=`` too): a
    mistyped name is refused with the closest choice suggested
    (``argument --planner: unknown planner 'rtt'; did you mean 'rrt'?``)."""

    def parse(text: str) -> str:
        if text.lower() in choices:
            return text.lower()
        raise argparse.ArgumentTypeError(f"unknown {what} {text!r}{did_you_mean(text, choices)} "
                                         f"(choose from {', '.join(choices)})")

    parse.__name__ = what  # argparse names the type in its own messages
    return parse


def run_cli(main: Callable[[], int]) -> int:
    """Run ``main`` and flush stdout; a closed pipe gives exit code 141 and no traceback, a
    missing optional extra one ``error:`` line naming it (:mod:`needlesim.extras`) and exit 2."""
    try:
        code = main()
        sys.stdout.flush()
        return code
    except ModuleNotFoundError as error:
        message = missing_extra_message(error, "this command")
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # Python flushes stdout again at exit: point it at /dev/null so that flush is silent.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout without a file descriptor (captured)
            pass
        return EXIT_BROKEN_PIPE
