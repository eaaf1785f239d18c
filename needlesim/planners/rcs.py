"""``rcs``: a resolution-complete search of the needle's control space (after RCS/RCS*,
Fu, Salzman and Alterovitz, RSS 2021), anytime.

At resolution level ``r`` the search space is the tree of step sequences whose every step
rolls by one of ``roll_steps * 2^r`` equally spaced angles (plus, at every node, the roll
that bends toward the target centre) and, for the variable needle, uses one of
``2^r + 1`` duty cycles ``k / 2^r`` (curvature ``u * kappa``); every step is
``step_length`` mm. Two states count as one when they fall in the same **cell**: positions
in cubes of ``cell_mm / 2^r`` mm and tip headings in cube-map cells of about
``heading_cell_rad / 2^r`` rad; only the cheapest state found in a cell is kept.

A best-first search (``cost + weight * distance-to-sphere``; the cost is aorrt's: length
plus a clearance penalty, so it is not quantised to whole steps) expands that space,
pruning only what cannot lead to a valid plan: steps leaving the volume, states that cannot
reach the target sphere within the depth left or that have it inside their turning torus,
steps that collide (the clearance grid proves a step free; every step it cannot prove gets
the exact swept FCL check, so no free step is discarded on the grid's word), and, once a
solution of cost ``c*`` exists, states whose cost plus the straight distance to the sphere
is at least ``c*``.

So at each level the search ends in one of three ways: a plan (then it goes on, pruning by
the plan's cost, and the next level improves it: anytime); the open list runs empty with no
plan, which **proves that no plan exists at this resolution** (no step sequence of the
lattice, with one state kept per cell, reaches the target); or the time limit. When a level is
exhausted without a plan the search refines (next level). The plan's status is
``reached``; ``no_plan`` with the finest exhausted resolution in ``info["reason"]`` when
no level found a plan and at least one was exhausted; ``timeout`` when not even the first
level could be finished.

What the proof does not say: nothing about controls off the lattice, or about states merged
into a cell's cheaper representative (the resolution's two parts). It is a statement about
this finite search space, as RCS's is; finer levels shrink what it leaves out.

The inner loop is :func:`needlesim.planners.kernels.rcs_search` (numba; plain Python, with
a warning, when numba is unavailable). ``plan.info``: ``first_solution_time``,
``best_solution_time``, ``history`` (``[time_s, cost, length_mm, min_clearance_mm]`` per
improvement), ``levels`` (per level: resolution, rolls, duties, cell, heading cell, outcome
``solved``/``exhausted``/``interrupted``, nodes, expansions, seconds), ``resolution`` (the
finest level finished), ``cost``, ``length_mm``, ``min_clearance_mm``, ``exact_checks``,
``grid_cleared``, ``propagations``, ``validation``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from needlesim.collision import capsule_collides, children_collide, start_inside, step_collides_exempt
from needlesim.env.clearance import GridClearance
from needlesim.labels import LABEL_IDS
from needlesim.kinematics import Pose, sagitta, tip_direction
from needlesim.needle import NEEDLE_KINDS, NeedleModel, check_exemption
from needlesim.plan import Plan
from needlesim.planners import kernels as kn
from needlesim.planners.base import bevel_angles, finish_plan, no_plan, prepare_scene
from needlesim.planners.ompl import sampling_bounds
from needlesim.planners.sampling import grid_error_bound, scene_grid_pack, search_problem
from needlesim.task import PAPER_TASK, check_number

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["RCSConfig", "RCSPlanner", "MAX_RESOLUTION"]

MAX_RESOLUTION = 6
"""Finest level a config may ask for (64x the base rolls; cells 1/64 of the base)."""


@dataclass(frozen=True)
class RCSConfig:
    """Settings of ``rcs``.

    Attributes:
        time_limit: wall-clock limit per plan, s (the search improves its plan until then).
        seed: None or an int >= 0; sets the phase of the roll lattice (a fraction of one
            lattice step, ``seed * golden ratio`` mod 1; None or 0: rolls from -pi). The
            search is otherwise deterministic.
        needle: ``"constant"`` (paper) or ``"variable"`` (duty-cycled curvature).
        step_length, kappa, max_insertion, target_radius, needle_radius, entry_exemption: the
            task, as :class:`~needlesim.planners.sampling.SamplingConfig`.
        resolution: first resolution level searched (int >= 0).
        max_resolution: last level (>= resolution, <= :data:`MAX_RESOLUTION`).
        roll_steps: rolls of the lattice at level 0 (>= 2); level r has ``roll_steps * 2^r``.
        cell_mm: position cell edge at level 0, mm; level r: ``cell_mm / 2^r``.
        heading_cell_rad: heading cell at level 0, rad; level r: ``heading_cell_rad / 2^r``.
        weight: heuristic weight of the best-first order (>= 1; 1 is A*). Larger finds the
            first plan sooner; the proof and the pruning do not depend on it.
        clearance_weight, clearance_reference: the cost's clearance penalty (as aorrt's).
        budget: expansions per kernel call between time checks.
    """

    time_limit: float = 1.0
    seed: int | None = None
    needle: str = PAPER_TASK.curvature_model
    step_length: float = PAPER_TASK.step_length
    kappa: float = PAPER_TASK.kappa
    max_insertion: float = PAPER_TASK.max_insertion
    target_radius: float = PAPER_TASK.target_radius
    needle_radius: float = PAPER_TASK.needle_radius
    entry_exemption: float = PAPER_TASK.entry_exemption
    resolution: int = 0
    max_resolution: int = 3
    roll_steps: int = 8
    cell_mm: float = 1.0
    heading_cell_rad: float = 0.05
    weight: float = 3.0
    clearance_weight: float = 1.0
    clearance_reference: float = 5.0
    budget: int = 256

    def __post_init__(self) -> None:
        if self.needle not in NEEDLE_KINDS:
            raise ValueError(f"RCSConfig.needle must be one of {NEEDLE_KINDS}, got {self.needle!r}")
        NeedleModel(self.needle, self.kappa, self.step_length)
        check_exemption(self.entry_exemption)
        positive = ("time_limit", "max_insertion", "target_radius", "cell_mm", "heading_cell_rad",
                    "clearance_reference")
        for name in positive + ("needle_radius", "clearance_weight", "weight"):
            check_number("RCSConfig", name, getattr(self, name), sign=">0" if name in positive else ">=0")
        if self.weight < 1.0:
            raise ValueError(f"RCSConfig.weight must be >= 1, got {self.weight!r}")
        for name, low in (("resolution", 0), ("max_resolution", 0), ("roll_steps", 2), ("budget", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"RCSConfig.{name} must be an int >= {low}, got {value!r}")
        if not self.resolution <= self.max_resolution <= MAX_RESOLUTION:
            raise ValueError(f"RCSConfig: need resolution <= max_resolution <= {MAX_RESOLUTION}, got "
                             f"resolution={self.resolution}, max_resolution={self.max_resolution}")
        if self.cell_mm / 2 ** self.max_resolution < 0.1:
            raise ValueError(f"RCSConfig: the finest position cell cell_mm / 2^max_resolution must be >= 0.1 mm, "
                             f"got {self.cell_mm / 2 ** self.max_resolution:.3g}")
        if self.heading_cell_rad > 1.0 or self.heading_cell_rad / 2 ** self.max_resolution < 2.0 / 1023:
            raise ValueError("RCSConfig.heading_cell_rad must be <= 1 rad and its finest level >= 0.002 rad, "
                             f"got {self.heading_cell_rad!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"RCSConfig.seed must be None or an int >= 0, got {self.seed!r}")

    def level(self, r: int) -> dict[str, Any]:
        """The search space of level ``r``: rolls, duty cycles, cell (mm), heading cell (rad)."""
        return {"resolution": r, "rolls": self.roll_steps * 2 ** r,
                "duties": 2 ** r + 1 if self.needle == "variable" else 1,
                "cell_mm": self.cell_mm / 2 ** r, "heading_cell_rad": self.heading_cell_rad / 2 ** r}


def describe_level(level: dict[str, Any]) -> str:
    """One line naming a level's search space."""
    duty = (f", duty cycles k/{level['duties'] - 1} (k = 0..{level['duties'] - 1})" if level["duties"] > 1 else "")
    return (f"resolution {level['resolution']}: rolls every {360.0 / level['rolls']:.3g} deg (+ the roll aimed at "
            f"the target){duty}, one state per {level['cell_mm']:.3g} mm cell and {level['heading_cell_rad']:.3g} "
            "rad heading cell")


