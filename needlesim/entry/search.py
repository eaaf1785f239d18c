"""Entry-point search: every planner picks its own burr hole (paper contribution 3).

Given a scene, a target and an entry region, :func:`search_entries` spreads ``K`` candidate
entries over the region (farthest-point sampling of its brain-surface columns), optionally
with insertion directions inside a cone around the insertion axis, prunes the candidates
the solvability oracle (:func:`needlesim.reachability.solvability`) proves unsolvable,
plans the rest in one batch (:func:`needlesim.planners.base.plan_candidates`), measures
every validated plan with :class:`EntryObjective` and returns the candidates ranked::

    from needlesim.entry.search import EntrySearchConfig, search_entries
    result = search_entries(scene, make_planner("rrt", seed=0), config=EntrySearchConfig(candidates=32))
    result.best.pose, result.best.plan, result.best.objective

Regions: ``"paper"`` (both of the paper's 35 x 100 mm rectangles beside the midline,
:class:`needlesim.entry.region.StartRegion`), ``"tumor-side"`` (the rectangle on the tumor's side),
``(x0, x1, y0, y1)`` or the string ``"x0,x1,y0,y1"`` (a rectangle in mm over the brain
surface), a boolean (X, Y) column mask or (X, Y, Z) surface mask, or a ready
:class:`~needlesim.entry.region.StartRegion`.

Cone: the axis is the paper's insertion direction (inferior, scene -z: the inward normal of
the top of the head the paper's region is drawn on). ``cone_deg = 0`` (default) inserts
every candidate along it, as the paper; for ``cone_deg > 0`` each entry position is tried
along the axis and along the direction toward the target, tilted at most ``cone_deg``.
Policies plan from a tilted entry too: the episode starts in the candidate's orientation and
observes in its start frame (:class:`needlesim.env.observations.StartFrame`: a tilted start
looks to the policy like an untilted one with the target rotated about the entry).
The straight rigid needle re-aims at the target whatever the cone (it is the rigid
reference, not a steered needle), from entries whose line to the target points into the
head (less than 90 degrees from inferior); its plan records the angle it used.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from needlesim.entry.region import StartRegion, surface_source
from needlesim.kinematics import DEFAULT_KAPPA, DEFAULT_STEP_LENGTH, INSERTION_QUATERNION, Pose, tip_direction
from needlesim.plan import Plan
from needlesim.reachability import Solvability, solvability
from needlesim.reachability import cached_solvability
from needlesim.distance import path_clearance
from needlesim.evaluation.metrics import total_rotation_deg
from needlesim.planners.base import plan_candidates
from needlesim.planners.base import resolve_target
from needlesim.planners.straight import aim_quaternion

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = [
    "EntryCandidate",
    "EntryObjective",
    "EntrySearchConfig",
    "EntrySearchResult",
    "NeedleModel",
    "REGION_NAMES",
    "candidate_poses",
    "parse_region",
    "planner_model",
    "resolve_region",
    "search_entries",
]

REGION_NAMES = ("paper", "tumor-side")
"""Named entry regions (besides a rectangle or a mask)."""

INFERIOR = np.array([0.0, 0.0, -1.0])
"""The cone axis: the paper's insertion direction in the RAS scene frame."""

OBJECTIVE_KEYS = ("clearance", "length", "rotation")


