"""Files shipped inside the package, found through :mod:`importlib.resources`.

Layout (installed with the wheel, so a plain ``pip install`` has everything)::

    needlesim/data/scenes/cohort.json              the synthetic cohort's recipe
    needlesim/data/scenes/cohort_checksums.json    label checksums recorded for it
    needlesim/data/scenes/template/                the compact MNI152 2009a template (+ NOTICE.md)
    needlesim/data/scenes/default/default.npz      one small prepared scene: gym.make(ID) without scenes
    needlesim/data/models/<algo>/                  the shipped SAC / PPO / DDPG policies

``$NEEDLESIM_SCENES`` replaces the ``scenes`` folder (recipe, checksums, template) with
another one; the models and the default scene always come from the package. Nothing here
downloads anything.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

__all__ = [
    "DEFAULT_SCENE_ALIAS",
    "DEFAULT_SCENE_NAME",
    "data_dir",
    "default_scene_path",
    "model_dir",
    "models_dir",
    "resolve_scene_alias",
    "scenes_dir",
    "shipped_models",
]

DEFAULT_SCENE_NAME = "default.npz"


def data_dir() -> Path:
    """The installed ``needlesim/data`` folder (a real directory: needlesim is not zip-safe)."""
    root = resources.files(__name__)
    if not isinstance(root, Path):  # pragma: no cover - only for zip imports
        raise RuntimeError(
            f"needlesim's package data lies in {root}, which is not a folder on disk; "
            "install needlesim as a normal (unzipped) package"
        )
    return root


def scenes_dir() -> Path:
    """The ``scenes`` data folder: ``$NEEDLESIM_SCENES`` when set, else the package's."""
    env = os.environ.get("NEEDLESIM_SCENES")
    return Path(env).expanduser() if env else data_dir() / "scenes"


def default_scene_path() -> Path:
    """The small prepared scene ``gym.make(ENV_ID)`` uses when no scenes are given."""
    path = data_dir() / "scenes" / "default" / DEFAULT_SCENE_NAME
    if not path.is_file():
        raise FileNotFoundError(
            f"the default scene {path} is missing from this installation; reinstall needlesim or "
            "pass scenes= (a scene file, a folder of them, or scenes='cohort' for the cohort's train split)"
        )
    return path


DEFAULT_SCENE_ALIAS = "default"
"""The name that stands for :func:`default_scene_path` wherever a scene path is taken
(``needlesim plan --scene default``, ``gym.make(ID, scenes="default")``, ``--scenes default``)."""


def resolve_scene_alias(entry: str | os.PathLike[str]) -> Path:
    """``entry`` as a path, with :data:`DEFAULT_SCENE_ALIAS` meaning the shipped default scene
    (unless a file or folder of that name exists in the working directory)."""
    path = Path(entry).expanduser()
    if str(entry) == DEFAULT_SCENE_ALIAS and not path.exists():
        return default_scene_path()
    return path


def models_dir() -> Path:
    """The folder of the shipped policies (``<algo>/model.zip`` + ``config.yaml``)."""
    return data_dir() / "models"


def shipped_models() -> list[str]:
    """Names of the shipped policies (folders of :func:`models_dir` holding a ``model.zip``)."""
    return sorted(p.parent.name for p in models_dir().glob("*/model.zip"))


def model_dir(name: str) -> Path:
    """The folder of the shipped policy ``name`` (``"sac"``, ``"ppo"``, ``"ddpg"``).

    Raises:
        FileNotFoundError: naming the missing ``model.zip`` and the models that are shipped.
    """
    folder = models_dir() / name
    if not (folder / "model.zip").is_file():
        raise FileNotFoundError(
            f"no shipped model {name!r}: {folder / 'model.zip'} does not exist "
            f"(shipped: {', '.join(shipped_models()) or 'none'}); pass the folder of a trained run instead"
        )
    return folder
