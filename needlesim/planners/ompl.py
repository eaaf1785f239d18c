"""Kinodynamic RRT (and EST, KPIECE1) on OMPL's control-based planning (paper IV-B).

The problem OMPL sees:

- **State space**: compound ``SE(3) x R^1``. The SE(3) part is the tip pose (position in
  scene-frame mm, SO(3) quaternion, which OMPL also stores scalar-last ``x, y, z, w``),
  bounded to the box around start and target padded by ``bounds_margin`` mm and clipped to
  the volume. The R^1 part is the inserted depth (mm, bounds ``[0, max_insertion]``,
  weight 0 in the distance, so nearest neighbours are chosen on the pose alone).
- **Control**: one real, the roll increment applied before a step, in
  ``[-max_roll, max_roll]``. The paper's action is the absolute bevel angle; since the
  bevel angle after a step is the previous angle plus the roll, and every roll in
  ``[-pi, pi)`` is available from any state, a uniformly sampled roll reaches exactly the
  states a uniformly sampled bevel angle does. The plan's ``actions`` are the wrapped
  cumulative rolls (:func:`needlesim.planners.base.bevel_angles`).
- **Propagator**: :func:`needlesim.kinematics.step` (5 mm at kappa 0.01, the function the
  environment uses), one call per control with duration fixed to 1
  (``setMinMaxControlDuration(1, 1)``, ``setPropagationStepSize(1)``). The propagator also
  runs the swept-step collision check (:func:`needlesim.collision.check_step`, which also
  refuses a step that starts inside an obstacle; a step cannot end inside one without
  crossing its surface), because control planners validate motions by checking the
  *result* state only: a step that touches an obstacle gets an out-of-range depth, which
  the validity checker rejects.
- **Validity**: inside the sampling box, depth within ``max_insertion``, and the target
  still within reach (``depth + |tip - target| - radius <= max_insertion``: the tip cannot
  travel less than the straight distance), so the tree never grows where no plan can end.
- **Goal**: a ``GoalSampleableRegion`` subclass for the target sphere. Its distance is the
  tip-to-centre distance and its threshold the radius, so orientation never enters the
  goal test (an SE(3) ``GoalState`` would mix it in). Samples are drawn uniformly in the
  sphere, oriented along the start-to-sample direction, which gives RRT's goal bias
  something to steer toward.

Seeding: ``ompl.util.RNG.setSeed`` is called before the planning objects are built for
each plan; OMPL logs an error when random numbers were already drawn in the process, but
re-seeds its seed generator anyway, so seeded plans repeat in one process (tested; see
docs/planners.md). The goal sampler's numpy generator is seeded from the same seed.
"""

from __future__ import annotations

import contextlib
import logging
import dataclasses
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterator, Sequence

import numpy as np

from needlesim.extras import MissingExtraError, missing_extra_message
from needlesim.kinematics import DEFAULT_KAPPA, DEFAULT_STEP_LENGTH, Pose, frame_columns, quaternion_multiply, step
from needlesim.collision import check_step_exempt
from needlesim.needle import check_exemption
from needlesim.validation import check_entry_clearance
from needlesim.planners.base import (
    OMPL_ALGORITHMS,
    bevel_angles,
    finish_plan,
    no_plan,
    oracle_problem,
    prepare_scene,
    resolve_start,
    resolve_target,
    start_problem,
    target_problem,
    turning_gap,
)
from needlesim.plan import Plan
from needlesim.task import PAPER_TASK, check_number

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["OMPLConfig", "OMPLPlanner", "import_ompl", "sampling_bounds"]

_LOG_LEVELS = ("debug", "info", "warn", "error", "none")


