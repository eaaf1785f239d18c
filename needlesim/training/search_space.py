"""Hyperparameter search spaces for ``python -m training.sweep``, in RL Zoo hyperparameter names.

A space file is one YAML mapping from a hyperparameter name (a key of the training configs,
``needlesim/training/configs/<algo>.yaml``; dotted keys reach nested ones) to its range::

    learning_rate: {loguniform: [1.0e-4, 3.0e-3]}   # log-uniform between the bounds
    gae_lambda: {uniform: [0.9, 0.99]}              # uniform between the bounds
    n_epochs: {int: [5, 20]}                        # integers, both bounds included
    batch_size: [128, 256, 512]                     # one of the listed values (= {choice: [...]})
    policy_kwargs.log_std_init: {choice: [-2.0, -1.5, -1.0]}

The names are checked against the algorithm's options (the SB3 constructor's keywords and the
run settings of :data:`needlesim.training.config.RUN_KEYS`); ``n_timesteps`` is the sweep's
budget (``--timesteps``) and cannot be searched. Each value of a space is also checked on the
base config (every listed value, both bounds of a range), so a bad value fails before any
trial starts. Nothing here imports Ray except :func:`tune_space`.
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from needlesim.training.config import (
    RUN_KEYS,
    ConfigError,
    TrainConfig,
    config_from_mapping,
    constructor_keys,
    set_dotted,
)

NOT_SEARCHABLE = {"n_timesteps": "the budget of every trial is --timesteps"}
KINDS = ("choice", "uniform", "loguniform", "int")


@dataclass(frozen=True)
class Dimension:
    """One searched hyperparameter: ``kind`` one of :data:`KINDS`; ``values`` the listed values
    (``choice``) or the two bounds (the ranges)."""

    name: str
    kind: str
    values: tuple[Any, ...]

    def sample(self, rng: np.random.Generator) -> Any:
        """One value drawn with ``rng``."""
        if self.kind == "choice":
            return copy.deepcopy(self.values[int(rng.integers(len(self.values)))])
        low, high = self.values
        if self.kind == "uniform":
            return float(rng.uniform(low, high))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(low), math.log(high))))
        return int(rng.integers(low, high + 1))

    def extremes(self) -> tuple[Any, ...]:
        """The values checked on the base config: every listed value, or both bounds."""
        return self.values


@dataclass(frozen=True)
class SearchSpace:
    """The dimensions of a space file, in file order."""

    dimensions: tuple[Dimension, ...]
    source: str = "--space"

    @property
    def names(self) -> tuple[str, ...]:
        """The hyperparameter names (dotted)."""
        return tuple(d.name for d in self.dimensions)

    def grid_size(self) -> int:
        """Number of points of the full grid (every dimension must be a ``choice``)."""
        return math.prod(len(d.values) for d in self._grid_dimensions())

    def grid(self) -> list[dict[str, Any]]:
        """Every combination of the listed values, the first dimension varying slowest."""
        dims = self._grid_dimensions()
        return [dict(zip(self.names, copy.deepcopy(combo))) for combo in itertools.product(*(d.values for d in dims))]

    def random(self, n: int, seed: int) -> list[dict[str, Any]]:
        """``n`` points drawn independently (the same ``seed`` gives the same points)."""
        rng = np.random.default_rng(seed)
        return [{d.name: d.sample(rng) for d in self.dimensions} for _ in range(n)]

    def _grid_dimensions(self) -> tuple[Dimension, ...]:
        for d in self.dimensions:
            if d.kind != "choice":
                raise ConfigError(f"{self.source}: {d.name!r} is a {d.kind} range; --search grid needs a list "
                                  f"of values for every hyperparameter (e.g. {d.name}: [{d.values[0]}, {d.values[1]}])")
        return self.dimensions


def searchable_names(algo: str) -> list[str]:
    """The hyperparameter names a space of ``algo`` may use (top-level keys; dotted keys below them)."""
    return sorted((constructor_keys(algo) | RUN_KEYS) - set(NOT_SEARCHABLE))


def _dimension(name: str, spec: Any, source: str) -> Dimension:
    if isinstance(spec, list):
        spec = {"choice": spec}
    if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in KINDS):
        raise ConfigError(f"{source}: {name!r} must be a list of values or one of "
                          f"{{choice: [...]}}, {{uniform: [low, high]}}, {{loguniform: [low, high]}}, "
                          f"{{int: [low, high]}}; got {spec!r}")
    (kind, values), = spec.items()
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{source}: {name!r}: {kind} needs a non-empty list, got {values!r}")
    if kind == "choice":
        return Dimension(name, kind, tuple(values))
    if len(values) != 2:
        raise ConfigError(f"{source}: {name!r}: {kind} needs [low, high], got {values!r}")
    low, high = (_number(v, name, source) for v in values)
    if not low < high:
        raise ConfigError(f"{source}: {name!r}: {kind} needs low < high, got [{low}, {high}]")
    if kind == "loguniform" and low <= 0:
        raise ConfigError(f"{source}: {name!r}: loguniform needs positive bounds, got [{low}, {high}]")
    if kind == "int":
        if not (float(low).is_integer() and float(high).is_integer()):
            raise ConfigError(f"{source}: {name!r}: int needs integer bounds, got [{low}, {high}]")
        low, high = int(low), int(high)
    return Dimension(name, kind, (low, high))


def _number(value: Any, name: str, source: str) -> float:
    if isinstance(value, str):  # YAML 1.1 reads "3e-4" as a string
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{source}: {name!r}: bounds must be finite numbers, got {value!r}")
    return value


def parse_space(data: Any, algo: str, source: str = "--space") -> SearchSpace:
    """Validate the mapping of a space file (names and ranges; not yet the values on a config)."""
    if data is None or (isinstance(data, dict) and not data):
        raise ConfigError(f"{source}: the search space is empty; give at least one hyperparameter, "
                          f"e.g. 'learning_rate: {{loguniform: [1.0e-4, 1.0e-3]}}'")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a search space is a mapping 'name: range', got {type(data).__name__}")
    valid = searchable_names(algo)
    dims = []
    for name, spec in data.items():
        name = str(name)
        top = name.split(".", 1)[0]
        if top in NOT_SEARCHABLE:
            raise ConfigError(f"{source}: {name!r} cannot be searched: {NOT_SEARCHABLE[top]}")
        if top not in valid or not all(name.split(".")):
            raise ConfigError(f"{source}: unknown hyperparameter {name!r} for {algo.upper()}; valid names: "
                              f"{', '.join(valid)} (dotted names reach nested keys, e.g. policy_kwargs.log_std_init)")
        dims.append(_dimension(name, spec, source))
    return SearchSpace(tuple(dims), source)


def load_space(path: str | Path, algo: str) -> SearchSpace:
    """Read and validate a space file (see the module docstring)."""
    path = Path(path)
    source = f"--space {path}"
    if not path.is_file():
        raise ConfigError(f"{source}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {exc}".replace("\n", " ")) from None
    return parse_space(data, algo, source)


def apply_point(base: Mapping[str, Any], point: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of the flat config mapping ``base`` with the dotted names of ``point`` set."""
    out = copy.deepcopy(dict(base))
    for name, value in point.items():
        set_dotted(out, name.split("."), copy.deepcopy(value), f"search space {name!r}")
    return out


