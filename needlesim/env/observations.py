"""Observation features of the needle-steering environment.

The paper's state (IV-B) is the 7-D tip pose ``(x, y, z, q1, q2, q3, q4)``. It says nothing
about where the target or the obstacles are, so needlesim offers richer, named modes
built from the features below; ``"paper"`` stays the default.

Features (all float32, concatenated in the order a mode lists them):

========== ==== ======================================================================
name       size meaning (scene frame is the RAS volume frame, mm)
========== ==== ======================================================================
position   3    tip position ``(p - c) / h``: ``c`` centre, ``h`` half-size of the volume
                box, so the volume maps to [-1, 1]; clipped to [-1.5, 1.5] (the last step
                of an episode may leave the volume)
orientation 4   tip quaternion relative to the episode's start frame (the insertion frame
                unless the episode starts tilted, see below), scalar-last, sign chosen so
                ``q4 >= 0``; ``(0, 0, 0, 1)`` at every reset as in the paper
goal_tip   3    target minus tip, in the tip frame (x, y = lateral, +y the bevel side at
                zero roll, z = ahead), divided by ``max_insertion``; clipped to [-2, 2]
goal_distance 1 distance tip-target divided by ``max_insertion``; clipped to [0, 3]
clearance  1    signed clearance of the tip (mm, grid estimate) / ``probe_scale``, [-1, 1]
probes     K*M  signed clearance at ``M`` arc lengths ahead along the arcs of ``K``
                candidate actions ``a_k = -1 + 2k/K`` (what the next steps would sweep if
                the action stayed ``a_k``), / ``probe_scale``, clipped to [-1, 1]; ordered
                action-major
depth      1    insertion so far / ``max_insertion``, [0, 1]
bevel      2    ``(sin, cos)`` of the bevel angle relative to the insertion frame
last_action 1   the previous action in [-1, 1] (0 at reset)
========== ==== ======================================================================

Modes: ``"paper"`` = position, orientation (7); ``"goal"`` = paper + goal_tip,
goal_distance (11); ``"clearance"`` = goal + clearance, probes (12 + K*M, 36 by default);
``"full"`` = clearance + depth, bevel (39 by default); ``"sensing"`` = full + last_action
(40 by default: the obstacle-sensing state of issue 18: clearance probes along the candidate
bevel directions and ahead of the tip, target direction and distance in the tip frame,
insertion so far, last action). A tuple of feature names is a mode too.

**Tilted starts** (:class:`StartFrame`). An episode may start in another orientation than the
insertion frame (an angled insertion). Its ``position`` and ``orientation`` features are then
those of the *virtual* untilted episode: the rigid rotation about the start point that takes
the start frame onto the insertion frame maps the tip to ``s + R (p - s)`` and its frame to
``R q``; the tip-frame features (``goal_tip``, ``goal_distance``, ``bevel``, the increments)
are the same in both, and ``clearance``/``probes`` measure the real anatomy. A policy trained
from untilted starts so sees a tilted start as an untilted one with the target rotated about
the start. For a start in the insertion frame nothing changes, bit for bit.

:func:`batch_observations` builds the same vectors for N needles at once (the vector
environment and the fast policy rollout).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from needlesim.kinematics import INSERTION_QUATERNION, arc_offsets, frame_columns, rotation_matrix

if TYPE_CHECKING:  # pragma: no cover
    from needlesim.env.clearance import GridClearance
    from needlesim.env.config import EnvConfig

__all__ = [
    "FEATURES",
    "OBSERVATION_MODES",
    "ObservationBuilder",
    "StartFrame",
    "batch_observations",
    "observation_layout",
    "relative_quaternion",
    "resolve_features",
]

FEATURES: dict[str, tuple[float, float]] = {
    "position": (-1.5, 1.5),
    "orientation": (-1.0, 1.0),
    "goal_tip": (-2.0, 2.0),
    "goal_distance": (0.0, 3.0),
    "clearance": (-1.0, 1.0),
    "probes": (-1.0, 1.0),
    "depth": (0.0, 1.0),
    "bevel": (-1.0, 1.0),
    "last_action": (-1.0, 1.0),
}
"""Feature name -> (low, high) bounds of its values."""

OBSERVATION_MODES: dict[str, tuple[str, ...]] = {
    "paper": ("position", "orientation"),
    "goal": ("position", "orientation", "goal_tip", "goal_distance"),
    "clearance": ("position", "orientation", "goal_tip", "goal_distance", "clearance", "probes"),
    "full": (
        "position", "orientation", "goal_tip", "goal_distance", "clearance", "probes",
        "depth", "bevel",
    ),
    "sensing": (
        "position", "orientation", "goal_tip", "goal_distance", "clearance", "probes",
        "depth", "bevel", "last_action",
    ),
}
"""Named observation modes; ``"paper"`` is the paper's 7-D state (IV-B)."""

