"""The straight rigid-needle reference planner."""

from __future__ import annotations

import numpy as np
import pytest

from needlesim.kinematics import tip_direction
from needlesim.planners import make_planner
from needlesim.planners.straight import StraightConfig, aim_points, aim_quaternion
from needlesim.scene import Scene
from needlesim.synthetic import box_labels
from needlesim.validation import validate_plan

SHAPE = (60, 60, 100)
START = np.array([24.0, 33.0, 90.0])
TARGET = np.array([30.0, 30.0, 20.0])


def _scene(low: tuple[int, int, int], high: tuple[int, int, int]) -> Scene:
    return Scene.from_labels(box_labels(SHAPE, low, high, 1), None, landmarks={"target": TARGET})


def test_free_line_aims_at_the_centre() -> None:
    scene = _scene((0, 0, 0), (3, 3, 3))
    plan = make_planner("straight").plan(scene, START)
    assert plan.status == "reached" and plan.reached_target and plan.kappa == 0.0
    assert plan.info["aimed_at_centre"]
    distance = np.linalg.norm(TARGET - START)
    assert plan.n_steps == round(distance / 5.0)
    assert np.all(plan.rolls == 0) and np.all(plan.actions == 0)
    direction = (TARGET - START) / distance
    np.testing.assert_allclose(tip_direction(plan.pose(0)), direction, atol=1e-12)
    assert validate_plan(scene, plan).valid


def test_blocked_centre_line_uses_another_aim_point() -> None:
    # A thin ventricle rod on the centre line near the target; the sphere's rim is free.
    scene = _scene((29, 29, 30), (32, 32, 34))
    plan = make_planner("straight").plan(scene, (30.0, 30.0, 90.0))
    assert plan.reached_target and not plan.info["aimed_at_centre"]
    assert np.linalg.norm(plan.positions[-1] - TARGET) <= 5.0
    assert plan.info["lines_tried"] > 1


def test_fully_blocked_reports_the_collision() -> None:
    scene = _scene((0, 0, 50), (60, 60, 54))
    plan = make_planner("straight").plan(scene, START)
    assert plan.status == "collision" and not plan.reached_target
    assert plan.info["validation"]["structure"] == "ventricle"
    assert "touches the ventricle" in plan.info["validation"]["reason"]


def test_start_in_obstacle_and_out_of_reach() -> None:
    scene = _scene((20, 20, 60), (40, 40, 70))
    assert make_planner("straight").plan(scene, (30.0, 30.0, 65.0)).status == "no_plan"
    far = make_planner("straight", max_insertion=20.0).plan(scene, START)
    assert far.status == "no_plan" and "maximum insertion" in far.info["reason"]


def test_aim_helpers() -> None:
    points = aim_points(TARGET, 5.0, 16)
    assert points.shape == (33, 3)
    np.testing.assert_allclose(points[0], TARGET)
    radii = np.linalg.norm(points[1:] - TARGET, axis=1)
    np.testing.assert_allclose(np.sort(np.unique(radii.round(9))), [2.5, 4.5])
    for direction in ((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (1.0, 2.0, -3.0)):
        q = aim_quaternion(np.array(direction))
        assert np.linalg.norm(q) == pytest.approx(1.0)
        from needlesim.kinematics import Pose

        np.testing.assert_allclose(tip_direction(Pose((0, 0, 0), q)), np.array(direction) / np.linalg.norm(direction), atol=1e-12)
    np.testing.assert_allclose(aim_quaternion(np.array([0.0, 0.0, -1.0])), (1.0, 0.0, 0.0, 0.0), atol=1e-12)
    with pytest.raises(ValueError, match="aim_directions"):
        StraightConfig(aim_directions=-1)
