"""The training configs hold the paper's hyperparameters (FNPG-NH III-B1); bad options fail clearly."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from needlesim.training.config import CONFIG_DIR, ConfigError, apply_overrides, load_config, parse_override
from needlesim.networks import PaperActorCriticPolicy


def test_sac_config_is_the_papers() -> None:
    c = load_config("sac", "paper")  # sac.yaml; the default of python -m training.sac is sac_fast.yaml
    h = c.hyperparams
    assert c.policy == "MlpPolicy"
    assert c.policy_kwargs["net_arch"] == [256, 256]
    assert c.policy_kwargs["activation_fn"] == "relu"
    assert h["buffer_size"] == 1_000_000
    assert h["batch_size"] == 256
    assert h["learning_rate"] == pytest.approx(3e-4)
    assert h["gamma"] == pytest.approx(0.99)
    assert h["tau"] == pytest.approx(0.005)


def test_ddpg_config_is_the_papers() -> None:
    c = load_config("ddpg")
    h = c.hyperparams
    assert c.policy_kwargs["net_arch"] == [400, 300]
    assert c.policy_kwargs["activation_fn"] == "relu"
    assert h["buffer_size"] == 1_000_000
    assert h["learning_rate"] == pytest.approx(1e-3)
    assert h["batch_size"] == 100
    assert h["gamma"] == pytest.approx(0.99)
    assert h["tau"] == pytest.approx(0.005)
    assert c.noise_type == "ornstein-uhlenbeck"


def test_ppo_config_is_the_papers() -> None:
    c = load_config("ppo")
    h = c.hyperparams
    assert c.policy == "PaperMlpPolicy"
    assert c.policy_kwargs["net_arch"] == {"pi": [64, 64], "vf": [64, 64]}
    assert c.policy_kwargs["pi_activations"] == ["relu", "tanh"]
    assert c.policy_kwargs["vf_activations"] == ["relu", "linear"]
    assert h["batch_size"] == 64
    assert h["learning_rate"] == pytest.approx(3e-4)
    assert h["gamma"] == pytest.approx(0.99)
    assert h["gae_lambda"] == pytest.approx(0.95)
    assert h["clip_range"] == pytest.approx(0.2)


def test_sac_default_keeps_the_papers_networks_and_changes_only_run_settings() -> None:
    paper, default = load_config("sac", "paper"), load_config("sac")
    assert default == load_config("sac", CONFIG_DIR / "sac_fast.yaml")
    assert default.policy == paper.policy and default.policy_kwargs == paper.policy_kwargs
    for key in ("buffer_size", "batch_size", "gamma", "tau", "train_freq", "gradient_steps"):
        assert default.hyperparams[key] == paper.hyperparams[key]
    assert default.hyperparams["learning_rate"] == pytest.approx(1e-3)
    assert default.hyperparams["ent_coef"] == "auto_0.1" and "ent_coef" not in paper.hyperparams
    assert default.vector_env and default.start_pool == 64 and not paper.vector_env
    assert default.env_kwargs == paper.env_kwargs and default.n_envs == paper.n_envs


@pytest.mark.parametrize("algo", ["sac", "ppo", "ddpg"])
def test_run_settings_shared_by_the_three_configs(algo: str) -> None:
    c = load_config(algo)
    assert c.observation == "goal"
    assert c.env_kwargs["action_mode"] == "increment"
    # SAC's default starts on the tumor's side (paper future work (1)); PPO/DDPG keep the paper's region
    assert c.env_kwargs.get("start_side", "either") == ("tumor" if algo == "sac" else "either")
    assert c.normalize == {"norm_obs": False, "norm_reward": True}
    assert c.n_envs == 4 and c.n_timesteps > 0


def test_ppo_policy_has_per_layer_activations() -> None:
    from gymnasium import spaces
    import numpy as np

    obs = spaces.Box(-1, 1, (11,), np.float32)
    act = spaces.Box(-1, 1, (1,), np.float32)
    policy = PaperActorCriticPolicy(obs, act, lambda _: 3e-4, net_arch={"pi": [64, 64], "vf": [64, 64]},
                                    pi_activations=["relu", "tanh"], vf_activations=["relu", "linear"])
    pi = [type(m) for m in policy.mlp_extractor.policy_net]
    vf = [type(m) for m in policy.mlp_extractor.value_net]
    assert pi == [nn.Linear, nn.ReLU, nn.Linear, nn.Tanh]
    assert vf == [nn.Linear, nn.ReLU, nn.Linear, nn.Identity]
    assert policy.mlp_extractor.policy_net[0].out_features == 64
    actions, values, _ = policy(torch.zeros(3, 11))
    assert actions.shape == (3, 1) and values.shape == (3, 1)


def test_overrides_reach_nested_keys_and_read_yaml_values() -> None:
    assert parse_override("learning_rate=3e-4") == (["learning_rate"], pytest.approx(3e-4))
    assert parse_override("policy_kwargs.net_arch=[32, 32]") == (["policy_kwargs", "net_arch"], [32, 32])
    out = apply_overrides({"policy_kwargs": {"net_arch": [1]}}, ["policy_kwargs.net_arch=[8,8]", "gamma=0.9"])
    assert out == {"policy_kwargs": {"net_arch": [8, 8]}, "gamma": 0.9}
    c = load_config("sac", overrides=["learning_starts=10", "policy_kwargs.net_arch=[32,32]"])
    assert c.hyperparams["learning_starts"] == 10 and c.policy_kwargs["net_arch"] == [32, 32]


@pytest.mark.parametrize(
    ("algo", "override", "message"),
    [
        ("sac", "not_an_option=1", "unknown option 'not_an_option' for SAC"),
        ("ppo", "buffer_size=10", "unknown option 'buffer_size' for PPO"),
        ("sac", "seed=3", "use --seed"),
        ("sac", "n_timesteps=-5", "n_timesteps (--timesteps) must be a positive integer"),
        ("ppo", "her=true", "needs an off-policy algorithm"),
        ("sac", "gamma=1.5", "option 'gamma'"),
        ("sac", "policy_kwargs.activation_fn=swish", "unknown activation 'swish'"),
        ("sac", "noise_type=pink", "noise_type"),
        ("sac", "no_equals_sign", "expected key=value"),
        ("sac", "normalize={norm_obs: true}", "norm_obs is not supported"),
        ("sac", "normalize=true", "true means observations and rewards (RL Zoo"),
        ("sac", "policy_kwargs=dict(net_arch=[8], activation_fn=nn.Swish)", "unknown activation 'nn.Swish'"),
        ("sac", "policy_kwargs=dict(net_arch=__import__('os'))", "is not a literal"),
    ],
)
def test_bad_options_are_named(algo: str, override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_config(algo, overrides=[override])


def test_zoo_string_forms_read_as_plain_values() -> None:
    from needlesim.training.config import from_zoo

    out = from_zoo({"policy_kwargs": "dict(net_arch=[64, 64], activation_fn=th.nn.Tanh)",
                    "normalize": "{'norm_obs': False, 'norm_reward': True}",
                    "policy": "needlesim.networks.PaperMlpPolicy"})
    assert out == {"policy_kwargs": {"net_arch": [64, 64], "activation_fn": "tanh"},
                   "normalize": {"norm_obs": False, "norm_reward": True}, "policy": "PaperMlpPolicy"}


def test_unknown_algorithm_and_missing_config_file(tmp_path) -> None:
    with pytest.raises(ConfigError, match="unknown algorithm 'td4'"):
        load_config("td4")
    with pytest.raises(ConfigError, match="--config: file .* does not exist"):
        load_config("sac", tmp_path / "nope.yaml")


def test_start_pool_is_a_vector_env_count() -> None:
    cfg = load_config("ppo", CONFIG_DIR / "ppo_vector.yaml", ["start_pool=8"])
    assert cfg.start_pool == 8 and cfg.to_mapping()["start_pool"] == 8
    with pytest.raises(ConfigError, match="start_pool' needs vector_env"):
        load_config("ppo", overrides=["start_pool=8"])
    with pytest.raises(ConfigError, match="start_pool' must be an integer >= 0"):
        load_config("ppo", CONFIG_DIR / "ppo_vector.yaml", ["start_pool=-2"])


def test_ppo_vector_config_keeps_the_papers_networks_and_starts_with_a_narrow_gaussian() -> None:
    paper, vec = load_config("ppo"), load_config("ppo", CONFIG_DIR / "ppo_vector.yaml")
    for key in ("net_arch", "pi_activations", "vf_activations"):
        assert vec.policy_kwargs[key] == paper.policy_kwargs[key]
    for key in ("gamma", "gae_lambda", "clip_range"):
        assert vec.hyperparams[key] == paper.hyperparams[key]
    assert "log_std_init" not in paper.policy_kwargs  # the reproduction keeps SB3's std 1
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from needlesim.training.core import sb3_policy_kwargs

    model = PPO(PaperActorCriticPolicy, make_vec_env("Pendulum-v1", n_envs=1), policy_kwargs=sb3_policy_kwargs(vec),
                device="cpu")
    assert torch.exp(model.policy.log_std).item() == pytest.approx(0.2231, abs=1e-3)  # exp(-1.5)
    assert vec.vector_env and vec.start_pool == 64
