"""Policy-guided search (``<algo>-search``) on the corridor scenes: proposals, branching,
the sampling fallback, the critic and the refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from needlesim.distance import path_clearance
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.planners import PLANNER_NAMES, make_planner
from needlesim.planners.base import SEARCH_POLICY_PLANNERS
from needlesim.planners.search import SearchConfig
from needlesim.synthetic import box_labels
from needlesim.validation import validate_plan

from corridor_scenes import SHAPE, START, blocked_scene  # noqa: F401 (blocked_scene: a fixture)
from corridor_scenes import corridor_scene

STARTS = [START, START + [3.0, 0.0, 0.0], START + [0.0, -4.0, 0.0], START + [5.0, 5.0, 0.0]]


def _save(model, folder: Path, algo: str, config: EnvConfig) -> Path:
    folder.mkdir()
    model.save(folder / "model.zip")
    document = {"algo": algo, "env_config": config.to_dict(), "hyperparameters": {"her": False}}
    (folder / "config.yaml").write_text(yaml.safe_dump(document))
    return folder / "model.zip"


@pytest.fixture(scope="module")
def random_sac(tmp_path_factory: pytest.TempPathFactory, blocked_scene) -> Path:  # noqa: F811
    """An untrained SAC (random weights): a useless policy with a critic."""
    from stable_baselines3 import SAC

    config = EnvConfig()
    env = NeedleSteeringEnv(scenes=[blocked_scene], config=config)
    model = SAC("MlpPolicy", env, buffer_size=100, seed=3, device="cpu", policy_kwargs={"net_arch": [32, 32]})
    return _save(model, tmp_path_factory.mktemp("models") / "sac", "sac", config)


@pytest.fixture(scope="module")
def random_ppo(tmp_path_factory: pytest.TempPathFactory, blocked_scene) -> Path:  # noqa: F811
    """An untrained PPO: the state-value critic."""
    from stable_baselines3 import PPO

    config = EnvConfig()
    env = NeedleSteeringEnv(scenes=[blocked_scene], config=config)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    return _save(model, tmp_path_factory.mktemp("models") / "ppo", "ppo", config)


def test_search_planners_are_registered() -> None:
    assert set(SEARCH_POLICY_PLANNERS) == {"sac-search", "ppo-search", "ddpg-search"}
    assert set(SEARCH_POLICY_PLANNERS) <= set(PLANNER_NAMES)


@pytest.mark.parametrize("limit", [0, 0.0, -1.0, math.nan, math.inf])
def test_bad_time_limits_are_refused(limit: float) -> None:
    with pytest.raises(ValueError, match="time_limit must be a finite number of seconds > 0"):
        SearchConfig(time_limit=limit)
    with pytest.raises(ValueError, match="time_limit"):
        make_planner("sac-search", time_limit=limit)


def test_bad_options_are_refused() -> None:
    with pytest.raises(ValueError, match="fallback must be one of"):
        SearchConfig(fallback="sometimes")
    with pytest.raises(ValueError, match="branch_dives"):
        SearchConfig(branch_rolls=2, branch_dives=3)


def test_solves_what_the_deterministic_policy_fails(blocked_scene, random_sac: Path) -> None:  # noqa: F811
    policy = make_planner("sac", model_path=random_sac).plan_many(blocked_scene, [START])[0]
    assert not policy.reached_target
    plan = make_planner("sac-search", model_path=random_sac, time_limit=20.0, seed=0).plan(blocked_scene, START)
    assert plan.reached_target and validate_plan(blocked_scene, plan).valid
    assert plan.info["min_clearance_mm"] == path_clearance(blocked_scene, plan.dense_points()).min_distance
    assert 0 < plan.info["first_solution_time"] <= plan.computation_time <= 20.0


def test_falls_back_to_sampling_when_the_policy_is_useless(blocked_scene, random_sac: Path) -> None:  # noqa: F811
    """One proposal and one branch of the random actor: exhausted at once, fastrrt continues
    from their tree; without the fallback the same search fails, and says so."""
    lean = {"model_path": random_sac, "samples": 1, "max_rounds": 1, "branch_nodes": 1, "branch_rolls": 1,
            "branch_dives": 1, "seed": 0}
    plan = make_planner("sac-search", time_limit=20.0, **lean).plan(blocked_scene, START)
    assert plan.reached_target and validate_plan(blocked_scene, plan).valid
    assert plan.info["fallback_used"] and plan.info["reached_leaves"] == 0 and plan.info["rounds"] == 1
    assert plan.info["min_clearance_mm"] == path_clearance(blocked_scene, plan.dense_points()).min_distance
    assert "min_clearance_mm" not in plan.info["fallback_search"]  # the grid estimate is no claim
    seeded = make_planner("sac-search", time_limit=20.0, fallback_tree=True, **lean).plan(blocked_scene, START)
    assert seeded.reached_target and seeded.info["fallback_used"] and validate_plan(blocked_scene, seeded).valid
    failed = make_planner("sac-search", fallback="none", **lean).plan(blocked_scene, START)
    assert not failed.reached_target and not failed.info["fallback_used"] and "min_clearance_mm" not in failed.info


def test_never_worse_than_the_policy_alone(blocked_scene, random_sac: Path) -> None:  # noqa: F811
    """Same seed, samples and temperature: the search's proposals are the sampled planner's
    rollouts, so every start either solves is solved by the search too (without any fallback)."""
    scene = corridor_scene(box_labels(SHAPE, (0, 0, 0), (4, 4, 4), 2))  # a far vessel corner
    for current in (scene, blocked_scene):
        options = {"model_path": random_sac, "seed": 5, "samples": 8, "temperature": 3.0}
        sampled = make_planner("sac-sampled", **options).plan_many(current, STARTS)
        deterministic = make_planner("sac", model_path=random_sac).plan_many(current, STARTS)
        searched = make_planner("sac-search", fallback="none", max_rounds=3, **options).plan_many(current, STARTS)
        for alone, drawn, plan in zip(deterministic, sampled, searched):
            assert plan.reached_target >= max(alone.reached_target, drawn.reached_target)
            if plan.reached_target:
                assert validate_plan(current, plan).valid


def test_batched_problems_equal_one_at_a_time(blocked_scene, random_ppo: Path) -> None:  # noqa: F811
    """PPO's value critic; several problems in one batched call; validated plans only."""
    planner = make_planner("ppo-search", model_path=random_ppo, time_limit=20.0, seed=1, fallback="each")
    plans = planner.plan_problems([(blocked_scene, STARTS[:2], None), (blocked_scene, [STARTS[3]], None)])
    assert [len(group) for group in plans] == [2, 1]
    for plan in (p for group in plans for p in group):
        assert plan.planner == "ppo-search" and plan.info["batch_size"] == 3
        assert plan.reached_target == validate_plan(blocked_scene, plan).valid
        assert plan.reached_target  # the fallback completes every problem in time


