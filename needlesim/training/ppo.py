"""``python -m training.ppo``: train PPO with the FNPG-NH paper's hyperparameters (see needlesim/training/configs/ppo.yaml)."""

from __future__ import annotations

from collections.abc import Sequence

from needlesim.training.launch import run_trainer


def main(argv: Sequence[str] | None = None) -> int:
    """Run the PPO trainer with command-line arguments ``argv`` (default: sys.argv)."""
    return run_trainer("ppo", argv)


if __name__ == "__main__":
    raise SystemExit(main())
