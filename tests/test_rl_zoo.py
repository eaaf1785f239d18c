"""The shipped training YAML runs unchanged under RL Baselines3 Zoo (``python -m rl_zoo3.train``)."""

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import needlesim
from needlesim.training.config import CONFIG_DIR, load_config

pytest.importorskip("rl_zoo3", reason="RL Zoo is the 'zoo' extra (pip install needlesim[zoo]); make test installs it")

ZOO_KEYS = {  # what rl_zoo3 2.9's ExperimentManager consumes or passes to the SB3 constructor
    "policy", "n_timesteps", "n_envs", "normalize", "env_kwargs", "policy_kwargs", "noise_type", "noise_std",
    "frame_stack", "env_wrapper", "callback", "vec_env_wrapper", "monitor_kwargs",
}


@pytest.mark.parametrize("algo", ["sac", "ppo", "ddpg"])
def test_every_key_is_a_zoo_key_or_a_constructor_argument(algo):
    from needlesim.training.config import constructor_keys

    (env_id, mapping), = yaml.safe_load((CONFIG_DIR / f"{algo}.yaml").read_text()).items()
    assert env_id == needlesim.ENV_ID
    assert set(mapping) <= ZOO_KEYS | constructor_keys(algo)
    # the needlesim-only settings are gym.make keywords, which the registered env accepts
    env = gym.make(env_id, **mapping["env_kwargs"])
    assert env.unwrapped.config.observation == load_config(algo).observation == "goal"


@pytest.mark.slow
def test_rl_zoo_trains_sac_from_the_shipped_yaml(tmp_path):
    command = [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--env", needlesim.ENV_ID,
               "-conf", str(CONFIG_DIR / "sac.yaml"), "--gym-packages", "needlesim", "-n", "120",
               "-f", str(tmp_path), "--eval-freq", "-1", "--num-threads", "1", "--seed", "0",
               "-params", "learning_starts:40", "batch_size:16", "buffer_size:500", "n_envs:1"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "sac" / "needlesim-NeedleSteering-v0_1"
    assert (run / "needlesim-NeedleSteering-v0" / "vecnormalize.pkl").is_file()  # normalize was applied
    from stable_baselines3 import SAC

    model = SAC.load(run / "needlesim-NeedleSteering-v0.zip", device="cpu")
    env = gym.make(needlesim.ENV_ID, **load_config("sac").env_kwargs)
    obs, _ = env.reset(seed=0)
    assert model.observation_space.shape == obs.shape == (11,)
    action, _ = model.predict(obs, deterministic=True)
    assert np.all(np.abs(action) <= 1.0)