_FIXED_SIZES = {
    "position": 3, "orientation": 4, "goal_tip": 3, "goal_distance": 1,
    "clearance": 1, "depth": 1, "bevel": 2, "last_action": 1,
}


def resolve_features(observation: str | Sequence[str]) -> tuple[str, ...]:
    """Feature names of an observation mode name or of an explicit tuple of features."""
    if isinstance(observation, str):
        if observation not in OBSERVATION_MODES:
            raise ValueError(
                f"observation must be one of {sorted(OBSERVATION_MODES)} or a tuple of "
                f"features from {sorted(FEATURES)}, got {observation!r}"
            )
        return OBSERVATION_MODES[observation]
    names = tuple(observation)
    if not names:
        raise ValueError("observation must name at least one feature")
    unknown = [n for n in names if n not in FEATURES]
    if unknown:
        raise ValueError(f"unknown observation features {unknown}; known: {sorted(FEATURES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"observation features must not repeat, got {names}")
    return names


def observation_layout(
    config: "EnvConfig",
) -> tuple[tuple[str, ...], dict[str, int], np.ndarray, np.ndarray]:
    """(feature names, name -> size, low (D,), high (D,)) of ``config.observation``."""
    features = resolve_features(config.observation)
    probes = config.probe_angles * len(config.probe_distances)
    sizes = {name: _FIXED_SIZES.get(name, probes) for name in features}
    lows: list[float] = []
    highs: list[float] = []
    for name in features:
        low, high = FEATURES[name]
        lows += [low] * sizes[name]
        highs += [high] * sizes[name]
    return features, sizes, np.asarray(lows, dtype=np.float32), np.asarray(highs, dtype=np.float32)


def _conjugate(q: Sequence[float]) -> tuple[float, float, float, float]:
    return (-q[0], -q[1], -q[2], q[3])


_INSERTION_CONJ = _conjugate(INSERTION_QUATERNION)


@dataclass(frozen=True)
class StartFrame:
    """The start pose of an episode that does not start in the insertion frame.

    Attributes:
        position: (3,) start point, mm.
        quaternion: (4,) world start orientation, scalar-last, unit.
        rotation: (3, 3) the rotation ``R`` taking the start frame onto the insertion frame
            (``R = R(q_ins) R(q_start)^T``), applied about ``position``.
    """

    position: np.ndarray
    quaternion: np.ndarray
    rotation: np.ndarray

    @classmethod
    def of(cls, position: Sequence[float], quaternion: Sequence[float]) -> "StartFrame | None":
        """The frame of a start pose, or ``None`` when ``quaternion`` is exactly the insertion
        frame (then every observation is the untilted one, bit for bit)."""
        q = np.asarray(quaternion, dtype=np.float64).reshape(4)
        if tuple(q.tolist()) == tuple(INSERTION_QUATERNION):
            return None
        rotation = rotation_matrix(INSERTION_QUATERNION) @ rotation_matrix(q).T
        return cls(np.asarray(position, dtype=np.float64).reshape(3).copy(), q.copy(), rotation)

    def virtual_position(self, position: np.ndarray) -> np.ndarray:
        """``s + R (p - s)`` of (..., 3) tip positions, mm."""
        return self.position + (np.asarray(position, dtype=np.float64) - self.position) @ self.rotation.T

    def relative(self, world: Sequence[float]) -> tuple[float, float, float, float]:
        """Orientation relative to the start frame, ``conj(q_start) * q_world``, with q4 >= 0."""
        return _relative_to(_conjugate(self.quaternion.tolist()), world)


def _relative_to(conj: Sequence[float], world: Sequence[float]) -> tuple[float, float, float, float]:
    """``conj * world`` (scalar-last), sign chosen so the scalar part is >= 0."""
    ax, ay, az, aw = conj
    bx, by, bz, bw = world
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    if w < 0.0:
        return (-x, -y, -z, -w)
    return (x, y, z, w)


def relative_quaternion(world: Sequence[float]) -> tuple[float, float, float, float]:
    """Orientation relative to the insertion frame, ``conj(q_ins) * q_world``, with q4 >= 0."""
    return _relative_to(_INSERTION_CONJ, world)


class ObservationBuilder:
    """Builds the observation vector of one configuration on one scene.

    Args:
        config: the environment configuration (mode, scales, probes).
        bounds: (2, 3) mm box of the scene volume.
        target: (3,) target point in mm.
        clearance: a :class:`~needlesim.env.clearance.GridClearance` (or any callable
            mapping (N, 3) mm points to (N,) signed clearances in mm with an ``at(point)``
            method for one point); used only by the ``clearance`` and ``probes`` features.
    """

    def __init__(
        self,
        config: "EnvConfig",
        bounds: np.ndarray,
        target: np.ndarray,
        clearance: "GridClearance",
    ) -> None:
        self.config = config
        bounds = np.asarray(bounds, dtype=np.float64)
        self.centre = bounds.mean(axis=0)
        self.half = np.maximum((bounds[1] - bounds[0]) / 2.0, 1e-9)
        self.target = np.asarray(target, dtype=np.float64)
        self.clearance_fn = clearance
        self._probe_local = _probe_points_local(config)
        self.features, self.sizes, self.low, self.high = observation_layout(config)
        self.size = int(sum(self.sizes.values()))

    def normalise_position(self, position: np.ndarray) -> np.ndarray:
        """``(p - c) / h`` of (..., 3) mm points (unclipped, float64)."""
        return (np.asarray(position, dtype=np.float64) - self.centre) / self.half

    def __call__(
        self, position: np.ndarray, quaternion: np.ndarray, bevel: float, depth: float,
        last_action: float = 0.0, start: StartFrame | None = None,
    ) -> np.ndarray:
        """Observation of a tip at ``position`` (3,) mm with world ``quaternion`` (4,),
        absolute ``bevel`` angle (rad), ``depth`` (mm inserted so far) and the previous
        action ``last_action`` in [-1, 1]; ``start``: the episode's tilted start frame
        (``position`` and ``orientation`` are then the virtual untilted episode's)."""
        out = np.empty(self.size, dtype=np.float32)
        frame = None
        i = 0
        for name in self.features:
            n = self.sizes[name]
            if name == "position":
                seen = position if start is None else start.virtual_position(position)
                out[i:i + 3] = (seen - self.centre) / self.half
            elif name == "orientation":
                out[i:i + 4] = (relative_quaternion(quaternion.tolist()) if start is None
                                else start.relative(quaternion.tolist()))
            elif name == "goal_tip":
                if frame is None:
                    frame = frame_columns(quaternion.tolist())
                dx, dy, dz = (self.target - position).tolist()
                scale = 1.0 / self.config.max_insertion
                for j, (cx, cy, cz) in enumerate(frame):
                    out[i + j] = (dx * cx + dy * cy + dz * cz) * scale
            elif name == "goal_distance":
                out[i] = math.dist(self.target.tolist(), position.tolist()) / self.config.max_insertion
            elif name == "clearance":
                out[i] = self.clearance_fn.at(position) / self.config.probe_scale
            elif name == "probes":
                if frame is None:
                    frame = frame_columns(quaternion.tolist())
                out[i:i + n] = self._probes(position, np.array(frame).T, bevel)
            elif name == "depth":
                out[i] = depth / self.config.max_insertion
            elif name == "bevel":
                out[i] = math.sin(bevel)
                out[i + 1] = math.cos(bevel)
            elif name == "last_action":
                out[i] = last_action
            i += n
        np.clip(out, self.low, self.high, out=out)
        return out

    def _probes(self, position: np.ndarray, rotation: np.ndarray, bevel: float) -> np.ndarray:
        if self.config.action_mode == "absolute":
            # Candidate k rolls by beta_k - bevel: Rz(-bevel) applied to the beta_k arcs.
            c, s = math.cos(-bevel), math.sin(-bevel)
            rotation = rotation @ np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))
        points = position + self._probe_local @ rotation.T
        return np.asarray(self.clearance_fn(points), dtype=np.float64) / self.config.probe_scale


