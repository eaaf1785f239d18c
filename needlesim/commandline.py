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

One error rule for every command (:func:`run_command`): a needlesim error (``ValueError``,
``OSError``: bad input, a missing or malformed file) is printed as one ``error:`` line naming
the argument or file, exit code 2; so is a library of a missing optional extra (one line naming
the extra to install, :mod:`needlesim.extras`); Ctrl-C exits 130; any other exception is a bug and is
printed with its traceback and a request to report it, exit code 1.

Counts and rates take :func:`bounded_int` / :func:`bounded_float` as their argparse ``type``:
a value outside ``[low, high]`` (or NaN/infinite) is a usage error (exit 2) naming the flag
and its range, which the flag's ``--help`` states too.
"""

from __future__ import annotations

import argparse
import difflib
import logging
import math
import os
import sys
import traceback
from typing import Callable, Sequence

from needlesim.extras import missing_extra_message

__all__ = ["LOGGERS", "USER_ERRORS", "apply_common_options", "bounded_float", "bounded_int", "choice_of",
           "common_options", "configure_logging", "did_you_mean", "run_cli", "run_command", "show_progress",
           "stderr_is_terminal"]

USER_ERRORS: tuple[type[Exception], ...] = (ValueError, OSError)
"""Exceptions that mean bad input (a wrong option, a missing, unreadable or malformed file, an
output path that is a folder): printed as one ``error:`` line with exit code 2. Anything else
(a TypeError, an AttributeError, a library's RuntimeError) is a bug and surfaces with its
traceback."""

EXIT_USAGE = 2
EXIT_BUG = 1
EXIT_INTERRUPTED = 130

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


def run_command(command: str, handler: Callable[[], int]) -> int:
    """Run one command's ``handler`` under the error rule of the module docstring.

    ``command`` names it in messages (``"needlesim plan"``). Returns the exit code.
    """
    logger = logging.getLogger("needlesim")
    try:
        return int(handler() or 0)
    except BrokenPipeError:
        raise  # an OSError, but not bad input: run_cli exits 141 without a traceback
    except USER_ERRORS as error:
        message = " ".join(str(error).split()) or type(error).__name__
        logger.error("%s: error: %s", command, message)
        return EXIT_USAGE
    except KeyboardInterrupt:
        logger.error("%s: interrupted", command)
        return EXIT_INTERRUPTED
    except ModuleNotFoundError as error:
        message = missing_extra_message(error, "this command")
        if message is None:
            sys.stderr.write(traceback.format_exc())
            logger.error("%s: internal error: %s", command, error)
            return EXIT_BUG
        logger.error("%s: error: %s", command, message)
        return EXIT_USAGE
    except Exception:  # noqa: BLE001 - the one place a bug is reported as one
        sys.stderr.write(traceback.format_exc())
        logger.error("%s: internal error: this is a bug in needlesim %s, not a problem with your input; "
                     "please report it with the traceback above and the command line", command, _version())
        return EXIT_BUG


def _version() -> str:
    """The installed needlesim version (this module imports nothing of needlesim: layering)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("needlesim")
    except PackageNotFoundError:
        return "(not installed)"


def _number_range(low: float | None, high: float | None) -> str:
    if low is not None and high is not None:
        return f"in [{low:g}, {high:g}]"
    return f">= {low:g}" if low is not None else f"<= {high:g}"


def bounded_int(low: int | None, high: int | None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[low, high]`` (None: unbounded on that side).

    Accepts ``1e3``-style spellings of whole numbers; refuses fractions, NaN and infinity.
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            try:
                number = float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
            if not math.isfinite(number) or number != int(number):
                raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
            value = int(number)
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{text} is out of range: must be an integer {_number_range(low, high)}")
        return value

    parse.__name__ = "integer"  # argparse names the type in "invalid integer value" messages
    return parse


def bounded_float(low: float | None, high: float | None, *, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
        too_low = low is not None and (value <= low if low_open else value < low)
        if not math.isfinite(value) or too_low or (high is not None and value > high):
            bound = _number_range(low, high).replace("[", "(", 1) if low_open else _number_range(low, high)
            raise argparse.ArgumentTypeError(f"{text} is out of range: must be a finite number {bound}")
        return value

    parse.__name__ = "number"
    return parse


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
    missing optional extra raised outside :func:`run_command` (a trainer's imports) one
    ``error:`` line naming it (:mod:`needlesim.extras`) and exit 2."""
    try:
        code = main()
        sys.stdout.flush()
        return code
    except ModuleNotFoundError as error:
        message = missing_extra_message(error, "this command")
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # Python flushes stdout again at exit: point it at /dev/null so that flush is silent.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout without a file descriptor (captured)
            pass
        return EXIT_BROKEN_PIPE
