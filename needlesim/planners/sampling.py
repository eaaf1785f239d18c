"""Batched sampling planners in numpy: ``fastrrt`` (RRT, goal bias) and ``aorrt`` (anytime).

Both grow a tree of needle steps from the start, many nodes per iteration, and return a
:class:`~needlesim.plan.Plan` checked by the same validator as every other planner. OMPL's
RRT (:mod:`needlesim.planners.ompl`) stays the reference implementation; these planners
exist because OMPL's Python callbacks cap it at about 15k propagations/s.

One iteration:

1. **Samples**: ``batch_size`` points, uniform in the box around start and target padded by
   ``bounds_margin`` mm (the OMPL planner's box), a ``goal_bias`` fraction uniform in the
   target sphere instead. ``aorrt`` also draws a cost bound per sample (below).
2. **Nearest node** per sample: the ``neighbours`` nearest tree positions (scipy
   ``cKDTree``, rebuilt when the nodes added since the last build outnumber the built ones
   or reach 2,048; the recent tail is searched by brute force), ranked by the needle's
   *arc distance*: the length of the circular arc tangent to the node's heading through
   the sample, infinite when that arc would bend more than ``kappa`` or turn away.
3. **Controls**: per (node, sample), the roll that bends toward the sample (and, for the
   variable needle, the duty cycle of the tangent arc) plus ``controls_per_sample - 1``
   random ones; all are propagated at once with :func:`needlesim.kinematics.step_batch`,
   and the end nearest the sample is kept. Each new branch then grows up to
   ``extend_steps`` aimed steps toward its sample (one ``step_batch`` per depth for all
   branches); in ``fastrrt`` a branch aimed at a goal sample keeps growing until it
   reaches the sphere or is stopped.
4. **Pruning**: the end must stay in the box and the target still be reachable (depth left
   and the turning torus, as OMPL's validity checker).
5. **Collision**: the grid's signed clearance (the per-obstacle EDT of
   :func:`needlesim.distance.signed_distance_grid`) clears a step when the balls of radius
   ``chord / 4 + needle radius + sagitta + error`` around the chord's quarter points lie in
   free space (``error = 1.68 h``, h the largest voxel size, bounds the grid's distance
   error to the marching-cubes surface: :func:`grid_error_bound`). Only the remaining
   steps, near obstacles (and near the entry when an exemption is set), get the exact
   swept FCL check (:func:`needlesim.collision.check_step_exempt`).

``fastrrt`` stops at the first node inside the target sphere. ``aorrt`` is AO-RRT
(Hauser & Zhou 2016, cost-augmented sampling): once a solution of cost ``c*`` exists, each
sample also draws a cost bound ``c ~ U(0, c*)`` and its nearest node is chosen among the
candidates whose cost is at most ``c``; nodes (and new steps) whose cost plus the straight
distance to the target sphere is at least ``c*`` are pruned. The cost of a path is its
length plus a clearance penalty: every step costs ``step_length * (1 + clearance_weight *
clearance_reference / (clearance_reference + max(clearance, 0)))``, clearance the grid
estimate from the shaft surface: the penalty falls continuously with clearance (2 L at
contact, 1.5 L at 5 mm, 1.2 L at 20 mm), so the cost is not quantised to whole steps and a
clearer path of the same length is always cheaper. The best cost never increases (a solution replaces the best only when it is
cheaper); ``plan.info["history"]`` lists every improvement.

``plan.info``: ``first_solution_time``, ``best_solution_time`` (s, from the start of the
search), ``history`` (``[time_s, cost, length_mm, min_clearance_mm]`` per improvement),
``iterations``, ``nodes``, ``propagations``, ``grid_cleared``, ``exact_checks``,
``cost``, ``length_mm``, ``min_clearance_mm``, ``needle``, ``validation``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from scipy.spatial import cKDTree

from needlesim.kinematics import Pose, frame_columns, sagitta, step_batch
from needlesim.collision import step_collides_exempt
from needlesim.needle import NEEDLE_KINDS, NeedleModel, check_exemption
from needlesim.validation import check_entry_clearance
from needlesim.planners.base import (
    SAMPLING_ALGORITHMS,
    bevel_angles,
    finish_plan,
    no_plan,
    prepare_scene,
    resolve_start,
    resolve_target,
    start_problem,
    target_problem,
)
from needlesim.planners.ompl import sampling_bounds
from needlesim.plan import Plan
from needlesim.task import PAPER_TASK, check_number
from needlesim.env.clearance import GridClearance
from needlesim.planners import kernels as kn
from needlesim.tissue import resolve_tissue_model, tissue_curvature

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["SAMPLING_ALGORITHMS", "SamplingConfig", "SamplingPlanner", "grid_error_bound"]

_TAIL_LIMIT = 2048


@dataclass(frozen=True)
class SamplingConfig:
    """Settings of ``fastrrt`` and ``aorrt``.

    Attributes:
        time_limit: wall-clock limit per plan, s. ``fastrrt`` returns at its first solution;
            ``aorrt`` keeps improving until the limit.
        seed: seed of the sampler's numpy generator (None: fresh entropy).
        needle: needle model, ``"constant"`` (paper) or ``"variable"`` (duty-cycled
            curvature ``u * kappa``, u in [0, 1] per step; :mod:`needlesim.needle`).
        step_length: insertion per step, mm (paper IV-B: 5).
        kappa: (maximum) curvature, mm^-1 (paper IV-B: 0.01).
        max_insertion: maximum insertion depth, mm (paper III-B3: 150).
        target_radius: target sphere radius, mm (paper III-B3: 5).
        needle_radius: needle radius, mm; clearance is measured from the shaft surface
            (paper: 0, the needle as a curve).
        entry_exemption: obstacle contact within this many mm of the entry point is
            ignored (0: the paper's rule).
        bounds_margin: padding of the sampling box around start and target, mm (as OMPLConfig).
        goal_bias: fraction of samples drawn in the target sphere.
        batch_size: samples (and new nodes at most) per iteration.
        controls_per_sample: controls tried per sample (the aimed one plus random ones).
        extend_steps: steps a new branch grows toward its sample per iteration (the first
            with the best of the tried controls, the rest aimed at the sample).
        neighbours: nearest tree positions ranked by arc distance per sample.
        goal_neighbours: the same for a goal sample.
        max_failures: a node whose proposed steps were rejected (collision, out of the box or
            of reach) this many times is no longer expanded (0: never closed); this keeps a
            frontier stuck at an obstacle from absorbing every sample near it.
        clearance_weight: weight of the clearance penalty in aorrt's cost (0: length only).
        clearance_reference: clearance (mm) at which a step's penalty is half its value at
            contact (``weight * ref / (ref + clearance)`` per mm of step).
        path_bias: aorrt only, once a solution exists: fraction of the non-goal samples drawn
            around the best path's nodes (Gaussian, one step length wide), the rest uniform.
        max_nodes: the search stops when the tree holds this many nodes.
        compiled: run the inner loops as numba kernels (:mod:`needlesim.planners.kernels`);
            False, numba missing or failing to build (a warning says so), or a tissue model
            other than ``"uniform"`` runs the numpy path. Both give the same plans
            (tests/test_kernels.py).
        tissue_model: ``"uniform"`` (the paper: every step at ``kappa``), ``"labels"`` or a
            table ``{class: curvature}``: each step bends at the curvature of the tissue at its
            start (:mod:`needlesim.tissue`; ``kappa`` is then the largest, 1/R_min).
        validate: re-check the found plan from scratch (:func:`needlesim.validation.validate_plan`,
            recorded in ``plan.info["validation"]``; default). False returns the search's plan as
            is, for replanning inside a control loop: every step of it already passed the
            search's own collision test (the grid's proven-free balls or the exact swept check).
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
    bounds_margin: float = 20.0
    goal_bias: float = 0.1
    batch_size: int = 16
    controls_per_sample: int = 4
    extend_steps: int = 10
    neighbours: int = 16
    goal_neighbours: int = 128
    max_failures: int = 16
    clearance_weight: float = 1.0
    clearance_reference: float = 5.0
    path_bias: float = 0.3
    max_nodes: int = 500_000
    tissue_model: Any = "uniform"
    validate: bool = True
    compiled: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.validate, bool):
            raise ValueError(f"SamplingConfig.validate must be True or False, got {self.validate!r}")
        resolve_tissue_model(self.tissue_model, self.kappa)  # raises on a bad model or table
        if self.needle not in NEEDLE_KINDS:
            raise ValueError(f"SamplingConfig.needle must be one of {NEEDLE_KINDS}, got {self.needle!r}")
        NeedleModel(self.needle, self.kappa, self.step_length)  # kappa > 0, step_length > 0
        positive = ("time_limit", "max_insertion", "target_radius", "clearance_reference")
        non_negative = ("needle_radius", "bounds_margin", "clearance_weight")
        for name in positive + non_negative + ("goal_bias", "path_bias"):
            check_number("SamplingConfig", name, getattr(self, name), sign=">0" if name in positive else ">=0")
        check_exemption(self.entry_exemption)
        for name in ("goal_bias", "path_bias"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SamplingConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if isinstance(self.max_failures, bool) or not isinstance(self.max_failures, int) or self.max_failures < 0:
            raise ValueError(f"SamplingConfig.max_failures must be an int >= 0, got {self.max_failures!r}")
        for name in ("batch_size", "controls_per_sample", "extend_steps", "neighbours", "goal_neighbours",
                     "max_nodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"SamplingConfig.{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.compiled, bool):
            raise ValueError(f"SamplingConfig.compiled must be a bool, got {self.compiled!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"SamplingConfig.seed must be None or an int >= 0, got {self.seed!r}")

    @property
    def model(self) -> NeedleModel:
        """The needle model these settings describe."""
        return NeedleModel(self.needle, self.kappa, self.step_length)


def grid_error_bound(scene: "Scene") -> float:
    """Largest amount (mm) by which the grid clearance can exceed the exact clearance:
    ``(sqrt(3)/2 + sqrt(2/3)) h`` = 1.68 h, h the largest voxel size.

    The grid holds, at voxel centres, D - h/2 with D the distance to the nearest obstacle
    voxel centre. Trilinear interpolation of the 1-Lipschitz D overestimates it by at most
    ``sqrt(sum_axes t (1 - t)) h <= sqrt(3)/2 h``. Marching cubes on the binary mask puts
    every mesh vertex at the midpoint of an edge from an obstacle voxel centre (h/2 from
    it), and every point of a triangle within ``sqrt(2/3) h`` (its longest possible edge,
    sqrt(2) h, over sqrt(3)) of a vertex, so the surface lies within ``h/2 + sqrt(2/3) h``
    of obstacle voxel centres: the exact clearance is at least
    ``grid - sqrt(3)/2 h + h/2 - h/2 - sqrt(2/3) h``. (Measured on a cohort scene: at most
    0.36 mm at 1 mm voxels; the bound is 1.68 mm.)
    """
    return (math.sqrt(3.0) / 2.0 + math.sqrt(2.0 / 3.0)) * float(np.max(scene.voxel_size))


class _Tree:
    """Growable node arrays of the search tree (positions, orientations, controls, costs)."""

    def __init__(self, capacity: int) -> None:
        self.size = 0
        self.positions = np.empty((capacity, 3))
        self.quaternions = np.empty((capacity, 4))
        self.parents = np.empty(capacity, dtype=np.int64)
        self.rolls = np.empty(capacity)
        self.kappas = np.empty(capacity)
        self.depths = np.empty(capacity, dtype=np.int64)
        self.costs = np.empty(capacity)
        self.clearances = np.empty(capacity)
        self.open = np.empty(capacity, dtype=bool)
        self.failures = np.zeros(capacity, dtype=np.int64)
        self._built = 0
        self._kdtree: cKDTree | None = None

    def _grow(self, needed: int) -> None:
        capacity = self.positions.shape[0]
        if needed <= capacity:
            return
        new = max(needed, 2 * capacity)
        for name in ("positions", "quaternions", "parents", "rolls", "kappas", "depths", "costs",
                     "clearances", "open", "failures"):
            old = getattr(self, name)
            array = np.zeros((new,) + old.shape[1:], dtype=old.dtype)
            array[: self.size] = old[: self.size]
            setattr(self, name, array)

    def add(self, positions: np.ndarray, quaternions: np.ndarray, parents: np.ndarray, rolls: np.ndarray,
            kappas: np.ndarray, depths: np.ndarray, costs: np.ndarray, clearances: np.ndarray,
            open_: np.ndarray) -> np.ndarray:
        """Append nodes; returns their indices."""
        count = positions.shape[0]
        self._grow(self.size + count)
        rows = slice(self.size, self.size + count)
        self.positions[rows], self.quaternions[rows], self.parents[rows] = positions, quaternions, parents
        self.rolls[rows], self.kappas[rows], self.depths[rows] = rolls, kappas, depths
        self.costs[rows], self.clearances[rows], self.open[rows] = costs, clearances, open_
        self.size += count
        return np.arange(rows.start, rows.stop)

    def candidates(self, samples: np.ndarray, k: int) -> np.ndarray:
        """(S, <=k) indices of the nodes nearest each sample in position (KD-tree + tail)."""
        tail = self.size - self._built
        if self._kdtree is None or tail > max(256, min(self._built, _TAIL_LIMIT)):
            self._kdtree = cKDTree(self.positions[: self.size])
            self._built = self.size
            tail = 0
        k_tree = min(k, self._built)
        _, near = self._kdtree.query(samples, k=k_tree)
        near = np.asarray(near).reshape(samples.shape[0], k_tree)
        if tail == 0:
            return near
        rows = np.arange(self._built, self.size)
        gap = samples[:, None, :] - self.positions[rows][None, :, :]
        tail_distance = np.einsum("skd,skd->sk", gap, gap)
        tree_gap = samples[:, None, :] - self.positions[near]
        tree_distance = np.einsum("skd,skd->sk", tree_gap, tree_gap)
        both = np.concatenate([near, np.broadcast_to(rows, (samples.shape[0], rows.size))], axis=1)
        distance = np.concatenate([tree_distance, tail_distance], axis=1)
        keep = min(k, both.shape[1])
        order = np.argpartition(distance, keep - 1, axis=1)[:, :keep]
        return np.take_along_axis(both, order, axis=1)

    def path(self, node: int) -> list[int]:
        """Node indices from the root to ``node``."""
        nodes = [node]
        while self.parents[nodes[-1]] >= 0:
            nodes.append(int(self.parents[nodes[-1]]))
        return nodes[::-1]


def _headings(quaternions: np.ndarray) -> np.ndarray:
    """Unit insertion directions (local +z in the scene frame) of (N, 4) quaternions."""
    return np.stack(frame_columns(quaternions.T)[2], axis=1)


def _to_local(quaternions: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Scene-frame ``vectors`` (N, 3) expressed in the tip frames of ``quaternions`` (N, 4)
    (local = R^T v: the dot products with the frame's axes, :func:`frame_columns` applied
    column-wise)."""
    vx, vy, vz = vectors.T
    return np.stack([ax * vx + ay * vy + az * vz for ax, ay, az in frame_columns(quaternions.T)], axis=1)


def arc_distance(positions: np.ndarray, headings: np.ndarray, points: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Length (mm) of the arc tangent to each heading through each point, and its curvature.

    Shapes broadcast over leading axes (..., 3). The arc length is ``d theta / sin theta``
    (``d`` the distance, ``theta`` the angle between heading and chord) and the curvature
    ``2 sin theta / d``; the length is infinite where the point lies behind the heading,
    and 1e3 mm longer where the arc would bend more than ``kappa`` (the needle can still
    turn toward it at ``kappa``, but any node that can follow the arc ranks first).
    """
    offset = points - positions
    distance = np.sqrt(np.einsum("...d,...d->...", offset, offset))
    safe = np.maximum(distance, 1e-12)
    cosine = np.clip(np.einsum("...d,...d->...", offset, headings) / safe, -1.0, 1.0)
    angle = np.arccos(cosine)
    sine = np.sin(angle)
    curvature = 2.0 * sine / safe
    ratio = np.where(angle < 1e-6, 1.0, angle / np.maximum(sine, 1e-12))
    length = np.where(cosine > 0.0, distance * ratio + np.where(curvature <= kappa, 0.0, 1e3), np.inf)
    return length, curvature


def search_problem(scene: "Scene", start: Any, target: Any, config: Any) -> tuple[Pose, np.ndarray, str | None]:
    """(start pose, target centre, why there is nothing to search or None) for a search
    planner's ``config`` (``target_radius``, ``max_insertion``, ``kappa``, ``needle_radius``,
    ``entry_exemption``): the start's and target's checks of every planner, plus the entry
    clearance rule."""
    pose = resolve_start(start)
    centre = resolve_target(scene, target)
    problem = start_problem(scene, pose)
    if problem is not None and config.entry_exemption > 0 and scene.inside_volume(pose.position)[0]:
        problem = None  # the start lies in an obstacle voxel, but the entry is exempt
    problem = problem or target_problem(scene, pose, centre, config.target_radius, config.max_insertion,
                                        config.kappa)
    if problem is None:
        try:
            check_entry_clearance(scene, pose.position, config.needle_radius, config.entry_exemption)
        except ValueError as error:
            problem = str(error)
    return pose, centre, problem


def kernel_context(scene: "Scene", grid: Any) -> "tuple[kn.Kernels, kn.GridPack] | None":
    """The compiled kernels and the scene's packed grids (cached on the scene), or None when
    the kernels are unavailable (numpy path; :func:`needlesim.planners.kernels.load_kernels`
    warns). Called before a search's clock starts: compiling or loading the kernels is
    set-up, like the scene's grids."""
    kernels = kn.load_kernels()
    if kernels is None:
        return None
    return kernels, scene_grid_pack(scene, grid)


def scene_grid_pack(scene: "Scene", grid: Any) -> "kn.GridPack":
    """The scene's clearance grids packed for the kernels (:func:`kernels.pack_grid`), cached on the scene."""
    names = tuple(grid.names) if grid is not None else ()
    return scene.cached(("kernel_grid_pack", names), lambda: kn.pack_grid(grid))


class SamplingPlanner:
    """``fastrrt`` or ``aorrt`` (see the module docstring).

    ``plan(scene, start, target=None)`` searches within ``config.time_limit`` and returns a
    validated Plan; ``plan_many(scene, starts, target=None)`` plans from every start (one
    tree per start, each with the full time limit; the scene is prepared once).
    ``computation_time`` is the search's wall time (to the first solution for ``fastrrt``,
    to the time limit for ``aorrt``), not the scene's one-off preparation (FCL BVHs and
    clearance grids) nor the final validation, as for the OMPL planners.
    """

    def __init__(self, algorithm: str = "fastrrt", config: SamplingConfig | None = None) -> None:
        if algorithm not in SAMPLING_ALGORITHMS:
            raise ValueError(f"algorithm must be one of {SAMPLING_ALGORITHMS}, got {algorithm!r}")
        self.algorithm = algorithm
        self.name = algorithm
        self.config = config if config is not None else SamplingConfig()
        if not isinstance(self.config, SamplingConfig):
            raise ValueError(f"config must be a SamplingConfig, got {type(self.config).__name__}")

    # ------------------------------------------------------------------ public
    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Plan from ``start`` to the sphere around ``target`` (default: the scene's target)."""
        return self.plan_many(scene, [start], target)[0]

    def plan_many(self, scene: "Scene", starts: Sequence[Any], target: Any = None) -> list[Plan]:
        """One validated plan per start (same target), each searched within the time limit."""
        rng = np.random.default_rng(self.config.seed)
        return [self._plan_one(scene, start, target, rng) for start in starts]

    # ------------------------------------------------------------------ search
    def _plan_one(self, scene: "Scene", start: Any, target: Any, rng: np.random.Generator) -> Plan:
        began = time.perf_counter()
        config = self.config
        pose, centre, problem = search_problem(scene, start, target, config)
        common = {"step_length": config.step_length, "kappa": config.kappa}
        if problem is not None:
            return no_plan(self.name, pose, centre, config.target_radius, problem,
                           computation_time=time.perf_counter() - began, info={"needle": config.needle}, **common)
        prepare_scene(scene, pose)

        grid = GridClearance(scene) if scene.obstacles else None
        uniform = resolve_tissue_model(config.tissue_model, config.kappa) is None  # the kernels bend at kappa
        compiled = kernel_context(scene, grid) if config.compiled and uniform else None
        search = _Search(scene, config, pose, centre, rng, grid, anytime=self.algorithm == "aorrt", compiled=compiled)
        node, info = search.run()
        elapsed = info.pop("elapsed")
        info.update({"algorithm": self.algorithm, "seed": config.seed, "time_limit": config.time_limit,
                     "needle": config.needle, "needle_radius": config.needle_radius,
                     "entry_exemption": config.entry_exemption})
        if node is None:
            return no_plan(self.name, pose, centre, config.target_radius,
                           f"{self.algorithm} found no path in {elapsed:.3g} s ({info['nodes']} nodes)",
                           computation_time=elapsed, status="timeout", info=info, **common)
        plan = search.plan_of(node, self.name, elapsed, info)
        if not config.validate:
            return plan
        return finish_plan(scene, plan, needle_radius=config.needle_radius, max_insertion=config.max_insertion,
                           entry_exemption=config.entry_exemption, tissue_model=config.tissue_model)


class _Search:
    """One tree search (the state of a single plan)."""

    def __init__(self, scene: "Scene", config: SamplingConfig, start: Pose, target: np.ndarray,
                 rng: np.random.Generator, grid: Any, *, anytime: bool,
                 compiled: "tuple[kn.Kernels, kn.GridPack] | None" = None) -> None:
        self.scene, self.config, self.start, self.target, self.rng, self.grid = scene, config, start, target, rng, grid
        self.anytime = anytime
        self.tissue = resolve_tissue_model(config.tissue_model, config.kappa)
        self.bounds = sampling_bounds(scene, start.position, target, config.bounds_margin)
        bulge = sagitta(config.step_length, config.kappa)
        self.inner = np.stack([self.bounds[0] + bulge, self.bounds[1] - bulge])
        self.max_steps = int(math.floor(config.max_insertion / config.step_length + 1e-9))
        self.use_torus = config.max_insertion < math.pi / config.kappa
        self.error = grid_error_bound(scene)
        self.tree = _Tree(4096)
        clearance0 = self._grid_clearance(start.position[None, :])[0] - config.needle_radius
        self.tree.add(start.position[None, :], start.quaternion[None, :], np.array([-1]), np.zeros(1),
                      np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros(1), np.array([clearance0]), np.array([True]))
        self.best_cost = math.inf
        self.best_node: int | None = None
        self.history: list[list[float]] = []
        self.counts = {"iterations": 0, "propagations": 0, "grid_cleared": 0, "exact_checks": 0}
        self.compiled = compiled
        if compiled is not None:
            self._setup_kernels()

    def add_nodes(self, positions: np.ndarray, quaternions: np.ndarray, parents: np.ndarray, rolls: np.ndarray,
                  depths: np.ndarray, clearances: np.ndarray) -> np.ndarray:
        """Seed the tree with steps found elsewhere (the policy-guided search's tree): (M, 3)
        positions, (M, 4) orientations, parent node indices in this tree (M,), the roll before
        each step (M,) rad, depths in steps (M,) and shaft clearances (M,) mm (the smallest
        along the path). The steps must already be collision-free; each costs its length
        (no clearance penalty). Returns their node indices."""
        config = self.config
        depths = np.asarray(depths, dtype=np.int64)
        count = depths.size
        return self.tree.add(positions, quaternions, parents, rolls, np.full(count, config.kappa), depths,
                             depths * config.step_length, clearances, np.ones(count, dtype=bool))

    def plan_of(self, node: int, name: str, elapsed: float, info: dict[str, Any]) -> Plan:
        """The (not yet validated) plan of the tree path from the root to ``node``;
        ``info`` gains ``distance_to_target``."""
        config, tree = self.config, self.tree
        nodes = tree.path(node)
        steps = nodes[1:]
        poses = np.concatenate([tree.positions[nodes], tree.quaternions[nodes]], axis=1)
        rolls = tree.rolls[steps].copy()
        curvatures = tree.kappas[steps].copy() if config.needle == "variable" or self.tissue is not None else None
        info["distance_to_target"] = float(np.linalg.norm(poses[-1, :3] - self.target))
        return Plan(
            poses=poses, actions=bevel_angles(rolls), rolls=rolls, target=self.target, planner=name,
            computation_time=elapsed, reached_target=True, status="reached", target_radius=config.target_radius,
            info=info, curvatures=curvatures, step_length=config.step_length, kappa=config.kappa,
        )

    # -- geometry ---------------------------------------------------------------
    def _grid_clearance(self, points: np.ndarray) -> np.ndarray:
        if self.grid is None:
            return np.full(points.shape[0], np.inf)
        return self.grid(points)

    def _reachable(self, positions: np.ndarray, quaternions: np.ndarray, depths: np.ndarray) -> np.ndarray:
        """Inside the box and the target sphere still reachable (depth left, turning torus)."""
        config = self.config
        inside = np.all((positions >= self.inner[0]) & (positions <= self.inner[1]), axis=1)
        offset = self.target - positions
        distance = np.sqrt(np.einsum("nd,nd->n", offset, offset))
        ok = inside & (depths * config.step_length + distance - config.target_radius <= config.max_insertion + 1e-9)
        if self.use_torus:
            ahead = np.einsum("nd,nd->n", offset, _headings(quaternions))
            side = np.sqrt(np.maximum(distance * distance - ahead * ahead, 0.0))
            big = 1.0 / config.kappa
            gap = np.sqrt(ahead * ahead + (side - big) ** 2) - big
            ok &= gap >= -config.target_radius
        return ok

    def _collision_free(self, parents: np.ndarray, ends: np.ndarray, rolls: np.ndarray,
                        kappas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free (M,), shaft clearance estimate (M,) mm) of the steps parents -> ends."""
        config, tree = self.config, self.tree
        free, values, at_ends = self._grid_free(parents, ends, kappas, with_ends=True)
        exemption = config.entry_exemption
        self.counts["grid_cleared"] += int(free.sum())
        for index in np.nonzero(~free)[0]:
            self.counts["exact_checks"] += 1
            parent = int(parents[index])
            pose = Pose.unchecked(tree.positions[parent].copy(), tree.quaternions[parent].copy())
            free[index] = not step_collides_exempt(self.scene, pose, float(rolls[index]), config.step_length,
                                                   float(kappas[index]), config.needle_radius,
                                                   self.start.position, exemption)
        clearance = np.minimum(values, at_ends) - config.needle_radius
        return free, clearance

    def _grid_free(self, parents: np.ndarray, ends: np.ndarray, kappas: np.ndarray,
                   with_ends: bool = False) -> tuple[np.ndarray, ...]:
        """(cleared by the grid (M,), grid clearance at the chord's quarter points (M,) mm
        [, grid clearance at the ends (M,) mm, with ``with_ends``]).

        A step is cleared when the balls around the chord's quarter points, radius a quarter
        chord plus needle radius, sagitta and the grid's error bound, hold no obstacle; steps
        that start within the entry exemption are never cleared here (they need the exact,
        exemption-aware check)."""
        config, tree = self.config, self.tree
        starts = tree.positions[parents]
        probes = [0.75 * starts + 0.25 * ends, 0.25 * starts + 0.75 * ends] + ([ends] if with_ends else [])
        looked_up = self._grid_clearance(np.concatenate(probes)).reshape(len(probes), -1)
        values = np.minimum(looked_up[0], looked_up[1])
        chord = np.linalg.norm(ends - starts, axis=1)
        bulge = (1.0 - np.cos(0.5 * kappas * config.step_length)) / np.maximum(kappas, 1e-12)
        free = values > 0.25 * chord + config.needle_radius + bulge + self.error
        if config.entry_exemption > 0:
            free &= np.linalg.norm(starts - self.start.position, axis=1) >= config.entry_exemption
        return (free, values, looked_up[2]) if with_ends else (free, values)

    # -- one iteration -----------------------------------------------------------
    def _samples(self, count: int) -> tuple[np.ndarray, int]:
        """(count, 3) sample points, the goal samples (uniform in the target sphere) first,
        and how many goal samples there are."""
        config, rng = self.config, self.rng
        points = rng.uniform(self.bounds[0], self.bounds[1], size=(count, 3))
        n_goal = int((rng.random(count) < config.goal_bias).sum())
        if n_goal:
            direction = rng.normal(size=(n_goal, 3))
            direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
            radius = config.target_radius * rng.random(n_goal) ** (1.0 / 3.0)
            points[:n_goal] = self.target + direction * radius[:, None]
        if self.anytime and self.best_node is not None and config.path_bias > 0:
            # Informed samples: around the best path's nodes (Gaussian, one step wide).
            near_path = n_goal + np.nonzero(rng.random(count - n_goal) < config.path_bias)[0]
            path = self.tree.positions[self.tree.path(self.best_node)]
            picks = path[rng.integers(0, path.shape[0], near_path.size)]
            points[near_path] = picks + rng.normal(scale=config.step_length, size=(near_path.size, 3))
        return points, n_goal

    def _choose_parents(self, samples: np.ndarray, n_goal: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sample rows, parent nodes, needed curvature) of the samples some node can steer to.

        Goal samples rank ``goal_neighbours`` nearest nodes, the others ``neighbours``: near
        the target the nearest nodes are mostly ones passing beside it, which cannot turn
        into the sphere any more."""
        config = self.config
        groups = [(0, n_goal, config.goal_neighbours), (n_goal, samples.shape[0], config.neighbours)]
        parts = [self._nearest(samples[a:b], k, a) for a, b, k in groups if b > a]
        return tuple(np.concatenate(arrays) for arrays in zip(*parts))  # type: ignore[return-value]

    def _nearest(self, samples: np.ndarray, k: int, offset: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        config, tree = self.config, self.tree
        near = tree.candidates(samples, k)
        positions = tree.positions[near]
        headings = _headings(tree.quaternions[near].reshape(-1, 4)).reshape(near.shape + (3,))
        length, curvature = arc_distance(positions, headings, samples[:, None, :], config.kappa)
        usable = tree.open[near] & (tree.depths[near] < self.max_steps)
        if self.anytime and math.isfinite(self.best_cost):
            bound = self.rng.uniform(0.0, self.best_cost, size=samples.shape[0])
            costs = tree.costs[near]
            within = costs <= bound[:, None]
            # Prefer candidates within the sampled cost bound (AO-RRT); fall back to all.
            length = np.where(within, length, length + 1e3 + costs)
        length = np.where(usable, length, np.inf)
        best = np.argmin(length, axis=1)
        rows = np.arange(samples.shape[0])
        ok = np.isfinite(length[rows, best])
        rows = rows[ok]
        return rows + offset, near[rows, best[ok]], curvature[rows, best[ok]]

    def _controls(self, parents: np.ndarray, samples: np.ndarray, needed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rolls (P, C), duty cycles (P, C)): the aimed control first, then random ones."""
        config, rng, tree = self.config, self.rng, self.tree
        count, per = parents.shape[0], config.controls_per_sample
        local = _to_local(tree.quaternions[parents], samples - tree.positions[parents])
        rolls = rng.uniform(-math.pi, math.pi, size=(count, per))
        # After a roll psi the tip bends toward (-sin psi, cos psi, 0) of the tip frame.
        rolls[:, 0] = np.arctan2(-local[:, 0], local[:, 1])
        if config.needle == "variable":
            duty = rng.random((count, per))
            duty[:, 0] = np.clip(needed / config.kappa, 0.0, 1.0)
            if per > 2:
                duty[:, 1] = 0.0  # a straight step is always among the candidates
        else:
            duty = np.ones((count, per))
        return rolls, duty

    def iterate(self) -> None:
        """Grow the tree: one step toward each usable sample (best of the tried controls),
        then up to ``extend_steps - 1`` more aimed steps along each new branch."""
        if self.compiled is not None:
            self._iterate_compiled()
            return
        config, tree = self.config, self.tree
        self.counts["iterations"] += 1
        samples, n_goal = self._samples(config.batch_size)
        rows, parents, needed = self._choose_parents(samples, n_goal)
        if rows.size == 0:
            return
        samples = samples[rows]
        rolls, duty = self._controls(parents, samples, needed)
        per = rolls.shape[1]
        flat_parents = np.repeat(parents, per)
        kappas = self._tissue_kappas(flat_parents, (duty * config.kappa).reshape(-1))
        ends, quaternions = self._propagate(flat_parents, rolls.reshape(-1), kappas)
        gap = ends - np.repeat(samples, per, axis=0)
        score = np.einsum("pd,pd->p", gap, gap)
        # The control whose end is nearest the sample, preferring ends that stay reachable
        # and that the grid clears (an obstacle-blocked nearest end would waste the sample).
        reachable = self._reachable(ends, quaternions, np.repeat(tree.depths[parents] + 1, per))
        cleared = self._grid_free(flat_parents, ends, kappas)[0]
        score = score + np.where(reachable, 0.0, 1e12) + np.where(cleared, 0.0, 1e6)
        pick = np.argmin(score.reshape(-1, per), axis=1)
        chosen = np.arange(parents.shape[0]) * per + pick
        new, kept = self._grow(parents, rolls.reshape(-1)[chosen], kappas[chosen], ends[chosen], quaternions[chosen])
        samples = samples[kept]
        new, samples = self._extend(new, samples, config.extend_steps - 1)
        toward_goal = np.linalg.norm(samples - self.target, axis=1) <= config.target_radius
        if np.any(toward_goal) and not self.anytime:
            # Branches aimed at a goal sample keep growing until they reach it or are stopped.
            self._extend(new[toward_goal], samples[toward_goal], self.max_steps)
        if self.anytime and new.size:
            # Complete the new branches toward the target centre: every branch that stays
            # within the cost bound becomes a candidate solution (AO-RRT samples alone rarely
            # end one that beats a near-optimal first solution).
            self._extend(new, np.broadcast_to(self.target, new.shape[:1] + (3,)).copy(), self.max_steps)

    # -- the compiled path (numba kernels; the same steps as the numpy methods above) -----
    def _setup_kernels(self) -> None:
        """Parameter vectors and the pending-step buffers of the kernels."""
        config = self.config
        fp = np.zeros(kn.F_SIZE)
        fp[[kn.F_L, kn.F_KAPPA, kn.F_RADIUS, kn.F_MAX_INS, kn.F_NEEDLE_R, kn.F_ERROR, kn.F_EXEMPTION, kn.F_CW,
            kn.F_CREF]] = (config.step_length, config.kappa, config.target_radius, config.max_insertion,
                           config.needle_radius, self.error, config.entry_exemption, config.clearance_weight,
                           config.clearance_reference)
        fp[kn.F_INNER0:kn.F_INNER0 + 3], fp[kn.F_INNER1:kn.F_INNER1 + 3] = self.inner
        fp[kn.F_TARGET:kn.F_TARGET + 3], fp[kn.F_START:kn.F_START + 3] = self.target, self.start.position
        self.fp = fp
        self.ip = np.array([config.needle == "variable", self.max_steps, self.use_torus, config.max_failures,
                            self.anytime], dtype=np.int64)
        n = config.batch_size
        self.pending = (np.zeros(n, np.int64), np.zeros(n), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 4)),
                        np.zeros(n, np.int64), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool),
                        np.zeros((n, 2)))
        self.branches, self.bsamples = np.zeros(n, np.int64), np.zeros((n, 3))
        self.state = np.zeros(kn.S_LEN, np.int64)
        self.best = np.array([math.inf])
        pack = self.compiled[1]
        self.grid_args = (pack.flat, pack.floats, pack.ints, pack.affine, pack.forward)

    def _iterate_compiled(self) -> None:
        """:meth:`iterate` on the kernels: the same random draws in the same order."""
        config, tree, rng, kernels = self.config, self.tree, self.rng, self.compiled[0]
        self.counts["iterations"] += 1
        samples, n_goal = self._samples(config.batch_size)
        groups = [(0, n_goal, config.goal_neighbours), (n_goal, samples.shape[0], config.neighbours)]
        chosen = []
        for a, b, k in groups:
            if b <= a:
                continue
            near = np.ascontiguousarray(tree.candidates(samples[a:b], k), dtype=np.int64)
            use_bounds = self.anytime and math.isfinite(self.best_cost)
            bounds = rng.uniform(0.0, self.best_cost, size=b - a) if use_bounds else np.zeros(b - a)
            out = (np.empty(b - a, np.int64), np.empty(b - a, np.int64), np.empty(b - a))
            count = kernels.arc_choose(tree.positions, tree.quaternions, tree.open, tree.depths, tree.costs, near,
                                       samples[a:b], config.kappa, self.max_steps, bounds, use_bounds, *out)
            chosen.append((out[0][:count] + a, out[1][:count], out[2][:count]))
        rows, parents, needed = (np.concatenate(arrays) for arrays in zip(*chosen))
        if rows.size == 0:
            return
        samples = samples[rows]
        count, per = parents.shape[0], config.controls_per_sample
        rolls = rng.uniform(-math.pi, math.pi, size=(count, per))
        duty = rng.random((count, per)) if config.needle == "variable" else np.ones((count, per))
        pending = self.pending
        kernels.choose_controls(tree.positions, tree.quaternions, tree.depths, parents, samples, needed, rolls, duty,
                                self.fp, self.ip, *self.grid_args, *pending[:5])
        self.counts["propagations"] += count * per
        pending[5][:count] = np.arange(count)
        self.bsamples[:count] = samples
        state = self.state
        state[kn.S_PHASE], state[kn.S_GIVEN], state[kn.S_PENDING] = 0, 1, count
        state[kn.S_STEPS_LEFT], state[kn.S_BRANCHES] = config.extend_steps - 1, count
        self._run_kernel()
        new, samples = self.branches[: state[kn.S_BRANCHES]].copy(), self.bsamples[: state[kn.S_BRANCHES]].copy()
        if not self.anytime:
            toward_goal = np.linalg.norm(samples - self.target, axis=1) <= config.target_radius
            if np.any(toward_goal):
                self._extend_compiled(new[toward_goal], samples[toward_goal], self.max_steps)
        elif new.size:
            self._extend_compiled(new, np.broadcast_to(self.target, new.shape[:1] + (3,)), self.max_steps)

    def _extend_compiled(self, new: np.ndarray, samples: np.ndarray, steps: int) -> None:
        """:meth:`_extend` on the kernel."""
        state = self.state
        self.branches[: new.size], self.bsamples[: new.size] = new, samples
        state[kn.S_PHASE], state[kn.S_GIVEN], state[kn.S_PENDING] = 0, 0, 0
        state[kn.S_STEPS_LEFT], state[kn.S_BRANCHES] = steps, new.size
        self._run_kernel()

    def _run_kernel(self) -> None:
        """Run the grow/extend kernel to the end: exact FCL checks of the steps the grid
        cannot clear, and the history of every improvement, between its calls."""
        config, tree, state, kernels = self.config, self.tree, self.state, self.compiled[0]
        pending = self.pending
        state[kn.S_SIZE] = tree.size
        self.best[0] = self.best_cost
        while True:
            tree._grow(tree.size + max(int(state[kn.S_BRANCHES]), int(state[kn.S_PENDING]))
                       * (int(state[kn.S_STEPS_LEFT]) + 2))
            code = kernels.grow_extend(tree.positions, tree.quaternions, tree.parents, tree.rolls, tree.kappas,
                                       tree.depths, tree.costs, tree.clearances, tree.open, tree.failures,
                                       *self.grid_args, self.fp, self.ip, self.best, state, self.branches,
                                       self.bsamples, *pending)
            tree.size = int(state[kn.S_SIZE])
            if code == kn.NEED_EXACT:
                parents, rolls, kappas, free, need = pending[0], pending[1], pending[2], pending[7], pending[8]
                for j in np.nonzero(need[: state[kn.S_PENDING]])[0]:
                    parent = int(parents[j])
                    pose = Pose.unchecked(tree.positions[parent].copy(), tree.quaternions[parent].copy())
                    free[j] = not step_collides_exempt(self.scene, pose, float(rolls[j]), config.step_length,
                                                       float(kappas[j]), config.needle_radius, self.start.position,
                                                       config.entry_exemption)
            elif code == kn.IMPROVED:
                best = int(state[kn.S_IMPROVED_NODE])
                self.best_cost, self.best_node = float(self.best[0]), best
                self.history.append([time.perf_counter() - self.began, self.best_cost,
                                     float(tree.depths[best] * config.step_length), float(tree.clearances[best])])
            else:
                break
        for key, index in (("propagations", kn.S_PROPAGATIONS), ("grid_cleared", kn.S_GRID_CLEARED),
                           ("exact_checks", kn.S_EXACT)):
            self.counts[key] += int(state[index])
            state[index] = 0

    def _extend(self, new: np.ndarray, samples: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Grow each node of ``new`` up to ``steps`` aimed steps toward its sample; returns
        the branch ends still open and their samples."""
        config, tree = self.config, self.tree
        for _ in range(steps):
            if new.size == 0:
                break
            # The sample in each new tip's frame: ahead (local z > 0), farther than half a
            # step, and the depth budget left; the tangent arc's curvature 2 sin(theta) / d.
            local = _to_local(tree.quaternions[new], samples - tree.positions[new])
            distance = np.sqrt(np.einsum("nd,nd->n", local, local))
            go = (local[:, 2] > 0.0) & (distance > 0.5 * config.step_length) & (tree.depths[new] < self.max_steps)
            new, samples, local, distance = new[go], samples[go], local[go], distance[go]
            if new.size == 0:
                break
            needed = 2.0 * np.hypot(local[:, 0], local[:, 1]) / (distance * distance)
            rolls = np.arctan2(-local[:, 0], local[:, 1])
            kappas = (np.clip(needed / config.kappa, 0.0, 1.0) * config.kappa if config.needle == "variable"
                      else np.full(new.size, config.kappa))
            kappas = self._tissue_kappas(new, kappas)
            ends, quaternions = self._propagate(new, rolls, kappas)
            new, kept = self._grow(new, rolls, kappas, ends, quaternions)
            samples = samples[kept]
        return new, samples

    def _tissue_kappas(self, parents: np.ndarray, kappas: np.ndarray) -> np.ndarray:
        """The steps' curvatures (M,) mm^-1: ``kappas`` (at most ``config.kappa``) as they are
        for the uniform tissue model, else scaled by the tissue's curvature at each parent
        over ``config.kappa``."""
        if self.tissue is None:
            return kappas
        local = tissue_curvature(self.scene, self.tissue, self.tree.positions[parents])
        return kappas * (local / self.config.kappa)

    def _propagate(self, parents: np.ndarray, rolls: np.ndarray, kappas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End positions (M, 3) and orientations (M, 4) of one step from each parent node."""
        config, tree = self.config, self.tree
        self.counts["propagations"] += parents.size
        per_step = config.needle == "variable" or self.tissue is not None
        return step_batch(tree.positions[parents], tree.quaternions[parents], rolls, config.step_length,
                          kappas if per_step else config.kappa)

    def _grow(self, parents: np.ndarray, rolls: np.ndarray, kappas: np.ndarray, ends: np.ndarray,
              quaternions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the steps that pass pruning and the collision check; returns (new open node
        indices, their rows in the input)."""
        config, tree = self.config, self.tree
        rows = np.arange(parents.size)
        depths = tree.depths[parents] + 1
        keep = self._reachable(ends, quaternions, depths)
        rows = rows[keep]
        if rows.size:
            free, clearance = self._collision_free(parents[rows], ends[rows], rolls[rows], kappas[rows])
            rows, clearance = rows[free], clearance[free]
        if config.max_failures and rows.size < parents.size:
            failed = np.ones(parents.size, dtype=bool)
            failed[rows] = False
            np.add.at(tree.failures, parents[failed], 1)
            tree.open[parents[failed]] &= tree.failures[parents[failed]] < config.max_failures
            tree.open[0] = True  # the root is never closed
        if rows.size == 0:
            return rows, rows
        parents, ends, quaternions, kappas, rolls, depths = (
            a[rows] for a in (parents, ends, quaternions, kappas, rolls, depths))
        penalty = config.clearance_weight * config.clearance_reference / (
            config.clearance_reference + np.maximum(clearance, 0.0))
        costs = tree.costs[parents] + config.step_length * (1.0 + penalty)
        distance = np.linalg.norm(ends - self.target, axis=1)
        if self.anytime and math.isfinite(self.best_cost):
            promising = costs + np.maximum(distance - config.target_radius, 0.0) < self.best_cost
            if not np.any(promising):
                return rows[:0], rows[:0]
            rows, parents, ends, quaternions, kappas, rolls, depths, clearance, costs, distance = (
                a[promising] for a in (rows, parents, ends, quaternions, kappas, rolls, depths, clearance, costs,
                                       distance))
        reached = distance <= config.target_radius
        new = tree.add(ends, quaternions, parents, rolls, kappas, depths, costs,
                       np.minimum(tree.clearances[parents], clearance), ~reached)
        if np.any(reached):
            goal_nodes = new[reached]
            best = int(goal_nodes[np.argmin(tree.costs[goal_nodes])])
            if tree.costs[best] < self.best_cost:
                self.best_cost = float(tree.costs[best])
                self.best_node = best
                self.history.append([time.perf_counter() - self.began, self.best_cost,
                                     float(tree.depths[best] * config.step_length), float(tree.clearances[best])])
        return new[~reached], rows[~reached]

    def run(self) -> tuple[int | None, dict[str, Any]]:
        """Search until the first solution (``fastrrt``) or the time limit (``aorrt``)."""
        config = self.config
        self.began = time.perf_counter()
        deadline = self.began + config.time_limit
        while time.perf_counter() < deadline and self.tree.size < config.max_nodes:
            self.iterate()
            if self.best_node is not None and not self.anytime:
                break
            if self.anytime and self.best_node is not None and self.counts["iterations"] % 64 == 0:
                self._prune()
        elapsed = time.perf_counter() - self.began
        info: dict[str, Any] = dict(self.counts)
        info.update({"nodes": self.tree.size, "elapsed": elapsed, "history": self.history,
                     "first_solution_time": self.history[0][0] if self.history else None,
                     "best_solution_time": self.history[-1][0] if self.history else None})
        if self.best_node is not None:
            node = self.best_node
            info.update({"cost": self.best_cost, "length_mm": float(self.tree.depths[node] * config.step_length),
                         "min_clearance_mm": float(self.tree.clearances[node])})
        return self.best_node, info

    def _prune(self) -> None:
        """Close nodes that cannot lead to a path cheaper than the best (AO-RRT pruning)."""
        tree, size = self.tree, self.tree.size
        distance = np.linalg.norm(tree.positions[:size] - self.target, axis=1)
        hopeless = tree.costs[:size] + np.maximum(distance - self.config.target_radius, 0.0) >= self.best_cost
        tree.open[:size] &= ~hopeless