def test_group_fallback_runs_only_for_a_group_without_a_solution(blocked_scene, random_sac: Path) -> None:  # noqa: F811
    scene = corridor_scene(box_labels(SHAPE, (0, 0, 0), (4, 4, 4), 2))  # a far vessel corner
    planner = make_planner("sac-search", model_path=random_sac, fallback="group", time_limit=20.0, seed=0)
    plans = planner.plan_many(scene, STARTS)
    assert any(p.reached_target for p in plans)
    assert not any(p.info["fallback_used"] for p in plans if not p.reached_target)


def test_critic_matches_torch(random_sac: Path, random_ppo: Path) -> None:
    import torch

    from needlesim.models import load_model
    from needlesim.planners.critic import NumpyCritic
    from needlesim.planners.rollout import NumpyActor

    rng = np.random.default_rng(0)
    for path, algo in ((random_sac, "sac"), (random_ppo, "ppo")):
        model = load_model(path, algo=algo, device="cpu")
        actor = NumpyActor(model)
        critic = NumpyCritic(model, actor)
        observations = rng.uniform(-1, 1, size=(5, model.observation_space.shape[0])).astype(np.float32)
        with torch.no_grad():
            obs = torch.as_tensor(observations)
            if algo == "sac":
                actions = rng.uniform(-1, 1, size=(5, 1)).astype(np.float32)
                expected = torch.min(*model.policy.critic(obs, torch.as_tensor(actions))).numpy()[:, 0]
                np.testing.assert_allclose(critic.q(observations, actions), expected, rtol=1e-4, atol=1e-5)
                assert critic.has_q
            else:
                expected = model.policy.predict_values(obs).numpy()[:, 0]
                np.testing.assert_allclose(critic.value(observations), expected, rtol=1e-4, atol=1e-5)
                assert not critic.has_q
                with pytest.raises(ValueError, match="no Q"):
                    critic.q(observations, np.zeros((5, 1)))


@pytest.mark.parametrize("fallback_time", ["own", "shared"])
def test_fallback_gets_its_own_time_limit(blocked_scene, random_sac: Path, monkeypatch: pytest.MonkeyPatch,  # noqa: F811
                                          fallback_time: str) -> None:
    """``fallback_time="own"``: fastrrt gets the whole ``time_limit`` after the policy phase (so
    load that slows the policy phase cannot starve it); ``"shared"``: what the phase left."""
    from needlesim.planners import search

    budgets: list[tuple[float, float]] = []
    original = search._BatchSearch._sampling_search

    def spy(self, job: int, seconds: float):
        budgets.append((seconds, float(self.spent[job])))
        return original(self, job, seconds)

    monkeypatch.setattr(search._BatchSearch, "_sampling_search", spy)
    lean = {"model_path": random_sac, "samples": 1, "max_rounds": 1, "branch_nodes": 1, "branch_rolls": 1,
            "branch_dives": 1, "seed": 0}
    plan = make_planner("sac-search", time_limit=5.0, fallback_time=fallback_time, **lean).plan(blocked_scene, START)
    assert plan.reached_target and plan.info["fallback_used"]
    (seconds, spent), = budgets
    assert spent > 0
    assert seconds == (5.0 if fallback_time == "own" else pytest.approx(5.0 - spent))
    with pytest.raises(ValueError, match="fallback_time must be one of"):
        SearchConfig(fallback_time="half")
