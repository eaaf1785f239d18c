"""Which targets a curvature-bounded needle can reach, and a solvability oracle.

Two layers:

1. **Closed-form necessary conditions** (obstacles ignored). A needle whose path curvature
   is at most ``kappa`` (mm^-1), leaving a point along a unit direction, cannot reach -- on
   any path shorter than about pi/kappa (314 mm at the paper's 0.01) -- a point strictly
   inside the solid torus swept by the turning circles of radius 1/kappa tangent to that
   direction (:func:`turning_gap`, :func:`reachable_mask`); nor a point whose shortest
   curvature-bounded path (:func:`reach_lengths`: arc then tangent, or two arcs) is longer
   than the maximum insertion. With the paper's start orientation fixed (pointing inferior)
   and 100 mm turning radius, this rules out most start/target pairs whose target lies far
   to the side: at 60 mm depth the tip can deviate only about 19 mm sideways.

2. **The solvability oracle** :func:`solvability` adds a conservative connectivity test
   on the voxel grid: a flood fill (``scipy.ndimage.label``, 26-connected) over the cells
   that *might* lie on a valid path -- inside an over-approximation of the
   curvature-reachable set, and not certainly blocked by an obstacle inflated by the
   needle radius -- from the start's cell to the cells that touch the target sphere.
   See :class:`Solvability` and docs/planners.md ("The solvability oracle") for exactly
   what each verdict proves and where it can be wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from needlesim.kinematics import (
    DEFAULT_KAPPA, DEFAULT_STEP_LENGTH, INSERTION_QUATERNION, Pose, sphere_directions, tip_direction,
)
from needlesim.labels import LABEL_IDS

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = [
    "ORACLE_CELL_VOXELS",
    "SOLVABILITY_STATUSES",
    "Solvability",
    "cached_solvability",
    "certain_interior",
    "obstacle_fields",
    "reach_lengths",
    "reachable_mask",
    "shortest_sphere_reach",
    "solvability",
    "sphere_points",
    "step_reach_gap",
    "turning_gap",
]

SOLVABILITY_STATUSES = ("unreachable", "unknown", "connected")
"""The oracle's verdicts, from proved unsolvable to a free corridor found."""

_HALF_DIAGONAL = math.sqrt(3.0) / 2.0
_SPHERE_SAMPLES = 600
"""Points on the target sphere for the shortest-reach bound (about 0.7 mm apart at 5 mm)."""

_REACH_MARGIN = 1.0
"""mm added to the insertion bound before the sampled shortest reach proves anything: the
sphere's true minimum lies between samples at most ~0.4 mm away (at 5 mm radius)."""

_STEP_TOLERANCE = 1e-6
"""mm of rounding slack before the whole-step test proves anything (the test is exact)."""

ORACLE_CELL_VOXELS = 2
"""Default grid cell of the connectivity test used by planners, the evaluation and the
environment: 2 voxels (2 mm on the 1 mm cohort; measured in benchmarks/bench_entry.py)."""


# ------------------------------------------------------------------ closed-form tests
def turning_gap(
    position: Sequence[float], direction: Sequence[float], target: Sequence[float], kappa: float
) -> float:
    """Distance (mm) from ``target`` to the core circle of the tip's turning torus, minus 1/kappa.

    In the plane of ``direction`` and the target, with ``a`` the distance ahead and ``r``
    the distance sideways, the target is inside the torus when
    ``sqrt(a^2 + (r - 1/kappa)^2) < 1/kappa``; this returns that root minus 1/kappa, so a
    value below ``-radius`` means no point of a target sphere of that radius is reachable.
    ``inf`` for ``kappa == 0`` (a straight needle reaches only its own line).
    """
    if kappa <= 0.0:
        return math.inf
    big = 1.0 / kappa
    vx, vy, vz = (target[0] - position[0], target[1] - position[1], target[2] - position[2])
    ahead = vx * direction[0] + vy * direction[1] + vz * direction[2]
    side = math.sqrt(max(vx * vx + vy * vy + vz * vz - ahead * ahead, 0.0))
    return math.sqrt(ahead * ahead + (side - big) ** 2) - big


