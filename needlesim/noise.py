"""Execution noise: the needle does not do exactly what the kinematic model says.

:class:`ExecutionNoise` holds the parameters (all 0: the exact model, the default of every
environment and planner); :func:`resolve_noise` turns ``"none"``, ``"default"`` (the
documented preset :data:`DEFAULT_NOISE`) or a mapping of the parameters into one.
What each parameter perturbs, per needle:

- ``curvature_insertion_sd``: the curvature of every step of one insertion is scaled by
  ``s = exp(sd * z)``, ``z ~ N(0, 1)`` drawn once per insertion (the needle-tissue pair bends
  more or less than calibrated; the median scale is 1);
- ``curvature_step_sd``: and by ``exp(sd * z)`` drawn afresh for every step (local
  inhomogeneity);
- ``roll_sd`` (rad): the tip's roll misses the commanded roll by ``N(0, sd)`` per step;
- ``roll_lag`` in [0, 1): torsional lag of the tip behind the base. The tip turns by
  ``(1 - lag) * (commanded + pending)`` and the rest stays pending for the next step, so a
  roll is followed late but in full (a first-order lag, per step);
- ``insertion_sd`` (mm): the inserted length of a step is ``step_length + N(0, sd)``,
  clipped to [0.5, 1.5] x ``step_length`` (the depth the robot counts stays the commanded one);
- ``tracking_position_sd`` (mm, per axis) and ``tracking_angle_sd`` (rad, per body axis of a
  small rotation): the tip pose the controller observes (what a policy sees, what a
  replanner starts from) is the true pose with this Gaussian error, drawn afresh per reading.

Everything is drawn from one ``numpy.random.Generator`` in a fixed order (the insertion scale
at :meth:`ExecutionNoise.start`; per step the curvature, roll and length draws; per reading
the tracking draws), so the same seed and the same actions give the same trajectory.
The functions are batched: every array has one row per needle.

Sources of the preset (docs/environment.md, "Execution noise"): tracking error as an
electromagnetic tracker's (NDI Aurora, 0.5-0.7 mm RMS position, ~0.3 deg orientation; the
tracker Patil et al. T-RO 2014 replanned with); curvature varying between insertions and
layers (Moreira & Misra 2015 estimate curvature online because it differs between phantom
layers and insertions); roll error/lag from torsion of a long thin shaft (Reed et al. 2011
model it, the size here is an assumption). Magnitudes not found in a source are labelled as
assumptions there.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from needlesim.kinematics import quaternion_multiply
from needlesim.task import check_number

__all__ = ["DEFAULT_NOISE", "NOISE_PRESETS", "ExecutionNoise", "NoiseState", "resolve_noise"]


@dataclass(frozen=True)
class ExecutionNoise:
    """Parameters of the execution noise (see the module docstring; all >= 0, finite).

    Attributes:
        curvature_insertion_sd: log-sd of the per-insertion curvature scale (unitless).
        curvature_step_sd: log-sd of the per-step curvature scale (unitless).
        roll_sd: sd of the per-step roll error, rad.
        roll_lag: fraction of the roll the tip lags per step, in [0, 1).
        insertion_sd: sd of the inserted length per step, mm.
        tracking_position_sd: sd of the tracked tip position per axis, mm.
        tracking_angle_sd: sd of the tracked tip orientation per body axis, rad.
    """

    curvature_insertion_sd: float = 0.0
    curvature_step_sd: float = 0.0
    roll_sd: float = 0.0
    roll_lag: float = 0.0
    insertion_sd: float = 0.0
    tracking_position_sd: float = 0.0
    tracking_angle_sd: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = check_number("execution_noise", f.name, getattr(self, f.name), sign=">=0")
            object.__setattr__(self, f.name, value)
        if self.roll_lag >= 1.0:
            raise ValueError(f"execution_noise.roll_lag must be < 1 (1: the tip never turns), got {self.roll_lag!r}")

    @property
    def active(self) -> bool:
        """Whether any parameter is non-zero."""
        return any(getattr(self, f.name) != 0.0 for f in dataclasses.fields(self))

    @property
    def tracks(self) -> bool:
        """Whether the observed tip pose differs from the true one."""
        return self.tracking_position_sd > 0.0 or self.tracking_angle_sd > 0.0

    def to_dict(self) -> dict[str, float]:
        """The parameters as a plain dict (the mapping form :func:`resolve_noise` reads)."""
        return dataclasses.asdict(self)

    # ------------------------------------------------------------------ sampling
    def start(self, rng: np.random.Generator, n: int = 1) -> "NoiseState":
        """The state of ``n`` new insertions (draws their curvature scales)."""
        scale = np.exp(self.curvature_insertion_sd * rng.standard_normal(n))
        return NoiseState(scale=scale, pending=np.zeros(n))

    def perturb(self, rng: np.random.Generator, state: "NoiseState", rows: np.ndarray, rolls: np.ndarray,
                length: float, kappas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(true rolls (M,) rad, true lengths (M,) mm, true curvatures (M,) mm^-1) of one
        commanded step of needles ``rows`` (M,) with commanded ``rolls``, ``length`` and
        ``kappas`` (M,); updates the lag state of those rows."""
        m = len(rows)
        kappas = np.asarray(kappas, dtype=np.float64) * state.scale[rows]
        step_z = rng.standard_normal(m)
        roll_z = rng.standard_normal(m)
        length_z = rng.standard_normal(m)
        if self.curvature_step_sd:
            kappas = kappas * np.exp(self.curvature_step_sd * step_z)
        wanted = np.asarray(rolls, dtype=np.float64) + state.pending[rows]
        turned = (1.0 - self.roll_lag) * wanted
        state.pending[rows] = wanted - turned
        true_rolls = turned + self.roll_sd * roll_z
        lengths = np.clip(length + self.insertion_sd * length_z, 0.5 * length, 1.5 * length)
        return true_rolls, lengths, kappas

    def track(self, rng: np.random.Generator, positions: np.ndarray,
              quaternions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tracked poses ((M, 3) mm, (M, 4) unit quaternions) of true poses (M, 3), (M, 4):
        position + N(0, sd) per axis, orientation times a small body-frame rotation."""
        m = positions.shape[0]
        position_z = rng.standard_normal((m, 3))
        angle_z = rng.standard_normal((m, 3))
        tracked_p = positions + self.tracking_position_sd * position_z
        if self.tracking_angle_sd == 0.0:
            return tracked_p, quaternions.copy()
        rotation = self.tracking_angle_sd * angle_z
        angle = np.linalg.norm(rotation, axis=1)
        half = 0.5 * angle
        axis_scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-12), 0.5)
        delta = np.concatenate([rotation * axis_scale[:, None], np.cos(half)[:, None]], axis=1)
        tracked_q = quaternion_multiply(quaternions, delta)
        tracked_q /= np.linalg.norm(tracked_q, axis=1, keepdims=True)
        return tracked_p, tracked_q


@dataclass
class NoiseState:
    """Per-insertion noise state of N needles: ``scale`` (N,) curvature scale of each
    insertion, ``pending`` (N,) rad of roll the tip still lags behind."""

    scale: np.ndarray
    pending: np.ndarray

    def restart(self, noise: ExecutionNoise, rng: np.random.Generator, rows: np.ndarray) -> None:
        """New insertions for needles ``rows`` (fresh curvature scales, no pending roll)."""
        fresh = noise.start(rng, len(rows))
        self.scale[rows] = fresh.scale
        self.pending[rows] = 0.0


DEFAULT_NOISE = ExecutionNoise(
    curvature_insertion_sd=0.10,
    curvature_step_sd=0.05,
    roll_sd=math.radians(3.0),
    roll_lag=0.1,
    insertion_sd=0.1,
    tracking_position_sd=0.5,
    tracking_angle_sd=math.radians(0.5),
)
"""The ``"default"`` preset (sources and assumptions in docs/environment.md): 10 % curvature
spread between insertions and 5 % per step, 3 deg roll error and 10 % torsional lag per
step, 0.1 mm insertion error per 5 mm step, 0.5 mm / 0.5 deg tracking error."""

NOISE_PRESETS: dict[str, ExecutionNoise] = {"none": ExecutionNoise(), "default": DEFAULT_NOISE}
"""Named presets: ``"none"`` (the exact model) and ``"default"``."""


def resolve_noise(spec: Any) -> ExecutionNoise:
    """``spec`` (a preset name, a mapping of :class:`ExecutionNoise` fields, or an
    ExecutionNoise) as an ExecutionNoise.

    Raises:
        ValueError: for an unknown preset or key, or a negative / NaN / infinite parameter.
    """
    if isinstance(spec, ExecutionNoise):
        return spec
    if isinstance(spec, str):
        if spec not in NOISE_PRESETS:
            raise ValueError(f"execution_noise: unknown preset {spec!r}; known: {sorted(NOISE_PRESETS)}")
        return NOISE_PRESETS[spec]
    if isinstance(spec, Mapping):
        names = {f.name for f in dataclasses.fields(ExecutionNoise)}
        unknown = sorted(set(spec) - names)
        if unknown:
            raise ValueError(f"execution_noise: unknown parameters {unknown}; known: {sorted(names)}")
        return ExecutionNoise(**dict(spec))
    raise ValueError(f"execution_noise must be a preset name, a mapping or an ExecutionNoise, got {spec!r}")