@dataclass(frozen=True)
class OMPLConfig:
    """Settings of the OMPL planners (``"rrt"``, ``"est"``, ``"kpiece"``).

    Attributes:
        time_limit: wall-clock limit per plan, s (the paper reports RRT's times, mean
            15.96 s and median 4.47 s, Table V, but not its limit; 20 s here).
        seed: seed for OMPL's and the goal sampler's random numbers; None: OMPL's
            time-based seed (runs do not repeat).
        step_length: insertion per step, mm (paper IV-B: 5).
        kappa: needle curvature, mm^-1 (paper IV-B: 0.01).
        max_insertion: maximum insertion depth, mm (paper III-B3: 150, i.e. 30 steps).
        target_radius: radius of the target sphere, mm (paper III-B3: 5).
        needle_radius: needle radius for the swept-step collision check, mm (0: the tip
            as a point, as the paper's voxel check); clearance from the shaft surface.
        entry_exemption: obstacle contact within this many mm of the entry point is
            ignored (0: the paper's rule; :mod:`needlesim.needle`).
        bounds_margin: padding of the sampling box around start and target, mm (not in
            the paper). Tight bounds matter a lot for RRT's time; 20 mm leaves room for
            the arcs' bulge (a 150 mm arc of radius 100 mm bows 28 mm from its chord, but
            detours that large are rarely needed).
        goal_bias: probability that RRT expands toward a goal sample (OMPL's default
            0.05; EST and KPIECE1 ignore it, their parameters cannot be set from Python).
        max_roll: control bounds ``[-max_roll, max_roll]`` of the roll increment, rad
            (paper III-B2: the bevel angle lies in [-pi, pi]).
        log_level: OMPL console log level while planning (``"debug"``, ``"info"``,
            ``"warn"``, ``"error"``, ``"none"``); restored afterwards.
        oracle: ask the solvability oracle (:func:`needlesim.reachability.solvability`)
            before searching, and return ``no_plan`` at once for a problem it proves
            unsolvable (its time counts in ``computation_time``). Not in the paper.
    """

    time_limit: float = 20.0
    seed: int | None = None
    step_length: float = DEFAULT_STEP_LENGTH
    kappa: float = DEFAULT_KAPPA
    max_insertion: float = PAPER_TASK.max_insertion
    target_radius: float = PAPER_TASK.target_radius
    needle_radius: float = PAPER_TASK.needle_radius
    entry_exemption: float = PAPER_TASK.entry_exemption
    bounds_margin: float = 20.0
    goal_bias: float = 0.05
    max_roll: float = math.pi
    log_level: str = "warn"
    oracle: bool = True

    def __post_init__(self) -> None:
        positive = ("time_limit", "step_length", "max_insertion", "target_radius", "max_roll")
        non_negative = ("kappa", "needle_radius", "bounds_margin", "goal_bias")
        for name in positive + non_negative:
            check_number("OMPLConfig", name, getattr(self, name), sign=">0" if name in positive else ">=0")
        check_exemption(self.entry_exemption)
        if self.goal_bias > 1:
            raise ValueError(f"OMPLConfig.goal_bias must be in [0, 1], got {self.goal_bias!r}")
        if self.max_roll > math.pi:
            raise ValueError(f"OMPLConfig.max_roll must be <= pi, got {self.max_roll!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"OMPLConfig.seed must be None or an int >= 0, got {self.seed!r}")
        if self.log_level not in _LOG_LEVELS:
            raise ValueError(f"OMPLConfig.log_level must be one of {_LOG_LEVELS}, got {self.log_level!r}")


def import_ompl() -> tuple[Any, Any, Any]:
    """``(ompl.base, ompl.control, ompl.util)``, or an ImportError that says what is missing.

    ``import ompl`` succeeds even when its compiled ``control`` module is missing (its
    ``__init__`` swallows ``ModuleNotFoundError``), so the submodules are imported by name.
    """
    try:
        # lazy: OMPL is heavy and optional for non-OMPL users
        from ompl import base as ob
        from ompl import control as oc
        from ompl import util as ou
    except ImportError as error:
        if isinstance(error, ModuleNotFoundError) and error.name == "ompl":  # not installed at all
            raise MissingExtraError(missing_extra_message(error, "an OMPL planner"), name="ompl") from None
        raise ImportError(
            f"the OMPL planners need the OMPL 2.x Python bindings with ompl.base, ompl.control "
            f"and ompl.util (pip install 'ompl>=2.0'): {error}"
        ) from None
    return ob, oc, ou


@contextlib.contextmanager
def _log_level(ou: Any, name: str) -> Iterator[None]:
    levels = {
        "debug": ou.LOG_DEBUG, "info": ou.LOG_INFO, "warn": ou.LOG_WARN,
        "error": ou.LOG_ERROR, "none": ou.LOG_NONE,
    }
    previous = ou.getLogLevel()
    ou.setLogLevel(levels[name])
    try:
        yield
    finally:
        ou.setLogLevel(previous)


def _seed_ompl(ou: Any, seed: int) -> np.random.Generator:
    """Seed OMPL (before the planning objects exist) and return the goal sampler's rng.

    OMPL refuses seed 0, so its seed is drawn from a ``SeedSequence`` of ``seed``. The
    "random number generation already started" error OMPL logs here is silenced: the
    seed generator is re-seeded regardless, and the objects built next draw from it.
    """
    sequence = np.random.SeedSequence(seed)
    ompl_seed = int(sequence.generate_state(1)[0] % 2_000_000_000) + 1
    with _log_level(ou, "none"):
        ou.RNG.setSeed(ompl_seed)
    return np.random.default_rng(sequence.spawn(1)[0])


def sampling_bounds(scene: "Scene", start: np.ndarray, target: np.ndarray, margin: float) -> np.ndarray:
    """(2, 3) box (mm) around ``start`` and ``target`` padded by ``margin``, clipped to the volume."""
    low = np.maximum(np.minimum(start, target) - margin, scene.bounds[0])
    high = np.minimum(np.maximum(start, target) + margin, scene.bounds[1])
    return np.stack([low, high])


def _insertion_quaternion_towards(direction: np.ndarray, rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A unit quaternion whose +z axis is ``direction``, with a uniformly random roll."""
    d = direction / np.linalg.norm(direction)
    # Shortest rotation taking +z onto d (scalar-last), then a roll about the new +z.
    w, x, y = 1.0 + d[2], -d[1], d[0]
    norm = math.sqrt(w * w + x * x + y * y)
    if norm < 1e-9:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    else:
        q = np.array([x / norm, y / norm, 0.0, w / norm])
    half = 0.5 * rng.uniform(-math.pi, math.pi)
    rolled = quaternion_multiply(q, np.array([0.0, 0.0, math.sin(half), math.cos(half)]))
    return tuple(float(v) for v in rolled)  # type: ignore[return-value]


class _NeedleProblem:
    """The OMPL objects of one planning query and the Python callbacks they call.

    Built fresh for every plan (OMPL keeps callbacks and goals by reference); the
    callbacks read and write OMPL states in place and allocate nothing but the Pose.
    """

    def __init__(self, scene: "Scene", config: OMPLConfig, start: Pose, target: np.ndarray,
                 bounds: np.ndarray, rng: np.random.Generator, modules: tuple[Any, Any, Any]) -> None:
        ob, oc, _ = modules
        self.scene, self.config = scene, config
        self.target = (float(target[0]), float(target[1]), float(target[2]))
        self.low = tuple(float(v) for v in bounds[0])
        self.high = tuple(float(v) for v in bounds[1])
        self.collided_depth = 2.0 * config.max_insertion + 1.0
        self.entry = np.asarray(start.position)
        self.propagations = 0
        self.collision_checks = 0
        self.validity_checks = 0

        pose_space = ob.SE3StateSpace()
        box = ob.RealVectorBounds(3)
        for axis in range(3):
            box.setLow(axis, self.low[axis])
            box.setHigh(axis, self.high[axis])
        pose_space.setBounds(box)
        depth_space = ob.RealVectorStateSpace(1)
        depth_bounds = ob.RealVectorBounds(1)
        depth_bounds.setLow(0.0)
        depth_bounds.setHigh(config.max_insertion)
        depth_space.setBounds(depth_bounds)
        space = ob.CompoundStateSpace()
        space.addSubspace(pose_space, 1.0)
        space.addSubspace(depth_space, 0.0)
        # EST and KPIECE1 grid the default projection: project onto the SE(3) part's own
        # (its position), with cells one step long.
        projection = ob.SubspaceProjectionEvaluator(space, 0)
        space.registerDefaultProjection(projection)

        controls = oc.RealVectorControlSpace(space, 1)
        control_bounds = ob.RealVectorBounds(1)
        control_bounds.setLow(-config.max_roll)
        control_bounds.setHigh(config.max_roll)
        controls.setBounds(control_bounds)

        si = oc.SpaceInformation(space, controls)
        si.setStatePropagator(self.propagate)
        si.setStateValidityChecker(self.is_valid)
        si.setPropagationStepSize(1.0)
        si.setMinMaxControlDuration(1, 1)
        si.setup()

        start_state = space.allocState()
        self.write_pose(start_state, start.position.tolist(), start.quaternion.tolist(), 0.0)
        pdef = ob.ProblemDefinition(si)
        pdef.addStartState(start_state)
        goal = _make_goal(ob, si, self.target, config.target_radius, np.asarray(start.position), rng)
        pdef.setGoal(goal)
        self.space, self.controls, self.si, self.pdef, self.goal = space, controls, si, pdef, goal
        self.projection = projection
        self.start_state = start_state

    # -- state access ---------------------------------------------------------
    @staticmethod
    def write_pose(state: Any, position: list[float], quaternion: list[float], depth: float) -> None:
        pose = state[0]
        pose.setXYZ(position[0], position[1], position[2])
        rotation = pose.rotation()
        rotation.x, rotation.y, rotation.z, rotation.w = quaternion
        state[1][0] = depth

    @staticmethod
    def read_pose(state: Any) -> Pose:
        """The Pose of a tree state without re-validating it.

        Every state the propagator starts from holds values written by this class: the
        validated start pose, or a pose :func:`needlesim.kinematics.step` computed (OMPL
        copies them bit for bit). ``Pose.unchecked`` is kinematics' unchecked constructor for
        exactly such values; the checked ``Pose(...)`` costs 3-5 times the step itself.
        """
        pose = state[0]
        rotation = pose.rotation()
        return Pose.unchecked(
            np.array((pose.getX(), pose.getY(), pose.getZ())),
            np.array((rotation.x, rotation.y, rotation.z, rotation.w)),
        )

    def in_reach(self, x: float, y: float, z: float, q: tuple[float, float, float, float], depth: float) -> bool:
        """Inside the box, and the target sphere still reachable: within the depth left
        (straight-line bound) and not inside the tip's turning torus (:func:`turning_gap`)."""
        low, high, (tx, ty, tz) = self.low, self.high, self.target
        if not (low[0] <= x <= high[0] and low[1] <= y <= high[1] and low[2] <= z <= high[2]):
            return False
        radius = self.config.target_radius
        gap = math.sqrt((x - tx) ** 2 + (y - ty) ** 2 + (z - tz) ** 2) - radius
        if depth + gap > self.config.max_insertion:
            return False
        direction = frame_columns(q)[2]
        return turning_gap((x, y, z), direction, self.target, self.config.kappa) >= -radius

    # -- OMPL callbacks -------------------------------------------------------
    def propagate(self, state: Any, control: Any, duration: float, result: Any) -> None:
        """One kinematics step from ``state`` with roll ``control[0]``; marks a colliding step."""
        self.propagations += 1
        config = self.config
        pose = self.read_pose(state)
        roll = control[0]
        moved = step(pose, roll, config.step_length, config.kappa)
        x, y, z = moved.position.tolist()
        depth = state[1][0] + config.step_length
        quaternion = moved.quaternion.tolist()
        if self.in_reach(x, y, z, quaternion, depth):
            self.collision_checks += 1
            if check_step_exempt(self.scene, pose, roll, config.step_length, config.kappa, config.needle_radius,
                                 self.entry, config.entry_exemption).hit:
                depth = self.collided_depth
        self.write_pose(result, [x, y, z], quaternion, depth)

    def is_valid(self, state: Any) -> bool:
        """Validity of a state: in the box, within the insertion budget, not marked collided."""
        self.validity_checks += 1
        pose = state[0]
        r = pose.rotation()
        return self.in_reach(pose.getX(), pose.getY(), pose.getZ(), (r.x, r.y, r.z, r.w), state[1][0])

    def release(self) -> None:
        """Drop the Python callbacks OMPL holds, breaking the reference cycles through C++."""
        self.si.setStatePropagator(_inert_propagator)
        self.si.setStateValidityChecker(_inert_validity)


def _inert_propagator(state: Any, control: Any, duration: float, result: Any) -> None:
    """Placeholder propagator installed after planning (never called)."""


def _inert_validity(state: Any) -> bool:
    """Placeholder validity checker installed after planning (never called)."""
    return False


def _make_goal(ob: Any, si: Any, target: tuple[float, float, float], radius: float,
               start: np.ndarray, rng: np.random.Generator) -> Any:
    """The target sphere as an OMPL ``GoalSampleableRegion`` (position-only distance).

    The subclass is made here because ``ompl.base`` is imported lazily; it holds plain
    values only (no reference back to the problem): OMPL keeps the goal alive from C++,
    and a reference cycle through C++ is never collected.
    """

    class SphereGoal(ob.GoalSampleableRegion):
        """Tip within ``radius`` mm of ``target``; samples uniform in the ball."""

        def __init__(self, space_information: Any) -> None:
            super().__init__(space_information)
            self.setThreshold(radius)

        def distanceGoal(self, state: Any) -> float:  # noqa: N802 (OMPL's name)
            pose = state[0]
            tx, ty, tz = target
            return math.sqrt((pose.getX() - tx) ** 2 + (pose.getY() - ty) ** 2 + (pose.getZ() - tz) ** 2)

        def sampleGoal(self, state: Any) -> None:  # noqa: N802
            offset = rng.normal(size=3)
            offset *= radius * rng.random() ** (1.0 / 3.0) / max(np.linalg.norm(offset), 1e-12)
            point = np.asarray(target) + offset
            direction = point - start
            if not np.any(direction):
                direction = np.array([0.0, 0.0, -1.0])
            _NeedleProblem.write_pose(state, point.tolist(), list(_insertion_quaternion_towards(direction, rng)), 0.0)

        def maxSampleCount(self) -> int:  # noqa: N802
            return 1 << 30

    return SphereGoal(si)


class OMPLPlanner:
    """An OMPL control-based planner (RRT, EST or KPIECE1) for the needle.

    ``plan(scene, start, target=None)`` builds a fresh OMPL problem, solves it within
    ``config.time_limit`` and returns a validated :class:`~needlesim.plan.Plan`.
    ``computation_time`` counts building the problem, solving and reading the path back;
    not the validation, nor the scene's one-off FCL set-up (:func:`prepare_scene`).
    """

    def __init__(self, algorithm: str = "rrt", config: OMPLConfig | None = None) -> None:
        if algorithm not in OMPL_ALGORITHMS:
            raise ValueError(f"algorithm must be one of {OMPL_ALGORITHMS}, got {algorithm!r}")
        self.algorithm = algorithm
        self.name = algorithm
        self.config = config if config is not None else OMPLConfig()
        if not isinstance(self.config, OMPLConfig):
            raise ValueError(f"config must be an OMPLConfig, got {type(self.config).__name__}")
        self._modules = import_ompl()

    def _planner(self, si: Any) -> Any:
        _, oc, _ = self._modules
        if self.algorithm == "rrt":
            planner = oc.RRT(si)
            planner.setGoalBias(self.config.goal_bias)
            return planner
        if self.algorithm == "est":
            return oc.EST(si)
        return oc.KPIECE1(si)

    def plan_many(self, scene: "Scene", starts: Sequence[Any], target: Any = None) -> list[Plan]:
        """One tree per start within one time budget (the entry search's batch).

        ``config.time_limit`` is the budget of the whole batch: the starts that pass the
        cheap start/target checks are planned in order, each with the time left divided by
        the starts left (time a quick solution does not use goes to the next), and seed
        ``seed + i`` for the i-th start (None stays None). Plans come back in the order of
        ``starts``; ``plan.info["batch_time_limit"]`` holds each one's share.
        """
        config = self.config
        centre = resolve_target(scene, target)
        poses = [resolve_start(s) for s in starts]
        common = {"step_length": config.step_length, "kappa": config.kappa}
        plans: list[Plan | None] = [None] * len(poses)
        todo = []
        for index, pose in enumerate(poses):
            problem_text = start_problem(scene, pose) or target_problem(
                scene, pose, centre, config.target_radius, config.max_insertion, config.kappa)
            if problem_text is None and config.oracle:
                problem_text, _ = oracle_problem(scene, pose, centre, radius=config.target_radius,
                                                 needle_radius=config.needle_radius, kappa=config.kappa,
                                                 step_length=config.step_length, max_insertion=config.max_insertion)
            if problem_text is not None:
                plans[index] = no_plan(self.name, pose, centre, config.target_radius, problem_text, **common)
            else:
                todo.append(index)
        deadline = time.perf_counter() + config.time_limit
        for rank, index in enumerate(todo):
            share = max((deadline - time.perf_counter()) / (len(todo) - rank), 1e-3)
            seed = None if config.seed is None else config.seed + rank
            single = OMPLPlanner(self.algorithm, dataclasses.replace(config, time_limit=share, seed=seed))
            plan = single.plan(scene, poses[index], centre)
            plans[index] = dataclasses.replace(plan, info={**plan.info, "batch_time_limit": share, "batch": len(todo)})
        return [p for p in plans if p is not None]

    def plan(self, scene: "Scene", start: Any, target: Any = None) -> Plan:
        """Plan from ``start`` to the sphere around ``target`` (default: the scene's target)."""
        began = time.perf_counter()
        config = self.config
        pose = resolve_start(start)
        centre = resolve_target(scene, target)
        common = {"step_length": config.step_length, "kappa": config.kappa}
        problem_text = start_problem(scene, pose)
        if problem_text is not None and config.entry_exemption > 0 and scene.inside_volume(pose.position)[0]:
            problem_text = None  # the start lies in an obstacle voxel, but the entry is exempt
        problem_text = problem_text or target_problem(
            scene, pose, centre, config.target_radius, config.max_insertion, config.kappa
        )
        if problem_text is None:
            try:
                check_entry_clearance(scene, pose.position, config.needle_radius, config.entry_exemption)
            except ValueError as error:
                problem_text = str(error)
        if problem_text is not None:
            return no_plan(self.name, pose, centre, config.target_radius, problem_text,
                           computation_time=time.perf_counter() - began, **common)
        prepare_scene(scene, pose)
        began = time.perf_counter()
        oracle: dict[str, str] | None = None
        if config.oracle:
            reason, oracle = oracle_problem(scene, pose, centre, radius=config.target_radius,
                                            needle_radius=config.needle_radius, kappa=config.kappa,
                                            step_length=config.step_length, max_insertion=config.max_insertion)
            if reason is not None:
                return no_plan(self.name, pose, centre, config.target_radius, reason,
                               computation_time=time.perf_counter() - began, info={"oracle": oracle}, **common)
        ob, oc, ou = self._modules
        bounds = sampling_bounds(scene, pose.position, centre, config.bounds_margin)
        with _log_level(ou, config.log_level):
            rng = _seed_ompl(ou, config.seed) if config.seed is not None else np.random.default_rng()
            problem = _NeedleProblem(scene, config, pose, centre, bounds, rng, self._modules)
            try:
                planner = self._planner(problem.si)
                planner.setProblemDefinition(problem.pdef)
                planner.setup()
                solve_began = time.perf_counter()
                status = planner.solve(ob.timedPlannerTerminationCondition(config.time_limit))
                solve_time = time.perf_counter() - solve_began
                status_name = str(status)
                exact = status.getStatus() == ob.PlannerStatus.EXACT_SOLUTION
                path = problem.pdef.getSolutionPath() if problem.pdef.hasSolution() else None
                states = [] if path is None else [_state_array(s) for s in path.getStates()]
                rolls = [] if path is None else [float(c[0]) for c in path.getControls()]
                path_length = 0.0 if path is None else float(path.length())
            finally:
                problem.release()
        elapsed = time.perf_counter() - began
        log.debug("%s: OMPL %s returned %s after %.2f s of %g s: %d propagations, %d collision checks, "
                  "%d states in the path", self.name, self.algorithm, status_name, solve_time, config.time_limit,
                  problem.propagations, problem.collision_checks, len(states))
        info = {
            "algorithm": self.algorithm, "ompl_status": status_name, "seed": config.seed,
            "time_limit": config.time_limit, "solve_time": solve_time,
            "propagations": problem.propagations, "collision_checks": problem.collision_checks,
            "validity_checks": problem.validity_checks,
            "ompl_path_length": path_length,  # sum of control durations (steps), not mm
            "sampling_bounds": bounds.tolist(), "needle_radius": config.needle_radius,
        }
        if oracle is not None:
            info["oracle"] = oracle
        if not states:
            return no_plan(self.name, pose, centre, config.target_radius,
                           f"OMPL {self.algorithm} found no path ({status_name}) in {config.time_limit:g} s",
                           computation_time=elapsed, status="timeout", info=info, **common)
        poses = np.asarray(states)
        info["distance_to_target"] = float(np.linalg.norm(poses[-1, :3] - centre))
        plan = Plan(
            poses=poses, actions=bevel_angles(rolls), rolls=np.asarray(rolls), target=centre,
            planner=self.name, computation_time=elapsed, reached_target=exact,
            status="reached" if exact else "timeout", target_radius=config.target_radius, info=info,
            **common,
        )
        return finish_plan(scene, plan, needle_radius=config.needle_radius, max_insertion=config.max_insertion,
                           status=None if exact else "timeout", entry_exemption=config.entry_exemption)


def _state_array(state: Any) -> list[float]:
    """``[x, y, z, qx, qy, qz, qw]`` of a compound needle state."""
    pose = state[0]
    rotation = pose.rotation()
    return [pose.getX(), pose.getY(), pose.getZ(), rotation.x, rotation.y, rotation.z, rotation.w]
