"""A small generated scene and plan shared by the render tests (and a check of them)."""

from __future__ import annotations

import numpy as np

from needlesim.kinematics import INSERTION_QUATERNION, Pose, step
from needlesim.plan import Plan
from needlesim.scene import Scene


def small_scene(size: int = 48) -> Scene:
    """A ``size``^3 1-mm scene: an ellipsoid brain, a ventricle blob, a vessel tube, a tumor."""
    i, j, k = np.meshgrid(*(np.arange(size),) * 3, indexing="ij")
    c = (size - 1) / 2.0
    brain = ((i - c) / (0.46 * size)) ** 2 + ((j - c) / (0.46 * size)) ** 2 + ((k - c) / (0.42 * size)) ** 2 <= 1.0
    labels = np.zeros((size,) * 3, dtype=np.uint8)
    labels[((i - c + 0.2 * size) ** 2 + (j - c) ** 2 + (k - c) ** 2) <= (0.12 * size) ** 2] = 1
    labels[((i - c - 0.22 * size) ** 2 + (j - c - 0.1 * size) ** 2 <= (0.05 * size) ** 2) & brain] = 2
    labels[((i - c) ** 2 + (j - c + 0.15 * size) ** 2 + (k - c + 0.12 * size) ** 2) <= (0.08 * size) ** 2] = 3
    return Scene.from_labels(labels, np.eye(4), masks={"brain": brain})


def small_plan(scene: Scene, n_steps: int = 6, planner: str = "sac") -> Plan:
    """A straight-down plan of ``n_steps`` 5 mm steps from above the tumor, gently rolled."""
    target = scene.landmarks["target"]
    pose = Pose(target + np.array([0.0, 0.0, 5.0 * n_steps - 2.0]), INSERTION_QUATERNION)
    poses, rolls = [pose], []
    for index in range(n_steps):
        roll = 0.3 if index == 0 else 0.0
        pose = step(pose, roll)
        poses.append(pose)
        rolls.append(roll)
    return Plan(
        poses=np.stack([p.as_array() for p in poses]),
        actions=np.cumsum(rolls),
        rolls=rolls,
        target=target,
        planner=planner,
        status="reached",
        reached_target=True,
    )


def test_small_scene_has_every_structure() -> None:
    scene = small_scene()
    assert scene.structures == ("ventricle", "vessel", "tumor")
    assert scene.masks["brain"].any()


def test_small_plan_ends_near_the_target() -> None:
    scene = small_scene()
    plan = small_plan(scene)
    assert plan.n_steps == 6
    assert np.linalg.norm(plan.positions[-1] - plan.target) < 5.0