def reachable_mask(
    positions: np.ndarray,
    direction: Sequence[float],
    target: Sequence[float],
    kappa: float,
    target_radius: float,
    max_insertion: float,
) -> np.ndarray:
    """(N,) bool: which start ``positions`` (N, 3) mm, all leaving along unit ``direction``,
    pass both necessary tests for reaching the target sphere.

    The sphere's nearest point must be within ``max_insertion`` mm in a straight line, and
    the sphere must not lie wholly inside the turning torus (:func:`turning_gap`). Passing
    does not prove a path exists (obstacles, depth along the curve); failing proves none does.
    """
    positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
    offset = np.asarray(target, dtype=np.float64) - positions
    distance = np.linalg.norm(offset, axis=1)
    near_enough = distance - target_radius <= max_insertion
    if kappa <= 0.0 or max_insertion >= math.pi / kappa:
        return near_enough
    big = 1.0 / kappa
    ahead = offset @ np.asarray(direction, dtype=np.float64)
    side = np.sqrt(np.maximum(distance**2 - ahead**2, 0.0))
    gap = np.sqrt(ahead**2 + (side - big) ** 2) - big
    return near_enough & (gap >= -target_radius)


def _cs_lengths(x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Planar arc-then-tangent lengths to points (x, y), y >= 0, from the origin heading +x;
    NaN for points inside the left turning circle (centre (0, radius)), which it cannot reach."""
    centre_distance = np.hypot(x, y - radius)
    with np.errstate(invalid="ignore", divide="ignore"):
        tangent = np.sqrt(centre_distance**2 - radius**2)
        psi = np.arctan2(y - radius, x) - np.arccos(np.minimum(radius / centre_distance, 1.0))
    arc = np.mod(psi + math.pi / 2.0, 2.0 * math.pi)
    arc = np.where(arc > 2.0 * math.pi - 1e-12, 0.0, arc)
    return np.where(centre_distance >= radius, radius * arc + tangent, np.nan)


def _cc_lengths(x: np.ndarray, y: np.ndarray, radius: float, samples: int = 721) -> np.ndarray:
    """Planar lengths of the shortest two-arc paths (either turn first) to points (x, y).

    The tip turns by ``alpha`` on a first circle, then the opposite way on a second circle of
    the same radius through the point; ``alpha`` is found on a grid of ``samples`` angles
    with linear interpolation of the sign change (length error well below 0.01 mm).
    """
    q = np.stack([x, y], axis=1)[:, None, :]  # (N, 1, 2)
    grid = np.linspace(0.0, 2.0 * math.pi, samples)
    best = np.full(len(x), np.inf)
    for first in (-1.0, 1.0):  # -1: right (clockwise) first, +1: left first
        c1 = np.array([0.0, first * radius])
        offsets = np.stack([np.sin(grid), -first * np.cos(grid)], axis=1)  # (S, 2)
        centres = c1 + 2.0 * radius * offsets
        gap = np.hypot(q[:, :, 0] - centres[None, :, 0], q[:, :, 1] - centres[None, :, 1]) - radius  # (N, S)
        lo, hi = gap[:, :-1], gap[:, 1:]
        rows, cols = np.nonzero((lo <= 0) & (hi > 0) | (lo >= 0) & (hi < 0))
        if rows.size == 0:
            continue
        t = lo[rows, cols] / np.where(lo[rows, cols] == hi[rows, cols], 1.0, lo[rows, cols] - hi[rows, cols])
        alpha = grid[cols] + t * (grid[1] - grid[0])
        unit = np.stack([np.sin(alpha), -first * np.cos(alpha)], axis=1)
        p1 = c1 + radius * unit
        c2 = c1 + 2.0 * radius * unit
        end = q[rows, 0]
        turn = -first * (np.arctan2(end[:, 1] - c2[:, 1], end[:, 0] - c2[:, 0])
                         - np.arctan2(p1[:, 1] - c2[:, 1], p1[:, 0] - c2[:, 0]))
        np.minimum.at(best, rows, radius * (alpha + np.mod(turn, 2.0 * math.pi)))
    return best


def reach_lengths(position: np.ndarray, direction: np.ndarray, targets: np.ndarray, kappa: float) -> np.ndarray:
    """Shortest forward path length (mm) with curvature <= ``kappa`` from ``position``
    leaving along ``direction`` to each of ``targets`` (N, 3), final direction free; (N,).

    The path lies in the plane of the start direction and the target: an arc then a
    straight segment when the target lies outside the turning circle (radius 1/kappa;
    exact), else the shorter two-arc path (an upper bound). ``kappa = 0`` allows only the
    straight ray (``inf`` off it).
    """
    position = np.asarray(position, dtype=np.float64)
    direction = np.asarray(direction, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    offsets = np.atleast_2d(np.asarray(targets, dtype=np.float64)) - position
    x = offsets @ direction
    y = np.linalg.norm(offsets - x[:, None] * direction, axis=1)
    if kappa <= 0:
        return np.where((y < 1e-9) & (x >= 0), x, np.inf)
    radius = 1.0 / kappa
    lengths = _cs_lengths(x, y, radius)
    inside = np.isnan(lengths)
    if inside.any():
        lengths[inside] = _cc_lengths(x[inside], y[inside], radius)
    return lengths


def _arc_distance(px: float, py: float, cx: float, cy: float, radius: float, lo: float, hi: float) -> float:
    """Distance from (px, py) to the arc of the circle (cx, cy, radius) between the angles
    ``lo`` <= ``hi`` (radians, about the centre, within (-pi, pi])."""
    angle = math.atan2(py - cy, px - cx)
    if lo <= angle <= hi:
        return abs(math.hypot(px - cx, py - cy) - radius)
    return min(math.hypot(px - cx - radius * math.cos(a), py - cy - radius * math.sin(a)) for a in (lo, hi))


def step_reach_gap(position: Sequence[float], direction: Sequence[float], target: Sequence[float], kappa: float,
                   length: float) -> float:
    """Distance (mm) from ``target`` to the set where a path of exactly ``length`` mm can end.

    The path leaves ``position`` along unit ``direction`` with curvature at most ``kappa``
    everywhere; ``length * kappa`` must not exceed 2 (the
    turning torus then spans every distance the end point can have). Its end point ``p`` (offset ``v`` from
    the start, angle ``theta`` from ``direction``) satisfies two classical bounds:

    - Schur's comparison theorem: ``|v|`` is at least the chord of the circular arc of the
      same length, ``2 sin(kappa L / 2) / kappa``, and at most ``L``;
    - the turning torus (:func:`turning_gap`): ``p`` is not strictly inside it, which on the
      sphere ``|v| = rho`` means ``sin(theta) <= rho kappa / 2``; the tip's heading stays
      within ``kappa L <= pi`` of ``direction``, so ``p`` lies ahead (``theta <= pi / 2``).

    The set is symmetric about the start axis, so the distance is taken in the target's
    meridian half-plane (ahead, sideways >= 0), exactly. A target sphere of radius ``r``
    holds no end point of a path of this length when the value exceeds ``r``.
    """
    vx, vy, vz = (target[0] - position[0], target[1] - position[1], target[2] - position[2])
    ahead = vx * direction[0] + vy * direction[1] + vz * direction[2]
    side = math.sqrt(max(vx * vx + vy * vy + vz * vz - ahead * ahead, 0.0))
    if kappa <= 0.0:
        return math.hypot(ahead - length, side)
    if length * kappa > 2.0 + 1e-12:
        raise ValueError(f"step_reach_gap needs length * kappa <= 2, got {length:g} * {kappa:g}")
    big = 1.0 / kappa
    chord = 2.0 * big * math.sin(0.5 * kappa * length)
    rho, theta = math.hypot(ahead, side), math.atan2(side, ahead)
    if chord <= rho <= length and theta <= 0.5 * math.pi and math.sin(theta) <= 0.5 * rho * kappa:
        return 0.0
    inner, outer = 0.5 * kappa * length, math.asin(min(1.0, 0.5 * kappa * length))
    # The torus arc between the polar radii chord and length: angles about its centre (0, big).
    lo = math.atan2(chord * math.sin(inner) - big, chord * math.cos(inner))
    hi = math.atan2(length * math.sin(outer) - big, length * math.cos(outer))
    axis = math.hypot(ahead - min(max(ahead, chord), length), side)
    return min(axis, _arc_distance(ahead, side, 0.0, 0.0, chord, 0.0, inner),
               _arc_distance(ahead, side, 0.0, 0.0, length, 0.0, outer),
               _arc_distance(ahead, side, 0.0, big, big, lo, hi))


def whole_step_gaps(position: Sequence[float], direction: Sequence[float], target: Sequence[float], kappa: float,
                    step_length: float, budget: float) -> list[tuple[float, float]]:
    """``(length, gap)`` for every insertion of a whole number of steps up to ``budget`` mm:
    :func:`step_reach_gap` of each length ``k * step_length``, k = 1, 2, ...."""
    steps = int(math.floor(budget / step_length + 1e-9))
    return [(k * step_length, step_reach_gap(position, direction, target, kappa, k * step_length))
            for k in range(1, steps + 1)]


def sphere_points(centre: np.ndarray, radius: float, n: int = 96) -> np.ndarray:
    """``n`` points spread evenly over a sphere's surface (Fibonacci lattice), (n, 3) mm."""
    return np.asarray(centre, dtype=np.float64) + radius * sphere_directions(n)


def shortest_sphere_reach(position: np.ndarray, direction: np.ndarray, centre: np.ndarray, radius: float,
                          kappa: float, samples: int = _SPHERE_SAMPLES) -> float:
    """Least :func:`reach_lengths` (mm) over ``samples`` points of the target sphere's surface,
    its centre and its point nearest the start; 0 when the start lies inside the sphere.
    The true minimum over the sphere can be slightly lower (sampling): callers add a margin."""
    position = np.asarray(position, dtype=np.float64)
    centre = np.asarray(centre, dtype=np.float64)
    offset = position - centre
    distance = float(np.linalg.norm(offset))
    if distance <= radius:
        return 0.0
    nearest = centre + radius * offset / distance
    points = np.vstack([centre, nearest, sphere_points(centre, radius, samples)])
    return float(reach_lengths(position, direction, points, kappa).min())


# ------------------------------------------------------------------ the oracle
@dataclass(frozen=True)
class Solvability:
    """The oracle's verdict on one problem (start pose, target sphere).

    Attributes:
        status: ``"unreachable"`` -- proved that no path of the needle model reaches the
            target sphere (under the assumptions in docs/planners.md); ``"connected"`` -- a
            corridor of grid cells that are certainly clear of every obstacle (by the needle
            radius) joins the start to the target sphere inside the over-approximated
            reachable set: evidence, not a proof, that a plan exists (the curvature along
            the corridor is not checked); ``"unknown"`` -- neither (the corridor needs cells
            near an obstacle, or the grid test could not run).
        reason: one sentence saying which test decided, with its numbers.
        test: the deciding test: ``"start"``, ``"target"``, ``"distance"``, ``"torus"``,
            ``"curvature"``, ``"steps"``, ``"connectivity"``, ``"corridor"`` or ``"grid"``.
    """

    status: str
    reason: str
    test: str = ""

    def __post_init__(self) -> None:
        if self.status not in SOLVABILITY_STATUSES:
            raise ValueError(f"status must be one of {SOLVABILITY_STATUSES}, got {self.status!r}")

    @property
    def unreachable(self) -> bool:
        """True when the problem is proved unsolvable."""
        return self.status == "unreachable"

    @property
    def open(self) -> bool:
        """True when the problem is not proved unsolvable (``unknown`` or ``connected``)."""
        return self.status != "unreachable"

    def to_dict(self) -> dict[str, str]:
        """JSON-able form."""
        return {"status": self.status, "reason": self.reason, "test": self.test}


def _as_pose(pose: Any) -> Pose:
    if isinstance(pose, Pose):
        return pose
    array = np.asarray(pose, dtype=np.float64).reshape(-1)
    if array.shape == (3,):
        return Pose(array, INSERTION_QUATERNION)
    if array.shape == (7,):
        return Pose.from_array(array)
    raise ValueError(f"pose must be a Pose, a position (3,) or a pose (7,), got shape {array.shape}")


def _check_number(name: str, value: float, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be {'>' if positive else '>='} 0, got {value!r}")
    return float(value)


def solvability(
    scene: "Scene",
    pose: Any,
    target: Sequence[float] | np.ndarray,
    *,
    target_radius: float = 5.0,
    needle_radius: float = 0.0,
    kappa: float = DEFAULT_KAPPA,
    step_length: float = DEFAULT_STEP_LENGTH,
    max_insertion: float = 150.0,
    cell_voxels: int = ORACLE_CELL_VOXELS,
    connectivity: bool = True,
    whole_steps: bool = True,
) -> Solvability:
    """Is the target sphere reachable from ``pose`` in ``scene``? (see :class:`Solvability`).

    Args:
        scene: the scene (its label volume gives the obstacles).
        pose: start :class:`~needlesim.kinematics.Pose`, a 7-vector, or a (3,) position in
            the paper's insertion frame (pointing inferior).
        target: target centre (3,) mm.
        target_radius: target sphere radius, mm (paper: 5).
        needle_radius: the needle's radius, mm: a valid path keeps this far from every
            obstacle surface.
        kappa: maximum path curvature, mm^-1 (paper: 0.01; any curvature up to it is allowed,
            which covers the constant-curvature bevel with rolls and duty cycling).
        step_length: insertion per step, mm; the path length is a multiple of it, so the
            insertion bound is ``floor(max_insertion / step_length) * step_length``.
        max_insertion: maximum insertion depth, mm (paper: 150).
        cell_voxels: grid cell edge in voxels for the connectivity test (1: the scene's own
            voxels; 2 (default) or more: coarser cells, faster and weaker, still sound).
        connectivity: run the grid test (False: only the closed-form tests; a passing
            problem is then ``"unknown"``).
        whole_steps: success needs the tip inside the sphere after a whole number of steps
            (the validator's rule, :func:`needlesim.validation.validate_plan`), so a sphere
            that only paths of other lengths end in is unreachable (:func:`step_reach_gap`).
            False: any path length counts (the environment's rule, which ends an episode
            when the arc enters the sphere mid-step).

    Tests, in order (the first that fails decides ``"unreachable"``): the start lies in
    the volume and not inside an obstacle; the target centre lies in the volume; the sphere
    is within the insertion bound in a straight line; it is not wholly inside the start's
    turning torus; its shortest curvature-bounded path (obstacles ignored) is not longer
    than the bound (+ 1 mm for sphere sampling); with ``whole_steps``, some whole number of
    steps can end inside the sphere (test ``"steps"``); and the connectivity test.
    """

    start = _as_pose(pose)
    centre = np.asarray(target, dtype=np.float64).reshape(-1)
    if centre.shape != (3,) or not np.all(np.isfinite(centre)):
        raise ValueError(f"target must be a finite (3,) point in mm, got {np.asarray(target).tolist()}")
    target_radius = _check_number("target_radius", target_radius, positive=False)
    needle_radius = _check_number("needle_radius", needle_radius, positive=False)
    kappa = _check_number("kappa", kappa, positive=False)
    step_length = _check_number("step_length", step_length, positive=True)
    max_insertion = _check_number("max_insertion", max_insertion, positive=True)
    if isinstance(cell_voxels, bool) or not isinstance(cell_voxels, int) or cell_voxels < 1:
        raise ValueError(f"cell_voxels must be an int >= 1, got {cell_voxels!r}")
    budget = math.floor(max_insertion / step_length + 1e-9) * step_length
    position = start.position
    direction = tip_direction(start)
    bounds = np.round(scene.bounds, 1).tolist()
    if not bool(scene.inside_volume(position)[0]):
        return Solvability("unreachable", f"start {np.round(position, 2).tolist()} mm is outside the volume {bounds}",
                           "start")
    for name in scene.obstacles:
        if scene.inside_structure(position, LABEL_IDS[name])[0]:
            return Solvability("unreachable", f"start {np.round(position, 2).tolist()} mm is inside the {name}", "start")
    if not bool(scene.inside_volume(centre)[0]):
        return Solvability("unreachable", f"target {np.round(centre, 2).tolist()} mm is outside the volume {bounds}",
                           "target")
    gap = float(np.linalg.norm(centre - position)) - target_radius
    if gap > budget:
        return Solvability("unreachable", f"the target sphere is {gap:.1f} mm away in a straight line, more than "
                           f"the insertion bound of {budget:g} mm", "distance")
    if kappa > 0 and budget < math.pi / kappa:
        turn = turning_gap(position.tolist(), direction.tolist(), centre.tolist(), kappa)
        if turn < -target_radius:
            return Solvability("unreachable", f"the target sphere lies {-turn - target_radius:.1f} mm inside the "
                               f"turning torus of curvature {kappa:g} /mm around the start direction "
                               f"{np.round(direction, 3).tolist()}", "torus")
    reach = shortest_sphere_reach(position, direction, centre, target_radius, kappa)
    if reach > budget + _REACH_MARGIN:
        return Solvability("unreachable", f"the shortest curvature-bounded path into the target sphere is "
                           f"{reach:.1f} mm (obstacles ignored), more than the insertion bound of {budget:g} mm",
                           "curvature")
    if whole_steps and (kappa == 0 or budget * kappa <= 2.0) and gap > 0:
        gaps = whole_step_gaps(position.tolist(), direction.tolist(), centre.tolist(), kappa, step_length, budget)
        length, nearest = min(gaps, key=lambda item: item[1])
        if nearest > target_radius + _STEP_TOLERANCE:
            return Solvability("unreachable", f"no whole number of {step_length:g} mm steps ends inside the target "
                               f"sphere: after {length:g} mm, the nearest, the tip ends at least "
                               f"{nearest - target_radius:.2f} mm outside it (obstacles ignored)", "steps")
    if not connectivity:
        return Solvability("unknown", "the closed-form tests passed; the connectivity test was not run", "grid")
    return _connectivity(scene, position, direction, centre, target_radius=target_radius,
                         needle_radius=needle_radius, kappa=kappa, budget=budget, cell_voxels=cell_voxels)


def _axis_aligned(affine: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    linear = affine[:3, :3]
    diagonal = np.diag(linear).copy()
    if not np.allclose(linear - np.diag(diagonal), 0.0, atol=1e-6 * np.abs(diagonal).max()):
        return None
    return diagonal, affine[:3, 3].copy()


def _connectivity(scene: "Scene", position: np.ndarray, direction: np.ndarray, centre: np.ndarray, *,
                  target_radius: float, needle_radius: float, kappa: float, budget: float,
                  cell_voxels: int) -> Solvability:
    """The grid part of :func:`solvability` (the closed-form tests have passed)."""
    # lazy: scipy is heavy; loaded only when this runs
    from scipy import ndimage


    aligned = _axis_aligned(scene.affine)
    if aligned is None:
        return Solvability("unknown", "the connectivity test needs an axis-aligned affine; only the closed-form "
                           "tests ran and passed", "grid")
    spacing, origin = aligned
    voxel = float(np.abs(spacing).max())
    diagonal = math.hypot(*np.abs(spacing))
    shape = np.asarray(scene.shape)
    # The box that can hold a valid path: |p - s| + |p - t| <= budget + radius (+ margins).
    semi_major = 0.5 * (budget + target_radius) + 2.0 * voxel * cell_voxels
    focal = 0.5 * float(np.linalg.norm(centre - position))
    semi_minor = math.sqrt(max(semi_major**2 - focal**2, 0.0))
    axis = (centre - position) / max(2.0 * focal, 1e-12)
    half = np.sqrt(semi_major**2 * axis**2 + semi_minor**2 * (1.0 - axis**2))
    middle = 0.5 * (position + centre)
    ijk_a = np.floor((middle - half - origin) / spacing)
    ijk_b = np.ceil((middle + half - origin) / spacing)
    low = np.clip(np.minimum(ijk_a, ijk_b).astype(int), 0, shape - 1)
    high = np.clip(np.maximum(ijk_a, ijk_b).astype(int) + 1, 1, shape)
    crop = tuple(slice(a, b) for a, b in zip(low, high))
    blocked_fine, free_distance = obstacle_fields(scene, needle_radius)
    half_diagonal = 0.5 * diagonal * cell_voxels
    # Certainly clear: farther than a voxel diagonal + the needle radius + the cell's half
    # diagonal from every obstacle voxel centre (a structure's surface lies within one voxel,
    # in each axis, of its voxels).
    clear_fine = free_distance[crop] > needle_radius + diagonal + half_diagonal
    blocked, clear = _pool(blocked_fine[crop], cell_voxels), _pool(clear_fine, cell_voxels)
    # Cell centres in mm (axis-aligned: separable coordinates).
    coords = []
    for a in range(3):
        index = low[a] + cell_voxels * np.arange(blocked.shape[a]) + 0.5 * (cell_voxels - 1)
        coords.append((origin[a] + spacing[a] * index).astype(np.float32))
    gx, gy, gz = np.meshgrid(*coords, indexing="ij", sparse=True)
    (sx, sy, sz), (tx, ty, tz) = position.tolist(), centre.tolist()  # Python floats keep float32
    dx, dy, dz = gx - sx, gy - sy, gz - sz
    from_start = np.sqrt(dx**2 + dy**2 + dz**2)
    to_target = np.sqrt((gx - tx) ** 2 + (gy - ty) ** 2 + (gz - tz) ** 2)
    # A path through a point p is at least |p - s| + |p - t| - radius long.
    possible = from_start + to_target - target_radius <= budget + 2.0 * half_diagonal
    if kappa > 0:
        big = 1.0 / kappa
        ux, uy, uz = direction.tolist()
        ahead = dx * ux + dy * uy + dz * uz
        side = np.sqrt(np.maximum(from_start**2 - ahead**2, 0.0))
        possible &= np.sqrt(ahead**2 + (side - big) ** 2) - big >= -half_diagonal
    possible &= ~blocked
    goal = possible & (to_target <= target_radius + half_diagonal)
    start_cell = tuple(int(v) for v in (np.rint((position - origin) / spacing).astype(int) - low) // cell_voxels)
    if not all(0 <= c < s for c, s in zip(start_cell, possible.shape)) or not possible[start_cell]:
        return Solvability("unreachable", f"the start {np.round(position, 2).tolist()} mm lies within the needle "
                           f"radius {needle_radius:g} mm of an obstacle's interior (voxel test)", "connectivity")
    if not goal.any():
        return Solvability("unreachable", "every grid cell touching the target sphere is blocked by an obstacle "
                           f"(inflated by the needle radius {needle_radius:g} mm) or out of reach", "connectivity")
    structure = np.ones((3, 3, 3), dtype=bool)
    components, _ = ndimage.label(possible, structure=structure)
    start_label = components[start_cell]
    if not np.any(goal & (components == start_label)):
        region = components == start_label
        closest = float(to_target[region].min() - target_radius) if region.any() else math.nan
        return Solvability(
            "unreachable",
            f"no free corridor: the {int(region.sum())} grid cells reachable from the start without crossing an "
            f"obstacle (inflated by {needle_radius:g} mm) inside the curvature/length bound come no closer than "
            f"{closest:.1f} mm to the target sphere", "connectivity")
    corridor = possible & clear
    corridor[start_cell] = True
    strict, _ = ndimage.label(corridor, structure=structure)
    if np.any(goal & clear & (strict == strict[start_cell])):
        return Solvability("connected", "a corridor of grid cells clear of every obstacle by the needle radius joins "
                           "the start to the target sphere inside the curvature/length bound (curvature along it "
                           "not checked)", "corridor")
    return Solvability("unknown", "the start connects to the target sphere only through grid cells near an obstacle "
                       "surface: the grid cannot decide", "corridor")


def _pool(mask: np.ndarray, cells: int) -> np.ndarray:
    """Cells of ``cells``^3 voxels that are wholly ``mask`` (edge cells padded with False)."""
    if cells == 1:
        return mask
    padded_shape = [cells * math.ceil(s / cells) for s in mask.shape]
    padded = np.zeros(padded_shape, dtype=bool)
    padded[: mask.shape[0], : mask.shape[1], : mask.shape[2]] = mask
    x, y, z = (s // cells for s in padded_shape)
    return padded.reshape(x, cells, y, cells, z, cells).all(axis=(1, 3, 5))


def _shifted(mask: np.ndarray, offset: tuple[int, int, int]) -> np.ndarray:
    """``mask`` at ``index + offset`` for every index (False beyond the volume)."""
    out = np.zeros_like(mask)
    source = tuple(slice(max(o, 0), mask.shape[a] + min(o, 0)) for a, o in enumerate(offset))
    target = tuple(slice(max(-o, 0), mask.shape[a] + min(-o, 0)) for a, o in enumerate(offset))
    out[target] = mask[source]
    return out


def certain_interior(obstacle: np.ndarray) -> np.ndarray:
    """(X, Y, Z) bool: obstacle voxels whose whole cube (half a voxel around the centre) lies
    inside the marching-cubes surface of ``obstacle`` (level 0.5, outside the volume free).

    The cube is split into 8 octants, each inside one marching-cubes cell that has the voxel
    as a corner. If the 4 corners of a face of that cell through the voxel are all obstacle,
    every sign-changing edge of the cell has its surface vertex at least half a voxel from
    that face (on an edge leaving the face, at its midpoint, or on the opposite face), so
    the surface's triangles -- convex hulls of those vertices -- stay outside the half of
    the cell next to the face, which therefore lies inside with the voxel. A voxel is
    certain when each of its 8 octants has such a face. One-voxel-thick sheets count;
    tubes thinner than 3 voxels do not.
    """
    certain = obstacle.copy()
    cache: dict[tuple[int, int, int], np.ndarray] = {}

    def at(offset: tuple[int, int, int]) -> np.ndarray:
        if offset not in cache:
            cache[offset] = _shifted(obstacle, offset)
        return cache[offset]

    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                face_x = at((0, sy, 0)) & at((0, 0, sz)) & at((0, sy, sz))
                face_y = at((sx, 0, 0)) & at((0, 0, sz)) & at((sx, 0, sz))
                face_z = at((sx, 0, 0)) & at((0, sy, 0)) & at((sx, sy, 0))
                certain &= face_x | face_y | face_z
    return certain


def obstacle_fields(scene: "Scene", needle_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-scene grids of the connectivity test, built once and cached on the scene.

    Returns ``(blocked, free_distance)``: ``blocked`` (X, Y, Z) bool marks voxels whose whole
    cube lies inside an obstacle's surface (:func:`certain_interior`) or, for a needle
    radius r > 0, within r of it -- its centre within ``r + s/2 - d/2`` of a certain cube's
    centre (the certain cube holds a ball of half the smallest spacing s; d is the voxel
    diagonal), or within ``r + s - d/2`` of a voxel whose 26 neighbours are all obstacle
    voxels too (every marching-cubes cell around it lies inside, a ball of one spacing);
    ``free_distance`` (X, Y, Z) float32 is the distance (mm) from each voxel centre to the
    nearest obstacle voxel centre (``edt``; 0 on obstacle voxels).
    """
    def build() -> tuple[np.ndarray, np.ndarray]:
        # lazy: edt and scipy are needed only when distance grids are built
        import edt
        from scipy import ndimage


        spacing = tuple(float(abs(s)) for s in scene.voxel_size)
        obstacle = np.isin(scene.labels, [LABEL_IDS[name] for name in scene.obstacles])
        if not obstacle.any():
            return np.zeros(scene.shape, dtype=bool), np.full(scene.shape, np.inf, dtype=np.float32)
        certain = certain_interior(obstacle)
        blocked = certain.copy()
        if needle_radius > 0:
            half_diagonal = 0.5 * math.hypot(*spacing)
            # Outside the volume counts as free, so border voxels are never "deep".
            deep = ndimage.binary_erosion(obstacle, structure=np.ones((3, 3, 3), bool), border_value=0)
            for core, ball in ((certain, 0.5 * min(spacing)), (deep, min(spacing))):
                if core.any():
                    distance = edt.edt(~core, anisotropy=spacing, black_border=False, parallel=1)
                    blocked |= distance <= needle_radius + ball - half_diagonal - 1e-9
        free_distance = edt.edt(~obstacle, anisotropy=spacing, black_border=False, parallel=1).astype(np.float32)
        return blocked, free_distance

    return scene.cached(("needlesim.reachability.obstacle_fields", float(needle_radius)), build)


def cached_solvability(scene: "Scene", pose: Any, target: Sequence[float] | np.ndarray, *,
                       target_radius: float = 5.0, needle_radius: float = 0.0, kappa: float = DEFAULT_KAPPA,
                       step_length: float = DEFAULT_STEP_LENGTH, max_insertion: float = 150.0,
                       cell_voxels: int = ORACLE_CELL_VOXELS, connectivity: bool = True,
                       whole_steps: bool = True) -> Solvability:
    """:func:`solvability` memoised on the scene (keyed by pose, target and every option), so
    the entry search, the planner it calls and the evaluation judge a problem once."""
    start = _as_pose(pose)
    options = {"target_radius": float(target_radius), "needle_radius": float(needle_radius), "kappa": float(kappa),
               "step_length": float(step_length), "max_insertion": float(max_insertion),
               "cell_voxels": int(cell_voxels), "connectivity": bool(connectivity),
               "whole_steps": bool(whole_steps)}
    key = ("needlesim.reachability.solvability", tuple(start.as_array().round(9).tolist()),
           tuple(np.asarray(target, dtype=np.float64).round(9).tolist()), tuple(sorted(options.items())))
    return scene.cached(key, lambda: solvability(scene, start, target, **options))
