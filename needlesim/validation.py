"""Re-check any plan from scratch: the paper's nonholonomic motion validator (IV-B).

:func:`validate_plan` trusts nothing the planner says. It replays the plan's roll
increments through :func:`needlesim.kinematics.step` and checks, in path order:

1. the start lies inside the volume and not inside an obstacle (label volume, with the
   inside test that follows the meshes: :meth:`needlesim.scene.Scene.in_obstacle`);
2. every pose is the kinematics step of the one before (5 mm arcs at the plan's kappa, or
   at its per-step ``curvatures`` for a variable-curvature needle, each in [0, kappa]),
   and every bevel angle is the previous one plus the roll (mod 2 pi, from 0);
3. every swept step is free of the ventricles and vessels
   (:func:`needlesim.collision.check_step`, exact swept capsule against the structures'
   surfaces, ``needle_radius``: clearance from the shaft surface), which also refuses a step
   that starts inside one (the environment's rule); with ``entry_exemption`` > 0, contact
   within that many mm of the entry point is ignored (:func:`needlesim.collision.check_step_exempt`);
4. the whole dense arc stays inside the volume;
5. the insertion is at most ``max_insertion`` (the task's, :class:`needlesim.task.TaskSpec`);
   with ``tissue_model="labels"`` (or a tissue table) every step's curvature is also checked
   against the tissue at its start (:mod:`needlesim.tissue`): equal to it for a constant
   needle, at most it for a variable one (``plan.info["needle"] == "variable"``);
6. the tip ends inside the target sphere (``|tip - target| <= target_radius``).

The first failure along the path is the verdict; ``valid`` is True only if all six hold.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from needlesim.kinematics import step_batch, wrap_angle
from needlesim.collision import check_step_exempt
from needlesim.needle import check_exemption
from needlesim.plan import Plan
from needlesim.task import PAPER_TASK
from needlesim.tissue import TISSUE_CLASSES, resolve_tissue_model, tissue_curvature

if TYPE_CHECKING:
    from needlesim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["ValidationResult", "check_entry_clearance", "check_plan_in_scene", "revalidated", "validate_plan",
           "recorded_verdict", "POSITION_TOLERANCE", "ANGLE_TOLERANCE", "SCENE_MARGIN_MM"]

SCENE_MARGIN_MM = 5.0
"""How far (mm) a plan's poses and target may lie outside a scene's volume box before the plan
is refused as not belonging to the scene (:func:`check_plan_in_scene`)."""

POSITION_TOLERANCE = 1e-6
"""Largest accepted gap (mm) between a plan's pose and the replayed kinematics step."""

ANGLE_TOLERANCE = 1e-6
"""Largest accepted quaternion / bevel-angle mismatch (unitless / rad)."""

FAILURES = ("kinematics", "actions", "collision", "out_of_bounds", "max_depth", "missed_target")
"""Values of :attr:`ValidationResult.failure` for an invalid plan (None when valid)."""

_PLAN_STATUS = {
    "kinematics": "no_plan", "actions": "no_plan", "collision": "collision",
    "out_of_bounds": "out_of_bounds", "max_depth": "max_depth", "missed_target": "max_depth",
}