# ---------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class EntryObjective:
    """How validated plans are ranked: lexicographically by ``order`` (best first).

    Default (the issue's, stated in docs/planners.md): maximise the minimum obstacle
    clearance beyond the first ``exempt_mm`` of insertion (where every path starts on the
    surface, often beside a superficial vessel), then minimise the path length, then the
    total rotation (the paper's sum of bevel-angle changes). Clearance is compared at
    ``clearance_resolution_mm`` and rotation at ``rotation_resolution_deg``, so that paths
    equal up to that resolution are told apart by the next criterion; clearance is measured
    with :func:`needlesim.distance.path_clearance` (exact FCL segment distances) on the
    plan's densely sampled arcs.

    Attributes:
        exempt_mm: insertion depth whose clearance is ignored, mm.
        order: the criteria in priority order, a permutation of a subset of
            ``("clearance", "length", "rotation")``.
        clearance_resolution_mm: clearance is rounded down to a multiple of this, mm.
        rotation_resolution_deg: rotation is rounded to a multiple of this, degrees.
    """

    exempt_mm: float = 3.0
    order: tuple[str, ...] = OBJECTIVE_KEYS
    clearance_resolution_mm: float = 0.1
    rotation_resolution_deg: float = 1.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.exempt_mm) or self.exempt_mm < 0:
            raise ValueError(f"EntryObjective.exempt_mm must be >= 0 mm, got {self.exempt_mm!r}")
        order = tuple(self.order)
        if not order or len(set(order)) != len(order) or not set(order) <= set(OBJECTIVE_KEYS):
            raise ValueError(f"EntryObjective.order must be distinct names from {OBJECTIVE_KEYS}, got {self.order!r}")
        object.__setattr__(self, "order", order)
        for name in ("clearance_resolution_mm", "rotation_resolution_deg"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"EntryObjective.{name} must be > 0, got {value!r}")

    def describe(self) -> str:
        """The objective in words."""
        words = {
            "clearance": f"maximise the minimum obstacle clearance beyond the first {self.exempt_mm:g} mm "
                         f"(at {self.clearance_resolution_mm:g} mm)",
            "length": "minimise the path length",
            "rotation": f"minimise the total rotation (at {self.rotation_resolution_deg:g} deg)",
        }
        return ", then ".join(words[name] for name in self.order)

    def measure(self, scene: "Scene", plan: Plan) -> dict[str, float]:
        """``clearance_beyond_mm`` (inf for a path no longer than ``exempt_mm``),
        ``min_clearance_mm`` (whole path), ``length_mm`` and ``rotation_deg`` of ``plan``."""

        points = plan.dense_points(4)  # 1.25 mm apart; an arc step bows 0.03 mm from its chord
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        whole = float(path_clearance(scene, points).min_distance) if scene.obstacles else math.inf
        beyond = math.inf
        if arc[-1] > self.exempt_mm and scene.obstacles:
            first = int(np.searchsorted(arc, self.exempt_mm, side="right"))
            fraction = (self.exempt_mm - arc[first - 1]) / max(arc[first] - arc[first - 1], 1e-12)
            cut = points[first - 1] + fraction * (points[first] - points[first - 1])
            beyond = float(path_clearance(scene, np.vstack([cut, points[first:]])).min_distance)
        return {"clearance_beyond_mm": beyond, "min_clearance_mm": whole,
                "length_mm": float(plan.insertion_depth), "rotation_deg": float(total_rotation_deg(plan.actions))}

    def key(self, values: dict[str, float]) -> tuple[float, ...]:
        """Sort key (smaller is better) of measured ``values``."""
        parts = {
            "clearance": -math.floor(values["clearance_beyond_mm"] / self.clearance_resolution_mm)
            if math.isfinite(values["clearance_beyond_mm"]) else -math.inf,
            "length": values["length_mm"],
            "rotation": round(values["rotation_deg"] / self.rotation_resolution_deg),
        }
        return tuple(parts[name] for name in self.order)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, with the objective in words."""
        return {"exempt_mm": self.exempt_mm, "order": list(self.order),
                "clearance_resolution_mm": self.clearance_resolution_mm,
                "rotation_resolution_deg": self.rotation_resolution_deg, "description": self.describe()}


@dataclass(frozen=True)
class EntrySearchConfig:
    """Settings of the entry search.

    Attributes:
        region: ``"paper"``, ``"tumor-side"``, ``(x0, x1, y0, y1)`` mm, ``"x0,x1,y0,y1"``,
            a boolean column/surface mask, or a :class:`~needlesim.entry.region.StartRegion`.
        cone_deg: half-angle of the cone of insertion directions around the inferior axis,
            degrees in [0, 90] (0: the paper's fixed insertion direction).
        candidates: number of candidate entries K (>= 1).
        oracle: prune candidates the solvability oracle proves unsolvable before planning.
        cell_voxels: grid cell of the oracle's connectivity test, voxels (2: 2 mm cells on
            the 1 mm cohort, a quarter of the time of 1 and still sound).
        objective: how plans are ranked.
    """

    region: Any = "paper"
    cone_deg: float = 0.0
    candidates: int = 64
    oracle: bool = True
    cell_voxels: int = 2
    objective: EntryObjective = field(default_factory=EntryObjective)

    def __post_init__(self) -> None:
        cone = self.cone_deg
        if isinstance(cone, bool) or not isinstance(cone, (int, float)) or not math.isfinite(cone) or not 0 <= cone <= 90:
            raise ValueError(f"entry cone must be between 0 and 90 degrees, got {cone!r}")
        k = self.candidates
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"number of candidates K must be an integer >= 1, got {k!r}")
        if isinstance(self.cell_voxels, bool) or not isinstance(self.cell_voxels, int) or self.cell_voxels < 1:
            raise ValueError(f"cell_voxels must be an int >= 1, got {self.cell_voxels!r}")
        if not isinstance(self.objective, EntryObjective):
            raise ValueError(f"objective must be an EntryObjective, got {type(self.objective).__name__}")


@dataclass(frozen=True)
class NeedleModel:
    """The needle a planner plans for, as the oracle needs it.

    Attributes:
        kappa: maximum curvature, mm^-1 (0 for the straight rigid needle).
        step_length, max_insertion, target_radius, needle_radius: mm.
        reaims: the planner chooses its own start direction (the straight needle), so the
            oracle judges the pose aimed at the target centre, with kappa 0.
        fixed_orientation: the planner only starts in the insertion frame (a planner that says
            so with a true ``fixed_orientation`` attribute; no built-in planner does).
    """

    kappa: float = DEFAULT_KAPPA
    step_length: float = DEFAULT_STEP_LENGTH
    max_insertion: float = 150.0
    target_radius: float = 5.0
    needle_radius: float = 0.0
    reaims: bool = False
    fixed_orientation: bool = False


def planner_model(planner: Any) -> NeedleModel:
    """The :class:`NeedleModel` of ``planner``, read from its config (``env_config`` for a
    policy, ``config`` otherwise; a variable-curvature model's ``kappa_max`` counts as its
    curvature bound); fields a config lacks keep the paper's values."""
    env_config = getattr(planner, "env_config", None)
    config = env_config if env_config is not None else getattr(planner, "config", None)
    reaims = getattr(planner, "name", "") == "straight"
    values: dict[str, Any] = {}
    for name in ("step_length", "max_insertion", "target_radius", "needle_radius"):
        value = getattr(config, name, None)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            values[name] = float(value)
    kappa = getattr(config, "kappa", None)
    needle = getattr(config, "needle", None)
    if needle is not None and getattr(needle, "kappa_max", None) is not None:
        kappa = needle.kappa_max
    if isinstance(kappa, (int, float)) and not isinstance(kappa, bool):
        values["kappa"] = float(kappa)
    if reaims:
        values["kappa"] = 0.0
    return NeedleModel(reaims=reaims, fixed_orientation=bool(getattr(planner, "fixed_orientation", False)), **values)


