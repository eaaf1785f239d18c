"""Load a saved SB3 model and check that it fits an environment.

The loading itself lives in :mod:`needlesim.models` (below the planners, which roll
models out); this module re-exports it and adds :func:`load_model_dir`, which rebuilds a
run's training environment.

Security: an SB3 ``.zip`` holds cloudpickled Python objects (learning-rate schedules, policy
class references). Loading one can execute arbitrary code: load only models you trust (the ones
shipped in ``needlesim/data/models/`` or trained yourself).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm

from needlesim.models import (
    INFERENCE_OBJECTS,
    SpaceMismatchError,
    algo_of,
    check_model_file,
    check_spaces,
    load_model,
    saved_spaces,
    space_differences,
)
from needlesim.training.config import config_from_mapping
from needlesim.training.envs import make_env

__all__ = [
    "INFERENCE_OBJECTS",
    "SpaceMismatchError",
    "algo_of",
    "check_model_file",
    "check_spaces",
    "load_model",
    "load_model_dir",
    "saved_spaces",
    "space_differences",
]


def load_model_dir(model_dir: str | Path, scenes: Any, device: str = "cpu") -> tuple[BaseAlgorithm, gym.Env]:
    """Load ``model_dir/model.zip`` with the env it was trained for, built on ``scenes``.

    ``model_dir`` is a run folder or a shipped ``needlesim/data/models/<algo>`` folder: its ``config.yaml`` gives
    the algorithm and the env config (observation and action mode, start side, HER or not).
    Returns ``(model, env)``; the spaces are checked. Trusted files only (pickled code).
    """
    model_dir = Path(model_dir)
    cfg_path = model_dir / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"model_dir: {str(model_dir)!r} is not a run or model folder (no config.yaml)")
    doc = yaml.safe_load(cfg_path.read_text())
    config = config_from_mapping(doc["algo"], doc["env_id"], doc["hyperparameters"])
    env = make_env(config, scenes)
    return load_model(model_dir / "model.zip", env, doc["algo"], device=device), env
