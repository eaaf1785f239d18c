"""``python -m training.ddpg``: train DDPG with the FNPG-NH paper's hyperparameters (see needlesim/training/configs/ddpg.yaml)."""

from __future__ import annotations

from collections.abc import Sequence

from needlesim.training.launch import run_trainer


def main(argv: Sequence[str] | None = None) -> int:
    """Run the DDPG trainer with command-line arguments ``argv`` (default: sys.argv)."""
    return run_trainer("ddpg", argv)


if __name__ == "__main__":
    raise SystemExit(main())
