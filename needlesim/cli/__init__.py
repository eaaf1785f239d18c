"""The ``needlesim`` command line: one entry point, one subcommand per task.

This package is the application layer (docs/contracts.md): it may import every other
module of needlesim, and nothing imports it.

Each module listed in :data:`COMMAND_MODULES` exposes ``register(subparsers)``, adding its
subcommands with ``set_defaults(func=handler)``; handlers take the parsed arguments and
return an exit code. Modules import their heavy libraries inside the handlers, so
``needlesim --help`` stays fast.

Every subcommand gets the shared options of :func:`needlesim.commandline.common_options`
(``-v``, ``-q``, ``--no-progress``) through one parent parser, and logs through
``logging.getLogger(__name__)``; :func:`main` sets up logging from them and exits quietly
(code 141) when stdout is a closed pipe (``needlesim ... | head``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Sequence

from needlesim.commandline import USER_ERRORS, apply_common_options, common_options, run_cli, run_command
from needlesim import __version__

log = logging.getLogger(__name__)

COMMAND_MODULES: tuple[str, ...] = (
    "needlesim.cli.anatomy",
    "needlesim.cli.scene",
    "needlesim.cli.evaluate",
    "needlesim.cli.plan",
    "needlesim.cli.render",
    "needlesim.cli.export",
    "needlesim.cli.configs",
)


class _CommandParser(argparse.ArgumentParser):
    """A subcommand's parser: always carries the shared ``-v/-q/--no-progress`` options."""

    def __init__(self, *args, parents: Sequence[argparse.ArgumentParser] = (), **kwargs) -> None:
        super().__init__(*args, parents=[*parents, common_options()], **kwargs)
def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered subcommand."""

    parser = argparse.ArgumentParser(
        prog="needlesim",
        description="Simulate and plan bevel-tip needle insertions through the brain (FNPG-NH).",
        epilog="Every command takes -v/--verbose, -q/--quiet and --no-progress.",
    )
    parser.add_argument("--version", action="version", version=f"needlesim {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_CommandParser)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    return run_cli(lambda: _parse_and_run(argv))


def _parse_and_run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    apply_common_options(args)
    return _run(args)


def _run(args: argparse.Namespace) -> int:
    """Run the subcommand's handler under the one error rule (:func:`needlesim.commandline.run_command`)."""
    return run_command(f"needlesim {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
