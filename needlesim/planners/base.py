"""The planner interface and the pieces every planner shares.

A planner turns ``(scene, start, target)`` into a :class:`needlesim.plan.Plan`::

    planner = make_planner("rrt", time_limit=5.0, seed=1)   # needlesim.planners.registry
    plan = planner.plan(scene, start)          # target: scene.landmarks["target"]

``start`` is a tip position (3,) in scene-frame mm, which starts in the paper's insertion
frame (pointing inferior, :data:`needlesim.kinematics.INSERTION_QUATERNION`), or a full
:class:`~needlesim.kinematics.Pose` / 7-vector ``(x, y, z, qx, qy, qz, qw)``.

Every planner validates its plan from scratch (:func:`needlesim.validation.validate_plan`)
before returning it: ``plan.reached_target`` is True only for a plan that passed, and
``plan.info["validation"]`` says why a plan failed. A start the needle cannot begin from
(outside the volume, inside an obstacle) or a target it cannot reach within the maximum
insertion gives status ``"no_plan"`` at once, never a search that runs to its time limit.

Importing this module stays light (no FCL, trimesh): the command line reads the planner
names from it to build ``needlesim --help``. The collision and validation layers below it
are imported inside the functions that use them.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import TYPE_CHECKING, Any, Protocol, Sequence, runtime_checkable

import numpy as np

from needlesim.kinematics import INSERTION_QUATERNION, Pose, tip_direction, wrap_angle
from needlesim.reachability import turning_gap
from needlesim.plan import Plan
from needlesim.task import PAPER_TASK
from needlesim.reachability import cached_solvability

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = [
    "MAX_INSERTION",
    "PLANNER_NAMES",
    "POLICY_ALGORITHMS",
    "POLICY_PLANNERS",
    "SAMPLED_POLICY_PLANNERS",
    "SEARCH_POLICY_PLANNERS",
    "DEFAULT_POLICY_SAMPLES",
    "DEFAULT_POLICY_TEMPERATURE",
    "OMPL_ALGORITHMS",
    "Planner",
    "no_plan",
    "resolve_start",
    "resolve_target",
    "prepare_scene",
    "oracle_problem",
    "start_problem",
    "target_problem",
    "turning_gap",
    "finish_plan",
    "wrap_angle",
    "bevel_angles",
    "plan_candidates",
]

MAX_INSERTION = PAPER_TASK.max_insertion
"""Maximum insertion depth in mm (:data:`needlesim.task.PAPER_TASK`; kept for callers)."""

OMPL_ALGORITHMS = ("rrt", "est", "kpiece")
"""OMPL control-based planners that can be constructed from Python (docs/planners.md)."""

POLICY_ALGORITHMS = ("sac", "ppo", "ddpg")
"""Trained stable-baselines3 policies (paper IV-B)."""

SAMPLED_POLICY_PLANNERS = tuple(f"{algo}-sampled" for algo in POLICY_ALGORITHMS)
"""The same policies with :data:`DEFAULT_POLICY_SAMPLES` rollouts per problem, the best valid
one kept (``PolicyConfig.samples``; not in the paper)."""

DEFAULT_POLICY_SAMPLES = 32
"""Rollouts per problem of the ``<algo>-sampled`` planners."""

DEFAULT_POLICY_TEMPERATURE = {"sac": 3.0, "ppo": 4.0, "ddpg": 3.0}
"""``PolicyConfig.temperature`` of the ``<algo>-sampled`` planners, chosen on the cohort's
train split for the shipped models (benchmarks/results/policy_sampling.md)."""

SEARCH_POLICY_PLANNERS = tuple(f"{algo}-search" for algo in POLICY_ALGORITHMS)
"""Policy-guided search (:mod:`needlesim.planners.search`): the policy's rollouts as proposals,
its critic ranking the nodes to branch from, fastrrt as the fallback (not in the paper)."""

POLICY_PLANNERS = POLICY_ALGORITHMS + SAMPLED_POLICY_PLANNERS + SEARCH_POLICY_PLANNERS
"""Every planner name that rolls out a trained policy."""

SAMPLING_ALGORITHMS = ("fastrrt", "aorrt")
"""Batched numpy sampling planners (:mod:`needlesim.planners.sampling`)."""

RESOLUTION_ALGORITHMS = ("rcs",)
"""Resolution-complete search over the control lattice (:mod:`needlesim.planners.rcs`)."""

SEARCH_ALGORITHMS = SAMPLING_ALGORITHMS + RESOLUTION_ALGORITHMS
"""The numeric search planners with a needle model (``needle``) and their own 1 s time limit."""

PLANNER_NAMES = OMPL_ALGORITHMS + POLICY_PLANNERS + ("straight",) + SEARCH_ALGORITHMS
"""Every name :func:`needlesim.planners.make_planner` accepts."""


@runtime_checkable
class Planner(Protocol):
    """Anything with a ``name`` and ``plan(scene, start, target=None) -> Plan``."""

    name: str

    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Plan from ``start`` to the target sphere around ``target`` (scene-frame mm)."""
        ...


