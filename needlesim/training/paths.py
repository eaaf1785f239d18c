"""Where the shipped training configs are installed (no heavy import: ``needlesim config-path``)."""

from __future__ import annotations

from pathlib import Path


def configs_dir() -> Path:
    """The installed folder of the training YAML files (``<name>.yaml``, RL Zoo format; package
    data, so ``python -m rl_zoo3.train -conf "$(needlesim config-path sac)"`` works from any folder)."""
    return Path(__file__).resolve().parent / "configs"
