"""needlesim.load_policy: every shipped model predicts through the one line its README documents."""

import re

import numpy as np
import pytest

import needlesim
from needlesim.data import model_dir, models_dir, shipped_models
from needlesim.models import policy_dir

LINE = re.compile(r"^import needlesim; model, env = needlesim\.load_policy\(.*$", re.MULTILINE)


def test_every_algorithm_ships_a_model_in_the_package():
    assert shipped_models() == ["ddpg", "ppo", "sac"]
    assert models_dir().parts[-3:] == ("needlesim", "data", "models")


@pytest.mark.parametrize("name", ["sac", "ppo", "ddpg"])
def test_the_documented_line_gives_a_model_that_predicts_in_its_env(name):
    readme = (model_dir(name) / "README.md").read_text()
    lines = LINE.findall(readme)
    assert len(lines) == 1, f"{name}/README.md must document exactly one load line"
    namespace: dict = {}
    exec(lines[0], namespace)  # the README's line, verbatim
    model, env = namespace["model"], namespace["env"]
    obs, _ = env.reset(seed=0)
    assert obs.shape == model.observation_space.shape == (11,)  # the goal observation it was trained on
    assert env.unwrapped.config.action_mode == "increment"
    action, _ = model.predict(obs, deterministic=True)
    assert action in env.action_space
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.isfinite(reward) and "termination" in info


def test_load_policy_takes_a_run_folder_and_scenes(tmp_path):
    from needlesim.synthetic import toy_scene

    path = toy_scene(seed=0).save(tmp_path / "toy.npz")
    model, env = needlesim.load_policy(model_dir("ppo"), scenes=str(path))
    assert env.unwrapped.sources[0].name == "toy.npz"
    assert model.predict(env.reset(seed=1)[0], deterministic=True)[0] in env.action_space


def test_unknown_model_names_the_argument_and_the_shipped_ones(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"'td3'.*ddpg, ppo, sac"):
        policy_dir("td3")
    (tmp_path / "run").mkdir()
    with pytest.raises(FileNotFoundError, match="has no model.zip"):
        needlesim.load_policy(tmp_path / "run")
