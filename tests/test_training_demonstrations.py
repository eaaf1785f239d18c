"""Planner demonstrations (needlesim.training.demonstrations): replayed in the env's spaces with the
env's reward, cloned into the actor, seeded into the replay buffer, and the trainer's route."""

from __future__ import annotations

import json
import math
import types
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from needlesim.synthetic import toy_scene
from needlesim.training import sac
from needlesim.training.config import ConfigError, load_config
from needlesim.training.demonstrations import (
    DemoConfig,
    DemoReplayBuffer,
    Demonstrations,
    behaviour_clone,
    generate_demonstrations,
    plan_actions,
    seed_replay_buffer,
    warm_up_critic,
)
from needlesim.training.envs import make_env, make_vec_env

DEMO = DemoConfig(starts_per_scene=6, time_limit=1.0, seed=0)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread, as the trainer runs (several threads on a loaded machine are ~100x slower)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demo_scenes") / "toy.npz"
    toy_scene(seed=0).save(path)
    return path


@pytest.fixture(scope="module")
def config():
    return load_config("sac", overrides=["n_timesteps=200", "n_envs=2", "policy_kwargs.net_arch=[32,32]",
                                         "learning_starts=0"])


@pytest.fixture(scope="module")
def demos(config, scene_file: Path) -> Demonstrations:
    env = make_env(config, [scene_file])
    return generate_demonstrations(env, DEMO)


def test_plan_actions_wrap_rolls_into_the_action_box() -> None:
    # a flip of the bending plane (roll +-pi) is always +1, never -1
    plan = types.SimpleNamespace(rolls=np.array([0.5 * math.pi, 1.5 * math.pi, -math.pi, math.pi,
                                                 np.nextafter(math.pi, 4.0)]),
                                 actions=np.array([0.25 * math.pi, -2.5 * math.pi, 0.0, 3 * math.pi, 0.0]))
    np.testing.assert_allclose(plan_actions(plan, math.pi, "increment")[:, 0], [0.5, -0.5, 1.0, 1.0, 1.0], atol=1e-7)
    np.testing.assert_allclose(plan_actions(plan, math.pi, "absolute")[:, 0], [0.25, -0.5, 0.0, 1.0, 0.0], atol=1e-7)


def test_demonstrations_are_env_transitions_that_reach_the_target(demos: Demonstrations, config,
                                                                  scene_file: Path) -> None:
    info = demos.info
    assert info["problems"] == 6 and info["replayed"] >= 3 and info["replay_mismatch"] == 0
    env = make_env(config, [scene_file])
    assert all(env.observation_space.contains(o) for o in demos.observations)
    assert all(env.action_space.contains(a) for a in demos.actions)
    # every episode ends in exactly one terminal transition, paid the paper's target reward
    ends = np.nonzero(demos.dones)[0]
    assert len(ends) == info["replayed"]
    assert np.all(demos.rewards[ends] >= env.config.reward.target)
    # next_obs of step t is obs of step t + 1 inside an episode
    inner = np.nonzero(~demos.dones[:-1])[0]
    np.testing.assert_array_equal(demos.next_observations[inner], demos.observations[inner + 1])
    # replaying the first episode's actions in a fresh env gives the same rewards
    first = demos.episodes == 0
    env.reset(options={"scene": 0, "start": _start_of(env, demos)})
    rewards = [env.step(a)[1] for a in demos.actions[first]]
    np.testing.assert_allclose(rewards, demos.rewards[first], rtol=1e-6)


def _start_of(env, demos: Demonstrations) -> np.ndarray:
    """The start point of demonstration 0 (re-drawn with the generator's seed)."""
    return np.asarray(env.sample_starts(0, np.random.default_rng(DEMO.seed), DEMO.starts_per_scene))[0]


