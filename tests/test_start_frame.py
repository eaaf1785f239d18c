"""Tilted starts: observations in the episode's start frame (bit for bit unchanged untilted)."""

import copy
import math

import numpy as np
import pytest

from needlesim.entry.search import direction_quaternion
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.env.vector import NeedleBatch
from needlesim.kinematics import INSERTION_QUATERNION, rotation_matrix
from needlesim.synthetic import toy_scene

START = np.array([32.0, 32.0, 56.0])
ACTIONS = [0.3, -0.8, 0.1, 0.6, -0.2]


def _tilted(degrees: float) -> np.ndarray:
    tilt = math.radians(degrees)
    return direction_quaternion(np.array([math.sin(tilt) * 0.6, math.sin(tilt) * 0.8, -math.cos(tilt)]))


def _episode(env: NeedleSteeringEnv, **options) -> list[np.ndarray]:
    observations = [env.reset(options={"scene": 0, "start": START, **options})[0]]
    for action in ACTIONS:
        observation, _, terminated, _, _ = env.step(np.array([action]))
        observations.append(observation)
        if terminated:
            break
    return observations


@pytest.mark.parametrize("observation", ["goal", "sensing"])
def test_an_untilted_start_observes_exactly_as_before(observation):
    env = NeedleSteeringEnv(scenes=[toy_scene()], config=EnvConfig(observation=observation))
    plain = _episode(env)
    explicit = _episode(env, orientation=INSERTION_QUATERNION)
    assert len(plain) == len(explicit) and all(np.array_equal(a, b) for a, b in zip(plain, explicit))
    context = env._scene_context(0)
    batch = NeedleBatch([context], env.config, 2)
    batch.place([0, 1], [0, 0], np.stack([START, START]))
    before = batch.observe()
    batch.place([0, 1], [0, 0], np.stack([START, START]), np.tile(INSERTION_QUATERNION, (2, 1)))
    assert np.array_equal(before, batch.observe())
    np.testing.assert_allclose(before[0], plain[0], atol=1e-6)


def test_a_tilted_start_looks_like_an_untilted_one_with_the_target_rotated():
    """The tilted episode's observations equal those of the untilted episode whose target is
    rotated about the start by the rotation taking the start frame onto the insertion frame."""
    scene = toy_scene()
    quaternion = _tilted(15.0)
    rotation = rotation_matrix(INSERTION_QUATERNION) @ rotation_matrix(quaternion).T
    virtual = copy.copy(scene)
    virtual.landmarks["target"] = START + rotation @ (scene.landmarks["target"] - START)
    config = EnvConfig(observation="goal")
    tilted = _episode(NeedleSteeringEnv(scenes=[scene], config=config), orientation=quaternion)
    untilted = _episode(NeedleSteeringEnv(scenes=[virtual], config=config))
    assert len(tilted) == len(untilted) >= 3
    for a, b in zip(tilted, untilted):
        np.testing.assert_allclose(a, b, atol=2e-6)
    # the plain insertion-frame observation of the tilted start differs (what a policy saw before)
    assert not np.allclose(tilted[0], _episode(NeedleSteeringEnv(scenes=[scene], config=config))[0], atol=1e-3)


def test_the_batch_observes_tilted_starts_as_the_single_environment():
    env = NeedleSteeringEnv(scenes=[toy_scene()], config=EnvConfig(observation="goal"))
    quaternion = _tilted(20.0)
    single = env.reset(options={"scene": 0, "start": START, "orientation": quaternion})[0]
    batch = NeedleBatch([env._scene_context(0)], env.config, 2)
    batch.place([0, 1], [0, 0], np.stack([START, START]), np.stack([INSERTION_QUATERNION, quaternion]))
    np.testing.assert_allclose(batch.observe()[1], single, atol=1e-6)
    batch.step(np.array([[0.4], [0.4]]))
    after = env.step(np.array([0.4]))[0]
    np.testing.assert_allclose(batch.observe()[1], after, atol=1e-5)


def test_a_bad_orientation_is_refused():
    env = NeedleSteeringEnv(scenes=[toy_scene()], config=EnvConfig())
    with pytest.raises(ValueError, match=r"options\['orientation'\] must be a unit"):
        env.reset(options={"scene": 0, "start": START, "orientation": (0.0, 0.0, 0.0, 2.0)})
