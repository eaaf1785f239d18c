"""OMPL planners (RRT, EST, KPIECE1) on small generated scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needlesim.kinematics import INSERTION_QUATERNION, Pose, step
from needlesim.planners import make_planner
from needlesim.planners.base import turning_gap
from needlesim.planners.ompl import OMPLPlanner, OMPLConfig, _NeedleProblem, import_ompl, sampling_bounds
from needlesim.scene import Scene
from needlesim.synthetic import box_labels
from needlesim.validation import validate_plan

from corridor_scenes import SHAPE, START, TARGET, blocked_scene  # noqa: F401 (blocked_scene: a fixture)
from corridor_scenes import corridor_scene as _scene


@pytest.fixture(scope="module")
def free_scene() -> Scene:
    """No obstacle between start and target (a scene needs one: a vessel in a far corner)."""
    return _scene(box_labels(SHAPE, (0, 0, 0), (4, 4, 4), 2))


@pytest.fixture(scope="module")
def walled_scene() -> Scene:
    """A ventricle slab across the whole volume between start and target: no plan exists."""
    return _scene(box_labels(SHAPE, (0, 0, 50), (60, 60, 54), 1))


@pytest.mark.parametrize("name", ["rrt", "est", "kpiece"])
def test_finds_a_valid_plan_without_obstacles(free_scene: Scene, name: str) -> None:
    plan = make_planner(name, time_limit=10.0, seed=3).plan(free_scene, START)
    assert plan.status == "reached" and plan.reached_target
    assert plan.planner == name
    assert plan.info["validation"]["valid"]
    assert validate_plan(free_scene, plan).valid
    assert np.linalg.norm(plan.positions[-1] - TARGET) <= 5.0
    assert plan.n_steps <= 30 and plan.step_length == 5.0 and plan.kappa == 0.01
    np.testing.assert_allclose(plan.poses[0], np.r_[START, INSERTION_QUATERNION])


def test_rrt_goes_around_an_obstacle(blocked_scene: Scene) -> None:
    straight = make_planner("straight", aim_directions=0).plan(blocked_scene, START)
    assert straight.status == "collision"  # the straight line is blocked
    plan = make_planner("rrt", time_limit=10.0, seed=1).plan(blocked_scene, START)
    assert plan.reached_target and plan.status == "reached"
    result = validate_plan(blocked_scene, plan)
    assert result.valid, result.reason


def test_seeded_runs_repeat_and_seeds_differ(blocked_scene: Scene) -> None:
    first = make_planner("rrt", time_limit=10.0, seed=5).plan(blocked_scene, START)
    again = make_planner("rrt", time_limit=10.0, seed=5).plan(blocked_scene, START)
    other = make_planner("rrt", time_limit=10.0, seed=6).plan(blocked_scene, START)
    assert first.reached_target and again.reached_target
    np.testing.assert_array_equal(first.poses, again.poses)
    np.testing.assert_array_equal(first.rolls, again.rolls)
    assert first.info["propagations"] == again.info["propagations"]
    same = other.poses.shape == first.poses.shape and np.array_equal(other.poses, first.poses)
    assert not (same and other.info["propagations"] == first.info["propagations"])


def test_start_inside_an_obstacle_is_no_plan(blocked_scene: Scene) -> None:
    plan = make_planner("rrt", time_limit=30.0, seed=0).plan(blocked_scene, (30.0, 30.0, 54.0))
    assert plan.status == "no_plan" and not plan.reached_target
    assert "inside the ventricle" in plan.info["reason"]
    assert plan.n_steps == 0 and "propagations" not in plan.info  # never searched


@pytest.mark.parametrize(
    ("target", "words"),
    [
        ((30.0, 30.0, -200.0), "outside the volume"),
        ((30.0, 50.0, 80.0), "turning torus"),  # 20 mm sideways, 10 mm ahead: too sharp a bend
        ((55.0, 55.0, 95.0), "turning torus"),  # behind-ish and to the side
    ],
)
def test_unreachable_target_is_no_plan(free_scene: Scene, target: tuple[float, float, float], words: str) -> None:
    plan = make_planner("rrt", time_limit=30.0, seed=0).plan(free_scene, START, np.array(target))
    assert plan.status == "no_plan" and words in plan.info["reason"]


def test_far_target_is_no_plan() -> None:
    labels = box_labels((40, 40, 240), (0, 0, 0), (3, 3, 3), 2)
    scene = Scene.from_labels(labels, None, landmarks={"target": np.array([20.0, 20.0, 10.0])})
    plan = make_planner("rrt", time_limit=30.0).plan(scene, (20.0, 20.0, 230.0))
    assert plan.status == "no_plan" and "maximum insertion" in plan.info["reason"]


def test_blocked_target_times_out_with_the_closest_path(walled_scene: Scene) -> None:
    plan = make_planner("rrt", time_limit=0.5, seed=0, oracle=False).plan(walled_scene, START)
    assert plan.status == "timeout" and not plan.reached_target
    assert plan.info["ompl_status"] in ("Approximate solution", "Timeout")
    assert not plan.info["validation"]["valid"]
    if plan.n_steps:  # the approximate path stops above the wall, without contact
        assert np.all(plan.positions[:, 2] > 50.0)
        assert plan.info["validation"]["failure"] == "missed_target"


def test_the_oracle_proves_the_walled_target_unsolvable_before_searching(walled_scene: Scene) -> None:
    plan = make_planner("rrt", time_limit=30.0, seed=0).plan(walled_scene, START)
    assert plan.status == "no_plan" and "solvability oracle" in plan.info["reason"]
    assert plan.info["oracle"]["status"] == "unreachable"


def test_propagator_is_the_kinematics_step(free_scene: Scene) -> None:
    modules = import_ompl()
    config = OMPLConfig(seed=0)
    pose = Pose(START, INSERTION_QUATERNION)
    bounds = sampling_bounds(free_scene, START, TARGET, config.bounds_margin)
    problem = _NeedleProblem(free_scene, config, pose, TARGET, bounds, np.random.default_rng(0), modules)
    try:
        state, result = problem.space.allocState(), problem.space.allocState()
        control = problem.controls.allocControl()
        start = Pose(START, (0.2, -0.1, 0.3, math.sqrt(1 - 0.14)))
        problem.write_pose(state, start.position.tolist(), start.quaternion.tolist(), 10.0)
        control[0] = 0.7
        problem.propagate(state, control, 1.0, result)
        expected = step(start, 0.7, 5.0, 0.01)
        got = problem.read_pose(result)
        np.testing.assert_allclose(got.position, expected.position, atol=1e-12)
        np.testing.assert_allclose(got.quaternion, expected.quaternion, atol=1e-12)
        assert result[1][0] == pytest.approx(15.0)
        assert problem.propagations == 1 and problem.collision_checks == 1
    finally:
        problem.release()


def test_colliding_step_is_marked_invalid(blocked_scene: Scene) -> None:
    modules = import_ompl()
    config = OMPLConfig(seed=0)
    above = Pose((30.0, 30.0, 59.0), INSERTION_QUATERNION)
    bounds = sampling_bounds(blocked_scene, START, TARGET, config.bounds_margin)
    problem = _NeedleProblem(blocked_scene, config, above, TARGET, bounds, np.random.default_rng(0), modules)
    try:
        state, result = problem.space.allocState(), problem.space.allocState()
        control = problem.controls.allocControl()
        problem.write_pose(state, above.position.tolist(), above.quaternion.tolist(), 30.0)
        assert problem.is_valid(state)
        control[0] = 0.0
        problem.propagate(state, control, 1.0, result)  # 59 -> 54 mm crosses the box top at 56.5
        assert not problem.is_valid(result)
    finally:
        problem.release()


def test_turning_gap_matches_the_arc() -> None:
    # A point on the full-curvature arc lies on the torus surface: gap 0.
    end = step(Pose((0.0, 0.0, 0.0)), 0.0, 40.0, 0.01).position
    assert turning_gap((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), end, 0.01) == pytest.approx(0.0, abs=1e-9)
    assert turning_gap((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 50.0), 0.01) > 0
    assert turning_gap((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 30.0, 5.0), 0.01) < -5
    assert turning_gap((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 30.0, 5.0), 0.0) == math.inf


def test_make_planner_rejects_bad_names_and_options() -> None:
    with pytest.raises(ValueError, match="unknown planner 'sst'"):
        make_planner("sst")
    with pytest.raises(ValueError, match="no option time_limt"):
        make_planner("rrt", time_limt=3)
    with pytest.raises(ValueError, match="time_limit must be > 0"):
        make_planner("rrt", time_limit=0)
    with pytest.raises(ValueError, match="seed"):
        OMPLConfig(seed=-1)
    with pytest.raises(ValueError, match="algorithm must be one of"):
        OMPLPlanner("sst")
    planner = make_planner("kpiece", config=OMPLConfig(time_limit=1.0))
    assert planner.name == "kpiece" and planner.config.time_limit == 1.0


def test_bad_start_and_target_raise(free_scene: Scene) -> None:
    planner = make_planner("rrt", time_limit=1.0)
    with pytest.raises(ValueError, match="start must be"):
        planner.plan(free_scene, (1.0, 2.0))
    with pytest.raises(ValueError, match="target must be"):
        planner.plan(free_scene, START, (np.nan, 0.0, 0.0))
    plan = planner.plan(free_scene, (-50.0, 0.0, 0.0))
    assert plan.status == "no_plan" and "outside the volume" in plan.info["reason"]


def test_rrt_actions_replay_in_the_environment(blocked_scene: Scene) -> None:
    """The plan's bevel angles, fed to the environment as its absolute actions, retrace the
    plan: planners and environment share kinematics and the bevel-angle convention."""
    from needlesim.env import EnvConfig, NeedleSteeringEnv

    plan = make_planner("rrt", time_limit=10.0, seed=1).plan(blocked_scene, START)
    assert plan.reached_target
    env = NeedleSteeringEnv(scenes=[blocked_scene], config=EnvConfig(action_mode="absolute"))
    env.reset(options={"scene": 0, "start": START})
    for angle in plan.actions:
        _, _, terminated, truncated, _ = env.step(np.array([angle / math.pi], dtype=np.float32))
    assert terminated and not truncated
    replay = env.trajectory_plan()
    np.testing.assert_allclose(replay.poses, plan.poses, atol=1e-4)  # float32 actions
    assert replay.status == "reached"
    assert validate_plan(blocked_scene, replay).valid