def _probe_points_local(config: "EnvConfig") -> np.ndarray:
    """(K*M, 3) tip-frame probe points: candidate rolls ``a_k * max_angle`` (absolute
    mode: relative to the insertion frame, rotated by ``-bevel`` at run time), arcs of
    curvature ``kappa`` at each probe distance."""
    k = config.probe_angles
    angles = (-1.0 + 2.0 * np.arange(k) / k) * config.max_angle
    dy, dz = arc_offsets(np.asarray(config.probe_distances, dtype=np.float64), config.kappa)
    # Roll psi maps the bevel direction +y to (-sin psi, cos psi, 0) (kinematics.arc_points).
    x = -np.sin(angles)[:, None] * dy[None, :]
    y = np.cos(angles)[:, None] * dy[None, :]
    z = np.broadcast_to(dz[None, :], x.shape)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def batch_observations(
    config: "EnvConfig",
    positions: np.ndarray,
    quaternions: np.ndarray,
    bevels: np.ndarray,
    depths: np.ndarray,
    last_actions: np.ndarray,
    centres: np.ndarray,
    halves: np.ndarray,
    targets: np.ndarray,
    clearance: "Callable[[np.ndarray, np.ndarray], np.ndarray] | None" = None,
    tip_clearance: np.ndarray | None = None,
    start_positions: np.ndarray | None = None,
    start_quaternions: np.ndarray | None = None,
) -> np.ndarray:
    """(N, D) float32 observations of N needles, the batched :class:`ObservationBuilder`.

    Args:
        config: the environment configuration (mode, scales, probes).
        positions: (N, 3) mm; quaternions: (N, 4) world, scalar-last.
        bevels, depths, last_actions: (N,) rad, mm, [-1, 1].
        centres, halves: (N, 3) mm, each needle's volume box centre and half-size.
        targets: (N, 3) mm target points.
        clearance: ``f(points (M, 3), rows (M,)) -> (M,)`` signed clearance in mm of points
            that belong to needle ``rows[m]``; needed by the ``clearance`` and ``probes``
            features only.
        tip_clearance: (N,) ``clearance(positions, arange(N))`` if the caller has it already
            (the vector environment's step computes it for ``info["clearance"]``).
        start_positions, start_quaternions: (N, 3) mm and (N, 4) start poses of the episodes
            (:class:`StartFrame`: rows not starting in the insertion frame observe the virtual
            untilted episode); None: every row starts in the insertion frame.
    """
    features, sizes, low, high, local = _batch_layout(config)
    n = positions.shape[0]
    out = np.empty((n, int(sum(sizes.values()))), dtype=np.float64)
    q = quaternions
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    frame = None
    i = 0
    rows = np.arange(n)
    tilted = np.zeros(n, dtype=bool)
    if start_quaternions is not None:
        tilted = np.any(np.asarray(start_quaternions) != np.asarray(INSERTION_QUATERNION), axis=1)
    for name in features:
        size = sizes[name]
        if name == "position":
            out[:, i:i + 3] = (positions - centres) / halves
            if tilted.any():
                out[tilted, i:i + 3] = (_virtual_positions(positions[tilted], start_positions[tilted],
                                                           start_quaternions[tilted]) - centres[tilted]) / halves[tilted]
        elif name == "orientation":
            out[:, i:i + 4] = _relative_quaternion_batch(q)
            if tilted.any():
                out[tilted, i:i + 4] = _relative_quaternion_batch(q[tilted], start_quaternions[tilted])
        elif name in ("goal_tip", "probes") and frame is None:
            frame = _frame_columns_batch(qx, qy, qz, qw)
        if name == "goal_tip":
            d = targets - positions
            for j, (cx, cy, cz) in enumerate(frame):
                out[:, i + j] = (d[:, 0] * cx + d[:, 1] * cy + d[:, 2] * cz) * (1.0 / config.max_insertion)
        elif name == "goal_distance":
            d = targets - positions
            out[:, i] = np.sqrt(np.einsum("ij,ij->i", d, d)) / config.max_insertion
        elif name == "clearance":
            tip = clearance(positions, rows) if tip_clearance is None else tip_clearance
            out[:, i] = tip / config.probe_scale
        elif name == "probes":
            (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = frame
            if config.action_mode == "absolute":
                c, s_ = np.cos(-bevels), np.sin(-bevels)
                # rotation @ Rz(-bevel): new x = c x + s y, new y = -s x + c y.
                x0, x1, x2, y0, y1, y2 = (c * x0 + s_ * y0, c * x1 + s_ * y1, c * x2 + s_ * y2,
                                          c * y0 - s_ * x0, c * y1 - s_ * x1, c * y2 - s_ * x2)
            lx, ly, lz = local[None, :, 0], local[None, :, 1], local[None, :, 2]
            points = np.stack([
                positions[:, 0:1] + lx * x0[:, None] + ly * y0[:, None] + lz * z0[:, None],
                positions[:, 1:2] + lx * x1[:, None] + ly * y1[:, None] + lz * z1[:, None],
                positions[:, 2:3] + lx * x2[:, None] + ly * y2[:, None] + lz * z2[:, None],
            ], axis=-1)  # (N, P, 3)
            values = clearance(points.reshape(-1, 3), np.repeat(rows, local.shape[0]))
            out[:, i:i + size] = values.reshape(n, -1) / config.probe_scale
        elif name == "depth":
            out[:, i] = depths / config.max_insertion
        elif name == "bevel":
            out[:, i] = np.sin(bevels)
            out[:, i + 1] = np.cos(bevels)
        elif name == "last_action":
            out[:, i] = last_actions
        i += size
    return np.clip(out.astype(np.float32), low, high)


@functools.lru_cache(maxsize=64)
def _batch_layout(config: "EnvConfig") -> tuple[tuple[str, ...], dict[str, int], np.ndarray, np.ndarray, np.ndarray]:
    """:func:`observation_layout` and the (P, 3) probe points of ``config`` (a frozen, hashable
    dataclass), computed once per configuration for :func:`batch_observations` (read-only arrays)."""
    features, sizes, low, high = observation_layout(config)
    local = _probe_points_local(config)
    for array in (low, high, local):
        array.setflags(write=False)
    return features, sizes, low, high, local


def _virtual_positions(positions: np.ndarray, starts: np.ndarray, start_quaternions: np.ndarray) -> np.ndarray:
    """Batched :meth:`StartFrame.virtual_position`: (M, 3) tips of episodes started at
    ``starts`` (M, 3) in ``start_quaternions`` (M, 4)."""
    rotation = rotation_matrix(INSERTION_QUATERNION) @ np.swapaxes(rotation_matrix(start_quaternions), -1, -2)
    return starts + np.einsum("mij,mj->mi", rotation, positions - starts)


def _relative_quaternion_batch(q: np.ndarray, start_quaternions: np.ndarray | None = None) -> np.ndarray:
    """Batched :func:`relative_quaternion` of (N, 4) world quaternions (relative to the
    insertion frame, or to each row's start orientation)."""
    if start_quaternions is None:
        ax, ay, az, aw = _INSERTION_CONJ
    else:
        ax, ay, az, aw = -start_quaternions[:, 0], -start_quaternions[:, 1], -start_quaternions[:, 2], start_quaternions[:, 3]
    bx, by, bz, bw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    out = np.stack([x, y, z, w], axis=1)
    return np.where((w < 0.0)[:, None], -out, out)


def _frame_columns_batch(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, qw: np.ndarray) -> tuple:
    """Batched :func:`_frame_columns`: three axes, each a tuple of three (N,) arrays."""
    return (
        (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qz * qw), 2.0 * (qx * qz - qy * qw)),
        (2.0 * (qx * qy - qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qx * qw)),
        (2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)),
    )
