"""Load a saved stable-baselines3 model and check that it fits an environment.

Model loading lives in needlesim (below the planners, which roll models out); the
training package re-exports it from :mod:`needlesim.training.loading`. This module imports
stable-baselines3 (and torch) at the top: import it only where a model is loaded.

:func:`load_policy` (``needlesim.load_policy``) loads a policy folder together with an
environment it fits: a shipped ``needlesim/data/models/<algo>`` or a run folder of
``python -m training.<algo>`` holds ``model.zip`` and ``config.yaml``, whose algorithm, env id
and exact ``EnvConfig`` rebuild the environment through ``gym.make``.

Security: an SB3 ``.zip`` holds cloudpickled Python objects (learning-rate schedules, policy
class references). Loading one can execute arbitrary code: load only models you trust (the ones
shipped in ``needlesim/data/models/`` or trained yourself).
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3 import DDPG, PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import load_from_zip_file
from needlesim import ENV_ID, GOAL_ENV_ID
from needlesim.data import model_dir, shipped_models

__all__ = [
    "ALGORITHMS",
    "INFERENCE_OBJECTS",
    "SpaceMismatchError",
    "algo_of",
    "check_model_file",
    "check_spaces",
    "load_model",
    "load_policy",
    "policy_dir",
    "policy_env_spec",
    "saved_spaces",
    "space_differences",
]

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"sac": SAC, "ppo": PPO, "ddpg": DDPG}
"""The stable-baselines3 algorithm class of each trained-policy name (paper IV-B)."""


class SpaceMismatchError(ValueError):
    """A model's observation or action space differs from the environment's."""


def space_differences(expected: gym.Space, actual: gym.Space, name: str) -> list[str]:
    """Human-readable differences between the model's space (``expected``) and the env's (``actual``)."""
    if type(expected) is not type(actual):
        return [f"{name}: model expects {expected}, environment gives {actual}"]
    if isinstance(expected, gym.spaces.Dict):
        diffs = []
        missing = sorted(set(expected.spaces) - set(actual.spaces))
        extra = sorted(set(actual.spaces) - set(expected.spaces))
        if missing:
            diffs.append(f"{name}: keys {missing} expected by the model are missing in the environment")
        if extra:
            diffs.append(f"{name}: environment has keys {extra} the model does not know")
        for key in sorted(set(expected.spaces) & set(actual.spaces)):
            diffs += space_differences(expected.spaces[key], actual.spaces[key], f"{name}[{key!r}]")
        return diffs
    if isinstance(expected, gym.spaces.Box):
        if expected.shape != actual.shape:
            return [f"{name}: model expects shape {expected.shape}, environment gives {actual.shape}"]
        diffs = []
        if expected.dtype != actual.dtype:
            diffs.append(f"{name}: model expects dtype {expected.dtype}, environment gives {actual.dtype}")
        for bound in ("low", "high"):
            a, b = getattr(expected, bound), getattr(actual, bound)
            if not np.array_equal(a, b):
                idx = np.flatnonzero(~np.isclose(a, b, equal_nan=True) | (np.isinf(a) != np.isinf(b)))
                shown = ", ".join(f"[{i}] {a.flat[i]:g} vs {b.flat[i]:g}" for i in idx[:5])
                diffs.append(f"{name}: {bound} bounds differ at {len(idx)} entries (model vs env: {shown})")
        return diffs
    return [] if expected == actual else [f"{name}: model expects {expected}, environment gives {actual}"]


def check_spaces(model: BaseAlgorithm, env: gym.Env | Any, source: str = "model") -> None:
    """Raise :class:`SpaceMismatchError` listing every difference between ``model`` and ``env`` spaces."""
    diffs = space_differences(model.observation_space, env.observation_space, "observation space")
    diffs += space_differences(model.action_space, env.action_space, "action space")
    if diffs:
        raise SpaceMismatchError(_mismatch_message(source, diffs))


def _mismatch_message(source: str, diffs: list[str]) -> str:
    return (f"{source} does not fit this environment:\n  - " + "\n  - ".join(diffs)
            + "\n(was it trained with another --observation mode, or with/without --her?)")


def saved_policy_module(path: str | Path) -> str:
    """The module a model zip's metadata names for its pickled policy class (``""`` if none)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise ValueError(f"model {str(path)!r} is not a stable-baselines3 model file: {exc}") from exc
    return str(data.get("policy_class", {}).get("__module__", ""))


