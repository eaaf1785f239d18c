"""Batched sampling planners (fastrrt, aorrt), needle models and the entry exemption."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needlesim.kinematics import INSERTION_QUATERNION, Pose, arc_points, step, step_batch
from needlesim.collision import check_step_exempt
from needlesim.needle import NeedleModel, check_duty_cycle, check_exemption, duty_cycled_step
from needlesim.plan import Plan
from needlesim.planners import PLANNER_NAMES, make_planner
from needlesim.planners.base import bevel_angles
from needlesim.planners.sampling import SamplingConfig, _Search, grid_error_bound
from needlesim.scene import Scene
from needlesim.synthetic import box_labels
from needlesim.validation import check_entry_clearance, validate_plan

from corridor_scenes import SHAPE, START, TARGET, blocked_scene  # noqa: F401 (blocked_scene: a fixture)
from corridor_scenes import corridor_scene as _scene


@pytest.fixture(scope="module")
def entry_scene() -> Scene:
    """A vessel slab 2.5-5.5 mm below the start (voxels z 85-87, surface z 84.5-87.5)."""
    labels = box_labels(SHAPE, (20, 20, 85), (41, 41, 88), 2)
    return _scene(labels)


def _random_poses(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    quaternions = rng.normal(size=(n, 4))
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    return rng.uniform(-50, 50, size=(n, 3)), quaternions


# ---------------------------------------------------------------------------- kinematics
def test_batched_expansion_equals_scalar_steps() -> None:
    rng = np.random.default_rng(0)
    positions, quaternions = _random_poses(rng, 40)
    rolls = rng.uniform(-math.pi, math.pi, 40)
    kappas = rng.uniform(0.0, 0.01, 40)
    kappas[:3] = 0.0  # straight steps
    for kappa in (0.01, kappas):
        new_positions, new_quaternions = step_batch(positions, quaternions, rolls, 5.0, kappa)
        for i in range(40):
            k = kappa if np.ndim(kappa) == 0 else kappa[i]
            expected = step(Pose(positions[i], quaternions[i]), rolls[i], 5.0, float(k))
            np.testing.assert_allclose(new_positions[i], expected.position, atol=1e-12)
            np.testing.assert_allclose(new_quaternions[i], expected.quaternion, atol=1e-12)


def test_step_batch_rejects_bad_curvatures() -> None:
    positions, quaternions = _random_poses(np.random.default_rng(1), 3)
    with pytest.raises(ValueError, match="kappa must be >= 0"):
        step_batch(positions, quaternions, np.zeros(3), 5.0, np.array([0.01, -0.001, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        step_batch(positions, quaternions, np.zeros(3), 5.0, np.array([0.01, 0.0]))


def _quaternion_gap(a: np.ndarray, b: np.ndarray) -> float:
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


@pytest.mark.parametrize("duty", [0.0, 0.3, 1.0])
def test_duty_cycled_step_converges_to_the_closed_form_arc(duty: float) -> None:
    pose = Pose([1.0, 2.0, 3.0], INSERTION_QUATERNION)
    closed = step(pose, 0.7, 5.0, duty * 0.01)
    errors = []
    for periods in (2, 8, 32, 128):
        simulated = duty_cycled_step(pose, 0.7, 5.0, 0.01, duty, periods)
        errors.append(np.linalg.norm(simulated.position - closed.position)
                      + _quaternion_gap(simulated.quaternion, closed.quaternion))
    if duty == 1.0:
        assert max(errors) < 1e-12  # no spinning: exactly the constant needle's arc
    else:
        assert all(later < earlier for earlier, later in zip(errors, errors[1:]))
        assert errors[-1] < 1e-3


def test_duty_cycle_limits_are_the_straight_line_and_the_full_arc() -> None:
    pose = Pose([0.0, 0.0, 0.0], (0.0, 0.0, 0.0, 1.0))
    straight = step(pose, 1.2, 5.0, NeedleModel("variable").curvature(0.0))
    np.testing.assert_allclose(straight.position, [0.0, 0.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(straight.quaternion[[0, 1]], [0.0, 0.0], atol=1e-12)  # heading unchanged
    full = step(pose, 1.2, 5.0, NeedleModel("variable").curvature(1.0))
    constant = step(pose, 1.2, 5.0, 0.01)
    np.testing.assert_allclose(full.position, constant.position, atol=1e-15)
    points = arc_points(pose, 0.0, 5.0, 0.0, 4)
    np.testing.assert_allclose(points[:, 2], np.linspace(0, 5, 5), atol=1e-12)


def test_needle_model_bad_input() -> None:
    with pytest.raises(ValueError, match="kappa_max must be > 0"):
        NeedleModel("variable", kappa_max=0.0)
    with pytest.raises(ValueError, match="kappa_max must be > 0"):
        NeedleModel("constant", kappa_max=-0.01)
    with pytest.raises(ValueError, match="kind"):
        NeedleModel("wobbly")
    with pytest.raises(ValueError, match=r"\[0, 1\], got 1.5"):
        NeedleModel("variable").curvature(1.5)
    with pytest.raises(ValueError, match=r"\[0, 1\], got -0.1"):
        check_duty_cycle(np.array([0.2, -0.1]))
    with pytest.raises(ValueError, match="duty cycle is 1"):
        NeedleModel("constant").curvature(0.5)
    assert NeedleModel("variable").curvature(0.5) == pytest.approx(0.005)
    with pytest.raises(ValueError, match="entry exemption must be >= 0"):
        check_exemption(-1.0)
    with pytest.raises(ValueError, match="entry_exemption|entry exemption"):
        SamplingConfig(entry_exemption=-0.5)
    with pytest.raises(ValueError, match="kappa_max must be > 0"):
        SamplingConfig(kappa=0.0)
    with pytest.raises(ValueError, match="needle must be one of"):
        SamplingConfig(needle="bendy")


# ---------------------------------------------------------------------------- plans
def _variable_plan(target: np.ndarray, curvatures: np.ndarray, rolls: np.ndarray) -> Plan:
    pose = Pose(START, INSERTION_QUATERNION)
    poses = [pose.as_array()]
    for roll, kappa in zip(rolls, curvatures):
        pose = step(pose, float(roll), 5.0, float(kappa))
        poses.append(pose.as_array())
    return Plan(poses=np.array(poses), actions=bevel_angles(rolls), rolls=rolls, target=target,
                kappa=0.01, curvatures=curvatures, target_radius=5.0)


def test_variable_curvature_plan_round_trips_and_validates(blocked_scene: Scene) -> None:
    rolls = np.zeros(4)
    curvatures = np.array([0.0, 0.004, 0.01, 0.0])
    plan = _variable_plan(START + np.array([0.0, 0.0, -20.0]), curvatures, rolls)
    again = Plan.from_dict(plan.to_dict())
    np.testing.assert_array_equal(again.curvatures, curvatures)
    assert "curvatures" not in Plan.from_dict({**plan.to_dict(), "curvatures": None}).to_dict()
    result = validate_plan(blocked_scene, plan, target=plan.positions[-1])
    assert result.valid, result.reason
    # The same poses claimed as a constant-curvature plan fail the kinematics replay.
    constant = Plan(poses=plan.poses, actions=plan.actions, rolls=plan.rolls, target=plan.target)
    assert validate_plan(blocked_scene, constant, target=plan.positions[-1]).failure == "kinematics"
    # A curvature above kappa_max is refused by the validator.
    sharp = _variable_plan(plan.target, np.array([0.0, 0.02, 0.0, 0.0]), rolls)
    sharp = Plan(poses=sharp.poses, actions=sharp.actions, rolls=sharp.rolls, target=sharp.target,
                 kappa=0.01, curvatures=sharp.curvatures)
    result = validate_plan(blocked_scene, sharp, target=sharp.positions[-1])
    assert result.failure == "kinematics" and "exceeds" in result.reason
    with pytest.raises(ValueError, match="curvatures"):
        Plan(poses=plan.poses, actions=plan.actions, rolls=plan.rolls, target=plan.target, curvatures=[0.0])


# ---------------------------------------------------------------------------- exemption
def test_exemption_applies_only_within_its_radius_of_the_entry(entry_scene: Scene) -> None:
    pose = Pose(START, INSERTION_QUATERNION)  # straight down into the slab 2 mm below
    assert check_step_exempt(entry_scene, pose, 0.0, 5.0, 0.0, 0.0).hit
    # The slab spans 2.5-5.5 mm below the entry: a 3 mm exemption
    # still leaves contact beyond 3 mm, a 6 mm one clears the step.
    assert check_step_exempt(entry_scene, pose, 0.0, 5.0, 0.0, 0.0, START, 3.0).hit
    assert not check_step_exempt(entry_scene, pose, 0.0, 5.0, 0.0, 0.0, START, 6.0).hit
    # The exemption is about distance from the entry: the same step started 10 mm away from
    # the entry gets no exemption.
    assert check_step_exempt(entry_scene, pose, 0.0, 5.0, 0.0, 0.0, START + [0.0, 10.0, 0.0], 6.0).hit
    # Reported fraction: contact begins where the exempt prefix ends (3 mm of 5).
    hit = check_step_exempt(entry_scene, pose, 0.0, 5.0, 0.0, 0.0, START, 3.0)
    assert hit.fraction == pytest.approx(0.6, abs=1e-3)


def test_validator_honours_the_exemption(entry_scene: Scene) -> None:
    pose = Pose(START, INSERTION_QUATERNION)
    poses = [pose.as_array()]
    for _ in range(2):
        pose = step(pose, 0.0, 5.0, 0.0)
        poses.append(pose.as_array())
    plan = Plan(poses=np.array(poses), actions=np.zeros(2), rolls=np.zeros(2), target=pose.position, kappa=0.0)
    assert validate_plan(entry_scene, plan).failure == "collision"
    # The slab ends 5.5 mm below the entry: exempting 6 mm passes, exempting 3 mm does not.
    assert validate_plan(entry_scene, plan, entry_exemption=6.0).valid
    assert validate_plan(entry_scene, plan, entry_exemption=3.0).failure == "collision"
    with pytest.raises(ValueError, match="entry exemption"):
        validate_plan(entry_scene, plan, entry_exemption=-1.0)


def test_needle_radius_too_large_for_the_entry_says_by_how_much(entry_scene: Scene) -> None:
    with pytest.raises(ValueError, match=r"needle radius 3 mm is too large .* 2\.500 mm from the vessel.* 0\.500 mm inside"):
        check_entry_clearance(entry_scene, START, 3.0)
    check_entry_clearance(entry_scene, START, 2.0)  # 2.5 mm clearance: fine
    check_entry_clearance(entry_scene, START, 3.0, exemption=4.0)  # exempt entry: fine
    plan = make_planner("fastrrt", seed=0, needle_radius=3.0).plan(entry_scene, START)
    assert plan.status == "no_plan" and "too large" in plan.info["reason"]


# ---------------------------------------------------------------------------- planners
@pytest.mark.parametrize("name", ["fastrrt", "aorrt"])
@pytest.mark.parametrize("needle", ["constant", "variable"])
def test_planner_finds_a_plan_the_exact_validator_accepts(blocked_scene: Scene, name: str, needle: str) -> None:
    assert name in PLANNER_NAMES
    plan = make_planner(name, seed=2, time_limit=2.0 if name == "fastrrt" else 0.3, needle=needle).plan(
        blocked_scene, START)
    assert plan.reached_target and plan.status == "reached", plan.info.get("reason")
    result = validate_plan(blocked_scene, plan)
    assert result.valid, result.reason
    assert (plan.curvatures is None) == (needle == "constant")
    if needle == "variable":
        assert np.all((plan.curvatures >= 0) & (plan.curvatures <= 0.01))
    info = plan.info
    assert 0 < info["first_solution_time"] <= info["best_solution_time"] <= plan.computation_time
    assert info["length_mm"] == plan.insertion_depth
    np.testing.assert_allclose(plan.poses[0], np.r_[START, INSERTION_QUATERNION])


def test_plan_with_radius_and_exemption_validates(entry_scene: Scene) -> None:
    # Through the slab there is no way without the exemption (the slab covers the whole
    # box below the start within reach)...
    plan = make_planner("fastrrt", seed=0, time_limit=0.3, needle_radius=0.5).plan(entry_scene, START)
    assert not plan.reached_target
    # ...with a 7 mm exemption (the slab ends 5.5 mm below the entry, the shaft surface
    # 0.5 mm beyond the centreline) the needle passes.
    plan = make_planner("fastrrt", seed=0, time_limit=2.0, needle_radius=0.5, entry_exemption=7.0).plan(
        entry_scene, START)
    assert plan.reached_target, plan.info.get("reason")
    assert validate_plan(entry_scene, plan, needle_radius=0.5, entry_exemption=7.0).valid
    assert not validate_plan(entry_scene, plan, needle_radius=0.5).valid


def test_anytime_cost_never_increases(blocked_scene: Scene) -> None:
    config = SamplingConfig(seed=4, time_limit=0.5)
    from needlesim.env.clearance import GridClearance

    pose = Pose(START, INSERTION_QUATERNION)
    search = _Search(blocked_scene, config, pose, TARGET, np.random.default_rng(4), GridClearance(blocked_scene),
                     anytime=True)
    search.began = __import__("time").perf_counter()
    costs = []
    for _ in range(300):
        search.iterate()
        costs.append(search.best_cost)
        if search.best_node is not None and search.counts["iterations"] % 64 == 0:
            search._prune()
    finite = [c for c in costs if math.isfinite(c)]
    assert finite, "no solution found"
    assert all(later <= earlier for earlier, later in zip(costs, costs[1:]))
    history = [row[1] for row in search.history]
    assert all(later < earlier for earlier, later in zip(history, history[1:]))
    # The reported best node's cost is the best cost, and its path reaches the sphere.
    node = search.best_node
    assert search.tree.costs[node] == search.best_cost
    assert np.linalg.norm(search.tree.positions[node] - TARGET) <= 5.0


def test_plan_many_returns_one_validated_plan_per_start(blocked_scene: Scene) -> None:
    starts = [START, START + np.array([2.0, 0.0, 0.0]), np.array([30.0, 30.0, 54.0])]  # last: inside the box
    plans = make_planner("fastrrt", seed=1, time_limit=1.0).plan_many(blocked_scene, starts)
    assert len(plans) == 3
    assert plans[0].reached_target and plans[1].reached_target
    assert plans[2].status == "no_plan"
    np.testing.assert_allclose(plans[1].positions[0], starts[1])


def test_grid_error_bound_holds_near_surfaces(blocked_scene: Scene) -> None:
    from needlesim.distance import clearance
    from needlesim.env.clearance import GridClearance

    rng = np.random.default_rng(0)
    points = rng.uniform([20, 20, 44], [41, 41, 65], size=(400, 3))
    grid = GridClearance(blocked_scene)(points)
    exact = clearance(blocked_scene, points).distance
    assert np.all(grid - exact <= grid_error_bound(blocked_scene))


def test_a_straight_step_of_a_point_needle_is_checked(entry_scene: Scene) -> None:
    # FCL finds no contact for a zero-radius capsule: the swept check pads it (1e-9 mm) so a
    # straight step (kappa 0, the variable needle at u = 0, the straight planner) is checked.
    from needlesim.collision import check_step, step_collides

    pose = Pose(START, INSERTION_QUATERNION)
    assert check_step(entry_scene, pose, 0.0, 5.0, 0.0, 0.0).hit
    assert step_collides(entry_scene, pose, 0.0, 5.0, 0.0, 0.0)
    assert not step_collides(entry_scene, pose, 0.0, 2.0, 0.0, 0.0)


# ---------------------------------------------------------------------------- environment
def test_env_variable_needle_duty_cycle_sets_the_step_curvature(blocked_scene: Scene) -> None:
    from needlesim.env import EnvConfig, NeedleSteeringEnv

    with pytest.raises(ValueError, match="curvature_model"):
        EnvConfig(curvature_model="bendy")
    variable = NeedleSteeringEnv(scenes=[blocked_scene], config=EnvConfig(curvature_model="variable"))
    constant = NeedleSteeringEnv(scenes=[blocked_scene], config=EnvConfig())
    assert variable.action_space.shape == (2,) and constant.action_space.shape == (1,)
    start = START + np.array([10.0, 0.0, 0.0])
    variable.reset(options={"scene": 0, "start": start})
    constant.reset(options={"scene": 0, "start": start})
    _, _, _, _, info = variable.step(np.array([0.3, -1.0]))  # u = 0: straight
    assert info["curvature"] == 0.0
    np.testing.assert_allclose(variable.pose.position, start + [0.0, 0.0, -5.0], atol=1e-12)
    variable.step(np.array([0.3, 1.0]))  # u = 1: the constant needle's arc
    variable.step(np.array([-0.2, 0.0]))  # u = 0.5
    constant.step(np.array([0.3]))
    straight = step(Pose(start, INSERTION_QUATERNION), 0.3 * math.pi, 5.0, 0.0)  # action 0.3 = 0.3 pi rad
    expected = step(straight, 0.0, 5.0, 0.01)  # the bevel stays at 0.3 pi: roll 0
    np.testing.assert_allclose(variable.trajectory_plan().poses[2], expected.as_array(), atol=1e-9)
    # The constant needle's first step is that arc from the start itself.
    arc = step(Pose(start, INSERTION_QUATERNION), 0.3 * math.pi, 5.0, 0.01)
    np.testing.assert_allclose(constant.trajectory_plan().poses[1], arc.as_array(), atol=1e-9)
    plan = variable.trajectory_plan()
    np.testing.assert_allclose(plan.curvatures, [0.0, 0.01, 0.005])
    result = validate_plan(blocked_scene, plan, target=plan.positions[-1])
    assert result.valid, result.reason
    with pytest.raises(ValueError, match="two finite values"):
        variable.step(np.array([0.1]))


# ---------------------------------------------------------------------------- command line
def test_cli_plans_with_the_sampling_planners(tmp_path, blocked_scene: Scene, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from needlesim.cli import main
    from needlesim.plan import Plan

    path = blocked_scene.save(tmp_path / "blocked.npz")
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", str(path), "--planner", "fastrrt", "--start", "30", "30", "90", "--needle",
                 "variable", "--entry-exemption", "3", "--needle-radius", "0.2", "--time-limit", "2", "--out",
                 str(out), "--json"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["valid"], result
    plan = Plan.load_json(out)
    assert plan.curvatures is not None and plan.info["entry_exemption"] == 3.0
    assert validate_plan(blocked_scene, plan, needle_radius=0.2, entry_exemption=3.0).valid
    base = ["plan", "--scene", str(path), "--planner", "fastrrt", "--start", "30", "30", "90"]
    assert main(base + ["--entry-exemption", "-1"]) == 2
    assert "entry exemption must be >= 0" in capsys.readouterr().err
    assert main(base + ["--needle-radius", "40"]) == 2
    assert "too large for the entry" in capsys.readouterr().err
    assert main(["plan", "--scene", str(path), "--planner", "straight", "--start", "30", "30", "90",
                 "--needle", "variable"]) == 2


def test_evaluation_seeds_the_sampling_planners_and_keeps_their_time_limit() -> None:
    from needlesim.cli.evaluate import planner_specs

    specs = planner_specs(["rrt", "fastrrt", "aorrt"], rrt_time_limit=5.0, seed=3, options=[])
    options = {spec.name: dict(spec.options) for spec in specs}
    assert options["rrt"] == {"seed": 3, "time_limit": 5.0}
    assert options["fastrrt"] == {"seed": 3} and options["aorrt"] == {"seed": 3}


def test_evaluation_seeds_the_search_fallback_as_fastrrt() -> None:
    """The search's fallback repeats fastrrt's search only with fastrrt's seed: the run seed."""
    from needlesim.cli.evaluate import planner_specs

    specs = planner_specs(["fastrrt", "sac", "sac-sampled", "ppo-search"], rrt_time_limit=None, seed=7, options=[])
    options = {spec.name: dict(spec.options) for spec in specs}
    assert options["fastrrt"] == options["sac-sampled"] == options["ppo-search"] == {"seed": 7}
    assert options["sac"] == {}  # deterministic: nothing to seed
