"""A trained SB3 policy as a planner: rollout, validation, space checks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.kinematics import Pose
from needlesim.planners import make_planner
from needlesim.planners.policy import default_model_path
from needlesim.scene import Scene
from needlesim.synthetic import box_labels
from needlesim.validation import validate_plan

TARGET = np.array([30.0, 30.0, 20.0])
START = np.array([30.0, 31.0, 60.0])


@pytest.fixture(scope="module")
def scene() -> Scene:
    labels = box_labels((60, 60, 100), (0, 0, 0), (4, 4, 4), 2)
    return Scene.from_labels(labels, None, landmarks={"target": TARGET})


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory, scene: Scene) -> Path:
    """A PPO model trained for 64 steps (it need not be good) and its run config."""
    from stable_baselines3 import PPO

    config = EnvConfig()
    env = NeedleSteeringEnv(scenes=[scene], config=config)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    folder = tmp_path_factory.mktemp("models") / "ppo"
    folder.mkdir()
    model.save(folder / "model.zip")
    document = {"algo": "ppo", "env_config": config.to_dict(), "hyperparameters": {"her": False}}
    (folder / "config.yaml").write_text(yaml.safe_dump(document))
    return folder


def test_rollout_is_validated_and_timed(scene: Scene, model_dir: Path) -> None:
    planner = make_planner("ppo", model_path=model_dir / "model.zip")
    plan = planner.plan(scene, START)
    assert plan.planner == "ppo" and plan.n_steps >= 1 and plan.computation_time > 0
    result = validate_plan(scene, plan)
    assert plan.reached_target == result.valid
    assert plan.info["validation"]["valid"] == result.valid
    assert plan.status == ("reached" if result.valid else plan.status)
    assert plan.info["deterministic"] and plan.info["model_path"].endswith("model.zip")
    again = planner.plan(scene, START)  # deterministic: the same rollout
    np.testing.assert_array_equal(plan.poses, again.poses)


def test_torch_threads_are_restored(scene: Scene, model_dir: Path) -> None:
    import torch

    before = torch.get_num_threads()
    make_planner("ppo", model_path=model_dir / "model.zip", torch_threads=1).plan(scene, START)
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="torch_threads"):
        make_planner("ppo", model_path=model_dir / "model.zip", torch_threads=0)


def test_space_mismatch_names_the_difference(scene: Scene, model_dir: Path, tmp_path: Path) -> None:
    document = yaml.safe_load((model_dir / "config.yaml").read_text())
    document["env_config"]["observation"] = "goal"
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(document))
    planner = make_planner("ppo", model_path=model_dir / "model.zip", config_path=config)
    with pytest.raises(ValueError, match="observation space: model expects shape"):
        planner.plan(scene, START)


def test_missing_model_and_wrong_config(tmp_path: Path, model_dir: Path) -> None:
    with pytest.raises(FileNotFoundError, match="python -m training.sac"):
        make_planner("sac", model_path=tmp_path / "nothing.zip")
    other = tmp_path / "config.yaml"
    other.write_text(yaml.safe_dump({"algo": "sac", "env_config": EnvConfig().to_dict()}))
    with pytest.raises(ValueError, match="is for 'sac', not 'ppo'"):
        make_planner("ppo", model_path=model_dir / "model.zip", config_path=other)
    assert default_model_path("ddpg").parts[-3:] == ("models", "ddpg", "model.zip")


def test_starts_the_policy_cannot_take(scene: Scene, model_dir: Path) -> None:
    planner = make_planner("ppo", model_path=model_dir / "model.zip")
    tilted = Pose(START, (math.cos(0.5 * math.radians(170.0)), 0.0, 0.0, math.sin(0.5 * math.radians(170.0))))
    plan = planner.plan(scene, tilted)  # a tilted start is taken (10 deg from inferior), not refused
    np.testing.assert_allclose(plan.poses[0, 3:], tilted.quaternion)
    assert planner.plan(scene, (-5.0, 0.0, 0.0)).status == "no_plan"
    sideways = planner.plan(scene, START, np.array([30.0, 55.0, 55.0]))
    assert sideways.status == "no_plan" and "turning torus" in sideways.info["reason"]


def test_another_target_is_rolled_out_toward_it(scene: Scene, model_dir: Path) -> None:
    planner = make_planner("ppo", model_path=model_dir / "model.zip")
    target = np.array([31.0, 30.0, 25.0])
    plan = planner.plan(scene, START, target)
    np.testing.assert_array_equal(plan.target, target)
    assert "target" in scene.landmarks and np.array_equal(scene.landmarks["target"], TARGET)


def test_her_model_rolls_out_in_the_goal_environment(scene: Scene, tmp_path: Path) -> None:
    from stable_baselines3 import SAC, HerReplayBuffer

    from needlesim.env import GoalNeedleSteeringEnv

    config = EnvConfig(observation="goal")
    env = GoalNeedleSteeringEnv(scenes=[scene], config=config)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs={"copy_info_dict": True}, learning_starts=64, buffer_size=500,
                seed=0, device="cpu", policy_kwargs={"net_arch": [16, 16]})
    model.learn(80)
    folder = tmp_path / "sac"
    folder.mkdir()
    model.save(folder / "model.zip")
    document = {"algo": "sac", "env_config": config.to_dict(), "hyperparameters": {"her": True}}
    (folder / "config.yaml").write_text(yaml.safe_dump(document))
    plan = make_planner("sac", model_path=folder / "model.zip").plan(scene, START)
    assert plan.info["her"] and plan.info["observation"] == "goal" and plan.n_steps >= 1
    assert plan.reached_target == validate_plan(scene, plan).valid
