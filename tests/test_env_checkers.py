"""Both env checkers, vector environments, rendering and hindsight relabelling."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import needlesim  # noqa: F401  (registers the environment id)
from needlesim.env import EnvConfig, GoalNeedleSteeringEnv, NeedleSteeringEnv
from needlesim.synthetic import toy_scene


@pytest.fixture(scope="module")
def toy_path(tmp_path_factory):
    return str(toy_scene(seed=1).save(tmp_path_factory.mktemp("scenes") / "toy.npz"))


@pytest.mark.parametrize("observation", ["paper", "goal", "clearance", "full"])
@pytest.mark.parametrize("action_mode", ["absolute", "increment"])
def test_gymnasium_and_sb3_checkers_pass(toy_path, observation, action_mode):
    config = EnvConfig(observation=observation, action_mode=action_mode, render_width=32, render_height=24)
    gymnasium_check_env(NeedleSteeringEnv(toy_path, config), skip_render_check=True)
    sb3_check_env(NeedleSteeringEnv(toy_path, config), warn=True)


def test_gymnasium_checker_through_make_with_render(toy_path):
    env = gym.make(
        "needlesim/NeedleSteering-v0", scenes=toy_path,
        config=EnvConfig(render_width=32, render_height=24), render_mode="rgb_array",
    )
    gymnasium_check_env(env.unwrapped)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.shape == (24, 32, 3) and frame.dtype == np.uint8
    env.close()


def test_goal_env_passes_sb3_checker_and_relabels_vectorised(toy_path):
    env = GoalNeedleSteeringEnv(toy_path)
    sb3_check_env(env)
    gymnasium_check_env(GoalNeedleSteeringEnv(toy_path), skip_render_check=True)
    obs, _ = env.reset(seed=0)
    infos, achieved = [], []
    for _ in range(5):
        obs, reward, terminated, _, info = env.step(np.array([0.0], np.float32))
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert reward == pytest.approx(sum(info["reward_terms"].values()), abs=1e-9)
        infos.append(info)
        achieved.append(obs["achieved_goal"])
        if terminated:
            break
    achieved = np.array(achieved)
    # Relabelled with the achieved goal itself: every step reaches its goal (the target term
    # pays) and moves closer to it; obstacle and tumor terms come from the stored events.
    relabelled = env.compute_reward(achieved, achieved, np.array(infos, dtype=object))
    tumor = np.array([i["reward_terms"]["tumor"] for i in infos])
    assert relabelled.shape == (len(infos),)
    assert np.allclose(relabelled, 10000.0 + 1.0 + tumor)


def test_her_replay_buffer_trains(toy_path):
    from stable_baselines3 import SAC, HerReplayBuffer

    env = GoalNeedleSteeringEnv(toy_path, EnvConfig(observation="goal"))
    model = SAC(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 2, "copy_info_dict": True}, learning_starts=40, batch_size=16,
        policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu",
    )
    model.learn(60)
    assert model.replay_buffer.size() > 0
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.compute_reward(np.zeros((2, 3)), np.zeros((2, 3)), np.array([{}, {}]))


def _make(path: str) -> NeedleSteeringEnv:
    return NeedleSteeringEnv(path, EnvConfig(observation="goal"))


@pytest.mark.parametrize("vector", ["sync", "async"])
def test_gymnasium_vector_envs(toy_path, vector):
    fns = [functools.partial(_make, toy_path) for _ in range(2)]
    envs = gym.vector.SyncVectorEnv(fns) if vector == "sync" else gym.vector.AsyncVectorEnv(fns)
    try:
        obs, info = envs.reset(seed=[1, 2])
        assert obs.shape == (2, 11)
        assert not np.array_equal(obs[0], obs[1])
        for _ in range(40):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert obs.shape == (2, 11) and reward.shape == (2,)
        assert "reward_terms" in info
    finally:
        envs.close()


def test_sb3_vector_envs_match(toy_path):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [functools.partial(_make, toy_path) for _ in range(2)]
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 2, 1)).astype(np.float32)
    traces = []
    for cls in (DummyVecEnv, SubprocVecEnv):
        venv = cls(fns)
        try:
            venv.seed(11)
            trace = [venv.reset()]
            for action in actions:
                obs, reward, done, infos = venv.step(action)
                trace += [obs, reward]
            traces.append(trace)
        finally:
            venv.close()
    assert all(np.array_equal(a, b) for a, b in zip(*traces))