class RCSPlanner:
    """``rcs`` (see the module docstring): ``plan(scene, start, target=None)`` and
    ``plan_many(scene, starts, target=None)`` (one search per start)."""

    def __init__(self, config: RCSConfig | None = None) -> None:
        self.name = "rcs"
        self.config = config if config is not None else RCSConfig()
        if not isinstance(self.config, RCSConfig):
            raise ValueError(f"config must be an RCSConfig, got {type(self.config).__name__}")

    def plan_many(self, scene: "Scene", starts: Sequence[Any], target: Any = None) -> list[Plan]:
        """One validated plan per start (same target), each searched within the time limit."""
        return [self.plan(scene, start, target) for start in starts]

    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Plan from ``start`` to the sphere around ``target`` (default: the scene's target)."""
        began = time.perf_counter()
        config = self.config
        pose, centre, problem = search_problem(scene, start, target, config)
        common = {"step_length": config.step_length, "kappa": config.kappa}
        if problem is not None:
            return no_plan(self.name, pose, centre, config.target_radius, problem,
                           computation_time=time.perf_counter() - began, info={"needle": config.needle}, **common)
        prepare_scene(scene, pose)
        grid = GridClearance(scene) if scene.obstacles else None
        kernels = kn.load_kernels() or kn.python_kernels()
        pack = scene_grid_pack(scene, grid)
        search = _Levels(scene, config, pose, centre, kernels, pack, inside_threshold(scene, grid, pose, config))
        path, info = search.run()
        info.update({"algorithm": "rcs", "seed": config.seed, "time_limit": config.time_limit,
                     "needle": config.needle, "needle_radius": config.needle_radius,
                     "entry_exemption": config.entry_exemption, "compiled": kernels.compiled})
        elapsed = info.pop("elapsed")
        if path is None:
            exhausted = [lv for lv in info["levels"] if lv["outcome"] == "exhausted"]
            if exhausted:
                finest = exhausted[-1]
                reason = (f"no plan at {describe_level(finest)} (searched all {finest['nodes']} states in "
                          f"{finest['seconds']:.3g} s)")
                status = "no_plan"
            else:
                reason = f"rcs found no plan in {elapsed:.3g} s and finished no resolution level"
                status = "timeout"
            return no_plan(self.name, pose, centre, config.target_radius, reason, computation_time=elapsed,
                           status=status, info=info, **common)
        poses, rolls, kappas = path
        info["distance_to_target"] = float(np.linalg.norm(poses[-1, :3] - centre))
        plan = Plan(poses=poses, actions=bevel_angles(rolls), rolls=rolls, target=centre, planner=self.name,
                    computation_time=elapsed, reached_target=True, status="reached",
                    target_radius=config.target_radius, info=info,
                    curvatures=kappas if config.needle == "variable" else None, **common)
        return finish_plan(scene, plan, needle_radius=config.needle_radius, max_insertion=config.max_insertion,
                           entry_exemption=config.entry_exemption)


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def label_pack(scene: "Scene") -> tuple[np.ndarray, ...]:
    """The scene's label box for :func:`kernels.in_obstacle_voxel`: (crop, low voxel, volume
    shape, mm -> voxel (3, 4), obstacle label ids)."""
    labels = scene._labels  # the CroppedVolume behind Scene.occupancy_at_point
    ids = np.array([LABEL_IDS[name] for name in scene.obstacles], dtype=np.int64)
    # a writable copy, cached: numba compiles read-only arrays as another type
    crop = scene.cached(("kernel_label_crop",), lambda: np.array(labels.crop, dtype=np.uint8))
    return (crop, np.asarray(labels.low, np.int64), np.asarray(labels.shape, np.int64),
            np.ascontiguousarray(scene.inverse_affine[:3], dtype=np.float64), ids)


def inside_threshold(scene: "Scene", grid: Any, start: Pose, config: RCSConfig) -> float:
    """Grid value (mm) below which a chord point is certainly inside an obstacle's mesh, so a
    step from a node outside every mesh to it certainly collides; -inf (never) when the start
    is not certainly outside (grid clearance within the error bound) or an entry exemption
    applies.

    A grid value below -c at a point means a corner voxel centre v of its cube (at most
    sqrt(3) h away) holds -d + h_min/2 < -c, d the distance from v to the nearest
    non-obstacle voxel centre. Every mesh point lies within (1/2 + sqrt(2/3)) h of such a
    centre, so the ball around the obstacle centre v of radius d - (1/2 + sqrt(2/3)) h is
    inside the mesh, and holds the point when c >= (sqrt(3) + 1/2 + sqrt(2/3)) h (+ the
    grid's quantum). Every node is outside every mesh (its step from an outside parent is
    free), so the step crosses a surface."""
    if grid is None or config.entry_exemption > 0:
        return -math.inf
    if not grid(start.position[None, :])[0] > grid_error_bound(scene):
        return -math.inf
    h = float(np.max(scene.voxel_size))
    return -((math.sqrt(3.0) + 0.5 + math.sqrt(2.0 / 3.0)) * h + 0.02)


class _Levels:
    """The searches of one plan, level after level (state of a single plan)."""

    def __init__(self, scene: "Scene", config: RCSConfig, start: Pose, target: np.ndarray, kernels: kn.Kernels,
                 pack: kn.GridPack, inside: float) -> None:
        self.scene, self.config, self.start, self.target, self.kernels = scene, config, start, target, kernels
        self.grid_args = (pack.flat, pack.floats, pack.ints, pack.affine, pack.forward)
        self.label_args = label_pack(scene)
        low, high = sampling_bounds(scene, start.position, target, 1e6)  # the volume
        bulge = sagitta(config.step_length, config.kappa)
        fp = np.zeros(kn.F_RCS_SIZE)
        fp[[kn.F_L, kn.F_KAPPA, kn.F_RADIUS, kn.F_MAX_INS, kn.F_NEEDLE_R, kn.F_ERROR, kn.F_EXEMPTION, kn.F_CW,
            kn.F_CREF, kn.F_WEIGHT]] = (config.step_length, config.kappa, config.target_radius, config.max_insertion,
                                        config.needle_radius, grid_error_bound(scene), config.entry_exemption,
                                        config.clearance_weight, config.clearance_reference, config.weight)
        fp[kn.F_INNER0:kn.F_INNER0 + 3], fp[kn.F_INNER1:kn.F_INNER1 + 3] = low + bulge, high - bulge
        fp[kn.F_TARGET:kn.F_TARGET + 3], fp[kn.F_START:kn.F_START + 3] = target, start.position
        fp[kn.F_ORIGIN:kn.F_ORIGIN + 3] = low
        fp[kn.F_INSIDE] = inside
        fp[kn.F_ROLL_PHASE] = (config.seed or 0) * _GOLDEN % 1.0
        self.fp = fp
        self.max_steps = int(math.floor(config.max_insertion / config.step_length + 1e-9))
        self.use_torus = config.max_insertion < math.pi / config.kappa
        self.best = np.array([math.inf])
        self.path: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.history: list[list[float]] = []
        self.counts = {"expansions": 0, "propagations": 0, "grid_cleared": 0, "exact_checks": 0, "grid_hits": 0,
                       "union_checks": 0, "union_cleared": 0}

    def run(self) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, dict[str, Any]]:
        """Search level after level until the time limit or the last level is finished."""
        config = self.config
        self.began = time.perf_counter()
        deadline = self.began + config.time_limit
        levels = []
        for r in range(config.resolution, config.max_resolution + 1):
            level = config.level(r)
            outcome, nodes, expansions, seconds = self._search(level, deadline)
            level.update({"outcome": outcome, "nodes": nodes, "expansions": expansions, "seconds": seconds})
            levels.append(level)
            if outcome == "interrupted":
                break
        elapsed = time.perf_counter() - self.began
        finished = [lv["resolution"] for lv in levels if lv["outcome"] != "interrupted"]
        info: dict[str, Any] = dict(self.counts)
        info.update({"elapsed": elapsed, "levels": levels, "resolution": finished[-1] if finished else None,
                     "history": self.history,
                     "first_solution_time": self.history[0][0] if self.history else None,
                     "best_solution_time": self.history[-1][0] if self.history else None})
        if self.path is not None:
            last = self.history[-1]
            info.update({"cost": last[1], "length_mm": last[2], "min_clearance_mm": last[3]})
        return self.path, info

    def _search(self, level: dict[str, Any], deadline: float) -> tuple[str, int, int, float]:
        """One level's search: (outcome, nodes, expansions, seconds)."""
        config, kernels = self.config, self.kernels
        began = time.perf_counter()
        fp = self.fp.copy()
        fp[kn.F_CELL], fp[kn.F_HEADING_N] = level["cell_mm"], math.ceil(2.0 / level["heading_cell_rad"])
        ip = np.array([config.needle == "variable", self.max_steps, self.use_torus, 0, 0, level["rolls"],
                       level["duties"]], dtype=np.int64)
        per = 1 + (level["rolls"] * (level["duties"] - 1) + 1 if config.needle == "variable" else level["rolls"])
        state = np.zeros(kn.R_LEN, np.int64)
        budget = min(config.budget, 16) if self.path is None else config.budget
        arrays = _SearchArrays(4096)
        arrays.add_root(self.start, fp)
        state[kn.R_SIZE], state[kn.R_HEAP], state[kn.R_HASHED] = 1, 1, 1
        outcome = "interrupted"
        while time.perf_counter() < deadline:
            arrays.reserve(state, budget * per + per + 1)
            if state[kn.R_PHASE] == 0:
                state[kn.R_BUDGET] = state[kn.R_EXPANSIONS] + budget
            code = kernels.rcs_search(*arrays.nodes, arrays.hf, arrays.hn, arrays.hkeys, arrays.hvals,
                                      *self.grid_args, *self.label_args, fp, ip, self.best, state, arrays.free)
            if code == kn.NEED_EXACT:
                arrays.free[0] = self._step_free(arrays, int(state[kn.R_EXPANDING]))
            elif code == kn.NEED_UNION:
                self.counts["union_checks"] += 1
                arrays.free[0] = self._children_free(arrays, int(state[kn.R_EXPANDING]),
                                                     int(state[kn.R_FIRST_CHILD]), int(state[kn.R_SIZE]))
            elif code == kn.IMPROVED:
                self._record(arrays, int(state[kn.R_BEST_NODE]))
                budget = config.budget
            elif code == kn.DONE:
                outcome = "exhausted" if self.path is None else "solved"
                break
        for key, index in (("expansions", kn.R_EXPANSIONS), ("propagations", kn.R_PROPAGATIONS),
                           ("grid_cleared", kn.R_CLEARED), ("exact_checks", kn.R_EXACT), ("grid_hits", kn.R_HITS),
                           ("union_cleared", kn.R_UNION_FREED)):
            self.counts[key] += int(state[index])
        return outcome, int(state[kn.R_SIZE]), int(state[kn.R_EXPANSIONS]), time.perf_counter() - began

    def _step_free(self, arrays: "_SearchArrays", node: int) -> bool:
        """The exact swept FCL check of the step into ``node`` (exemption-aware when an entry
        exemption is set)."""
        config = self.config
        positions, quaternions, parents, rolls, kappas = arrays.nodes[:5]
        parent = int(parents[node])
        pose = Pose.unchecked(positions[parent].copy(), quaternions[parent].copy())
        if config.entry_exemption > 0:
            return not step_collides_exempt(self.scene, pose, float(rolls[node]), config.step_length,
                                            float(kappas[node]), config.needle_radius, self.start.position,
                                            config.entry_exemption)
        return not children_collide(self.scene, pose, positions[node:node + 1], config.step_length,
                                    kappas[node:node + 1], config.needle_radius)[0]

    def _children_free(self, arrays: "_SearchArrays", node: int, first: int, stop: int) -> bool:
        """Whether one capsule proves every child ``first .. stop-1`` of ``node`` free: around
        the node's straight step, radius needle radius + sagitta + the children's largest end
        offset from the straight step's end (each child's chord lies within that offset of the
        straight chord, its arc within the sagitta of its chord)."""
        config = self.config
        positions, quaternions = arrays.nodes[0], arrays.nodes[1]
        pose = Pose.unchecked(positions[node].copy(), quaternions[node].copy())
        if start_inside(self.scene, pose):
            return False
        straight = pose.position + config.step_length * tip_direction(pose)
        offset = float(np.max(np.linalg.norm(positions[first:stop] - straight, axis=1))) if stop > first else 0.0
        radius = config.needle_radius + sagitta(config.step_length, config.kappa) + offset + 1e-9
        return not capsule_collides(self.scene, pose.position, straight, radius)

    def _record(self, arrays: "_SearchArrays", node: int) -> None:
        """Keep the path to ``node`` (a cheaper solution) and note it in the history."""
        positions, quaternions, parents, rolls, kappas, depths, costs, clearances = arrays.nodes[:8]
        nodes = [node]
        while parents[nodes[-1]] >= 0:
            nodes.append(int(parents[nodes[-1]]))
        nodes.reverse()
        poses = np.concatenate([positions[nodes], quaternions[nodes]], axis=1)
        self.path = (poses, rolls[nodes[1:]].copy(), kappas[nodes[1:]].copy())
        self.history.append([time.perf_counter() - self.began, float(costs[node]),
                             float(depths[node] * self.config.step_length), float(clearances[node])])


