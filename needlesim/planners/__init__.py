"""Needle planners behind one interface: ``make_planner(name).plan(scene, start, target)``.

Names (:data:`PLANNER_NAMES`): ``"rrt"``, ``"est"``, ``"kpiece"`` (OMPL control-based
planners, :mod:`needlesim.planners.ompl`), ``"sac"``, ``"ppo"``, ``"ddpg"`` (trained
stable-baselines3 policies rolled out in the environment, :mod:`needlesim.planners.policy`),
``"sac-sampled"``, ``"ppo-sampled"``, ``"ddpg-sampled"`` (the same policies, 32 rollouts per
problem drawn from the policy, the clearest valid one kept),
``"straight"`` (the rigid-needle reference, :mod:`needlesim.planners.straight`), and
``"fastrrt"``, ``"aorrt"`` (batched RRT and anytime AO-RRT on numba kernels,
:mod:`needlesim.planners.sampling`), and ``"rcs"`` (resolution-complete search of the
control lattice, :mod:`needlesim.planners.rcs`).
Every plan is validated from scratch (:mod:`needlesim.validation`) before it is returned.
OMPL, torch and stable-baselines3 are imported only when a planner that needs them is built.
``import needlesim.planners`` itself loads only :mod:`~needlesim.planners.base` (the CLI
builds its ``--help`` from the names there); :func:`make_planner`, the configs and the
planner classes are imported on first use (FCL, trimesh and the environment take about a
second to import).
"""

from __future__ import annotations

import importlib
from typing import Any

from needlesim.planners.base import (
    MAX_INSERTION,
    OMPL_ALGORITHMS,
    PLANNER_NAMES,
    POLICY_ALGORITHMS,
    POLICY_PLANNERS,
    Planner,
)


__all__ = [
    "MAX_INSERTION",
    "OMPL_ALGORITHMS",
    "PLANNER_NAMES",
    "POLICY_ALGORITHMS",
    "POLICY_PLANNERS",
    "OMPLPlanner",
    "Planner",
    "PolicyConfig",
    "PolicyPlanner",
    "OMPLConfig",
    "RCSConfig",
    "SamplingConfig",
    "StraightConfig",
    "StraightPlanner",
    "make_planner",
]

_LAZY = {
    "make_planner": "needlesim.planners.registry",
    "OMPLConfig": "needlesim.planners.ompl",
    "OMPLPlanner": "needlesim.planners.ompl",
    "PolicyConfig": "needlesim.planners.policy",
    "PolicyPlanner": "needlesim.planners.policy",
    "StraightConfig": "needlesim.planners.straight",
    "RCSConfig": "needlesim.planners.rcs",
    "RCSPlanner": "needlesim.planners.rcs",
    "SamplingConfig": "needlesim.planners.sampling",
    "SamplingPlanner": "needlesim.planners.sampling",
    "StraightPlanner": "needlesim.planners.straight",
}


def __getattr__(name: str) -> Any:
    """The registry, configs and planner classes, imported on first use (heavy: FCL, trimesh)."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'needlesim.planners' has no attribute {name!r}")