def plan_candidates(planner: Planner, scene: "Scene", starts: Sequence[Any], target: Any = None) -> list[Plan]:
    """One validated plan per start in ``starts`` (the batched entry point of the entry search).

    Calls ``planner.plan_many(scene, starts, target)`` when the planner defines it (planners
    that can plan several starts at once: the straight needle, the OMPL planners, batched
    policies), else loops ``planner.plan(scene, start, target)``. Either way the result is a
    list of ``len(starts)`` plans in the order of ``starts``.

    Raises:
        ValueError: if ``plan_many`` returns another number of plans than starts given.
    """
    starts = list(starts)
    many = getattr(planner, "plan_many", None)
    if callable(many):
        plans = list(many(scene, starts, target))
        if len(plans) != len(starts):
            raise ValueError(f"{getattr(planner, 'name', planner)!r}.plan_many returned {len(plans)} plans for "
                             f"{len(starts)} starts")
        return plans
    return [planner.plan(scene, start, target) for start in starts]



# ---------------------------------------------------------------------------- inputs
def resolve_start(start: Any) -> Pose:
    """The start pose: a Pose as is, a 7-vector as a pose, a 3-vector in the insertion frame.

    Raises:
        ValueError: if ``start`` is not a finite 3- or 7-vector or a Pose.
    """
    if isinstance(start, Pose):
        return start
    array = np.asarray(start, dtype=np.float64).reshape(-1)
    if array.shape == (3,):
        if not np.all(np.isfinite(array)):
            raise ValueError(f"start must be finite, got {array.tolist()}")
        return Pose(array, INSERTION_QUATERNION)
    if array.shape == (7,):
        try:
            return Pose.from_array(array)
        except ValueError as error:
            raise ValueError(f"start pose is invalid: {error}") from None
    raise ValueError(f"start must be a position (3,), a pose (7,) or a Pose, got shape {array.shape}")


def resolve_target(scene: "Scene", target: Any) -> np.ndarray:
    """``target`` as a (3,) array, defaulting to ``scene.landmarks["target"]``.

    Raises:
        ValueError: if no target is given and the scene has no ``"target"`` landmark, or the
            target is not a finite 3-vector.
    """
    if target is None:
        if "target" not in scene.landmarks:
            raise ValueError(
                "no target given and the scene has no 'target' landmark; "
                f"its landmarks are {sorted(scene.landmarks)}"
            )
        target = scene.landmarks["target"]
    array = np.asarray(target, dtype=np.float64).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"target must be a finite (3,) point in mm, got {np.asarray(target).tolist()}")
    return array


def start_problem(scene: "Scene", pose: Pose) -> str | None:
    """Why the needle cannot start at ``pose`` (outside the volume, inside an obstacle), or None."""
    position = pose.position
    if not bool(scene.inside_volume(position)[0]):
        return f"start {np.round(position, 3).tolist()} mm is outside the volume {np.round(scene.bounds, 1).tolist()}"
    inside = scene.obstacle_at(position)[0]
    if inside is not None:
        return f"start {np.round(position, 3).tolist()} mm is inside the {inside}"
    return None


def target_problem(
    scene: "Scene", pose: Pose, target: np.ndarray, target_radius: float, max_insertion: float,
    kappa: float | None = None,
) -> str | None:
    """Why the target sphere is out of reach from ``pose`` (necessary tests), or None.

    The target centre must lie inside the volume; the tip travels at least the straight
    distance, so a sphere whose nearest point is farther than ``max_insertion`` mm cannot
    be reached; and with curvature ``kappa`` (None: skip this test) a sphere wholly inside
    the turning torus of the start pose cannot be reached either (:func:`turning_gap`).
    """
    if not bool(scene.inside_volume(target)[0]):
        return f"target {np.round(target, 3).tolist()} mm is outside the volume {np.round(scene.bounds, 1).tolist()}"
    gap = float(np.linalg.norm(target - pose.position)) - target_radius
    if gap > max_insertion:
        return (
            f"target is {gap:.1f} mm beyond its sphere's surface from the start, more than the "
            f"maximum insertion of {max_insertion:g} mm"
        )
    if kappa is not None and max_insertion < math.pi / max(kappa, 1e-12):
        direction = tip_direction(pose)
        turn = turning_gap(pose.position.tolist(), direction.tolist(), target.tolist(), kappa)
        if turn < -target_radius:
            return (
                f"target is out of the needle's reach from this start: it lies {-turn - target_radius:.1f} mm "
                f"inside the turning torus of curvature {kappa:g} /mm around the insertion direction "
                f"{np.round(direction, 3).tolist()} (it would need to bend more sharply than the needle can)"
            )
    return None


