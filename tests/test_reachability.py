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


# ------------------------------------------------------------------ whole-step quantisation
_TOY_KAPPA = 0.04
"""A sharp toy needle (25 mm radius) so a few 5 mm steps already bend far."""


def _whole_step_ends(steps: int, rolls: int = 6) -> list[np.ndarray]:
    """End points (N, 3) after 1..``steps`` steps from the origin heading +z: every sequence
    of ``rolls`` roll angles or a straight step (curvature 0) per step (brute force)."""
    from needlesim.kinematics import step_batch

    choices = [(2.0 * math.pi * i / rolls, _TOY_KAPPA) for i in range(rolls)] + [(0.0, 0.0)]
    positions, quaternions = np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0, 1.0]])
    ends = []
    for _ in range(steps):
        n = len(positions)
        roll = np.repeat([[c[0] for c in choices]], n, axis=0).reshape(-1)
        kappa = np.repeat([[c[1] for c in choices]], n, axis=0).reshape(-1)
        positions, quaternions = step_batch(np.repeat(positions, len(choices), axis=0),
                                            np.repeat(quaternions, len(choices), axis=0), roll, 5.0, kappa)
        ends.append(positions)
    return ends


def test_every_whole_step_end_point_lies_in_the_step_reach_set():
    from needlesim.reachability import step_reach_gap

    rng = np.random.default_rng(1)
    for k, ends in enumerate(_whole_step_ends(5), start=1):
        gaps = [step_reach_gap((0, 0, 0), (0, 0, 1), end, _TOY_KAPPA, 5.0 * k) for end in ends]
        assert max(gaps) <= 1e-9, (k, max(gaps))
    # continuous rolls and duty-cycled curvatures, at the paper's kappa and 30 steps too
    for kappa, steps in ((_TOY_KAPPA, 10), (0.01, 30)):
        for _ in range(200):
            pose = Pose((0.0, 0.0, 0.0))
            for k in range(1, steps + 1):
                pose = step(pose, float(rng.uniform(-math.pi, math.pi)), 5.0, float(kappa * rng.uniform(0.0, 1.0)))
                assert step_reach_gap((0, 0, 0), (0, 0, 1), pose.position, kappa, 5.0 * k) <= 1e-9


def test_step_reach_gap_is_the_distance_to_the_end_point_set():
    from needlesim.reachability import step_reach_gap

    # straight ahead at 7.5 mm: the nearest ends are the straight 5 mm step and the arc's chord at 10 mm
    chord = 2.0 / _TOY_KAPPA * math.sin(0.5 * _TOY_KAPPA * 10.0)
    assert step_reach_gap((0, 0, 0), (0, 0, 1), (0, 0, 7.5), _TOY_KAPPA, 5.0) == pytest.approx(2.5)
    assert step_reach_gap((0, 0, 0), (0, 0, 1), (0, 0, 7.5), _TOY_KAPPA, 10.0) == pytest.approx(chord - 7.5)
    assert step_reach_gap((0, 0, 0), (0, 0, 1), (0, 0, 7.5), 0.0, 10.0) == pytest.approx(2.5)
    with pytest.raises(ValueError, match="length \\* kappa <= 2"):
        step_reach_gap((0, 0, 0), (0, 0, 1), (0, 0, 7.5), _TOY_KAPPA, 60.0)


def _toy_problem_verdicts(target: np.ndarray, radius: float) -> tuple[str, str]:
    from needlesim.reachability import solvability

    scene = toy_scene()
    start = np.array([32.0, 32.0, 56.0])
    options = dict(target_radius=radius, kappa=_TOY_KAPPA, step_length=5.0, max_insertion=25.0, connectivity=False)
    pose = Pose(start, INSERTION_QUATERNION)
    return (solvability(scene, pose, start + target, **options).status,
            solvability(scene, pose, start + target, whole_steps=False, **options).status)


def test_whole_step_oracle_is_sound_against_brute_force_and_not_vacuous():
    """Spheres around random points near the reachable set: the oracle never calls one that a
    whole-step sequence ends in unreachable; some only continuous arcs reach are proved
    unreachable by the step test."""
    ends = np.vstack(_whole_step_ends(5))
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # +z -> inferior (-z)
    ends = ends @ rotation.T
    rng = np.random.default_rng(2)
    proved = 0
    for _ in range(150):
        radius = float(rng.uniform(0.3, 1.5))
        arc = Pose((0.0, 0.0, 0.0), INSERTION_QUATERNION)
        arc = step(arc, float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(2.0, 25.0)), float(rng.uniform(0, _TOY_KAPPA)))
        target = arc.position + rng.normal(0.0, 0.7, 3)
        hit = bool(np.any(np.linalg.norm(ends - target, axis=1) <= radius))
        quantised, continuous = _toy_problem_verdicts(target, radius)
        if hit:
            assert quantised != "unreachable", (target, radius)
        proved += quantised == "unreachable" and continuous != "unreachable"
    assert proved >= 10


def test_a_target_between_two_whole_steps_is_proved_unreachable():
    status, continuous = _toy_problem_verdicts(np.array([0.0, 0.0, -7.5]), 1.0)
    assert (status, continuous) == ("unreachable", "unknown")
    from needlesim.reachability import solvability

    verdict = solvability(toy_scene(), Pose((32.0, 32.0, 56.0), INSERTION_QUATERNION), (32.0, 32.0, 48.5),
                          target_radius=1.0, kappa=_TOY_KAPPA, max_insertion=25.0, connectivity=False)
    assert verdict.test == "steps" and "whole number of 5 mm steps" in verdict.reason