def algo_of(path: str | Path) -> str:
    """The algorithm of a saved model: from ``config.yaml`` beside it, else from the zip's metadata."""
    path = Path(path)
    for cfg in (path.parent / "config.yaml", path.parent.parent / "config.yaml"):
        if cfg.is_file():
            data = yaml.safe_load(cfg.read_text()) or {}
            if data.get("algo") in ALGORITHMS:
                return data["algo"]
    module = saved_policy_module(path)
    for key, algo in (("sac", "sac"), ("td3", "ddpg"), ("ddpg", "ddpg"), ("ppo", "ppo"), ("needlesim.networks", "ppo"), ("training.policies", "ppo")):
        if key in module:
            return algo
    raise ValueError(f"model {str(path)!r}: cannot tell its algorithm (policy module {module!r}); pass algo=")


# Replaces pickled training-only objects, so a model saved with another Python still loads for
# inference, and gives off-policy models a one-transition buffer instead of the 1e6 (or HER) one.
INFERENCE_OBJECTS = {
    "learning_rate": 0.0,
    "lr_schedule": lambda _: 0.0,
    "clip_range": lambda _: 0.0,
    "buffer_size": 1,
    "replay_buffer_class": None,
    "replay_buffer_kwargs": {},
}


LEGACY_POLICY_MODULES = ("training.policies",)
"""Where models saved before the training package moved into ``needlesim.training`` (December
2026) pickled the paper's PPO policy class; loading maps it to :mod:`needlesim.networks`."""


def custom_objects(path: str | Path, for_training: bool = False) -> dict[str, Any] | None:
    """SB3 ``custom_objects`` for loading ``path``: the inference replacements (unless
    ``for_training``), and the paper's policy class for a model that pickled its old module path."""
    out: dict[str, Any] = {} if for_training else dict(INFERENCE_OBJECTS)
    try:
        module = saved_policy_module(path)
    except (ValueError, AttributeError):  # not a readable model zip: check_model_file / SB3 say why
        module = ""
    if module in LEGACY_POLICY_MODULES:
        from needlesim.networks import PaperActorCriticPolicy  # lazy: torch only when loading such a model

        out["policy_class"] = PaperActorCriticPolicy
    return out or None


MODEL_MEMBERS = ("data", "policy.pth")
"""Members every stable-baselines3 model zip holds."""


def check_model_file(path: str | Path, algo: str | None = None) -> None:
    """Open a model zip and check it is a stable-baselines3 model (before any work uses it).

    Checks the zip's directory and CRCs, its ``data`` JSON and saved spaces, then loads the
    model for inference (networks and optimizer states; no environment), so a file that
    passes is one :func:`load_model` reads. Raises ``ValueError`` naming the file otherwise.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            missing = [m for m in MODEL_MEMBERS if m not in names]
            if missing:
                raise ValueError(f"it lacks the member(s) {', '.join(missing)}")
            bad = zf.testzip()
            if bad is not None:
                raise ValueError(f"member {bad!r} is corrupt")
            data = json.loads(zf.read("data"))
        if not isinstance(data, dict):
            raise ValueError("its data member is not a JSON object")
        saved_spaces(path)
        algo = algo or algo_of(path)
        if algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {algo!r}")
        ALGORITHMS[algo].load(path, device="cpu", custom_objects=custom_objects(path))
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError,
            UnicodeDecodeError) as exc:
        raise ValueError(f"model {str(path)!r} is not a stable-baselines3 model file: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - unpickling the spaces of a foreign file fails in many ways
        first_line = (str(exc).strip().splitlines() or [""])[0]
        raise ValueError(f"model {str(path)!r} is not a stable-baselines3 model file: "
                         f"{type(exc).__name__}: {first_line}") from None


def saved_spaces(path: str | Path) -> tuple[gym.Space, gym.Space]:
    """(observation space, action space) stored in a model file, without building the model."""
    data, _, _ = load_from_zip_file(path, custom_objects=custom_objects(path), device="cpu")
    if data is None or "observation_space" not in data or "action_space" not in data:
        raise ValueError(f"model {str(path)!r} holds no observation/action spaces")
    if not isinstance(data["observation_space"], gym.Space) or not isinstance(data["action_space"], gym.Space):
        raise ValueError(f"model {str(path)!r}: its saved spaces are not gymnasium spaces")
    return data["observation_space"], data["action_space"]


def load_model(path: str | Path, env: gym.Env | Any | None = None, algo: str | None = None,
               device: str = "auto", for_training: bool = False) -> BaseAlgorithm:
    """Load an SB3 model (trusted files only: they can carry pickled code), checking its spaces.

    With ``env`` the observation and action spaces are compared first and every difference is
    reported in one :class:`SpaceMismatchError`. ``for_training`` keeps the saved schedules (needed
    to continue training); otherwise they are replaced so that only inference state is unpickled.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    algo = algo or algo_of(path)
    if algo not in ALGORITHMS:
        raise ValueError(f"algo: unknown algorithm {algo!r}; choose one of {sorted(ALGORITHMS)}")
    if env is not None:
        obs_space, act_space = saved_spaces(path)
        diffs = space_differences(obs_space, env.observation_space, "observation space")
        diffs += space_differences(act_space, env.action_space, "action space")
        if diffs:
            raise SpaceMismatchError(_mismatch_message(f"model {path}", diffs))
    try:
        return ALGORITHMS[algo].load(path, env=env, device=device,
                                     custom_objects=custom_objects(path, for_training))
    except AssertionError as exc:  # SB3 asserts an env for HerReplayBuffer
        raise ValueError(f"model {path}: {exc} (pass env= to continue training a HER model)") from exc


