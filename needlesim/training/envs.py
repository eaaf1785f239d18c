"""Build the training and evaluation environments from scene files or the cohort."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from needlesim.env import EnvConfig, GoalNeedleSteeringEnv, NeedleSteeringEnv
from needlesim.scene import scene_files
from needlesim.training.config import ENV_ID, TrainConfig


def is_needle_env(env_id: str) -> bool:
    """True for the needlesim environment id (other ids are plain Gymnasium envs, for debugging)."""
    return env_id == ENV_ID


def resolve_scene_paths(scenes: Sequence[str | Path] | None, split: str, limit: int | None,
                        flag: str) -> list[Path]:
    """Scene files from explicit paths (files or folders of ``*.npz``) or the cohort's ``split``.

    ``flag`` names the command-line flag in error messages.
    """
    if limit is not None and limit <= 0:
        raise ValueError(f"{flag}: the scene limit must be a positive integer, got {limit}")
    if scenes:
        paths: list[Path] = []
        for entry in scenes:
            try:
                paths.extend(scene_files(entry))
            except (FileNotFoundError, ValueError) as error:
                raise FileNotFoundError(f"{flag}: {error}") from None
        return paths[:limit] if limit else paths
    try:  # lazy: the cohort module is needed only without --scenes
        from needlesim.anatomy.cohort import cohort_scene_paths
    except ImportError as exc:
        raise RuntimeError(
            f"{flag}: no scene given and the cohort module needlesim.anatomy.cohort is not available "
            f"({exc}); pass scene files with --scenes"
        ) from exc
    try:
        paths = [Path(p) for p in cohort_scene_paths(split, limit=limit)]
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise RuntimeError(f"{flag}: cannot get the cohort's {split!r} split: {exc}") from exc
    if not paths:
        raise RuntimeError(f"{flag}: the cohort's {split!r} split is empty")
    return paths


def env_config(config: TrainConfig) -> Any:
    """The ``needlesim.env.EnvConfig`` of a training config (observation mode + ``env_kwargs``)."""
    data = dict(config.env_kwargs)
    if config.observation is not None:
        data["observation"] = config.observation
    try:
        return EnvConfig.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--observation / env_kwargs: {exc}") from exc


def make_env(config: TrainConfig, scenes: Sequence[Path] | None) -> gym.Env:
    """One environment: the needle env on scene files ``scenes`` (goal-conditioned when ``config.her``).

    Scene files are loaded lazily and cached once per process by ``needlesim.env``, so the
    envs of one DummyVecEnv share them.
    """
    if not is_needle_env(config.env_id):
        return gym.make(config.env_id, **dict(config.env_kwargs))
    cfg = env_config(config)
    cls = GoalNeedleSteeringEnv if config.her else NeedleSteeringEnv
    env = cls(scenes=list(scenes) if scenes is not None else None, config=cfg)
    # No TimeLimit: the env ends every episode at cfg.max_steps with terminated=True (the
    # needle fully inserted), which a TimeLimit at the same step would also mark truncated.
    return env


class NeedleVecEnv(VecEnv):
    """stable-baselines3 ``VecEnv`` over :class:`needlesim.env.vector.VectorNeedleEnv`: N needles
    stepped together in numpy instead of N Python envs in a ``DummyVecEnv``.

    Same-step autoreset as SB3 expects: a finished sub-env's last observation is in its info's
    ``"terminal_observation"``, and ``info["episode"]`` holds ``r``/``l``/``t`` as
    ``Monitor`` writes them; ``is_success``, ``termination`` and ``clearance`` are there for
    :class:`needlesim.training.callbacks.NeedleMetricsCallback`.
    """

    def __init__(self, vector: Any) -> None:
        import time

        self.vector = vector
        self.render_mode = None
        self._actions: np.ndarray | None = None
        self._t0 = time.perf_counter()
        super().__init__(vector.num_envs, vector.single_observation_space, vector.single_action_space)

    def reset(self) -> VecEnvObs:
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, _ = self.vector.reset(seed=seeds)
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self) -> VecEnvStepReturn:
        import time

        from needlesim.env.vector import TERMINATION_CODES

        obs, rewards, terminated, truncated, info = self.vector.step(self._actions)
        dones = terminated | truncated
        termination = info["termination"]
        clearance = info["clearance"].tolist()
        infos: list[dict[str, Any]] = [{"clearance": c} for c in clearance]
        for i in np.nonzero(dones)[0]:
            record = infos[i]
            record["terminal_observation"] = info["final_obs"][i]
            record["is_success"] = bool(info["is_success"][i])
            record["termination"] = TERMINATION_CODES[int(termination[i])]
            record["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            record["episode"] = {"r": float(info["episode"]["r"][i]), "l": int(info["episode"]["l"][i]),
                                 "t": round(time.perf_counter() - self._t0, 6)}
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.vector.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * len(self._indices(indices))
        value = getattr(self.vector, attr_name)
        return [value] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.vector, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError(f"NeedleVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def start_pool(env: VecEnv) -> list[np.ndarray] | None:
    """The per-scene start pools ((P, 3) mm arrays) of a :class:`NeedleVecEnv` with ``start_pool``
    (drawn by resetting it now, with its seed), or None for any other env."""
    while isinstance(env, VecEnvWrapper):
        env = env.venv
    if not isinstance(env, NeedleVecEnv) or not env.vector.start_pool:
        return None
    env.reset()
    return env.vector.pool


def preload_scenes(env: gym.Env | VecEnv, progress: bool = True, desc: str = "loading scenes") -> None:
    """Prepare every scene of a needle env (or of a DummyVecEnv's first env) now, with a progress bar.

    A 256^3 scene costs seconds on first use (clearance grids at its first reset, FCL trees at its
    first step); doing it up front keeps that out of the training bar's rate and ETA. The work is
    cached on the scene objects, which the envs of one process share. Call before seeding: it
    resets and steps the raw env.
    """
    from tqdm.auto import tqdm

    if isinstance(env, NeedleVecEnv):  # built every scene's grids when it was made
        base = env.vector.template
    else:
        first = env.envs[0] if isinstance(env, DummyVecEnv) else env
        base = first.unwrapped
    for i in tqdm(range(base.n_scenes), desc=desc, unit="scene", disable=not progress):
        base.reset(options={"scene": i})
        base.step(np.zeros(base.action_space.shape, dtype=base.action_space.dtype))


def make_vec_env(config: TrainConfig, scenes: Sequence[Path] | None, seed: int,
                 n_envs: int | None = None) -> VecEnv:
    """``n_envs`` training envs, seeded: with ``vector_env: true`` one :class:`NeedleVecEnv`
    (numpy, N needles per call), else Monitor-wrapped envs in a DummyVecEnv (fastest of the
    Python-env choices on 2 cores, see docs/measurements.md)."""
    n = n_envs or config.n_envs
    if config.vector_env and is_needle_env(config.env_id):
        from needlesim.env.vector import VectorNeedleEnv

        vector = VectorNeedleEnv(list(scenes) if scenes is not None else None, env_config(config),
                                 num_envs=n, exact_fractions=False, start_pool=config.start_pool)
        vec = NeedleVecEnv(vector)
        vec.seed(seed)
        return vec

    def factory(rank: int) -> Callable[[], gym.Env]:
        def _make() -> gym.Env:
            env = Monitor(make_env(config, scenes))
            env.action_space.seed(seed + rank)
            return env

        return _make

    vec = DummyVecEnv([factory(i) for i in range(n)])
    vec.seed(seed)
    return vec
