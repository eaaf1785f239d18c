"""Curvature/depth reachability tests, and the environment's reachable-start option."""

import math

import numpy as np
import pytest

from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.kinematics import INSERTION_QUATERNION, Pose, step, tip_direction
from needlesim.reachability import reachable_mask, turning_gap
from needlesim.synthetic import toy_scene


def test_points_on_the_turning_circle_are_on_the_torus_boundary():
    pose = Pose((0.0, 0.0, 0.0))
    for length in (10.0, 60.0, 140.0):
        end = step(pose, 0.0, length, 0.01).position
        assert turning_gap((0, 0, 0), (0, 0, 1), end, 0.01) == pytest.approx(0.0, abs=1e-9)


def test_every_simulated_endpoint_passes_the_mask():
    rng = np.random.default_rng(0)
    origin = Pose((0.0, 0.0, 0.0), INSERTION_QUATERNION)
    ends = []
    for _ in range(300):
        pose = origin
        for roll in rng.uniform(-math.pi, math.pi, 30):
            pose = step(pose, float(roll))
        ends.append(pose.position)
    for end in ends:
        assert reachable_mask(np.zeros((1, 3)), tip_direction(origin), end, 0.01, 0.0, 150.0)[0]


def test_far_sideways_and_too_deep_targets_are_ruled_out():
    starts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    direction = (0.0, 0.0, -1.0)
    assert reachable_mask(starts[:1], direction, (0.0, 0.0, -60.0), 0.01, 5.0, 150.0)[0]
    assert not reachable_mask(starts[:1], direction, (40.0, 0.0, -30.0), 0.01, 5.0, 150.0)[0]
    assert not reachable_mask(starts[:1], direction, (0.0, 0.0, -200.0), 0.01, 5.0, 150.0)[0]


def test_reachable_start_filter_only_draws_reachable_starts():
    scene = toy_scene(seed=1, shape=(96, 96, 96))
    target = scene.landmarks["target"]
    env = NeedleSteeringEnv([scene], EnvConfig(start_filter="reachable"))
    plain = NeedleSteeringEnv([scene], EnvConfig())
    ok, plain_ok = [], []
    for seed in range(30):
        env.reset(seed=seed)
        plain.reset(seed=seed)
        for e, store in ((env, ok), (plain, plain_ok)):
            store.append(reachable_mask(e.pose.position, (0, 0, -1), target, 0.01, 5.0, 150.0)[0])
    assert all(ok)
    assert not all(plain_ok)  # the paper's draw includes unreachable starts here


def test_unknown_start_filter_is_refused():
    with pytest.raises(ValueError, match="start_filter"):
        EnvConfig(start_filter="best")


def test_sample_starts_follows_the_filter():
    scene = toy_scene(seed=1, shape=(96, 96, 96))
    target = scene.landmarks["target"]
    plain = NeedleSteeringEnv([scene], EnvConfig())
    np.testing.assert_array_equal(
        plain.sample_starts(0, np.random.default_rng(3), 5),
        plain.start_region(0).sample(np.random.default_rng(3), 5),
    )
    filtered = NeedleSteeringEnv([scene], EnvConfig(start_filter="reachable"))
    starts = filtered.sample_starts(0, np.random.default_rng(3), 20)
    assert starts.shape == (20, 3)
    assert reachable_mask(starts, (0, 0, -1), target, 0.01, 5.0, 150.0).all()
