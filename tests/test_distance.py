"""Clearance against analytic distances, path minima, filters, bad input."""

import numpy as np
import pytest

from needlesim import distance
from needlesim.kinematics import Pose
from needlesim.labels import TUMOR, VESSEL
from needlesim.scene import Scene
from needlesim.synthetic import box_labels, sphere_labels

# Marching cubes on a voxelised shape places the surface within about half a voxel of the
# analytic one; these tests allow 0.75 mm.
TOLERANCE = 0.75


@pytest.fixture(scope="module")
def sphere_scene():
    labels = sphere_labels((64, 64, 64), (32, 32, 32), 12.0)
    return Scene.from_labels(labels)


def analytic_sphere(points):
    return np.linalg.norm(points - 32.0, axis=1) - 12.0


@pytest.mark.parametrize("method", ["exact", "grid"])
def test_sphere_clearance_matches_closed_form(sphere_scene, method):
    rng = np.random.default_rng(1)
    points = rng.uniform(5, 59, size=(200, 3))
    result = distance.clearance(sphere_scene, points, method=method)
    np.testing.assert_allclose(result.distance, analytic_sphere(points), atol=TOLERANCE)
    assert set(result.structure) == {"ventricle"}
    # The nearest point lies on the sphere surface.
    np.testing.assert_allclose(np.linalg.norm(result.nearest_point - 32.0, axis=1), 12.0, atol=1.0)


def test_sign_is_negative_inside(sphere_scene):
    result = distance.clearance(sphere_scene, [[32, 32, 32], [32, 32, 60]])
    assert result.distance[0] < -10 and result.distance[1] > 10


def test_box_clearance_matches_closed_form():
    labels = box_labels((50, 50, 50), (10, 15, 20), (30, 35, 40))
    scene = Scene.from_labels(labels)
    # The surface of voxels 10..29 lies at 9.5 and 29.5.
    points = np.array([[5.0, 25, 30], [40.0, 25, 30], [20, 25, 45.0], [35.0, 40.0, 30.0]])
    expected = np.array([4.5, 10.5, 5.5, np.hypot(5.5, 5.5)])
    result = distance.clearance(scene, points)
    # Faces are exact; marching cubes chamfers edges by half a voxel (0.35 mm here).
    np.testing.assert_allclose(result.distance[:3], expected[:3], atol=0.05)
    assert expected[3] <= result.distance[3] <= expected[3] + 0.5


def test_nearest_structure_and_filters():
    labels = sphere_labels((60, 60, 60), (15, 30, 30), 5.0)
    labels[sphere_labels((60, 60, 60), (45, 30, 30), 5.0) > 0] = VESSEL
    labels[box_labels((60, 60, 60), (28, 5, 28), (32, 9, 32)) > 0] = TUMOR
    scene = Scene.from_labels(labels)
    point = [[22.0, 30.0, 30.0]]
    assert distance.clearance(scene, point).structure[0] == "ventricle"
    vessel_only = distance.clearance(scene, point, structures=("vessel",))
    assert vessel_only.structure[0] == "vessel"
    assert vessel_only.distance[0] == pytest.approx(45 - 22 - 5.5, abs=0.3)
    tumor = distance.clearance(scene, point, structures="tumor")
    assert tumor.structure[0] == "tumor" and tumor.distance[0] > 0
    with pytest.raises(ValueError, match="not in this scene"):
        distance.clearance(Scene.from_labels(sphere_labels((20, 20, 20), (10, 10, 10), 3)), point, structures="vessel")


def test_path_clearance_is_exact_per_segment(sphere_scene):
    # A straight segment passing 20 mm from the centre: minimum 8 mm at its middle,
    # though both end points are far away.
    path = np.array([[0.0, 52.0, 32.0], [64.0, 52.0, 32.0]])
    result = distance.path_clearance(sphere_scene, path)
    assert result.min_distance == pytest.approx(8.0, abs=TOLERANCE)
    assert result.index == 0 and result.structure == "ventricle"
    assert abs(result.point[0] - 32.0) < 2.0


def test_path_clearance_through_an_obstacle_is_negative(sphere_scene):
    path = np.array([[32.0, 32.0, 0.0], [32.0, 32.0, 64.0]])
    result = distance.path_clearance(sphere_scene, path)
    assert result.min_distance == pytest.approx(-12.0, abs=TOLERANCE)


def test_path_clearance_accepts_poses_and_single_points(sphere_scene):
    poses = [Pose((32, 32, 50.0)), Pose((32, 32, 55.0))]
    assert distance.path_clearance(sphere_scene, poses).min_distance == pytest.approx(6.0, abs=TOLERANCE)
    assert distance.path_clearance(sphere_scene, [[32.0, 32.0, 50.0]]).index == 0


@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((3, 2)), "shape"),
        (np.zeros((0, 3)), "empty"),
        ([[0.0, np.nan, 0.0]], "finite"),
        ([[0.0, np.inf, 0.0]], "finite"),
    ],
)
def test_bad_points_raise(sphere_scene, points, message):
    with pytest.raises(ValueError, match=message):
        distance.clearance(sphere_scene, points)


def test_unknown_method_raises(sphere_scene):
    with pytest.raises(ValueError, match="method"):
        distance.clearance(sphere_scene, [[1.0, 1.0, 1.0]], method="magic")
