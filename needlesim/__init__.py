"""needlesim: steering bevel-tip flexible needles through the brain.

A simulator and planning benchmark reproducing and extending FNPG-NH (Shah & Patel,
IEEE RA-L). Importing the package registers the Gymnasium environment
``needlesim/NeedleSteering-v0``; heavy libraries (FCL, MuJoCo, torch, OMPL) load only
when the module that needs them is imported.

Layers (lower never imports higher): ``kinematics`` -> ``labels``/``scene`` ->
``collision``/``distance`` -> ``env`` -> ``planners`` -> ``evaluation``; ``render`` reads
scenes and plans; ``anatomy`` builds scenes from MRI files.
"""

from __future__ import annotations

import gymnasium

__version__ = "0.1.0"

ENV_ID = "needlesim/NeedleSteering-v0"
GOAL_ENV_ID = "needlesim/GoalNeedleSteering-v0"
MAX_EPISODE_STEPS = 30  # 150 mm maximum insertion / 5 mm per step (paper, III-B3)


def _register() -> None:
    entry_points = {
        ENV_ID: "needlesim.env:NeedleSteeringEnv",
        GOAL_ENV_ID: "needlesim.env:GoalNeedleSteeringEnv",  # Dict goals, for HER
    }
    for env_id, entry_point in entry_points.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS)


_register()

__all__ = ["ENV_ID", "GOAL_ENV_ID", "MAX_EPISODE_STEPS", "__version__"]