def test_save_and_load_round_trip(demos: Demonstrations, tmp_path: Path) -> None:
    back = Demonstrations.load(demos.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(back.actions, demos.actions)
    np.testing.assert_array_equal(back.dones, demos.dones)
    assert back.info == dict(demos.info)


def test_behaviour_cloning_fits_the_actor_and_the_buffer_is_seeded(demos: Demonstrations, config,
                                                                   scene_file: Path) -> None:
    from needlesim.training.core import build_model

    model = build_model(config, make_vec_env(config, [scene_file], seed=0), seed=0, device="cpu")
    before = np.abs(model.predict(demos.observations, deterministic=True)[0] - demos.actions).mean()
    losses = behaviour_clone(model, demos, steps=300, batch_size=64, learning_rate=3e-3)
    after = np.abs(model.predict(demos.observations, deterministic=True)[0] - demos.actions).mean()
    assert np.mean(losses[-20:]) < losses[0] and after < 0.6 * before
    added = seed_replay_buffer(model, demos)
    assert added == len(demos) - len(demos) % 2 and model.replay_buffer.size() == added // 2
    np.testing.assert_array_equal(model.replay_buffer.actions[0, 0], demos.actions[0])
    actor = [p.detach().clone() for p in model.actor.parameters()]
    critic_losses = warm_up_critic(model, steps=100)
    assert np.mean(critic_losses[-10:]) < critic_losses[0]  # the critic fits the demonstrations' returns
    assert all(torch.equal(a, b) for a, b in zip(actor, model.actor.parameters()))  # the actor is held fixed


def test_demo_replay_buffer_mixes_a_fixed_share_of_demonstrations(demos: Demonstrations, config,
                                                                  scene_file: Path) -> None:
    from needlesim.training.core import build_model

    mixed = load_config("sac", overrides=["n_envs=2", "policy_kwargs.net_arch=[32,32]",
                                          "demonstrations.demo_fraction=0.25"])
    model = build_model(mixed, make_vec_env(mixed, [scene_file], seed=0), seed=0, device="cpu")
    buffer = model.replay_buffer
    assert isinstance(buffer, DemoReplayBuffer) and seed_replay_buffer(model, demos) == len(demos)
    only = buffer.sample(64)  # the online part is empty: every row is a demonstration
    assert only.observations.shape == (64, demos.observations.shape[1]) and only.discounts is None
    marker = np.full_like(demos.observations[:2], 9.0)  # online rows no demonstration holds
    buffer.add(marker, marker, demos.actions[:2], demos.rewards[:2], np.zeros(2, dtype=np.float32), [{}, {}])
    batch = buffer.sample(64).observations.numpy()
    assert int((batch == 9.0).all(axis=1).sum()) == 48


def test_shipped_configs_by_name() -> None:
    demos = load_config("sac", "demos")
    assert demos.demonstrations["planner"] == "fastrrt" and demos.vector_env and demos.start_pool == 64
    assert load_config("sac", "paper").demonstrations == {} == load_config("sac").demonstrations
    assert load_config("ppo", "vector").vector_env
    with pytest.raises(ConfigError, match="names: paper, demos"):
        load_config("sac", "nosuch")


def test_config_refuses_bad_demonstration_keys() -> None:
    with pytest.raises(ConfigError, match="unknown keys"):
        load_config("sac", overrides=["demonstrations.planners=fastrrt"])
    with pytest.raises(ConfigError, match="planner must be one of"):
        load_config("sac", overrides=["demonstrations.planner=rrt"])
    with pytest.raises(ConfigError, match="demo_fraction must be in"):
        load_config("sac", overrides=["demonstrations.demo_fraction=1.0"])
    with pytest.raises(ConfigError, match="bc_steps must be an integer >= 0"):
        load_config("sac", overrides=["demonstrations.bc_steps=-1"])


def test_trainer_runs_the_demonstration_route(scene_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["--scenes", str(scene_file), "--eval-scenes", str(scene_file), "--eval-starts", "2",
            "--timesteps", "60", "--n-envs", "2", "--no-progress", "--video-episodes", "0", "--out", str(out),
            "--config", "paper",  # the Python envs: starts_per_scene fresh draws (the default's start pool has 64)
            "--set", "policy_kwargs.net_arch=[32,32]", "--set", "demonstrations.starts_per_scene=4",
            "--set", "demonstrations.bc_steps=50", "--set", "demonstrations.critic_steps=10"]
    assert sac.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    record = summary["demonstrations"]
    assert record["problems"] == 4 and record["buffer_seeded"] > 0 and record["critic_steps"] == 10
    assert (out / "demonstrations.npz").is_file()
    assert yaml.safe_load((out / "config.yaml").read_text())["hyperparameters"]["demonstrations"]["bc_steps"] == 50