@dataclass(frozen=True)
class ValidationResult:
    """Verdict of :func:`validate_plan`.

    Attributes:
        valid: every check passed, including ending in the target sphere.
        reason: ``"ok"`` or a sentence naming the first failure (step, structure, numbers).
        failure: one of :data:`FAILURES`, or None when valid.
        step: index of the failing step (0-based), or None.
        structure: obstacle touched, or None.
        reached_target: the last pose lies inside the target sphere.
        final_distance: distance (mm) from the last tip position to the target centre.
        insertion_depth: inserted length (mm) = steps x step length.
        n_steps: number of steps.
        max_position_error: largest pose-vs-replay gap (mm) over the steps.
    """

    valid: bool
    reason: str
    failure: str | None
    step: int | None
    structure: str | None
    reached_target: bool
    final_distance: float
    insertion_depth: float
    n_steps: int
    max_position_error: float

    @property
    def status(self) -> str:
        """The :data:`needlesim.plan.STATUSES` value that fits this verdict."""
        return "reached" if self.valid else _PLAN_STATUS[self.failure or "missed_target"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict of the fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ValidationResult":
        """Inverse of :meth:`to_dict`; raises ValueError naming missing or unknown keys."""
        names = {f.name for f in fields(cls)}
        missing, unknown = sorted(names - set(data)), sorted(set(data) - names)
        if missing or unknown:
            raise ValueError(f"a validation verdict needs the keys {sorted(names)}; missing {missing}, unknown {unknown}")
        return cls(**data)


def recorded_verdict(plan: Plan) -> ValidationResult | None:
    """The validator's verdict a plan carries (``plan.info["validation"]``), or None.

    Every needlesim planner validates its plan once, from scratch, and records the verdict
    there (:func:`needlesim.planners.base.finish_plan`); later stages (the evaluation, the
    command line) read it back instead of validating again. A plan without a full verdict
    (a zero-step ``"no_plan"`` only notes why it has no plan, a third-party planner may
    record nothing) gives None: validate it with :func:`validate_plan`.
    """
    data = plan.info.get("validation")
    if not isinstance(data, Mapping) or set(data) != {f.name for f in fields(ValidationResult)}:
        return None
    return ValidationResult.from_dict(data)


def _kinematic_errors(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """Per-step position (mm) and quaternion errors of the poses against the replay."""
    poses = plan.poses
    kappa = plan.kappa if plan.curvatures is None else plan.curvatures
    positions, quaternions = step_batch(poses[:-1, :3], poses[:-1, 3:], plan.rolls, plan.step_length, kappa)
    position_error = np.linalg.norm(positions - poses[1:, :3], axis=1)
    q = poses[1:, 3:]
    quaternion_error = np.minimum(np.linalg.norm(quaternions - q, axis=1), np.linalg.norm(quaternions + q, axis=1))
    return position_error, quaternion_error


def _action_errors(plan: Plan) -> np.ndarray:
    """Per-step mismatch (rad, wrapped) between ``actions[k] - actions[k-1]`` and ``rolls[k]``."""
    previous = np.concatenate([[0.0], plan.actions[:-1]])
    difference = plan.actions - previous - plan.rolls
    return np.abs(wrap_angle(difference))


def validate_plan(
    scene: "Scene",
    plan: Plan,
    needle_radius: float = PAPER_TASK.needle_radius,
    *,
    max_insertion: float = PAPER_TASK.max_insertion,
    target: Any = None,
    target_radius: float | None = None,
    entry_exemption: float = PAPER_TASK.entry_exemption,
    tissue_model: Any = "uniform",
) -> ValidationResult:
    """Re-check ``plan`` in ``scene`` from scratch (see the module docstring).

    Args:
        scene: the collision scene the plan is for.
        plan: the plan; its own ``step_length``, ``kappa``, ``target``, ``target_radius``
            are used unless overridden.
        needle_radius: needle radius in mm (0: the tip as a point, as in the paper).
        max_insertion: largest accepted insertion depth, mm (:class:`needlesim.task.TaskSpec`).
        target: (3,) target centre in mm to check against instead of ``plan.target``.
        target_radius: target sphere radius in mm instead of ``plan.target_radius``.
        entry_exemption: obstacle contact within this many mm of the entry point (the
            plan's first position) is ignored (0: the paper's rule).
        tissue_model: ``"uniform"`` (the paper), ``"labels"`` or a tissue table: the curvature
            each step must have where it starts (:func:`needlesim.tissue.resolve_tissue_model`).

    Raises:
        ValueError: for a negative or non-finite ``needle_radius``/``max_insertion``/
            ``target_radius``/``entry_exemption``, or a target that is not a finite 3-vector.
    """
    if not isinstance(plan, Plan):
        raise TypeError(f"plan must be a needlesim.plan.Plan, got {type(plan).__name__}")
    for name, value in (("needle_radius", needle_radius), ("max_insertion", max_insertion)):
        if not math.isfinite(float(value)) or float(value) < 0:
            raise ValueError(f"{name} must be finite and >= 0, got {value}")
    centre = plan.target if target is None else np.asarray(target, dtype=np.float64).reshape(-1)
    if centre.shape != (3,) or not np.all(np.isfinite(centre)):
        raise ValueError(f"target must be a finite (3,) point, got {np.asarray(target).tolist()}")
    exemption = check_exemption(entry_exemption)
    sphere = plan.target_radius if target_radius is None else float(target_radius)
    if not math.isfinite(sphere) or sphere < 0:
        raise ValueError(f"target_radius must be finite and >= 0, got {target_radius}")

    n = plan.n_steps
    depth = n * plan.step_length
    final_distance = float(np.linalg.norm(plan.positions[-1] - centre))
    reached = final_distance <= sphere
    position_error, quaternion_error = (np.zeros(0), np.zeros(0)) if n == 0 else _kinematic_errors(plan)
    max_error = float(position_error.max()) if n else 0.0

    def verdict(failure: str | None, reason: str, step: int | None = None, structure: str | None = None) -> ValidationResult:
        return ValidationResult(
            valid=failure is None, reason=reason, failure=failure, step=step, structure=structure,
            reached_target=reached, final_distance=final_distance, insertion_depth=depth,
            n_steps=n, max_position_error=max_error,
        )

    start = plan.positions[0]
    if not bool(scene.inside_volume(start)[0]):
        return verdict("out_of_bounds", f"the start {np.round(start, 3).tolist()} mm is outside the volume")
    inside = scene.obstacle_at(start)[0] if exemption == 0.0 else None
    if inside is not None:
        return verdict("collision", f"the start lies inside the {inside}", 0, inside)

    kappas = plan.step_curvatures()
    too_sharp = np.nonzero(kappas > plan.kappa * (1.0 + 1e-9) + 1e-15)[0]
    if too_sharp.size:
        k = int(too_sharp[0])
        return verdict(
            "kinematics",
            f"step {k}: curvature {kappas[k]:.6g} /mm exceeds the needle's maximum kappa {plan.kappa:g} /mm",
            k,
        )

    table = resolve_tissue_model(tissue_model, plan.kappa)
    if table is not None and n:
        expected = tissue_curvature(scene, table, plan.positions[:-1])
        variable = plan.info.get("needle") == "variable"
        off = kappas > expected * (1.0 + 1e-9) + 1e-15 if variable else np.abs(kappas - expected) > 1e-9 * expected + 1e-15
        wrong = np.nonzero(off)[0]
        if wrong.size:
            k = int(wrong[0])
            name = TISSUE_CLASSES[int(np.argmin(np.abs(table.values - expected[k])))]
            return verdict(
                "kinematics",
                f"step {k}: curvature {kappas[k]:.6g} /mm does not fit the tissue at its start ({name}: "
                f"{expected[k]:.6g} /mm, tissue model 'labels')",
                k,
            )

    bad = np.nonzero((position_error > POSITION_TOLERANCE) | (quaternion_error > ANGLE_TOLERANCE))[0]
    if bad.size:
        k = int(bad[0])
        return verdict(
            "kinematics",
            f"step {k}: pose {k + 1} is {position_error[k]:.3g} mm / {quaternion_error[k]:.3g} (quaternion) "
            f"from the kinematics step of pose {k} with roll {plan.rolls[k]:.6g} rad "
            f"(length {plan.step_length:g} mm, kappa {kappas[k]:g} /mm)",
            k,
        )
    action_error = _action_errors(plan) if n else np.zeros(0)
    bad = np.nonzero(action_error > ANGLE_TOLERANCE)[0]
    if bad.size:
        k = int(bad[0])
        return verdict(
            "actions",
            f"step {k}: bevel angle {plan.actions[k]:.6g} rad is not the previous angle plus the "
            f"roll {plan.rolls[k]:.6g} rad (mismatch {action_error[k]:.3g} rad)",
            k,
        )

    points_per_step = 8
    outside = np.nonzero(~scene.inside_volume(plan.dense_points(points_per_step)))[0]
    first_outside = int((outside[0] - 1) // points_per_step) if outside.size else n
    for k in range(n):
        if k == first_outside:
            return verdict("out_of_bounds", f"step {k} leaves the volume", k)
        hit = check_step_exempt(scene, plan.pose(k), float(plan.rolls[k]), plan.step_length, float(kappas[k]),
                                needle_radius, start, exemption)
        if hit.hit:
            return verdict(
                "collision",
                f"step {k} touches the {hit.structure} at {hit.fraction:.3f} of the step",
                k, hit.structure,
            )
    if depth > max_insertion + 1e-9:
        return verdict(
            "max_depth", f"the insertion of {depth:g} mm ({n} steps) exceeds the maximum {max_insertion:g} mm"
        )
    if not reached:
        return verdict(
            "missed_target",
            f"the tip ends {final_distance:.2f} mm from the target centre, outside its {sphere:g} mm sphere",
        )
    return verdict(None, "ok")


def check_entry_clearance(scene: "Scene", position: np.ndarray, needle_radius: float,
                          exemption: float = 0.0) -> None:
    """Raise ValueError when a needle of ``needle_radius`` mm cannot start at ``position``.

    With no entry exemption the shaft surface at the entry must lie outside every obstacle:
    the exact clearance of the entry point (:func:`needlesim.distance.clearance`) must be at
    least the radius. The message says by how much the radius is too large. With an
    exemption the entry is exempt (a burr hole) and nothing is checked.
    """
    radius = float(needle_radius)
    if not math.isfinite(radius) or radius < 0.0:
        raise ValueError(f"needle radius must be >= 0 mm, got {radius!r}")
    if check_exemption(exemption) > 0.0 or radius == 0.0:
        return
    from needlesim.distance import clearance  # lazy: FCL meshes

    result = clearance(scene, np.asarray(position, dtype=np.float64))
    gap = float(result.distance[0])
    if gap < radius:
        raise ValueError(
            f"needle radius {radius:g} mm is too large for the entry {np.round(position, 3).tolist()} mm: "
            f"it lies {gap:.3f} mm from the {result.structure[0]}, so the shaft surface starts "
            f"{radius - gap:.3f} mm inside it (use a radius <= {max(gap, 0.0):.3f} mm or an entry exemption)"
        )


def check_plan_in_scene(scene: "Scene", plan: Plan, name: str, tolerance_mm: float = SCENE_MARGIN_MM) -> None:
    """Raise ``ValueError`` (naming ``name``, e.g. the plan file) when any pose or the target of
    ``plan`` lies more than ``tolerance_mm`` outside ``scene``'s volume box: a plan of another
    scene, or a corrupt one (a pose at 1e300 mm)."""
    bounds = np.asarray(scene.bounds, dtype=np.float64)
    points = np.vstack([plan.positions, plan.target[None]])
    outside = np.any((points < bounds[0] - tolerance_mm) | (points > bounds[1] + tolerance_mm), axis=1)
    if outside.any():
        index = int(np.argmax(outside))
        what = "target" if index == len(points) - 1 else f"pose {index}"
        raise ValueError(
            f"{name}: the plan's {what} {np.round(points[index], 1).tolist()} mm is outside this scene's volume "
            f"({np.round(bounds[0], 1).tolist()} to {np.round(bounds[1], 1).tolist()} mm): "
            "was it planned on another scene?"
        )


def revalidated(scene: "Scene", plan: Plan, name: str) -> Plan:
    """``plan`` as the validator sees it in ``scene``, for drawing and exporting a plan file.

    Refuses a plan outside the scene (:func:`check_plan_in_scene`), validates it from scratch
    (:func:`validate_plan`, the paper's rule: needle radius and entry exemption from
    ``plan.info`` when recorded, else 0) and returns it with the verdict's ``reached_target``
    and status (a zero-step plan keeps its own failure status) and the verdict in
    ``info["validation"]``. When the file claimed another outcome, a warning names both.
    """
    check_plan_in_scene(scene, plan, name)

    def recorded(key: str) -> float:
        value = plan.info.get(key, 0.0)
        return float(value) if isinstance(value, (int, float)) and math.isfinite(value) and value >= 0 else 0.0

    verdict = validate_plan(scene, plan, needle_radius=recorded("needle_radius"),
                            entry_exemption=recorded("entry_exemption"))
    status = verdict.status if (verdict.valid or plan.n_steps) else plan.status
    if status == "reached" and not verdict.valid:
        status = verdict.status
    if verdict.valid != bool(plan.reached_target) or status != plan.status:
        claim = f"{plan.status}{' (reached the target)' if plan.reached_target else ''}"
        log.warning("%s: the file claims %s, but validating it on this scene gives %s: %s; showing the "
                    "validator's verdict", name, claim, "valid" if verdict.valid else status, verdict.reason)
    info = {**plan.info, "validation": verdict.to_dict(), "claimed_status": plan.status}
    return dataclasses.replace(plan, reached_target=verdict.valid, status=status, info=info)
