"""Execute one problem on the noisy needle in one of three modes (issue 25).

The needle is a :class:`~needlesim.env.NeedleSteeringEnv` with execution noise (and,
optionally, the tissue model): the environment's exact swept check decides collisions on
the true, noisy path and its arc-sphere test decides success. Three ways to execute:

- ``"open-loop"``: a plan made on the exact model is replayed, its roll increments one per
  step, whatever the needle really does (:func:`execute_open_loop`);
- ``"replan"``: the planner plans from the start, then replans from the *tracked* tip pose
  (what the tracker reports, not the truth) every ``k`` steps with the insertion depth
  left, as Patil et al. (T-RO 2014) did with a fast RRT; when a replan fails the rest of
  the previous plan is kept (:func:`execute_replan`);
- ``"closed-loop"``: a trained policy acts on its observation of the tracked state at every
  step (:func:`execute_policy`).

Every mode records the same :class:`Execution`: success, the closest approach of the true
path to the target centre (``target_error_mm``), the exact minimum clearance of the true
path (:func:`needlesim.distance.path_clearance` on its arcs), and the compute spent while
the needle is in the tissue (``online_compute_s``: replanning or policy inference; an
open-loop plan is computed before insertion, ``initial_compute_s``). The executions of one
problem with the same ``noise_seed`` share the noise: the same curvature scale of the
insertion and the same per-step draws, step by step.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from needlesim.distance import path_clearance
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.plan import Plan

__all__ = ["MODES", "Execution", "PolicyActor", "Replanner", "execute_open_loop", "execute_policy", "execute_replan", "execution_env"]

MODES = ("open-loop", "replan", "closed-loop")
"""The three ways to execute a problem (module docstring)."""

_POINTS_PER_STEP = 8  # arc samples per step of the true path (clearance, target error)


@dataclass(frozen=True)
class Execution:
    """One execution of a problem on the noisy needle.

    Attributes:
        planner: planner or policy name; mode: one of :data:`MODES`.
        success: the true path reached the target sphere without touching an obstacle.
        termination: the environment's ending (``"target"``, ``"obstacle"``,
            ``"out_of_bounds"``, ``"max_depth"``) or ``"stopped"`` (the plan ran out first).
        target_error_mm: closest approach of the true path to the target centre, mm.
        min_clearance_mm: exact minimum clearance of the true path to the obstacles, mm.
        n_steps: steps executed.
        online_compute_s: compute while inserting (replans, policy calls), s.
        initial_compute_s: compute of the plan made before insertion, s (0 for a policy).
        replans: replans run (successful or not); replans_failed: those that found no plan.
        path: (P, 3) mm, the true path's dense points (not written to CSV).
    """

    planner: str
    mode: str
    success: bool
    termination: str
    target_error_mm: float
    min_clearance_mm: float
    n_steps: int
    online_compute_s: float
    initial_compute_s: float
    replans: int = 0
    replans_failed: int = 0
    path: np.ndarray | None = None

    @property
    def compute_per_step_s(self) -> float:
        """Online compute per executed step, s (0 for open-loop replay)."""
        return self.online_compute_s / self.n_steps if self.n_steps else math.nan

    def row(self) -> dict[str, Any]:
        """The ``noisy.csv`` columns of this execution."""
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "path"}
        data["compute_per_step_s"] = self.compute_per_step_s
        return data


def execution_env(scene: Any, config: EnvConfig) -> NeedleSteeringEnv:
    """The noisy needle on one scene (``config`` carries the noise and tissue model)."""
    return NeedleSteeringEnv([scene], config)


def _increment_config(config: EnvConfig) -> EnvConfig:
    """``config`` with roll-increment actions (what a plan's rolls are) and the cheap paper observation."""
    return dataclasses.replace(config, action_mode="increment", observation="paper")


def _finish(env: NeedleSteeringEnv, planner: str, mode: str, online: float, initial: float,
            replans: int = 0, failed: int = 0) -> Execution:
    termination = env.termination or "stopped"
    points = env.path_points(_POINTS_PER_STEP)
    target = env.target
    error = float(np.min(np.linalg.norm(points - target, axis=1)))
    clearance = float(path_clearance(env.scene, points).min_distance) if env.scene.obstacles else math.inf
    return Execution(planner=planner, mode=mode, success=termination == "target", termination=termination,
                     target_error_mm=error, min_clearance_mm=clearance, n_steps=(len(points) - 1) // _POINTS_PER_STEP,
                     online_compute_s=online, initial_compute_s=initial, replans=replans, replans_failed=failed,
                     path=points)


def _roll_action(roll: float, max_angle: float) -> np.ndarray:
    return np.array([min(max(float(roll) / max_angle, -1.0), 1.0)])


def execute_open_loop(env: NeedleSteeringEnv, start: np.ndarray, plan: Plan, noise_seed: int) -> Execution:
    """Replay ``plan``'s roll increments on ``env`` (an increment-action env, see
    :func:`needlesim.evaluation.noisy_protocol`) from ``start`` under noise ``noise_seed``."""
    env.reset(options={"scene": 0, "start": start, "noise_seed": int(noise_seed)})
    for roll in plan.rolls:
        _, _, terminated, _, _ = env.step(_roll_action(roll, env.config.max_angle))
        if terminated:
            break
    return _finish(env, plan.planner, "open-loop", 0.0, float(plan.computation_time))


def execute_replan(env: NeedleSteeringEnv, start: np.ndarray, plan: Plan, noise_seed: int,
                   replan: Callable[[Any, float, list[float]], list[float] | None], every: int = 1) -> Execution:
    """Execute ``plan`` and replan every ``every`` steps from the tracked tip pose.

    ``replan(pose, max_insertion, rolls)`` (e.g. a :class:`Replanner`) returns the roll
    increments to go on with from ``pose`` (a Pose, the tracked one) with at most
    ``max_insertion`` mm left, given the current plan's remaining ``rolls``, or None to keep
    them (no path found); its wall time counts as online compute.
    """
    if every < 1:
        raise ValueError(f"replan every must be >= 1 step, got {every}")
    env.reset(options={"scene": 0, "start": start, "noise_seed": int(noise_seed)})
    queue = list(plan.rolls)
    online, replans, failed, done = 0.0, 0, 0, 0
    while queue:
        _, _, terminated, _, _ = env.step(_roll_action(queue.pop(0), env.config.max_angle))
        done += 1
        if terminated:
            break
        left = env.config.max_insertion - env.insertion_depth
        if done % every == 0 and left >= env.config.step_length - 1e-9:
            began = time.perf_counter()
            fresh = replan(env.tracked_pose, left, queue)
            online += time.perf_counter() - began
            replans += 1
            if fresh is None:
                failed += 1
            else:
                queue = list(fresh)
    return _finish(env, plan.planner, "replan", online, float(plan.computation_time), replans, failed)


class PolicyActor:
    """The deterministic action of an SB3 model for one observation, without ``predict``'s
    wrapping: the policy network's ``_predict`` under ``torch.no_grad``, then the same
    unscaling (squashed policies, e.g. SAC) or clipping to the action box (e.g. PPO) that
    ``BasePolicy.predict`` applies, so the actions equal ``model.predict(obs,
    deterministic=True)``'s (tests/test_noise.py) at a fraction of its Python overhead.
    """

    def __init__(self, model: Any) -> None:
        # lazy: torch loads only with a policy
        import torch

        self._torch = torch
        self.policy = model.policy
        self.policy.set_training_mode(False)
        space = self.policy.action_space
        self._low, self._high = space.low, space.high

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            tensor = self._torch.as_tensor(np.asarray(observation, dtype=np.float32)[None])
            action = self.policy._predict(tensor, deterministic=True).cpu().numpy().reshape(-1)
        if self.policy.squash_output:
            return self.policy.unscale_action(action)
        return np.clip(action, self._low, self._high)


def execute_policy(env: NeedleSteeringEnv, start: np.ndarray, actor: Callable[[np.ndarray], np.ndarray],
                   noise_seed: int, name: str) -> Execution:
    """Run a policy closed-loop from ``start``: ``actor(observation) -> action`` (e.g. a
    :class:`PolicyActor`) on the observation of the tracked state, once per step."""
    observation, _ = env.reset(options={"scene": 0, "start": start, "noise_seed": int(noise_seed)})
    online = 0.0
    for _ in range(env.config.max_steps):
        began = time.perf_counter()
        action = actor(observation)
        online += time.perf_counter() - began
        observation, _, terminated, _, _ = env.step(action)
        if terminated:
            break
    return _finish(env, name, "closed-loop", online, 0.0)


@dataclass
class Replanner:
    """The ``replan`` mode's controller step: keep the rest of the current plan while it
    still works from the tracked pose, else search a new one (Patil et al. T-RO 2014
    replan every step; keeping a plan that still reaches the target is the cheap half).

    ``__call__(pose, left, rolls)`` returns the roll increments to execute from ``pose``
    (the tracked tip) with ``left`` mm of insertion left, given the current plan's remaining
    ``rolls``: those rolls when, replayed from ``pose`` with the exact kinematics (at the
    tissue's curvature under the ``"labels"`` model) and the exact swept check, they stay
    obstacle-free and end within ``keep_radius`` mm of the target centre; else the rolls of
    ``search(pose, left)`` if it reaches the target; else None (keep the old rolls).

    Attributes:
        scene: the scene; target: (3,) mm target centre; keep_radius: mm.
        search: ``(pose, max_insertion) -> Plan`` (e.g. fastrrt without re-validation).
        kappa: the needle's curvature (mm^-1); tissue: a TissueTable or None (uniform).
        step_length: mm; needle_radius: mm.
    """

    scene: Any
    target: np.ndarray
    keep_radius: float
    search: Callable[[Any, float], Plan]
    kappa: float
    step_length: float
    needle_radius: float = 0.0
    tissue: Any = None
    searches: int = 0

    def keeps(self, pose: Any, rolls: Sequence[float]) -> bool:
        """Whether ``rolls`` replayed from ``pose`` stay clear and end within ``keep_radius``."""
        # lazy: FCL objects of the scene
        from needlesim.collision import advance
        from needlesim.tissue import tissue_curvature

        if not len(rolls):
            return False
        for roll in rolls:
            kappa = (self.kappa if self.tissue is None
                     else float(tissue_curvature(self.scene, self.tissue, pose.position)[0]))
            pose, contact = advance(self.scene, pose, float(roll), self.step_length, kappa, self.needle_radius)
            if contact.hit:
                return False
        return float(np.linalg.norm(pose.position - self.target)) <= self.keep_radius

    def __call__(self, pose: Any, left: float, rolls: Sequence[float]) -> list[float] | None:
        usable = list(rolls)[: int(math.floor(left / self.step_length + 1e-9))]
        if self.keeps(pose, usable):
            return usable
        self.searches += 1
        fresh = self.search(pose, left)
        return list(fresh.rolls) if fresh.reached_target and fresh.n_steps else None