def trial_config(algo: str, env_id: str, base: Mapping[str, Any], point: Mapping[str, Any]) -> TrainConfig:
    """The validated training config of one point of the space."""
    return config_from_mapping(algo, env_id, apply_point(base, point))


def check_on_config(space: SearchSpace, algo: str, env_id: str, base: Mapping[str, Any]) -> None:
    """Build the config of every listed value and both bounds of every range, one dimension at a
    time, so that a value the trainer would refuse fails now, naming the space file."""
    for d in space.dimensions:
        for value in d.extremes():
            try:
                trial_config(algo, env_id, base, {d.name: value})
            except ConfigError as exc:
                raise ConfigError(f"{space.source}: {d.name} = {value!r}: {exc}") from None


def tune_space(space: SearchSpace) -> dict[str, Any]:
    """The space as Ray Tune sampling domains (for a Tune searcher such as Optuna)."""
    from ray import tune  # lazy: Ray is optional (the sweep's extra)

    makers = {
        "choice": lambda v: tune.choice(list(v)),
        "uniform": lambda v: tune.uniform(*v),
        "loguniform": lambda v: tune.loguniform(*v),
        "int": lambda v: tune.randint(v[0], v[1] + 1),
    }
    return {d.name: makers[d.kind](d.values) for d in space.dimensions}


def point_label(point: Mapping[str, Any], names: Sequence[str]) -> str:
    """``"learning_rate=0.001 n_epochs=10"``: a point in a few characters a value."""
    def fmt(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)
    return " ".join(f"{n}={fmt(point[n])}" for n in names if n in point)