# ---------------------------------------------------------------------- regions and poses
def parse_region(text: str) -> str | tuple[float, float, float, float]:
    """A CLI ``--entry-region`` value: a region name or ``"x0,x1,y0,y1"`` (mm).

    Raises:
        ValueError: for anything else.
    """
    text = str(text).strip()
    if text in REGION_NAMES:
        return text
    parts = text.split(",")
    if len(parts) == 4:
        try:
            values = tuple(float(p) for p in parts)
        except ValueError:
            values = ()
        if len(values) == 4 and all(math.isfinite(v) for v in values):
            return values  # type: ignore[return-value]
    raise ValueError(f"entry region must be one of {', '.join(REGION_NAMES)} or a rectangle 'x0,x1,y0,y1' in mm, "
                     f"got {text!r}")


def resolve_region(scene: "Scene", region: Any) -> StartRegion:
    """The :class:`~needlesim.entry.region.StartRegion` of ``region`` (see the module docstring).

    Raises:
        ValueError: for an unknown region, or one that is empty or off the brain surface
            (the message gives the region's extent and the brain surface's).
    """
    if isinstance(region, StartRegion):
        return region
    if isinstance(region, np.ndarray) and region.dtype == bool:
        return StartRegion.from_mask(scene, region)
    if isinstance(region, str):
        region = parse_region(region)
    if region == "paper":
        return StartRegion.from_scene(scene, "either")
    if region == "tumor-side":
        return StartRegion.from_scene(scene, "tumor")
    if isinstance(region, (tuple, list)) and len(region) == 4:
        x0, x1, y0, y1 = (float(v) for v in region)
        return StartRegion.from_rectangle(scene, (x0, x1), (y0, y1))
    raise ValueError(f"entry region must be one of {', '.join(REGION_NAMES)}, a rectangle (x0, x1, y0, y1) mm or a "
                     f"boolean mask, got {region!r}")


