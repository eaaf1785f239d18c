"""A trained stable-baselines3 policy as a planner (paper IV-B: SAC, PPO, DDPG).

The planner rolls the model out deterministically in the very environment it was trained
for: :class:`needlesim.env.NeedleSteeringEnv` (or its goal-conditioned HER form) built on
the one scene with the env config stored in the run's ``config.yaml`` beside
``model.zip``. Each call resets the environment at the given start
(``reset(options={"scene": 0, "start": start})``), steps until the episode ends, and
returns ``env.trajectory_plan()``, validated from scratch like every planner's plan.

Model files: the shipped ``needlesim/data/models/<algo>/model.zip`` by default (package data,
:func:`needlesim.data.model_dir`), or ``model_path=``.
The model's observation and action spaces are compared with the environment's before it is
used; every difference is listed in the error (``needlesim.models.SpaceMismatchError``).
SB3 ``.zip`` files hold pickled Python objects: load only models you trust.

Timing: ``computation_time`` is the reset plus the rollout (every ``model.predict`` and
``env.step``), the analogue of the RRT's problem set-up plus solve. Loading the model,
building the environment and its per-scene caches (the clearance grid, built by the first
reset: about 7 s on a 256^3 scene here; the FCL objects, by the first step) and torch's
first ``predict`` happen once per scene, in an untimed warm-up before the first plan, as the
scene's collision set-up is not counted for RRT (:func:`~needlesim.planners.base.prepare_scene`).
"""

from __future__ import annotations

import contextlib
import copy
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Sequence

import numpy as np
import yaml

from needlesim.env import EnvConfig, GoalNeedleSteeringEnv, NeedleSteeringEnv
from needlesim.kinematics import Pose
from needlesim.planners.base import (
    POLICY_ALGORITHMS,
    finish_plan,
    no_plan,
    oracle_problem,
    resolve_start,
    resolve_target,
    start_problem,
    target_problem,
)
from needlesim.plan import Plan
from needlesim.clearance_grid import GridBank
from needlesim.fcl_objects import mesh_object
from needlesim.labels import LABEL_IDS
from needlesim.data import models_dir
from needlesim.planners.rollout import NumpyActor
from needlesim.planners.rollout import record_plan, rollout, rollout_path

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["PolicyConfig", "PolicyPlanner", "default_model_path"]


def default_model_path(algo: str) -> Path:
    """The shipped ``needlesim/data/models/<algo>/model.zip`` (it may not exist for every algo)."""

    return models_dir() / algo / "model.zip"


