"""needlesim: steering bevel-tip flexible needles through the brain.

A simulator and planning benchmark reproducing and extending FNPG-NH (Shah & Patel,
IEEE RA-L). Importing the package registers the Gymnasium environments
``needlesim/NeedleSteering-v0`` and ``needlesim/GoalNeedleSteering-v0`` (``gym.make`` takes
every ``EnvConfig`` field as a keyword, see :mod:`needlesim.env.registration`);
:func:`load_policy` loads a shipped or trained policy with the environment it fits. Heavy
libraries (FCL, MuJoCo, torch, OMPL) load only when the module that needs them is imported.

Layers (lower never imports higher; the order is written in docs/contracts.md and
enforced by tests/test_layering.py): ``task`` -> ``kinematics`` -> ``scene``/``plan`` ->
``collision``/``distance`` -> ``validation``/``render`` -> ``env`` -> ``models`` ->
``planners`` -> ``evaluation`` -> ``training`` -> ``cli``.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium

from needlesim.extras import requires_extra
from needlesim.task import PAPER_TASK

__version__ = "0.1.0"

ENV_ID = "needlesim/NeedleSteering-v0"
GOAL_ENV_ID = "needlesim/GoalNeedleSteering-v0"
MAX_EPISODE_STEPS = PAPER_TASK.max_steps
"""The paper's step limit (150 mm / 5 mm = 30). The registered environments carry no fixed
``max_episode_steps``: their entry points (:mod:`needlesim.env.registration`) build each env
from the config, whose episodes end by themselves at ``config.max_steps``
(``max_insertion / step_length``, terminated: the needle is fully inserted), so
``gym.make(ENV_ID, max_insertion=300, step_length=2.5)`` runs 120 steps."""


def _register() -> None:
    entry_points = {
        ENV_ID: "needlesim.env.registration:make_env",
        GOAL_ENV_ID: "needlesim.env.registration:make_goal_env",  # Dict goals, for HER
    }
    for env_id, entry_point in entry_points.items():
        if env_id not in gymnasium.registry:
            # max_episode_steps=None: every episode ends by itself at config.max_steps.
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=None)


def load_policy(model: str | os.PathLike[str], scenes: Any = None, *, device: str = "cpu",
                render_mode: str | None = None) -> tuple[Any, Any]:
    """``(model, env)``: a trained stable-baselines3 policy and an environment it fits.

    ``model`` is the name of a shipped policy (``"sac"``, ``"ppo"``, ``"ddpg"``:
    ``needlesim/data/models/<name>``) or a folder holding ``model.zip`` and the
    ``config.yaml`` written by ``python -m training.<algo>``. The environment is
    ``gym.make`` of the model's env id with the env config it was trained with (observation
    mode, action mode, start side, HER form or not), on ``scenes`` (None: the shipped
    default scene). The spaces are checked. Model files hold pickled code: load only
    models you trust (the shipped ones, or your own)::

        model, env = needlesim.load_policy("sac")
        action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    """
    # lazy: loads torch, stable-baselines3 (the 'train' extra); needed only when this runs
    with requires_extra(f"load_policy({str(model)!r})"):
        from needlesim.models import load_policy as _load_policy

    return _load_policy(model, scenes, device=device, render_mode=render_mode)


_register()

__all__ = ["ENV_ID", "GOAL_ENV_ID", "MAX_EPISODE_STEPS", "__version__", "load_policy"]
