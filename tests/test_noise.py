"""Execution noise (issue 25): bad input, seeded determinism, zero noise equals the exact
model bit for bit, what each parameter perturbs, and the execution modes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import needlesim  # noqa: F401 - registers the env
from needlesim.env.config import EnvConfig
from needlesim.env.env import NeedleSteeringEnv
from needlesim.env.vector import VectorNeedleEnv
from needlesim.evaluation.executions import Replanner, execute_open_loop, execute_replan, execution_env
from needlesim.kinematics import step
from needlesim.noise import DEFAULT_NOISE, ExecutionNoise, resolve_noise
from needlesim.planners import make_planner
from needlesim.synthetic import toy_scene

REFERENCE = Path(__file__).parent / "data" / "noise_free_reference.json"
TOY_START = np.array([40.0, 36.0, 58.0])


def _actions(t: int) -> np.ndarray:
    return np.array([0.4 * math.sin(0.7 * t)])


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("spec, message", [
    ({"roll_sd": -0.1}, "roll_sd must be >= 0"),
    ({"insertion_sd": float("nan")}, "insertion_sd must be a finite number"),
    ({"roll_lag": 1.0}, "roll_lag must be < 1"),
    ({"wobble": 1.0}, "unknown parameters"),
    ("loud", "unknown preset"),
])
def test_bad_noise_is_refused_with_a_clear_message(spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_noise(spec)
    with pytest.raises(ValueError, match=message):
        EnvConfig(execution_noise=spec)


def test_presets_and_mappings_resolve():
    assert resolve_noise("none") == ExecutionNoise() and not ExecutionNoise().active
    assert resolve_noise("default") is DEFAULT_NOISE and DEFAULT_NOISE.active
    assert resolve_noise({"roll_sd": 0.1}).roll_sd == 0.1
    config = EnvConfig(execution_noise={"roll_sd": 0.1})
    assert isinstance(config.execution_noise, ExecutionNoise)
    assert EnvConfig.from_dict(config.to_dict()) == config
    assert EnvConfig().noise is None and EnvConfig(execution_noise={"roll_sd": 0.0}).noise is None


# ------------------------------------------------------------------ zero noise = today
def test_defaults_reproduce_the_exact_model_bit_for_bit():
    """Trajectories, observations, rewards and a fastrrt plan recorded with the code from
    before issue 25 (scripts/make_noise_free_reference.py) are reproduced exactly."""
    reference = json.loads(REFERENCE.read_text(encoding="utf-8"))
    env = gym.make("needlesim/NeedleSteering-v0", observation="goal").unwrapped
    observation, _ = env.reset(seed=0)
    observations, rewards = [observation.tolist()], []
    for t in range(30):
        observation, reward, terminated, _, _ = env.step(_actions(t))
        observations.append(observation.tolist())
        rewards.append(reward)
        if terminated:
            break
    single = reference["single_env"]
    assert env.trajectory_plan().poses.tolist() == single["poses"]
    assert observations == single["observations"] and rewards == single["rewards"]
    vector = VectorNeedleEnv(None, EnvConfig(observation="goal", action_mode="increment"), num_envs=4)
    observation, _ = vector.reset(seed=3)
    batches = [observation.tolist()]
    for t in range(12):
        observation, _, _, _, _ = vector.step(np.full((4, 1), 0.3 * math.cos(t)))
        batches.append(observation.tolist())
    assert batches == reference["vector_env"]
    plan = make_planner("fastrrt", seed=5).plan(toy_scene(), TOY_START)
    assert plan.reached_target
    assert plan.poses.tolist() == reference["fastrrt"]["poses"] and plan.rolls.tolist() == reference["fastrrt"]["rolls"]


# ------------------------------------------------------------------ determinism
def _run(env: NeedleSteeringEnv, seed: int, **options) -> tuple[np.ndarray, list]:
    observation, _ = env.reset(seed=seed, options=options or None)
    observations = [observation]
    for t in range(30):
        observation, _, terminated, _, _ = env.step(_actions(t))
        observations.append(observation)
        if terminated:
            break
    return env.path_points(), observations


def test_same_seed_and_actions_give_the_same_noisy_trajectory():
    env = gym.make("needlesim/NeedleSteering-v0", execution_noise="default").unwrapped
    path_a, obs_a = _run(env, 7)
    path_b, obs_b = _run(env, 7)
    assert np.array_equal(path_a, path_b) and all(np.array_equal(a, b) for a, b in zip(obs_a, obs_b))
    path_c, _ = _run(env, 7, noise_seed=123)
    path_d, _ = _run(env, 7, noise_seed=123)
    assert np.array_equal(path_c, path_d) and not np.array_equal(path_a, path_c)
    exact = gym.make("needlesim/NeedleSteering-v0").unwrapped
    path_exact, _ = _run(exact, 7)
    assert path_exact[0].tolist() == path_a[0].tolist()  # the same start: noise does not touch np_random before it
    assert np.max(np.linalg.norm(path_exact[-1] - path_a[-1])) > 0.5


def test_vector_env_noise_is_seeded():
    config = EnvConfig(observation="goal", action_mode="increment", execution_noise="default")
    runs = []
    for _ in range(2):
        vector = VectorNeedleEnv(None, config, num_envs=3)
        observation, _ = vector.reset(seed=11)
        for t in range(8):
            observation, _, _, _, _ = vector.step(np.full((3, 1), 0.2))
        runs.append(observation)
    assert np.array_equal(runs[0], runs[1])
    exact = VectorNeedleEnv(None, EnvConfig(observation="goal", action_mode="increment"), num_envs=3)
    observation, _ = exact.reset(seed=11)
    for t in range(8):
        observation, _, _, _, _ = exact.step(np.full((3, 1), 0.2))
    assert not np.array_equal(observation, runs[0])


# ------------------------------------------------------------------ what each parameter does
def test_insertion_curvature_scale_is_drawn_once_per_insertion():
    env = gym.make("needlesim/NeedleSteering-v0", execution_noise={"curvature_insertion_sd": 0.2}).unwrapped
    env.reset(seed=1)
    curvatures = [env.step(_actions(t))[4]["curvature"] for t in range(5)]
    assert len(set(curvatures)) == 1 and curvatures[0] != env.config.kappa
    env.reset(seed=2)
    assert env.step(_actions(0))[4]["curvature"] != curvatures[0]


def test_roll_lag_delays_the_roll_but_delivers_it():
    noise = ExecutionNoise(roll_lag=0.5)
    rng = np.random.default_rng(0)
    state = noise.start(rng, 1)
    rows = np.zeros(1, dtype=np.int64)
    turned = [float(noise.perturb(rng, state, rows, np.array([r]), 5.0, np.array([0.01]))[0][0])
              for r in (1.0, 0.0, 0.0, 0.0)]
    assert turned == [0.5, 0.25, 0.125, 0.0625]
    assert math.isclose(sum(turned) + float(state.pending[0]), 1.0)


def test_insertion_error_and_tracking_noise():
    env = gym.make("needlesim/NeedleSteering-v0", execution_noise={"insertion_sd": 0.2}).unwrapped
    env.reset(seed=4)
    before = env.pose
    info = env.step(np.array([0.0]))[4]
    assert info["step_length"] != env.config.step_length
    expected = step(before, 0.0, info["step_length"], env.config.kappa)
    assert np.allclose(env.pose.position, expected.position, atol=1e-9)
    tracked = gym.make("needlesim/NeedleSteering-v0", execution_noise={"tracking_position_sd": 1.0}).unwrapped
    tracked.reset(seed=4)
    assert not np.array_equal(tracked.tracked_pose.position, tracked.pose.position)
    exact = gym.make("needlesim/NeedleSteering-v0").unwrapped
    exact.reset(seed=4)
    assert np.array_equal(exact.pose.position, tracked.pose.position)  # only the reading is off
    assert not np.array_equal(exact._observe(), tracked._observe())


def test_noise_seed_needs_noise():
    env = gym.make("needlesim/NeedleSteering-v0").unwrapped
    with pytest.raises(ValueError, match="needs execution noise"):
        env.reset(seed=0, options={"noise_seed": 3})


# ------------------------------------------------------------------ execution modes
def test_open_loop_replay_and_replanning_on_the_noisy_needle():
    scene = toy_scene()
    plan = make_planner("fastrrt", seed=5).plan(scene, TOY_START)
    quiet = execution_env(scene, EnvConfig(action_mode="increment", execution_noise={"tracking_position_sd": 1e-6}))
    replay = execute_open_loop(quiet, TOY_START, plan, 1)
    assert replay.success and replay.n_steps == plan.n_steps and replay.online_compute_s == 0.0
    assert np.allclose(replay.path[-1], plan.positions[-1], atol=1e-9)
    noisy = execution_env(scene, EnvConfig(action_mode="increment", execution_noise={"curvature_insertion_sd": 0.5}))
    a = execute_open_loop(noisy, TOY_START, plan, 3)
    b = execute_open_loop(noisy, TOY_START, plan, 3)
    assert a.row() == b.row() and not np.allclose(a.path[-1], plan.positions[-1])
    searches = []

    def search(pose, left):
        searches.append(left)
        return make_planner("fastrrt", seed=len(searches), max_insertion=left, validate=False).plan(scene, pose)

    replanner = Replanner(scene, plan.target, 0.5 * plan.target_radius, search, 0.01, 5.0)
    assert replanner.keeps(plan.pose(0), plan.rolls) == (
        float(np.linalg.norm(plan.positions[-1] - plan.target)) <= 0.5 * plan.target_radius)
    replanned = execute_replan(noisy, TOY_START, plan, 3, replanner, every=1)
    assert replanned.replans >= 1 and replanned.online_compute_s > 0.0
    assert replanned.target_error_mm <= a.target_error_mm + 1e-9 or replanned.success


def test_policy_actor_equals_predict_and_the_noisy_protocol_resumes(tmp_path):
    from needlesim.evaluation.executions import PolicyActor
    from needlesim.evaluation.noisy_protocol import NOISY_COLUMNS, NoisyConfig, run_noisy_protocol, write_noisy_report
    from needlesim.evaluation.problems import Problem
    from needlesim.models import load_model, policy_dir, policy_env_spec

    folder = policy_dir("ppo")
    model = load_model(folder / "model.zip", algo=policy_env_spec(folder)["algo"], device="cpu")
    actor = PolicyActor(model)
    rng = np.random.default_rng(0)
    for observation in rng.uniform(-1.0, 1.0, (20,) + model.observation_space.shape).astype(np.float32):
        assert np.array_equal(actor(observation), model.predict(observation, deterministic=True)[0])
    scene = toy_scene()
    problem = Problem("toy", "toy.npz", 0, tuple(TOY_START.tolist()))
    config = NoisyConfig(executions=2, policies=(("ppo", "ppo"),))
    frame = run_noisy_protocol([problem], tmp_path, config, load=lambda path: scene)
    assert list(frame.columns) == list(NOISY_COLUMNS)
    assert sorted(frame.groupby(["planner", "mode"]).size().items()) == [
        (("fastrrt", "open-loop"), 2), (("fastrrt", "replan"), 2), (("ppo", "closed-loop"), 2)]
    assert frame.groupby("execution")["noise_seed"].nunique().eq(1).all()  # every mode shares the noise
    again = run_noisy_protocol([problem], tmp_path, NoisyConfig(executions=2, policies=(("ppo", "ppo"), ("ppo2", "ppo"))),
                               load=lambda path: scene)
    assert len(again) == len(frame) + 2 and set(again["planner"]) == {"fastrrt", "ppo", "ppo2"}
    ppo, ppo2 = (again[again["planner"] == name].reset_index(drop=True) for name in ("ppo", "ppo2"))
    assert ppo["target_error_mm"].tolist() == ppo2["target_error_mm"].tolist()  # seeded: the same model, the same run
    written = write_noisy_report(again, tmp_path)
    assert "Wilson" in written["noisy_report_md"].read_text() and written["noisy_boxplots_png"].is_file()
    with pytest.raises(ValueError, match="needs execution noise"):
        NoisyConfig(execution_noise="none")