class _SearchArrays:
    """Growable arrays of one level's search: nodes (position, quaternion, parent, roll,
    curvature, depth, cost, clearance, cell key, checked, union test), heap and cell table."""

    def __init__(self, capacity: int) -> None:
        self.nodes = [np.zeros((capacity, 3)), np.zeros((capacity, 4)), np.full(capacity, -1, np.int64),
                      np.zeros(capacity), np.zeros(capacity), np.zeros(capacity, np.int64), np.zeros(capacity),
                      np.zeros(capacity), np.zeros(capacity, np.int64), np.zeros(capacity, bool),
                      np.zeros(capacity, np.int8)]
        self.hf, self.hn = np.zeros(capacity), np.zeros(capacity, np.int64)
        self.hkeys, self.hvals = np.full(4 * capacity, -1, np.int64), np.zeros(4 * capacity, np.int64)
        self.free = np.zeros(1, bool)

    def add_root(self, start: Pose, fp: np.ndarray) -> None:
        """Node 0: the start, in the heap and the cell table."""
        positions, quaternions = self.nodes[0], self.nodes[1]
        positions[0], quaternions[0] = start.position, start.quaternion
        self.nodes[7][0] = math.inf  # clearance of the empty path
        key = kn.cell_key(positions[0], quaternions[0], fp)
        self.nodes[8][0] = key
        self.nodes[9][0] = True
        slot = kn.hash_slot(self.hkeys, key)
        self.hkeys[slot], self.hvals[slot] = key, 0
        self.hf[0], self.hn[0] = 0.0, 0

    def reserve(self, state: np.ndarray, extra: int) -> None:
        """Room for ``extra`` more nodes and heap items, the cell table at most half full."""
        size = int(state[kn.R_SIZE])
        if size + extra > self.nodes[0].shape[0]:
            new = max(2 * self.nodes[0].shape[0], size + extra)
            self.nodes = [_resized(a, new) for a in self.nodes]
        heap = int(state[kn.R_HEAP])
        if heap + extra > self.hf.shape[0]:
            new = max(2 * self.hf.shape[0], heap + extra)
            self.hf, self.hn = _resized(self.hf, new), _resized(self.hn, new)
        if 2 * (int(state[kn.R_HASHED]) + extra) > self.hkeys.shape[0]:
            capacity = self.hkeys.shape[0]
            while 2 * (int(state[kn.R_HASHED]) + extra) > capacity:
                capacity *= 2
            keys, values = self.hkeys, self.hvals
            self.hkeys, self.hvals = np.full(capacity, -1, np.int64), np.zeros(capacity, np.int64)
            for slot in np.nonzero(keys != -1)[0]:
                new_slot = kn.hash_slot(self.hkeys, int(keys[slot]))
                self.hkeys[new_slot], self.hvals[new_slot] = keys[slot], values[slot]


def _resized(array: np.ndarray, rows: int) -> np.ndarray:
    out = np.zeros((rows,) + array.shape[1:], dtype=array.dtype)
    out[: array.shape[0]] = array
    return out