@dataclass(frozen=True)
class PolicyConfig:
    """Settings of a policy planner.

    Attributes:
        model_path: the SB3 ``model.zip``; None: the shipped ``needlesim/data/models/<algo>/model.zip``.
        config_path: the run's ``config.yaml`` with the env config the model was trained
            with; None: ``config.yaml`` beside the model (the default env config, with a
            note in ``plan.info``, if there is none).
        deterministic: use the policy's deterministic action (paper: evaluation rollouts).
        device: torch device for inference (``"cpu"``: no GPU here, and the networks are
            small).
        torch_threads: torch intra-op threads, and BLAS threads of the numpy actor, during a
            rollout (restored afterwards). One: a batch of one observation gains nothing from
            more, and on a busy 2-core machine two threads made SAC's ``predict`` 16 ms
            instead of 0.6 ms, and a (64, 256) x (256, 256) product of the numpy actor 218 us
            instead of 119 us (measured here).
        oracle: ask the solvability oracle before the rollout and return ``no_plan`` for a
            problem it proves unsolvable (not in the paper).
        samples: rollouts per problem (not in the paper). 1: the one deterministic rollout.
            K > 1: the deterministic rollout plus K - 1 whose every action is drawn from the
            policy (SAC's squashed Gaussian, PPO's Gaussian, DDPG's action plus Gaussian
            noise), all in one batched rollout; of those that reach the target, the one with
            the largest grid clearance at its step ends is validated exactly and returned (the
            next one if the validator rejects it). Needs a flat-observation (non-HER) model.
        seed: seed of the sampled rollouts' random draws (each call starts from it).
        noise_std: DDPG only: the std of the noise added to its deterministic action, in the
            [-1, 1] action box; None: the run's training ``noise_std`` (0.1 if not recorded).
        temperature: factor on the sampled rollouts' standard deviation (1: the policy's own
            distribution). A trained SAC actor's std is small (median 0.03 of the action box
            on the shipped model), so its samples barely differ; the ``<algo>-sampled``
            default was chosen on the cohort's train split, see docs/planners.md.
    """

    model_path: str | Path | None = None
    config_path: str | Path | None = None
    deterministic: bool = True
    device: str = "cpu"
    torch_threads: int = 1
    oracle: bool = True
    samples: int = 1
    seed: int = 0
    noise_std: float | None = None
    temperature: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.torch_threads, bool) or not isinstance(self.torch_threads, int) or self.torch_threads < 1:
            raise ValueError(f"PolicyConfig.torch_threads must be an int >= 1, got {self.torch_threads!r}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 1:
            raise ValueError(f"PolicyConfig.samples must be an int >= 1, got {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"PolicyConfig.seed must be an int >= 0, got {self.seed!r}")
        if self.noise_std is not None and not (
            isinstance(self.noise_std, (int, float)) and not isinstance(self.noise_std, bool)
            and np.isfinite(self.noise_std) and self.noise_std >= 0
        ):
            raise ValueError(f"PolicyConfig.noise_std must be None or a finite number >= 0, got {self.noise_std!r}")
        if isinstance(self.temperature, bool) or not isinstance(self.temperature, (int, float)) or not (
            np.isfinite(self.temperature) and self.temperature > 0
        ):
            raise ValueError(f"PolicyConfig.temperature must be a finite number > 0, got {self.temperature!r}")
        if self.samples > 1 and not self.deterministic:
            raise ValueError("PolicyConfig.samples > 1 draws its own stochastic rollouts: keep deterministic=True")


@contextlib.contextmanager
def _torch_threads(count: int) -> Iterator[None]:
    """Run the block with ``count`` torch intra-op threads and ``count`` BLAS threads (the
    numpy actor's matrix products), then restore the previous counts."""
    # lazy: torch is heavy; only the policy planners need it
    import torch
    from threadpoolctl import threadpool_limits

    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        with threadpool_limits(limits=count, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(previous)


class PolicyPlanner:
    """Roll out a trained SB3 model in the environment (see the module docstring)."""

    def __init__(self, algo: str, config: PolicyConfig | None = None, name: str | None = None) -> None:
        if algo not in POLICY_ALGORITHMS:
            raise ValueError(f"algo must be one of {POLICY_ALGORITHMS}, got {algo!r}")
        self.config = config if config is not None else PolicyConfig()
        if not isinstance(self.config, PolicyConfig):
            raise ValueError(f"config must be a PolicyConfig, got {type(self.config).__name__}")
        self.algo = algo
        self.name = algo if name is None else str(name)
        self.model_path = Path(self.config.model_path) if self.config.model_path else default_model_path(algo)
        if not self.model_path.is_file():
            raise FileNotFoundError(
                f"{algo} model file {self.model_path} does not exist; train one with "
                f"`python -m training.{algo}` or pass model_path="
            )
        # lazy: loads torch, stable-baselines3; needed only when this runs
        from needlesim.models import check_model_file

        check_model_file(self.model_path, algo)  # a garbage file fails here, not in every plan
        self.config_path = Path(self.config.config_path) if self.config.config_path else self.model_path.parent / "config.yaml"
        if self.config.config_path and not self.config_path.is_file():
            raise FileNotFoundError(f"{algo} run config {self.config_path} does not exist")
        self.env_config, self.her, self.config_note, self.training_noise_std = self._read_run_config()
        if self.her and self.config.samples > 1:
            raise ValueError(f"{algo}: samples > 1 needs a flat-observation model; {self.model_path} is a HER "
                             f"(goal-conditioned) model, planned one deterministic rollout at a time")
        self._model: Any = None
        self._envs: dict[int, tuple[Any, Any]] = {}
        self._actor: Any = None
        self._contexts: dict[tuple[int, tuple[float, ...]], tuple[Any, Any]] = {}
        self._banks: dict[tuple[int, ...], tuple[list[Any], Any]] = {}
        self._grid_tables: dict[int, tuple[Any, Any]] = {}

    # ------------------------------------------------------------------ set-up
    def _read_run_config(self) -> tuple[Any, bool, str | None, float]:
        """(EnvConfig, HER flag, note, training action-noise std) from the run's config.yaml."""
        if not self.config_path.is_file():
            return EnvConfig(), False, f"no {self.config_path.name} beside the model: default EnvConfig used", 0.1
        try:
            document = yaml.safe_load(self.config_path.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as error:
            raise ValueError(f"run config {self.config_path} is not valid YAML: {error}") from None
        if not isinstance(document, dict):
            raise ValueError(f"run config {self.config_path} is not a mapping")
        algo = document.get("algo")
        if algo is not None and algo != self.algo:
            raise ValueError(f"run config {self.config_path} is for {algo!r}, not {self.algo!r}")
        env_config = document.get("env_config")
        hyper = document.get("hyperparameters") or {}
        her = bool(hyper.get("her", False)) if isinstance(hyper, dict) else False
        noise = hyper.get("noise_std", 0.1) if isinstance(hyper, dict) else 0.1
        noise = float(noise) if isinstance(noise, (int, float)) and not isinstance(noise, bool) else 0.1
        if env_config is None:
            return EnvConfig(), her, f"{self.config_path} has no env_config: default EnvConfig used", noise
        try:
            return EnvConfig.from_dict(env_config), her, None, noise
        except (TypeError, ValueError) as error:
            raise ValueError(f"run config {self.config_path}: env_config is invalid: {error}") from None

    def _environment(self, scene: "Scene", start: np.ndarray) -> Any:
        """The environment on ``scene`` (built once per scene object) and the loaded model.

        A new environment is warmed up with one untimed reset at ``start``, ``predict`` and
        ``step``: the first reset builds the scene's clearance grid, the first step its FCL
        objects, the first ``predict`` initialises torch: set-up costs, not planning.
        """
        key = id(scene)
        cached = self._envs.get(key)
        if cached is not None and cached[0] is scene:
            return cached[1]
        cls = GoalNeedleSteeringEnv if self.her else NeedleSteeringEnv
        env = cls(scenes=[scene], config=self.env_config)
        env.get_scene(0)  # per-scene caches, outside the timed rollout
        if self._model is None:
            # Lazy: stable-baselines3 and torch are heavy and needed only once a model loads.
            from needlesim.models import load_model

            self._model = load_model(self.model_path, env=env, algo=self.algo, device=self.config.device)
        else:
            from needlesim.models import check_spaces  # lazy: stable-baselines3 / torch

            check_spaces(self._model, env, source=f"model {self.model_path}")
        observation, _ = env.reset(options={"scene": 0, "start": start})
        action, _ = self._model.predict(observation, deterministic=self.config.deterministic)
        env.step(action)
        self._envs = {key: (scene, env)}
        return env

    # ------------------------------------------------------------------ planning
    def _problem(self, scene: "Scene", pose: Pose, centre: np.ndarray, argument: str,
                 start_checked: bool = False) -> str | None:
        """Why no rollout from ``pose`` can succeed (``start_problem``, ``target_problem``,
        then the solvability oracle when ``config.oracle``), or None: the one screen of
        :meth:`plan` and :meth:`plan_problems`. ``start_checked``: the start is known to pass
        ``start_problem``. A tilted pose is fine: the episode starts in it and observes in
        its start frame (:class:`~needlesim.env.observations.StartFrame`)."""
        config = self.env_config
        problem = (None if start_checked else start_problem(scene, pose)) or target_problem(
            scene, pose, centre, config.target_radius, config.max_insertion, config.kappa
        )
        if problem is None and self.config.oracle:
            problem, _ = oracle_problem(scene, pose, centre, radius=config.target_radius,
                                        needle_radius=config.needle_radius, kappa=config.kappa,
                                        step_length=config.step_length, max_insertion=config.max_insertion)
        return problem

    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Roll the policy out from ``start`` (a position: the episode starts in the
        insertion frame; or a :class:`~needlesim.kinematics.Pose`, possibly tilted) toward
        ``target`` (default: the scene's target)."""
        path = "batched" if self.config.samples > 1 else self._plan_path(scene, target)
        if path in ("batched", "compiled"):  # the batched (compiled where it can be) rollout
            return self.plan_problems([(scene, [start], target)])[0][0]
        config = self.env_config
        pose = resolve_start(start)
        centre = resolve_target(scene, target)
        common = {"step_length": config.step_length, "kappa": config.kappa}
        problem = self._problem(scene, pose, centre, "start")
        if problem is not None:
            return no_plan(self.name, pose, centre, config.target_radius, problem, **common)
        if "target" not in scene.landmarks or not np.allclose(scene.landmarks["target"], centre):
            scene = _with_target(scene, centre)
        with _torch_threads(self.config.torch_threads):
            env = self._environment(scene, pose.position.copy())
            model = self._model
            limit = config.max_steps  # the env ends every episode by then (docs/planners.md)
            began = time.perf_counter()
            observation, _ = env.reset(options={"scene": 0, "start": pose.position.copy(),
                                                "orientation": pose.quaternion.copy()})
            ended = False
            steps = 0
            while not ended and steps < limit:
                action, _ = model.predict(observation, deterministic=self.config.deterministic)
                observation, _, terminated, truncated, _ = env.step(action)
                ended = terminated or truncated
                steps += 1
            elapsed = time.perf_counter() - began
        plan = env.unwrapped.trajectory_plan(planner=self.name)
        info = dict(plan.info)
        info.update({"model_path": str(self.model_path), "deterministic": self.config.deterministic,
                     "her": self.her, "observation": config.observation, "action_mode": config.action_mode,
                     "rollout_path": f"environment (not compiled: {path})"})
        if self.config_note:
            info["note"] = self.config_note
        plan = Plan(
            poses=plan.poses, actions=plan.actions, rolls=plan.rolls, target=plan.target,
            step_length=plan.step_length, kappa=plan.kappa, planner=self.name, computation_time=elapsed,
            reached_target=plan.reached_target, status=plan.status if ended else "max_depth",
            target_radius=plan.target_radius, info=info,
        )
        return finish_plan(scene, plan, needle_radius=config.needle_radius, max_insertion=config.max_insertion,
                           status=None if plan.reached_target else plan.status)


    def _plan_path(self, scene: "Scene", target: Any) -> str:
        """``"compiled"`` when the rollout on ``scene`` runs on the compiled kernel (then
        :meth:`plan` takes the batched path: the same rollout as the environment's to float
        rounding, at a fraction of the cost), else why not (a HER model, ``deterministic=False``:
        SB3's own sampling, or :func:`rollout_path`'s reason). Builds the scene's context (set-up)."""
        if self.her:
            return "a HER model"
        if not self.config.deterministic:
            return "deterministic=False"
        try:
            centre = resolve_target(scene, target)
        except ValueError:
            return "no target"  # plan() reports it
        context = self._batch_context(scene, centre)
        path = rollout_path(self.env_config, self._actor, [context])
        return path if path == "compiled" else path.removeprefix("numpy (").removesuffix(")")

    # ------------------------------------------------------------------ batched planning
    def _batch_context(self, scene: "Scene", centre: np.ndarray) -> Any:
        """The env's per-scene context (grids, observation builder) for ``scene`` and target
        ``centre``, and the numpy actor; built once (untimed set-up, like the env's warm-up)."""

        key = (id(scene), tuple(np.round(centre, 9).tolist()))
        cached = self._contexts.get(key)
        if cached is None or cached[0] is not scene:
            target_scene = scene
            if "target" not in scene.landmarks or not np.allclose(scene.landmarks["target"], centre):
                target_scene = _with_target(scene, centre)
            env = NeedleSteeringEnv(scenes=[target_scene], config=self.env_config)
            if self._model is None:
                # lazy: loads torch, stable-baselines3; needed only when this runs
                from needlesim.models import load_model

                self._model = load_model(self.model_path, env=env, algo=self.algo, device=self.config.device)
            else:
                # lazy: loads torch, stable-baselines3; needed only when this runs
                from needlesim.models import check_spaces

                check_spaces(self._model, env, source=f"model {self.model_path}")
            context = env._scene_context(0)

            for name in target_scene.obstacles:  # the FCL trees, as prepare_scene builds them
                mesh_object(target_scene, name)
            cached = (scene, context)
            self._contexts[key] = cached
        if self._actor is None:
            noise = self.config.noise_std if self.config.noise_std is not None else self.training_noise_std
            self._actor = NumpyActor(self._model, noise_std=noise, temperature=self.config.temperature)
        return cached[1]

    def _bank(self, contexts: list[Any]) -> Any:
        """The grid bank of ``contexts``, built once per set of scenes (set-up, not planning)."""

        key = tuple(id(c) for c in contexts)
        cached = self._banks.get(key)
        if cached is None or any(a is not b for a, b in zip(cached[0], contexts)):
            if len(contexts) > 1:  # the new bank adopts the grids: drop banks holding the old copies
                self._banks = {k: v for k, v in self._banks.items() if not set(k) & set(key)}
            cached = (list(contexts), GridBank([c.clearance for c in contexts]))
            self._banks[key] = cached
        return cached[1]

    def _grids(self, contexts: list[Any], path: str) -> Any:
        """The compiled rollout's tables of :meth:`_bank`'s bank (built once per bank, set-up;
        None when the rollout runs in numpy: ``path``, :func:`rollout_path` of ``contexts``)."""
        if path != "compiled":
            return None
        bank = self._bank(contexts)
        cached = self._grid_tables.get(id(bank))
        if cached is None or cached[0] is not bank:
            # lazy: the compiled rollout's driver is needed only when it runs
            from needlesim.planners.compiled_rollout import bank_tables

            cached = (bank, bank_tables(bank))
            self._grid_tables = {id(bank): cached}
        return cached[1]

    def plan_many(self, scene: "Scene", starts: Sequence[Any], target: Any = None) -> list[Plan]:
        """Plan from every start at once (INTERFACES.md): the fast batched rollout of
        :mod:`needlesim.planners.rollout`, each plan then validated from scratch.

        ``computation_time`` of each plan is the batch's rollout time divided by the number
        of rolled-out starts (``info["batch_rollout_s"]`` holds the whole). Starts the needle
        cannot take, or whose target is out of reach, get ``"no_plan"`` as in :meth:`plan`.
        A HER (goal-conditioned) model has no flat observation: it is planned one start at
        a time with :meth:`plan`.
        """
        return self.plan_problems([(scene, starts, target)])[0]

    def plan_problems(self, problems: Sequence[tuple["Scene", Sequence[Any], Any]]) -> list[list[Plan]]:
        """:meth:`plan_many` of several ``(scene, starts, target)`` problems in ONE batched
        rollout (needles on different scenes step together); a list of plan lists."""

        if self.her:
            return [[self.plan(scene, start, target) for start in starts] for scene, starts, target in problems]
        config = self.env_config
        common = {"step_length": config.step_length, "kappa": config.kappa}
        results: list[list[Plan | None]] = []
        contexts: list[Any] = []
        context_index: dict[int, int] = {}
        jobs: list[tuple[int, int, np.ndarray, Any]] = []  # (problem, slot, start pose (7,), scene)
        centres = []
        with _torch_threads(self.config.torch_threads):
            for p, (scene, starts, target) in enumerate(problems):
                centre = resolve_target(scene, target)
                centres.append(centre)
                plans: list[Plan | None] = []
                poses = [resolve_start(start) for start in starts]
                fine = _plain_starts(scene, poses)
                for pose, plain in zip(poses, fine):
                    problem = self._problem(scene, pose, centre, "starts", start_checked=plain)
                    if problem is not None:
                        plans.append(no_plan(self.name, pose, centre, config.target_radius, problem, **common))
                        continue
                    context = self._batch_context(scene, centre)
                    if id(context) not in context_index:
                        context_index[id(context)] = len(contexts)
                        contexts.append(context)
                    jobs.append((p, len(plans), pose.as_array(), context_index[id(context)]))
                    plans.append(None)
                results.append(plans)
            if jobs:
                self._roll_jobs(jobs, contexts, centres, results)
        return [[plan for plan in plans] for plans in results]  # type: ignore[misc]


    def _roll_jobs(self, jobs: list[tuple[int, int, np.ndarray, int]], contexts: list[Any],
                   centres: list[np.ndarray], results: list[list[Plan | None]]) -> None:
        """Roll ``config.samples`` needles per job out in one batch, choose each job's plan
        (see :class:`PolicyConfig`), validate it and put it in ``results[problem][slot]``."""
        config = self.env_config
        k = self.config.samples
        scene_of = np.repeat([j[3] for j in jobs], k)
        poses = np.repeat(np.stack([j[2] for j in jobs]), k, axis=0)  # (M, 7) start poses
        explore = np.tile(np.arange(k) > 0, len(jobs))
        path = rollout_path(config, self._actor, contexts)
        grids = self._grids(contexts, path)
        records, elapsed = rollout(contexts, scene_of, poses[:, :3], config, self._actor, self._bank(contexts),
                                   explore=explore, rng=np.random.default_rng(self.config.seed),
                                   quaternions=poses[:, 3:], grids=grids)
        share = elapsed / len(jobs)
        info = {"model_path": str(self.model_path), "deterministic": k == 1, "her": False,
                "observation": config.observation, "action_mode": config.action_mode,
                "rollout": "batched", "batch_size": len(jobs), "batch_rollout_s": elapsed, "samples": k,
                "temperature": self.config.temperature,
                "rollout_path": path}
        if self.config_note:
            info["note"] = self.config_note
        for index, (p, slot, _, c) in enumerate(jobs):
            scene = contexts[c].scene
            candidates = records[index * k:(index + 1) * k]
            results[p][slot] = self._choose(scene, candidates, centres[p], share, info)

    def _choose(self, scene: "Scene", candidates: list[dict[str, Any]], centre: np.ndarray, share: float,
                info: dict[str, Any]) -> Plan:
        """The validated plan of one problem from its rollout ``candidates`` (the deterministic
        one first): reached candidates by decreasing grid clearance, the first the exact
        validator accepts; else the deterministic one. Validating a candidate that is then
        rejected is part of the search and is timed; the returned plan's own validation is
        not (as for every planner)."""
        config = self.env_config
        finish = {"needle_radius": config.needle_radius, "max_insertion": config.max_insertion}
        reached = [i for i, r in enumerate(candidates) if r["termination"] == 1]
        order = sorted(reached, key=lambda i: (-candidates[i]["min_clearance"], i))
        searched = 0.0
        for i in order:
            began = time.perf_counter()
            plan = record_plan(candidates[i], centre, config, self.name, share + searched,
                               {**info, "candidate": i, "reached_candidates": len(reached)})
            plan = finish_plan(scene, plan, **finish, status=None)
            if plan.reached_target:  # the validator's verdict
                return plan
            searched += time.perf_counter() - began
        plan = record_plan(candidates[0], centre, config, self.name, share + searched,
                           {**info, "candidate": 0, "reached_candidates": len(reached)})
        return finish_plan(scene, plan, **finish, status=None if plan.reached_target else plan.status)


def _plain_starts(scene: "Scene", poses: Sequence[Any]) -> np.ndarray:
    """(M,) bool: starts that certainly pass :func:`start_problem` (inside the volume, outside
    every obstacle), tested for all at once; the others go through start_problem for its reason."""

    points = np.array([pose.position for pose in poses], dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    fine = scene.inside_volume(points)
    for name in scene.obstacles:
        fine &= ~scene.inside_structure(points, LABEL_IDS[name])
    return fine


def _with_target(scene: "Scene", target: np.ndarray) -> "Scene":
    """A shallow copy of ``scene`` whose ``"target"`` landmark is ``target``."""
    copied = copy.copy(scene)
    copied.landmarks = {**scene.landmarks, "target": np.asarray(target, dtype=np.float64)}
    return copied