def policy_dir(model: str | os.PathLike[str]) -> Path:
    """The folder of ``model``: an existing folder, or the name of a shipped policy.

    Raises:
        FileNotFoundError: naming ``model`` when it is neither (and listing the shipped ones).
    """

    path = Path(model).expanduser()
    if path.is_dir():
        return path
    if isinstance(model, str) and os.sep not in model and model in shipped_models():
        return model_dir(model)
    raise FileNotFoundError(
        f"model: {str(model)!r} is neither a folder with model.zip and config.yaml nor a shipped "
        f"policy ({', '.join(shipped_models()) or 'none shipped'})"
    )


def policy_env_spec(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """``{"algo", "env_id", "config": EnvConfig, "her"}`` read from ``folder/config.yaml``.

    Raises:
        FileNotFoundError: if ``config.yaml`` or ``model.zip`` is missing.
        ValueError: if the config is not a training run's config.
    """
    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim.env import EnvConfig

    folder = Path(folder)
    for name in ("model.zip", "config.yaml"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"model folder {folder} has no {name}")
    path = folder / "config.yaml"
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as error:
        raise ValueError(f"{path} is not valid YAML: {error}") from None
    if not isinstance(document, dict) or "algo" not in document:
        raise ValueError(f"{path} is not a training run's config (no 'algo' key)")
    hyper = document.get("hyperparameters") or {}
    her = bool(hyper.get("her", False)) if isinstance(hyper, dict) else False
    env_id = document.get("env_id", ENV_ID)
    if env_id == ENV_ID and her:
        env_id = GOAL_ENV_ID
    try:
        config = EnvConfig.from_dict(document.get("env_config") or {})
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: env_config is invalid: {error}") from None
    return {"algo": str(document["algo"]), "env_id": env_id, "config": config, "her": her}


def load_policy(model: str | os.PathLike[str], scenes: Any = None, *, device: str = "cpu",
                render_mode: str | None = None) -> tuple[Any, Any]:
    """``(model, env)``: the SB3 policy of ``model`` (a folder or a shipped name, see
    :func:`policy_dir`) and ``gym.make(env_id, scenes=scenes, config=<its EnvConfig>)``
    (``scenes=None``: the shipped default scene). The spaces are checked
    (``SpaceMismatchError`` lists every difference). Trusted files only (pickled code)."""
    folder = policy_dir(model)
    spec = policy_env_spec(folder)
    env = gym.make(spec["env_id"], scenes=scenes, config=spec["config"], render_mode=render_mode)
    policy = load_model(folder / "model.zip", env=env, algo=spec["algo"], device=device)
    return policy, env
