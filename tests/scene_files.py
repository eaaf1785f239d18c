"""Scene files to break, shared by the hardening tests (tests/test_hardening.py, issue 16, and
tests/test_reliability.py, issue 28): the toy scene and its file as module fixtures (import them
with ``from scene_files import toy, toy_path``), its arrays, and a rewritten copy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from needlesim.scene import Scene
from needlesim.synthetic import toy_scene


@pytest.fixture(scope="module")
def toy() -> Scene:
    return toy_scene(seed=0)


@pytest.fixture(scope="module")
def toy_path(toy: Scene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return toy.save(tmp_path_factory.mktemp("scenes") / "toy.npz")


def arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of a scene ``.npz``."""
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def rewrite(path: Path, out: Path, **changes: np.ndarray | None) -> Path:
    """A copy of the scene file ``path`` at ``out`` with arrays replaced (None: dropped)."""
    content = arrays(path)
    for key, value in changes.items():
        if value is None:
            content.pop(key, None)
        else:
            content[key] = value
    np.savez_compressed(out, **content)
    return out
