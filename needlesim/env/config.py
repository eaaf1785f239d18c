"""Configuration of the needle-steering environment (paper III-B2..III-B4, IV-B).

Every default is the paper's value; each field says where it comes from. The dataclasses
are frozen and hold only plain values, so an :class:`EnvConfig` pickles and can be
written to / read from YAML or JSON through :meth:`EnvConfig.to_dict` /
:meth:`EnvConfig.from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from needlesim.env.observations import resolve_features
from needlesim.noise import ExecutionNoise, resolve_noise
from needlesim.task import CURVATURE_MODELS, PAPER_TASK, TaskSpec, check_number, max_steps
from needlesim.tissue import TissueTable, resolve_tissue_model

__all__ = [
    "ACTION_MODES",
    "CURVATURE_MODELS",
    "START_SIDES",
    "TUMOR_REWARD_MODES",
    "EnvConfig",
    "RewardWeights",
]

ACTION_MODES = ("absolute", "increment")
"""``"absolute"``: the action is the bevel angle relative to the insertion frame (the tip
rolls by the change of the action); ``"increment"``: the action is the roll itself."""

START_SIDES = ("either", "left", "right", "tumor")
"""Sides of the midline the start region may use (paper III-B4; ``"tumor"`` is its
future-work item (1): start on the tumor's side)."""

START_FILTERS = ("any", "reachable")
"""Which drawn start points an episode may use: ``"any"`` (the paper) or ``"reachable"``
(only starts from which the target sphere passes the curvature and depth tests of
:mod:`needlesim.reachability` and that the solvability oracle does not prove unsolvable)."""

TUMOR_REWARD_MODES = ("once", "per_step")
"""When the tumor reward is paid: on the first step that enters the tumor (default) or on
every step that ends inside it."""


@dataclass(frozen=True)
class RewardWeights:
    """The five reward terms of paper III-B3; each value is what the term pays.

    Attributes:
        closer: paid when the tip ends a step closer to the target (paper: +1).
        away: paid when the tip ends a step farther from (or as far from) the target
            (paper: -1).
        out_of_bounds: paid when the tip leaves the volume (paper: -1).
        obstacle: paid when the swept step hits a ventricle or vessel (paper: -1000).
        tumor: paid when the tip enters the tumor (paper: +1000); see ``tumor_mode``.
        target: paid when the tip reaches the 5 mm target sphere (paper: +10000).
        tumor_mode: ``"once"`` (default) pays ``tumor`` on the first step of an episode that
            enters the tumor; ``"per_step"`` pays it on every step that ends inside the
            tumor. The paper does not say; "once" is the default because a per-step bonus
            lets a policy earn more by wandering inside the tumor (ten steps inside pay as
            much as the target) than by reaching the target, which the paper's ordering of
            the terms (target 10x tumor) says it must prefer.
        clearance: clearance shaping (needlesim extension, the paper's section V "other
            reward functions"): paid, scaled by ``max(0, 1 - c / clearance_margin)``, on every
            step that ends with grid clearance ``c`` mm below ``clearance_margin``; e.g.
            ``-10`` pays -10 at contact and -5 halfway. 0 (default, the paper) leaves the term
            out of ``reward_terms``.
        clearance_margin: mm below which the clearance term is paid (> 0).
    """

    closer: float = 1.0
    away: float = -1.0
    out_of_bounds: float = -1.0
    obstacle: float = -1000.0
    tumor: float = 1000.0
    target: float = 10000.0
    tumor_mode: str = "once"
    clearance: float = 0.0
    clearance_margin: float = 5.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "tumor_mode":
                check_number("RewardWeights", f.name, getattr(self, f.name))
        check_number("RewardWeights", "clearance_margin", self.clearance_margin, sign=">0")
        if self.tumor_mode not in TUMOR_REWARD_MODES:
            raise ValueError(
                f"RewardWeights.tumor_mode must be one of {TUMOR_REWARD_MODES}, "
                f"got {self.tumor_mode!r}"
            )


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a :class:`~needlesim.env.NeedleSteeringEnv` task.

    Attributes:
        observation: observation mode name (see :data:`needlesim.env.observations.OBSERVATION_MODES`;
            ``"paper"``, the paper's 7-D state (IV-B), by default) or a tuple of feature names.
        action_mode: ``"absolute"`` (default) or ``"increment"``, see :data:`ACTION_MODES`.
        max_angle: the action ``Box(-1, 1)`` is scaled by this many rad (paper III-B2:
            the bevel rotation angle lies in [-pi, pi]).
        reward: the reward terms (paper III-B3).
        step_length, kappa, max_insertion, target_radius, needle_radius: the task
            (:class:`needlesim.task.TaskSpec`, whose defaults are the paper's): insertion per
            step (mm), needle curvature (mm^-1; the largest for the variable needle), total
            insertion that ends the episode (mm), target sphere radius (mm), needle radius for
            the swept collision check (mm).
        curvature_model: ``"constant"`` (the paper: every step bends at ``kappa``) or
            ``"variable"`` (needlesim extension, duty-cycled insertion: the action gains a
            second component ``a`` in [-1, 1], the duty cycle ``u = (a + 1) / 2``, and the
            step bends at ``u * kappa``; ``u = 0`` is a straight step).
        start_side: side of the midline for start points, one of :data:`START_SIDES`
            (paper III-B4: ``"either"``).
        start_width: left-right size of the start region in mm (paper III-B4, Fig. 3: 35).
        start_length: anterior-posterior size of the start region in mm (paper: 100).
        midline_gap: mm left free on each side of the midline (paper: 15).
        start_filter: ``"any"`` (the paper: every start of the region) or ``"reachable"``
            (needlesim extension: redraw, up to 64 candidates, until the target is not ruled
            out by the 100 mm turning radius and the 150 mm depth, nor by the solvability
            oracle's connectivity test at the start's voxel column (judged once per scene
            and column, 4-voxel cells); with the tip fixed pointing inferior most starts of
            the paper's region cannot reach the target).
        probe_angles: number of candidate actions the clearance probes look along
            (needlesim extension; not in the paper).
        probe_distances: arc lengths in mm ahead of the tip at which each candidate arc is
            probed (needlesim extension).
        probe_scale: clearance in mm that maps to 1 in the probe features (clipped to
            [-1, 1]; needlesim extension).
        render_width, render_height: frame size in pixels for ``render_mode="rgb_array"``.
        tissue_model: ``"uniform"`` (default, the paper: every step bends at ``kappa``),
            ``"labels"`` (needlesim extension: each step bends at the curvature of the tissue
            class at the tip, :data:`needlesim.tissue.DEFAULT_TISSUE_TABLE`; ``kappa`` is then
            the needle's largest curvature 1/R_min) or a table ``{class: curvature mm^-1}``
            (every class of :data:`needlesim.tissue.TISSUE_CLASSES`, each in (0, kappa]).
            Held as a :class:`~needlesim.tissue.TissueTable` when a table is given.
        execution_noise: ``"none"`` (default: the exact model), ``"default"`` (the preset
            :data:`needlesim.noise.DEFAULT_NOISE`) or a mapping of
            :class:`~needlesim.noise.ExecutionNoise` parameters (held as one): the true needle
            bends, rolls and inserts with seeded errors and the observation is built from the
            tracked (noisy) tip pose (:mod:`needlesim.noise`).
    """

    observation: str | tuple[str, ...] = "paper"
    action_mode: str = "absolute"
    max_angle: float = math.pi
    reward: RewardWeights = field(default_factory=RewardWeights)
    step_length: float = PAPER_TASK.step_length
    kappa: float = PAPER_TASK.kappa
    curvature_model: str = PAPER_TASK.curvature_model
    max_insertion: float = PAPER_TASK.max_insertion
    target_radius: float = PAPER_TASK.target_radius
    needle_radius: float = PAPER_TASK.needle_radius
    start_side: str = "either"
    start_width: float = 35.0
    start_length: float = 100.0
    midline_gap: float = 15.0
    start_filter: str = "any"
    probe_angles: int = 8
    probe_distances: tuple[float, ...] = (5.0, 10.0, 20.0)
    probe_scale: float = 20.0
    render_width: int = 640
    render_height: int = 480
    tissue_model: str | TissueTable = "uniform"
    execution_noise: str | ExecutionNoise = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.tissue_model, str) or self.tissue_model not in ("uniform", "labels"):
            object.__setattr__(self, "tissue_model", resolve_tissue_model(self.tissue_model, self.kappa))
        else:
            resolve_tissue_model(self.tissue_model, self.kappa)  # "labels": the default table fits kappa
        if not isinstance(self.execution_noise, str):
            object.__setattr__(self, "execution_noise", resolve_noise(self.execution_noise))
        else:
            resolve_noise(self.execution_noise)  # raises on an unknown preset
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {self.action_mode!r}")
        if self.start_side not in START_SIDES:
            raise ValueError(f"start_side must be one of {START_SIDES}, got {self.start_side!r}")
        if self.curvature_model not in CURVATURE_MODELS:
            raise ValueError(f"curvature_model must be one of {CURVATURE_MODELS}, got {self.curvature_model!r}")
        if self.curvature_model == "variable" and not self.kappa > 0:
            raise ValueError(f"kappa (the variable needle's kappa_max) must be > 0, got {self.kappa!r}")
        if self.start_filter not in START_FILTERS:
            raise ValueError(f"start_filter must be one of {START_FILTERS}, got {self.start_filter!r}")
        if not isinstance(self.reward, RewardWeights):
            raise TypeError(f"reward must be a RewardWeights, got {type(self.reward).__name__}")
        for name in ("max_angle", "step_length", "max_insertion", "target_radius",
                     "start_width", "start_length", "probe_scale"):
            check_number("EnvConfig", name, getattr(self, name), sign=">0")
        for name in ("kappa", "needle_radius", "midline_gap"):
            check_number("EnvConfig", name, getattr(self, name), sign=">=0")
        if self.max_insertion < self.step_length:
            raise ValueError(
                f"max_insertion ({self.max_insertion}) must be >= step_length ({self.step_length})"
            )
        if not isinstance(self.probe_angles, int) or self.probe_angles < 1:
            raise ValueError(f"probe_angles must be an int >= 1, got {self.probe_angles!r}")
        distances = tuple(float(d) for d in self.probe_distances)
        if not distances:
            raise ValueError("probe_distances must not be empty")
        for d in distances:
            check_number("EnvConfig", "probe_distances entry", d, sign=">0")
        object.__setattr__(self, "probe_distances", distances)
        for name in ("render_width", "render_height"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if isinstance(self.observation, list):
            object.__setattr__(self, "observation", tuple(self.observation))
        resolve_features(self.observation)  # raises on an unknown mode or feature

    @property
    def task(self) -> TaskSpec:
        """The task part of this config (needle, insertion limit, target sphere)."""
        return TaskSpec(
            step_length=self.step_length, kappa=self.kappa, curvature_model=self.curvature_model,
            max_insertion=self.max_insertion, target_radius=self.target_radius, needle_radius=self.needle_radius,
        )

    @property
    def tissue(self) -> TissueTable | None:
        """The tissue curvature table (None for ``tissue_model="uniform"``)."""
        return resolve_tissue_model(self.tissue_model, self.kappa)

    @property
    def noise(self) -> ExecutionNoise | None:
        """The execution noise, None when every parameter is 0 (``"none"``)."""
        noise = resolve_noise(self.execution_noise)
        return noise if noise.active else None

    @property
    def max_steps(self) -> int:
        """The episode's step limit, :attr:`needlesim.task.TaskSpec.max_steps` (30 for the
        paper's 150 mm / 5 mm); the environment ends every episode by then."""
        return max_steps(self.max_insertion, self.step_length)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON/YAML-able), the inverse of :meth:`from_dict`."""
        data = dataclasses.asdict(self)
        data["probe_distances"] = list(self.probe_distances)
        if isinstance(self.observation, tuple):
            data["observation"] = list(self.observation)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "EnvConfig":
        """Build from a plain dict; ``reward`` may be a nested dict. Unknown keys raise."""
        if not isinstance(data, Mapping):
            raise TypeError(f"data must be a mapping, got {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown EnvConfig keys: {unknown}; known: {sorted(names)}")
        kwargs = dict(data)
        if isinstance(kwargs.get("reward"), Mapping):
            reward_names = {f.name for f in dataclasses.fields(RewardWeights)}
            bad = sorted(set(kwargs["reward"]) - reward_names)
            if bad:
                raise ValueError(f"unknown RewardWeights keys: {bad}; known: {sorted(reward_names)}")
            kwargs["reward"] = RewardWeights(**kwargs["reward"])
        if "probe_distances" in kwargs:
            kwargs["probe_distances"] = tuple(kwargs["probe_distances"])
        if isinstance(kwargs.get("observation"), list):
            kwargs["observation"] = tuple(kwargs["observation"])
        return cls(**kwargs)