def spread_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``min(k, N)`` of ``points`` (N, 3) spread evenly: farthest-point sampling in
    (x, y) from the point nearest their centroid (deterministic)."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) <= k:
        return np.arange(len(xy))
    chosen = [int(np.argmin(np.linalg.norm(xy - xy.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(xy - xy[chosen[0]], axis=1)
    for _ in range(k - 1):
        index = int(np.argmax(distance))
        chosen.append(index)
        distance = np.minimum(distance, np.linalg.norm(xy - xy[index], axis=1))
    return np.asarray(chosen)


def direction_quaternion(direction: np.ndarray) -> np.ndarray:
    """The insertion frame turned by the smallest rotation taking its +z (scene -z) onto
    ``direction`` (3,); scalar-last (4,)."""

    return aim_quaternion(direction)


def cone_directions(position: np.ndarray, target: np.ndarray, cone_deg: float) -> list[np.ndarray]:
    """Insertion directions tried at ``position``: the inferior axis, and (cone > 0) the
    direction toward ``target`` tilted at most ``cone_deg`` from it (one if they coincide)."""
    directions = [INFERIOR.copy()]
    if cone_deg <= 0:
        return directions
    toward = np.asarray(target, dtype=np.float64) - position
    norm = np.linalg.norm(toward)
    if norm < 1e-9:
        return directions
    toward /= norm
    angle = math.acos(float(np.clip(toward @ INFERIOR, -1.0, 1.0)))
    if angle < 1e-6:
        return directions
    if angle > math.radians(cone_deg):
        perpendicular = toward - (toward @ INFERIOR) * INFERIOR
        perpendicular /= np.linalg.norm(perpendicular)
        tilt = math.radians(cone_deg)
        toward = math.cos(tilt) * INFERIOR + math.sin(tilt) * perpendicular
    directions.append(toward)
    return directions


def candidate_poses(scene: "Scene", region: StartRegion, target: np.ndarray, cone_deg: float, k: int) -> list[Pose]:
    """``k`` candidate entry poses (fewer if the region has fewer columns): positions spread
    over the region's surface columns (:func:`spread_points`), each with its
    :func:`cone_directions` (positions ``ceil(k / 2)`` when the cone is open)."""
    columns = region.column_points()
    positions = columns[spread_points(columns, k if cone_deg <= 0 else math.ceil(k / 2))]
    poses: list[Pose] = []
    for position in positions:
        for direction in cone_directions(position, target, cone_deg):
            quaternion = (np.asarray(INSERTION_QUATERNION) if np.allclose(direction, INFERIOR)
                          else direction_quaternion(direction))
            poses.append(Pose(position, quaternion))
    return poses[:k]


# ---------------------------------------------------------------------- results
@dataclass(frozen=True)
class EntryCandidate:
    """One candidate entry: its pose, the oracle's verdict, its plan and objective values.

    ``plan`` is None for a candidate the oracle pruned; ``objective`` is None unless the
    plan reached the target (validated).
    """

    index: int
    pose: Pose
    solvability: Solvability
    plan: Plan | None = None
    objective: dict[str, float] | None = None

    @property
    def solved(self) -> bool:
        """Whether the candidate has a validated plan that reaches the target."""
        return self.plan is not None and bool(self.plan.reached_target)

    @property
    def angle_deg(self) -> float:
        """Angle of the start direction from the inferior axis, degrees (the plan's own start
        orientation when there is a plan: the straight needle re-aims)."""
        pose = self.plan.pose(0) if self.plan is not None else self.pose
        return math.degrees(math.acos(float(np.clip(tip_direction(pose) @ INFERIOR, -1.0, 1.0))))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (no plan body)."""
        return {
            "index": self.index, "entry_mm": np.round(self.pose.position, 3).tolist(),
            "quaternion_xyzw": np.round(self.pose.quaternion, 6).tolist(), "angle_deg": round(self.angle_deg, 3),
            "solvability": self.solvability.to_dict(), "planned": self.plan is not None, "solved": self.solved,
            "status": None if self.plan is None else self.plan.status,
            "objective": None if self.objective is None else {k: _json_float(v) for k, v in self.objective.items()},
        }


def _json_float(value: float) -> float | None:
    return None if not math.isfinite(value) else round(float(value), 4)


@dataclass(frozen=True)
class EntrySearchResult:
    """Ranked candidates of one search (solved by objective, then open, then pruned).

    Attributes:
        planner: planner name.
        target: (3,) target centre, mm.
        candidates: every candidate, ranked.
        region: the region searched (description).
        cone_deg: the cone half-angle, degrees.
        objective: the objective used.
        surface_note: how the brain surface was taken (:func:`needlesim.entry.region.surface_source`).
        search_time_s: wall time of the whole search (oracle, planning, objective), s.
        oracle_time_s, planning_time_s, objective_time_s: its parts, s.
    """

    planner: str
    target: np.ndarray
    candidates: tuple[EntryCandidate, ...]
    region: dict[str, Any]
    cone_deg: float
    objective: EntryObjective
    surface_note: str
    search_time_s: float
    oracle_time_s: float
    planning_time_s: float
    objective_time_s: float

    @property
    def best(self) -> EntryCandidate | None:
        """The best solved candidate, or None when no candidate was solved."""
        return self.candidates[0] if self.candidates and self.candidates[0].solved else None

    @property
    def tried(self) -> int:
        """Candidates considered."""
        return len(self.candidates)

    @property
    def reachable(self) -> int:
        """Candidates the oracle did not prove unsolvable."""
        return sum(c.solvability.open for c in self.candidates)

    @property
    def solved(self) -> int:
        """Candidates with a validated plan."""
        return sum(c.solved for c in self.candidates)

    def to_dict(self, *, with_candidates: bool = True) -> dict[str, Any]:
        """JSON-able summary: counts, times, the chosen entry and (optionally) every candidate."""
        best = self.best
        record: dict[str, Any] = {
            "planner": self.planner, "target_mm": np.round(self.target, 3).tolist(), "region": self.region,
            "cone_deg": self.cone_deg, "objective": self.objective.to_dict(), "surface": self.surface_note,
            "candidates_tried": self.tried, "candidates_reachable": self.reachable, "candidates_solved": self.solved,
            "search_time_s": round(self.search_time_s, 6), "oracle_time_s": round(self.oracle_time_s, 6),
            "planning_time_s": round(self.planning_time_s, 6), "objective_time_s": round(self.objective_time_s, 6),
            "chosen": None if best is None else best.to_dict(),
        }
        if with_candidates:
            record["candidates"] = [c.to_dict() for c in self.candidates]
        return record


def _region_description(region: StartRegion) -> dict[str, Any]:
    return {"side": region.side, "rectangles_mm": np.round(region.rectangles, 2).tolist(),
            "mask": region.columns is not None, "columns": int(len(region.column_points()))}


def check_target(scene: "Scene", target: Any) -> np.ndarray:
    """``target`` (default: the scene's ``"target"`` landmark) as (3,) mm inside the volume.

    Raises:
        ValueError: for a missing, non-finite or outside-the-volume target.
    """

    centre = resolve_target(scene, target)
    if not bool(scene.inside_volume(centre)[0]):
        raise ValueError(f"target {np.round(centre, 3).tolist()} mm is outside the volume "
                         f"{np.round(scene.bounds, 1).tolist()} mm")
    return centre


def oracle_verdicts(scene: "Scene", poses: Sequence[Pose], target: np.ndarray, model: NeedleModel,
                    cell_voxels: int = 2, midline: float | None = None) -> list[Solvability]:
    """The solvability oracle on each pose for ``model`` (memoised on the scene, so the
    planner's own check of the same problem is free).

    A re-aiming planner (the straight needle) is judged from the pose aimed at the target
    centre, with the closed-form tests only (its exact line checks are cheaper than a grid
    search), and an entry whose line to the target points out of the head -- 90 degrees or
    more from inferior -- counts as unreachable, as does (given the region's ``midline``, x mm)
    an entry on the other side of the midline from the target: its straight line would cross
    the falx and the superior sagittal sinus to reach the other hemisphere.
    """

    verdicts = []
    for pose in poses:
        judged, grid = pose, True
        if model.reaims:
            offset = target - pose.position
            grid = False
            if midline is not None and (pose.position[0] - midline) * (target[0] - midline) < 0:
                verdicts.append(Solvability("unreachable", f"the straight line from this entry crosses the midline "
                                            f"(x = {midline:.1f} mm) to a target in the other hemisphere", "start"))
                continue
            if np.linalg.norm(offset) > 1e-9:
                direction = offset / np.linalg.norm(offset)
                angle = math.degrees(math.acos(float(np.clip(direction @ INFERIOR, -1.0, 1.0))))
                if angle >= 90.0:
                    verdicts.append(Solvability("unreachable", f"the straight line from this entry to the target "
                                                f"points out of the head ({angle:.0f} deg from inferior)", "start"))
                    continue
                judged = Pose(pose.position, direction_quaternion(offset))
        verdicts.append(cached_solvability(scene, judged, target, target_radius=model.target_radius,
                                           needle_radius=model.needle_radius, kappa=model.kappa,
                                           step_length=model.step_length, max_insertion=model.max_insertion,
                                           cell_voxels=cell_voxels, connectivity=grid))
    return verdicts


def screen_candidates(scene: "Scene", planner: Any, target: Any = None,
                      config: EntrySearchConfig = EntrySearchConfig()
                      ) -> tuple[np.ndarray, StartRegion, list[Pose], list[Solvability], float]:
    """The candidate entries of ``planner`` on ``scene`` and the oracle's verdict on each.

    The verdicts are memoised on the scene, so a second call for a planner with the same needle
    model is a lookup. ``needlesim evaluate --protocol entry`` calls this once per scene and
    planner before timing the search, so no planner's search time carries the screening's
    first-call cost (which otherwise fell on whichever planner came first in a process).

    Returns:
        (target centre (3,) mm, region, K candidate poses, K verdicts, seconds spent screening).

    Raises:
        ValueError: for a target outside the volume, an empty or off-surface region, or an
            open cone with a planner that only starts in the insertion frame.
    """
    centre = check_target(scene, target)
    model = planner_model(planner)
    if model.fixed_orientation and config.cone_deg > 0:
        raise ValueError(f"entry cone {config.cone_deg:g} deg: planner {getattr(planner, 'name', planner)!r} starts "
                         "every episode in the insertion frame (pointing inferior); use a cone of 0")
    region = resolve_region(scene, config.region)
    poses = candidate_poses(scene, region, centre, float(config.cone_deg), int(config.candidates))
    began = time.perf_counter()
    if config.oracle:
        verdicts = oracle_verdicts(scene, poses, centre, model, config.cell_voxels, region.midline)
    else:
        verdicts = [Solvability("unknown", "oracle switched off", "grid") for _ in poses]
    return centre, region, poses, verdicts, time.perf_counter() - began


def search_entries(scene: "Scene", planner: Any, target: Any = None,
                   config: EntrySearchConfig = EntrySearchConfig()) -> EntrySearchResult:
    """Search the entry region of ``scene`` for the best entry of ``planner`` (module docstring).

    Raises:
        ValueError: for a target outside the volume, an empty or off-surface region, or an
            open cone with a planner that only starts in the insertion frame.
    """

    began = time.perf_counter()
    centre, region, poses, verdicts, oracle_time = screen_candidates(scene, planner, target, config)
    open_indices = [i for i, v in enumerate(verdicts) if v.open]
    planning_began = time.perf_counter()
    plans = plan_candidates(planner, scene, [poses[i] for i in open_indices], centre) if open_indices else []
    planning_time = time.perf_counter() - planning_began
    objective_began = time.perf_counter()
    planned = dict(zip(open_indices, plans))
    candidates = []
    for index, (pose, verdict) in enumerate(zip(poses, verdicts)):
        plan = planned.get(index)
        values = config.objective.measure(scene, plan) if plan is not None and plan.reached_target else None
        candidates.append(EntryCandidate(index, pose, verdict, plan, values))
    objective_time = time.perf_counter() - objective_began

    def rank(candidate: EntryCandidate) -> tuple:
        if candidate.objective is not None:
            return (0, *config.objective.key(candidate.objective), candidate.index)
        return (1 if candidate.solvability.open else 2, candidate.index)

    ranked = tuple(sorted(candidates, key=rank))
    return EntrySearchResult(
        planner=str(getattr(planner, "name", type(planner).__name__)), target=centre, candidates=ranked,
        region=_region_description(region), cone_deg=float(config.cone_deg), objective=config.objective,
        surface_note=surface_source(scene), search_time_s=time.perf_counter() - began, oracle_time_s=oracle_time,
        planning_time_s=planning_time, objective_time_s=objective_time,
    )
