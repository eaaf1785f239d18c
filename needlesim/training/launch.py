"""The entry point of ``python -m needlesim.training.<algo>`` that works without torch.

Imported with nothing heavy, so a core install (no ``train`` extra) gets one line naming the
extra instead of an import traceback.
"""

from __future__ import annotations

from collections.abc import Sequence

from needlesim.commandline import run_cli


def run_trainer(algo: str, argv: Sequence[str] | None = None) -> int:
    """Run the trainer of ``algo`` (sac, ppo, ddpg) with ``argv`` (default: sys.argv); returns
    the exit code (2 and one line naming the ``train`` extra when torch/SB3 are missing)."""

    def run() -> int:
        # lazy: torch and stable-baselines3 come with the 'train' extra
        from needlesim.training.cli import main

        return main(algo, argv)

    return run_cli(run)