def oracle_problem(
    scene: "Scene", pose: Pose, target: np.ndarray, *, radius: float, needle_radius: float, kappa: float,
    step_length: float, max_insertion: float,
) -> tuple[str | None, dict[str, str]]:
    """The solvability oracle's verdict on a problem that passed :func:`target_problem`:
    ``(reason, verdict)`` with ``reason`` None unless the oracle proves it unsolvable
    (:func:`needlesim.reachability.solvability`; memoised on the scene). ``verdict`` is the
    JSON-able verdict recorded in ``plan.info["oracle"]``."""

    verdict = cached_solvability(scene, pose, target, target_radius=radius, needle_radius=needle_radius,
                                 kappa=kappa, step_length=step_length, max_insertion=max_insertion)
    reason = f"the solvability oracle proves no plan exists: {verdict.reason}" if verdict.unreachable else None
    return reason, verdict.to_dict()


def prepare_scene(scene: "Scene", pose: Pose) -> None:
    """Build the scene's lazy collision structures before a timed plan.

    The FCL BVH of each obstacle mesh is built by the first collision query on a scene
    (0.03-3 s, docs/measurements.md); like the meshes themselves it is scene preparation, not
    planning, so every planner calls this before its clock starts. ``pose`` must be a
    valid start (:func:`start_problem` passed).
    """
    from needlesim.collision import check_step  # lazy: FCL/trimesh, see the module docstring

    check_step(scene, pose, 0.0)


# ---------------------------------------------------------------------------- outputs
def bevel_angles(rolls: Sequence[float] | np.ndarray) -> np.ndarray:
    """Absolute bevel angles (n,) after each roll increment, relative to the insertion
    frame (the bevel starts at 0), wrapped into [-pi, pi)."""
    return wrap_angle(np.cumsum(np.asarray(rolls, dtype=np.float64)))


def no_plan(
    name: str, start: Pose, target: np.ndarray, target_radius: float, reason: str, *,
    step_length: float, kappa: float, computation_time: float = 0.0, status: str = "no_plan",
    info: dict[str, Any] | None = None,
) -> Plan:
    """A zero-step plan that says why there is no plan (``info["reason"]``)."""
    details = {"reason": reason}
    if info:
        details.update(info)
    details["validation"] = {"valid": False, "reason": reason}
    log.debug("%s: %s from %s mm after %.3f s: %s", name, status, np.round(start.position, 1).tolist(),
              computation_time, reason)
    return Plan(
        poses=start.as_array()[None, :], actions=np.zeros(0), rolls=np.zeros(0), target=target,
        step_length=step_length, kappa=kappa, planner=name, computation_time=computation_time,
        reached_target=False, status=status, target_radius=target_radius, info=details,
    )


def finish_plan(
    scene: "Scene", plan: Plan, *, needle_radius: float, max_insertion: float, status: str | None = None,
    entry_exemption: float = 0.0, tissue_model: Any = "uniform",
) -> Plan:
    """Validate ``plan`` from scratch and return it with the verdict recorded.

    ``reached_target`` becomes the validator's verdict; a plan that claimed success but
    failed validation gets the failure as its status (``"collision"``, ``"out_of_bounds"``,
    ``"max_depth"``); ``info["validation"]`` holds the result. ``status`` (optional) is the
    planner's own status for a plan that did not reach the target. ``entry_exemption``
    (mm) and ``tissue_model`` are passed to the validator. A target centre inside an obstacle is flagged as
    ``info["target_obstacle"]`` (the obstacle's name).
    """
    from needlesim.validation import validate_plan  # lazy: FCL/trimesh, see the module docstring

    result = validate_plan(scene, plan, needle_radius=needle_radius, max_insertion=max_insertion,
                           entry_exemption=entry_exemption, tissue_model=tissue_model)
    info = dict(plan.info)
    info["validation"] = result.to_dict()
    if bool(scene.inside_volume(plan.target)[0]):
        inside = scene.obstacle_at(plan.target)[0]
        if inside is not None:
            info["target_obstacle"] = inside  # flagged: reaching the sphere may be possible, its centre is not free
    if result.valid:
        new_status = "reached"
    elif status is not None:
        new_status = status
    else:
        new_status = result.status
    log.debug("%s: %s, %d steps in %.3f s from %s mm; validation: %s", plan.planner, new_status, plan.n_steps,
              plan.computation_time, np.round(plan.positions[0], 1).tolist(), info["validation"].get("reason"))
    return dataclasses.replace(plan, reached_target=result.valid, status=new_status, info=info)
