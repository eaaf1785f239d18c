"""Continuous collision check of one insertion step (paper, III-B2 / IV-B motion validator).

The tip's swept path over one step is a circular arc. It lies inside the capsule around
its chord whose radius is the needle radius plus the arc's sagitta (0.031 mm for 5 mm at
kappa 0.01), so a discrete ``fcl.collide`` of that capsule against each obstacle's surface
is a continuous check: a needle never slips through a 1-voxel vessel between two samples.
``fcl.continuousCollide`` is not used: docs/measurements.md records that it misses contacts here.

Because FCL meshes are surfaces, a step that starts inside an obstacle would touch
nothing; the start is therefore tested against the label volume first. The fraction of
the step at first contact is found by bisection on sub-arcs (to 1e-4 of the step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from needlesim.fcl_objects import CapsuleProbe, capsule_transform
from needlesim.kinematics import DEFAULT_KAPPA, DEFAULT_STEP_LENGTH, Pose, sagitta, step
from needlesim.labels import LABEL_IDS
from needlesim.needle import exempt_length
from needlesim.scene import Scene
from needlesim.task import PAPER_TASK

__all__ = ["StepCollision", "advance", "check_step", "check_step_exempt", "step_collides", "step_collides_exempt",
           "children_collide", "capsule_collides", "start_inside",
           "NO_COLLISION"]

_BISECTION_TOLERANCE = 1e-4

_MIN_PADDING = 1e-9
"""Smallest capsule radius (mm) of a swept check: FCL reports no contact at all for a
zero-radius capsule, so a straight step (kappa 0, sagitta 0) of a point needle (radius 0)
would pass through any obstacle."""


def _padding(radius: float, length: float, kappa: float) -> float:
    """Capsule radius that contains the arc: needle radius + sagitta (at least 1e-9 mm)."""
    return max(radius + sagitta(length, kappa), _MIN_PADDING)


@dataclass(frozen=True)
class StepCollision:
    """Result of :func:`check_step`.

    Attributes:
        hit: whether the step touches an obstacle.
        structure: name of the first structure touched, or None.
        fraction: fraction of the step (0-1) at first contact; 1.0 when there is no hit.
    """

    hit: bool
    structure: str | None
    fraction: float


NO_COLLISION = StepCollision(False, None, 1.0)


def _validate(pose: Pose, roll: float, length: float, kappa: float, needle_radius: float) -> None:
    if not isinstance(pose, Pose):
        raise TypeError(f"pose must be a needlesim.kinematics.Pose, got {type(pose).__name__}")
    for name, value in (("roll", roll), ("length", length), ("kappa", kappa), ("needle_radius", needle_radius)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    for name, value in (("length", length), ("kappa", kappa), ("needle_radius", needle_radius)):
        if value < 0:
            raise ValueError(f"{name} must be >= 0, got {value}")


def _segment_touches(
    scene: Scene, start: np.ndarray, end: np.ndarray, radius: float, names: tuple[str, ...],
    probe: CapsuleProbe | None = None,
) -> str | None:
    transform, chord = capsule_transform(start.tolist(), end.tolist())
    if probe is None:
        probe = CapsuleProbe(radius, chord)
    probe.place(transform)
    for name in names:
        if probe.collides(scene, name):
            return name
    return None


def _first_contact(
    scene: Scene, pose: Pose, roll: float, length: float, kappa: float, radius: float, name: str
) -> float:
    """Smallest fraction f such that the sub-arc [0, f] touches ``name`` (bisection)."""
    low, high = 0.0, 1.0
    while high - low > _BISECTION_TOLERANCE:
        middle = 0.5 * (low + high)
        sub_length = middle * length
        end = step(pose, roll, sub_length, kappa).position  # the sub-arc's end (scalar, fast)
        padding = _padding(radius, sub_length, kappa)
        if _segment_touches(scene, pose.position, end, padding, (name,)) is None:
            low = middle
        else:
            high = middle
    return high


def check_step(
    scene: Scene,
    pose: Pose,
    roll: float,
    length: float = DEFAULT_STEP_LENGTH,
    kappa: float = DEFAULT_KAPPA,
    needle_radius: float = PAPER_TASK.needle_radius,
) -> StepCollision:
    """Whether the step from ``pose`` (roll ``roll`` rad, insert ``length`` mm at ``kappa``)
    touches an obstacle (ventricle or vessel) of ``scene``.

    Args:
        scene: the collision scene.
        pose: the tip pose before the step (scene frame).
        roll: roll about the tip axis before inserting, rad.
        length: insertion, mm (the paper's 5 mm).
        kappa: curvature, mm^-1 (the paper's 0.01).
        needle_radius: needle radius, mm (0: the tip as a point, as in the paper).

    Returns:
        A :class:`StepCollision`; ``fraction`` is 0 when the step starts inside an obstacle.
    """
    return advance(scene, pose, roll, length, kappa, needle_radius)[1]


def step_collides(
    scene: Scene,
    pose: Pose,
    roll: float,
    length: float = DEFAULT_STEP_LENGTH,
    kappa: float = DEFAULT_KAPPA,
    needle_radius: float = PAPER_TASK.needle_radius,
) -> bool:
    """Whether :func:`check_step` would report a hit, without locating the first contact
    (no bisection: the cheap yes/no a planner needs). Same arguments as :func:`check_step`."""
    _validate(pose, roll, length, kappa, needle_radius)
    if _start_inside(scene, pose) is not None:
        return True
    end = step(pose, roll, length, kappa).position
    padding = _padding(needle_radius, length, kappa)
    probe = CapsuleProbe.for_scene(scene, padding, float(np.linalg.norm(end - pose.position)))
    return _segment_touches(scene, pose.position, end, padding, scene.obstacles, probe) is not None


def children_collide(scene: Scene, pose: Pose, ends: np.ndarray, length: float, kappas: np.ndarray,
                     needle_radius: float) -> np.ndarray:
    """(M,) bool: :func:`step_collides` of M steps from one ``pose`` whose end positions
    ``ends`` (M, 3) mm the caller has computed (a search expanding a node), each of
    ``length`` mm at curvature ``kappas[i]``: the start's obstacle test once, then each
    step's swept capsule (no input checks: the caller holds validated state)."""
    if _start_inside(scene, pose) is not None:
        return np.ones(ends.shape[0], dtype=bool)
    return np.array([capsule_collides(scene, pose.position, end, _padding(needle_radius, length, float(kappa)))
                     for end, kappa in zip(ends, kappas)], dtype=bool)


def capsule_collides(scene: Scene, start: np.ndarray, end: np.ndarray, radius: float) -> bool:
    """Whether the capsule of ``radius`` mm around the segment ``start`` -> ``end`` (mm)
    touches an obstacle surface (the swept test of :func:`step_collides`, without the
    start's obstacle-voxel test). A capsule that holds several steps' arcs proves them all
    free at once when it touches nothing."""
    probe = CapsuleProbe.for_scene(scene, radius, float(np.linalg.norm(end - start)))
    return _segment_touches(scene, start, end, radius, scene.obstacles, probe) is not None


def start_inside(scene: Scene, pose: Pose) -> bool:
    """Whether a step from ``pose`` starts in an obstacle voxel (occupancy > 0.5): every
    step from it then collides (:func:`step_collides`)."""
    return _start_inside(scene, pose) is not None


def _start_inside(scene: Scene, pose: Pose) -> str | None:
    """The obstacle whose label volume holds the step's start (occupancy > 0.5), or None."""
    occupancy = scene.occupancy_at_point(pose.position)
    for name in scene.obstacles:
        if occupancy.get(LABEL_IDS[name], 0.0) > 0.5:
            return name
    return None


def advance(
    scene: Scene,
    pose: Pose,
    roll: float,
    length: float = DEFAULT_STEP_LENGTH,
    kappa: float = DEFAULT_KAPPA,
    needle_radius: float = PAPER_TASK.needle_radius,
) -> tuple[Pose, StepCollision]:
    """The pose after the step and its :func:`check_step` result, computing the arc once.

    The returned pose is where the tip would be after the whole step (as
    :func:`needlesim.kinematics.step` gives it), whether or not the step touches anything.
    """
    _validate(pose, roll, length, kappa, needle_radius)
    after = step(pose, roll, length, kappa)
    names = scene.obstacles
    inside = _start_inside(scene, pose)
    if inside is not None:
        return after, StepCollision(True, inside, 0.0)
    end = after.position
    padding = _padding(needle_radius, length, kappa)
    chord = float(np.linalg.norm(end - pose.position))
    probe = CapsuleProbe.for_scene(scene, padding, chord)
    touched = [name for name in names if _segment_touches(scene, pose.position, end, padding, (name,), probe)]
    if not touched:
        return after, NO_COLLISION
    fractions = {name: _first_contact(scene, pose, roll, length, kappa, needle_radius, name) for name in touched}
    first = min(fractions, key=fractions.__getitem__)
    return after, StepCollision(True, first, fractions[first])


def _exempt_prefix(pose: Pose, roll: float, length: float, kappa: float,
                   entry: np.ndarray | None, exemption: float) -> float:
    """Length (mm) of the step's prefix that lies within ``exemption`` mm of ``entry``
    (0 without an exemption): the part of the step the exempt checks skip."""
    if exemption <= 0.0 or entry is None:
        return 0.0
    return exempt_length(np.asarray(entry, dtype=np.float64), pose, roll, length, kappa, exemption)


def step_collides_exempt(scene: Scene, pose: Pose, roll: float, length: float, kappa: float,
                         needle_radius: float, entry: np.ndarray | None = None, exemption: float = 0.0) -> bool:
    """Whether :func:`check_step_exempt` would report a hit (yes/no only, no bisection)."""
    skipped = _exempt_prefix(pose, roll, length, kappa, entry, exemption)
    if skipped <= 0.0:
        return step_collides(scene, pose, roll, length, kappa, needle_radius)
    if skipped >= length:
        return False
    return step_collides(scene, step(pose, roll, skipped, kappa), 0.0, length - skipped, kappa, needle_radius)


def check_step_exempt(scene: Scene, pose: Pose, roll: float, length: float, kappa: float,
                      needle_radius: float, entry: np.ndarray | None = None,
                      exemption: float = 0.0) -> StepCollision:
    """:func:`check_step` that ignores contact within ``exemption`` mm
    of ``entry`` (centreline distance; see the module docstring).

    With ``exemption == 0`` (or no ``entry``) this is exactly ``check_step``. Otherwise the
    step's exempt prefix is skipped and the rest is checked from the pose where it leaves
    the exempt ball; ``fraction`` is reported on the whole step.
    """
    skipped = _exempt_prefix(pose, roll, length, kappa, entry, exemption)
    if skipped <= 0.0:
        return check_step(scene, pose, roll, length, kappa, needle_radius)
    if skipped >= length:
        return NO_COLLISION
    rest = check_step(scene, step(pose, roll, skipped, kappa), 0.0, length - skipped, kappa, needle_radius)
    if not rest.hit:
        return NO_COLLISION
    fraction = (skipped + rest.fraction * (length - skipped)) / length
    return StepCollision(True, rest.structure, fraction)
