"""Which optional extra of needlesim holds a library, and the one-line message naming it.

``pip install needlesim`` is the core (environment, geometry, numpy planners, anatomy); the
heavy libraries come with extras (``pyproject.toml``: ``train``, ``render``, ``ompl``,
``eval``, ``zoo``, ``ray``, ``templates``, ``all``). Modules import them where they are needed;
when one is missing, :func:`missing_extra_message` turns the ``ModuleNotFoundError`` into::

    plan --planner rrt needs the 'ompl' extra (no module named 'ompl'): pip install 'needlesim[ompl]'

:func:`needlesim.commandline.run_cli` prints that line for every command line (exit code 2),
and :func:`requires_extra` raises it as a :class:`MissingExtraError` from library entry points
(``needlesim.load_policy``, ``needlesim.planners.make_planner``). This module imports nothing.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

__all__ = ["EXTRA_OF_MODULE", "MissingExtraError", "extra_for", "missing_extra_message", "requires_extra"]

EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "train",
    "stable_baselines3": "train",
    "tensorboard": "train",
    "threadpoolctl": "train",
    "mujoco": "render",
    "imageio_ffmpeg": "render",
    "moviepy": "render",
    "matplotlib": "render",
    "plotly": "render",
    "fast_simplification": "render",
    "ompl": "ompl",
    "pandas": "eval",
    "pingouin": "eval",
    "statsmodels": "eval",
    "markdown": "eval",
    "rl_zoo3": "zoo",
    "requests": "zoo",
    "ray": "ray",
    "optuna": "ray",
    "optuna": "ray",
    "numba": "fast",
    "nilearn": "templates",
}
"""Top-level import name -> the extra of ``pyproject.toml`` that installs it (the first that
does: matplotlib is also in ``eval``; tests/test_extras.py checks the table against
pyproject)."""


class MissingExtraError(ModuleNotFoundError):
    """A library of an optional extra is not installed; the message names the extra."""


def extra_for(module: str | None) -> str | None:
    """The extra that installs the top-level package of ``module`` (None: not an extra's)."""
    if not module:
        return None
    return EXTRA_OF_MODULE.get(module.split(".")[0])


def missing_extra_message(error: BaseException, what: str = "this") -> str | None:
    """One line naming the extra to install for a ``ModuleNotFoundError`` of an extra's
    library (None for any other error, or a module no extra provides)."""
    if isinstance(error, MissingExtraError):
        return str(error)
    if not isinstance(error, ModuleNotFoundError):
        return None
    extra = extra_for(error.name)
    if extra is None:
        return None
    return (f"{what} needs the '{extra}' extra (no module named '{error.name}'): "
            f"pip install 'needlesim[{extra}]'")


@contextlib.contextmanager
def requires_extra(what: str) -> Iterator[None]:
    """Turn a missing extra's ``ModuleNotFoundError`` raised inside the block into a
    :class:`MissingExtraError` whose message names the extra (``what``: the feature, e.g.
    ``"load_policy('sac')"``). Other errors pass unchanged."""
    try:
        yield
    except ModuleNotFoundError as error:
        message = missing_extra_message(error, what)
        if message is None or isinstance(error, MissingExtraError):
            raise
        raise MissingExtraError(message, name=error.name) from error
