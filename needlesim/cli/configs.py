"""``needlesim config-path``: where the shipped training configs are installed.

They are package data (``needlesim/training/configs/<name>.yaml``, RL Zoo format), so the RL
Zoo reads them from any folder after ``pip install 'needlesim[zoo]'``::

    python -m rl_zoo3.train --algo sac --env needlesim/NeedleSteering-v0 -conf "$(needlesim config-path sac)" --gym-packages needlesim
"""

from __future__ import annotations

import argparse

from needlesim.training.paths import configs_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``needlesim config-path`` to the ``needlesim`` parser."""
    names = sorted(path.stem for path in configs_dir().glob("*.yaml"))
    parser = subparsers.add_parser(
        "config-path", help="print the path of a shipped training config (for rl_zoo3 -conf)",
        description="Print the installed path of the training config NAME (RL Zoo YAML), or of their folder "
        "without NAME.")
    parser.add_argument("name", nargs="?", choices=names, help="config name (default: print the folder)")
    parser.set_defaults(func=_config_path)


def _config_path(args: argparse.Namespace) -> int:
    print(configs_dir() / f"{args.name}.yaml" if args.name else configs_dir())
    return 0
