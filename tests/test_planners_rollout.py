"""The fast batched policy rollout: numpy actors, plan_many == plan, validation is final."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.planners import make_planner
from needlesim.planners import policy as policy_module
from needlesim.planners.rollout import NumpyActor
from needlesim.scene import Scene
from needlesim.synthetic import box_labels

TARGET = np.array([30.0, 30.0, 20.0])
STARTS = [np.array([30.0, 31.0, 60.0]), np.array([26.0, 33.0, 70.0]), np.array([35.0, 28.0, 65.0])]


@pytest.fixture(scope="module")
def scene() -> Scene:
    labels = box_labels((60, 60, 100), (22, 22, 40), (38, 38, 44), 2)  # a vessel slab over the target
    return Scene.from_labels(labels, None, landmarks={"target": TARGET})


def _save(model, config: EnvConfig, folder: Path, algo: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.zip")
    document = {"algo": algo, "env_config": config.to_dict(), "hyperparameters": {"her": False}}
    (folder / "config.yaml").write_text(yaml.safe_dump(document))
    return folder / "model.zip"


@pytest.fixture(scope="module")
def ppo_model(tmp_path_factory: pytest.TempPathFactory, scene: Scene) -> Path:
    from stable_baselines3 import PPO

    from needlesim.networks import PaperActorCriticPolicy

    config = EnvConfig(observation="sensing", action_mode="increment")
    env = NeedleSteeringEnv(scenes=[scene], config=config)
    model = PPO(PaperActorCriticPolicy, env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [32, 32], "vf": [32, 32]}})
    model.learn(64)
    return _save(model, config, tmp_path_factory.mktemp("models") / "ppo", "ppo")


@pytest.mark.parametrize("algo", ["sac", "ddpg", "ppo"])
def test_numpy_actor_matches_predict(algo, scene: Scene) -> None:
    from stable_baselines3 import DDPG, PPO, SAC

    env = NeedleSteeringEnv(scenes=[scene], config=EnvConfig(observation="full"))
    cls = {"sac": SAC, "ddpg": DDPG, "ppo": PPO}[algo]
    model = cls("MlpPolicy", env, seed=1, device="cpu", policy_kwargs={"net_arch": [32, 16]})
    obs = np.random.default_rng(0).uniform(-1, 1, (50, env.observation_space.shape[0])).astype(np.float32)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(NumpyActor(model)(obs), expected, atol=2e-6)


def test_plan_many_equals_one_plan_at_a_time(scene: Scene, ppo_model: Path) -> None:
    # oracle off: these toy starts would be screened out before any rollout (tested below)
    planner = make_planner("ppo", model_path=ppo_model, oracle=False)
    many = planner.plan_many(scene, STARTS + [np.array([-5.0, 0.0, 0.0])])
    for start, plan in zip(STARTS, many):
        single = planner.plan(scene, start)
        assert plan.status == single.status and plan.reached_target == single.reached_target
        np.testing.assert_allclose(plan.poses, single.poses, atol=1e-6)
        np.testing.assert_allclose(plan.rolls, single.rolls, atol=1e-5)
        assert plan.info["validation"]["valid"] == single.info["validation"]["valid"]
        assert plan.info["batch_size"] == 3 and plan.computation_time > 0
    assert many[-1].status == "no_plan"  # a start outside the volume


def test_plan_problems_batches_scenes(scene: Scene, ppo_model: Path) -> None:
    other = Scene.from_labels(box_labels((60, 60, 100), (0, 0, 0), (4, 4, 4), 2), None,
                              landmarks={"target": TARGET})
    planner = make_planner("ppo", model_path=ppo_model, oracle=False)
    both = planner.plan_problems([(scene, STARTS[:2], None), (other, STARTS[2:], None)])
    assert [len(plans) for plans in both] == [2, 1]
    assert both[0][0].info["batch_size"] == 3
    np.testing.assert_allclose(both[1][0].poses, planner.plan(other, STARTS[2]).poses, atol=1e-6)


def test_a_plan_the_validator_rejects_is_never_a_success(scene: Scene, ppo_model: Path, monkeypatch) -> None:
    """The rollout claims every needle reached the target: the straight drop through the
    vessel slab collides, and the exact validator must say so."""
    real = policy_module.rollout
    claimed = []

    def overconfident(*args, **kwargs):
        records, elapsed = real(*args, **kwargs)
        for record in records:
            record["termination"] = 1  # "reached"
        claimed.append(len(records))
        return records, elapsed

    monkeypatch.setattr(policy_module, "rollout", overconfident)  # the name the planner calls
    for name, options in (("ppo", {}), ("ppo-sampled", {"samples": 4})):
        plans = make_planner(name, model_path=ppo_model, oracle=False, **options).plan_many(scene, STARTS)
        assert all(not plan.reached_target for plan in plans)
        assert all(plan.status != "reached" and not plan.info["validation"]["valid"] for plan in plans)
    assert claimed == [3, 3 * 4]  # the patched rollout ran: every needle claimed success


def test_space_mismatch_names_the_difference(scene: Scene, ppo_model: Path, tmp_path: Path) -> None:
    document = yaml.safe_load((ppo_model.parent / "config.yaml").read_text())
    document["env_config"]["observation"] = "goal"
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(document))
    planner = make_planner("ppo", model_path=ppo_model, config_path=config)
    with pytest.raises(ValueError, match=r"observation space: model expects shape \(40,\)"):
        planner.plan_many(scene, STARTS)


def test_plan_many_screens_with_the_oracle_like_plan(scene: Scene, ppo_model: Path) -> None:
    planner = make_planner("ppo", model_path=ppo_model)
    many = planner.plan_many(scene, STARTS)
    for start, plan in zip(STARTS, many):
        single = planner.plan(scene, start)
        assert plan.status == single.status and plan.reached_target == single.reached_target


@pytest.mark.parametrize("algo", ["sac", "ppo", "ddpg"])
def test_numpy_actor_samples_the_policy(algo, scene: Scene) -> None:
    """sample() is the policy's own distribution: SAC tanh(mu + sigma eps) with SB3's
    mean and log std, PPO mu + sigma eps clipped, DDPG mu + noise_std eps clipped."""
    import torch
    from stable_baselines3 import DDPG, PPO, SAC

    env = NeedleSteeringEnv(scenes=[scene], config=EnvConfig(observation="goal"))
    cls = {"sac": SAC, "ddpg": DDPG, "ppo": PPO}[algo]
    model = cls("MlpPolicy", env, seed=2, device="cpu", policy_kwargs={"net_arch": [16]})
    obs = np.random.default_rng(1).uniform(-1, 1, (40, env.observation_space.shape[0])).astype(np.float32)
    eps = np.random.default_rng(7).standard_normal((40, 1))
    drawn = NumpyActor(model, noise_std=0.25).sample(obs, np.random.default_rng(7))
    with torch.no_grad():
        tensor = torch.as_tensor(obs)
        if algo == "sac":
            mean, log_std, _ = model.actor.get_action_dist_params(tensor)
            expected = np.tanh(mean.numpy() + np.exp(log_std.numpy()) * eps)
        elif algo == "ppo":
            distribution = model.policy.get_distribution(tensor).distribution
            expected = np.clip(distribution.mean.numpy() + distribution.stddev.numpy() * eps, -1, 1)
        else:
            expected = np.clip(model.actor(tensor).numpy() + 0.25 * eps, -1, 1)
    np.testing.assert_allclose(drawn, expected, atol=2e-5)
    assert not np.allclose(drawn, NumpyActor(model)(obs))  # a draw, not the mode
    if algo == "ppo":  # temperature scales the std (away from the clip)
        hot = NumpyActor(model, temperature=3.0).sample(obs, np.random.default_rng(7))
        with torch.no_grad():
            distribution = model.policy.get_distribution(torch.as_tensor(obs)).distribution
            expected = np.clip(distribution.mean.numpy() + 3.0 * distribution.stddev.numpy() * eps, -1, 1)
        np.testing.assert_allclose(hot, expected, atol=2e-5)


def test_sampled_planner_keeps_every_deterministic_success(scene: Scene, ppo_model: Path) -> None:
    """The deterministic rollout is always candidate 0, so sampling can only add successes;
    each returned plan is validated, and reruns with the same seed are identical."""
    open_scene = Scene.from_labels(box_labels((60, 60, 100), (0, 0, 0), (4, 4, 4), 2), None,
                                   landmarks={"target": TARGET})  # a vessel in a far corner
    starts = [np.array([30.0, 30.0, z]) + offset for z in (45.0, 55.0, 65.0, 75.0)
              for offset in (np.zeros(3), np.array([2.0, -1.0, 0.0]))]
    single = make_planner("ppo", model_path=ppo_model, oracle=False).plan_many(open_scene, starts)
    sampled = make_planner("ppo-sampled", model_path=ppo_model, oracle=False, samples=16, seed=3)
    first = sampled.plan_many(open_scene, starts)
    again = sampled.plan_many(open_scene, starts)
    for one, many, repeat in zip(single, first, again):
        assert many.reached_target >= one.reached_target
        assert many.info["samples"] == 16 and "validation" in many.info
        assert many.reached_target == many.info["validation"]["valid"]
        np.testing.assert_array_equal(many.poses, repeat.poses)
        assert many.planner == "ppo-sampled"
    # the untrained policy drifts off by its arc; its own noise finds the target more often
    assert sum(p.reached_target for p in first) > sum(p.reached_target for p in single)


def test_sampled_planner_bad_settings(ppo_model: Path) -> None:
    with pytest.raises(ValueError, match="samples must be an int >= 1"):
        make_planner("ppo", model_path=ppo_model, samples=0)
    with pytest.raises(ValueError, match="keep deterministic=True"):
        make_planner("ppo", model_path=ppo_model, samples=4, deterministic=False)
    with pytest.raises(ValueError, match="noise_std"):
        make_planner("ddpg-sampled", model_path=ppo_model, noise_std=-1.0)
    with pytest.raises(ValueError, match="temperature must be a finite number > 0"):
        make_planner("sac-sampled", model_path=ppo_model, temperature=0.0)
    assert make_planner("ppo-sampled", model_path=ppo_model).config.samples == 32
