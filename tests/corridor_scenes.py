"""The small corridor scenes the planner tests share: a 60 x 60 x 100 mm volume, the needle
entering at the top (z 90 mm) and the target 70 mm straight below it (z 20 mm).

Imported by ``test_planners_rrt.py`` and ``test_planners_sampling.py`` (the fixture is
re-exported there with ``from corridor_scenes import blocked_scene``).
"""

from __future__ import annotations

import numpy as np
import pytest

from needlesim.scene import Scene
from needlesim.synthetic import box_labels

SHAPE = (60, 60, 100)
START = np.array([30.0, 30.0, 90.0])
TARGET = np.array([30.0, 30.0, 20.0])


def corridor_scene(labels: np.ndarray) -> Scene:
    """A scene of ``labels`` (shape :data:`SHAPE`, 1 mm voxels, identity affine) with the target landmark."""
    return Scene.from_labels(labels, None, landmarks={"target": TARGET})


@pytest.fixture(scope="module")
def blocked_scene() -> Scene:
    """A ventricle box on the straight line from start to target."""
    return corridor_scene(box_labels(SHAPE, (28, 28, 52), (33, 33, 57), 1))
