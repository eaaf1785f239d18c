"""Build a planner by name: :func:`make_planner`.

The planner implementations sit below this module and above
:mod:`needlesim.planners.base`, which they share. OMPL, torch and stable-baselines3 still
load only when a planner that needs them is built (the implementations import them lazily).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from needlesim.commandline import did_you_mean
from needlesim.planners.base import (
    DEFAULT_POLICY_SAMPLES,
    DEFAULT_POLICY_TEMPERATURE,
    OMPL_ALGORITHMS,
    PLANNER_NAMES,
    POLICY_ALGORITHMS,
    SAMPLED_POLICY_PLANNERS,
    RESOLUTION_ALGORITHMS,
    SAMPLING_ALGORITHMS,
    SEARCH_POLICY_PLANNERS,
    Planner,
)
from needlesim.planners.policy import PolicyConfig, PolicyPlanner
from needlesim.planners.ompl import OMPLPlanner, OMPLConfig
from needlesim.planners.rcs import RCSConfig, RCSPlanner
from needlesim.planners.sampling import SamplingConfig, SamplingPlanner
from needlesim.planners.search import PolicySearchPlanner, SearchConfig
from needlesim.planners.straight import StraightConfig, StraightPlanner

__all__ = ["make_planner"]


def make_planner(name: str, **kwargs: Any) -> Planner:
    """Build the planner called ``name`` (one of :data:`PLANNER_NAMES`).

    Keyword arguments are the fields of that planner's frozen config: :class:`OMPLConfig`
    for ``"rrt"``, ``"est"``, ``"kpiece"`` (e.g. ``time_limit=``, ``seed=``);
    :class:`PolicyConfig` for ``"sac"``, ``"ppo"``, ``"ddpg"`` (e.g. ``model_path=``) and
    for ``"sac-sampled"``, ``"ppo-sampled"``, ``"ddpg-sampled"`` (the same models with
    ``samples=`` :data:`~needlesim.planners.base.DEFAULT_POLICY_SAMPLES` and ``temperature=``
    :data:`~needlesim.planners.base.DEFAULT_POLICY_TEMPERATURE` by default);
    :class:`~needlesim.planners.search.SearchConfig` for ``"sac-search"``, ``"ppo-search"``,
    ``"ddpg-search"`` (the policy-guided search; e.g. ``time_limit=``, ``anytime=True``);
    :class:`StraightConfig` for ``"straight"``; :class:`SamplingConfig` for ``"fastrrt"``
    and ``"aorrt"`` (e.g. ``needle="variable"``); :class:`RCSConfig` for ``"rcs"`` (e.g.
    ``max_resolution=2``). A ready config may be passed as
    ``config=`` instead.

    Raises:
        ValueError: for an unknown name or an argument the config does not have.
    """
    key = str(name).lower()
    if key in OMPL_ALGORITHMS:
        return OMPLPlanner(key, _config(OMPLConfig, key, kwargs))
    if key in POLICY_ALGORITHMS:
        return PolicyPlanner(key, _config(PolicyConfig, key, kwargs))
    if key in SAMPLED_POLICY_PLANNERS:
        algo = key.removesuffix("-sampled")
        if "config" not in kwargs:
            kwargs.setdefault("samples", DEFAULT_POLICY_SAMPLES)
            kwargs.setdefault("temperature", DEFAULT_POLICY_TEMPERATURE[algo])
        return PolicyPlanner(algo, _config(PolicyConfig, key, kwargs), name=key)
    if key in SEARCH_POLICY_PLANNERS:
        algo = key.removesuffix("-search")
        if "config" not in kwargs:
            kwargs.setdefault("temperature", DEFAULT_POLICY_TEMPERATURE[algo])
        return PolicySearchPlanner(algo, _config(SearchConfig, key, kwargs), name=key)
    if key in SAMPLING_ALGORITHMS:
        return SamplingPlanner(key, _config(SamplingConfig, key, kwargs))
    if key in RESOLUTION_ALGORITHMS:
        return RCSPlanner(_config(RCSConfig, key, kwargs))
    if key == "straight":
        return StraightPlanner(_config(StraightConfig, key, kwargs))
    raise ValueError(f"unknown planner {name!r}{did_you_mean(key, PLANNER_NAMES)} (choose one of "
                     f"{', '.join(PLANNER_NAMES)})")


def _config(cls: type, name: str, kwargs: dict[str, Any]) -> Any:
    if "config" in kwargs:
        config = kwargs.pop("config")
        if kwargs:
            raise ValueError(f"planner {name!r}: pass either config= or fields, not both")
        if not isinstance(config, cls):
            raise ValueError(f"planner {name!r}: config must be a {cls.__name__}, got {type(config).__name__}")
        return config
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(kwargs) - fields)
    if unknown:
        raise ValueError(
            f"planner {name!r} has no option {', '.join(unknown)}; its {cls.__name__} fields are "
            f"{', '.join(sorted(fields))}"
        )
    return cls(**kwargs)
