"""Reward terms and step events of the needle-steering task (paper III-B3).

One step sweeps an arc of ``length`` mm and curvature ``kappa``. Three events can happen on
it, each at a *fraction* of the step in [0, 1]: the swept needle hits an obstacle
(``needlesim.collision.check_step``), the arc enters the target sphere (closed form below,
exact for the arc, not sampled), and the tip ends outside the volume. The first of
obstacle/target along the arc ends the episode and the other is ignored; leaving the
volume counts only if neither happened (obstacles and the target lie inside the volume,
so they come first). Reaching ``max_insertion`` ends an episode no event ended.

The five terms (defaults are the paper's, :class:`~needlesim.env.config.RewardWeights`):
``distance`` (+1 closer / -1 otherwise, tip-to-target distance after vs before the step),
``out_of_bounds`` (-1), ``obstacle`` (-1000), ``tumor`` (+1000, once per episode by
default) and ``target`` (+10000). The step reward is their sum.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from needlesim.env.config import RewardWeights
from needlesim.kinematics import frame_columns, rotation_matrix

__all__ = [
    "TERMINATIONS",
    "arc_sphere_entry",
    "arc_sphere_entry_batch",
    "arc_sphere_entry_local",
    "clearance_term",
    "decide_termination",
    "reward_terms",
    "rolled_frame",
]

TERMINATIONS = ("target", "obstacle", "out_of_bounds", "max_depth")
"""Values of ``info["termination"]`` besides ``None`` (episode still running)."""

_STRAIGHT = 1e-8


def rolled_frame(quaternion: Sequence[float], roll: float) -> tuple[tuple[float, ...], ...]:
    """Columns ``(x, y, z)`` of the tip frame after rolling ``roll`` rad about its +z axis.

    Plain floats (this runs once per environment step): the columns of
    :func:`needlesim.kinematics.frame_columns`, the first two turned by the roll.
    """
    x0, y0, z0 = frame_columns(quaternion)
    c, s = math.cos(roll), math.sin(roll)
    x1 = (c * x0[0] + s * y0[0], c * x0[1] + s * y0[1], c * x0[2] + s * y0[2])
    y1 = (c * y0[0] - s * x0[0], c * y0[1] - s * x0[1], c * y0[2] - s * x0[2])
    return x1, y1, z0


def arc_sphere_entry(
    start: Sequence[float],
    frame: Sequence[Sequence[float]],
    centre: Sequence[float],
    radius: float,
    length: float,
    kappa: float,
) -> float:
    """Fraction in [0, 1] of a step's arc at which it first enters a sphere, or ``inf``.

    Args:
        start: (3,) mm start of the arc (the tip before the step).
        frame: the rolled tip frame's columns ``(x, y, z)`` (:func:`rolled_frame`): the arc
            leaves along ``z`` and bends toward ``y``.
        centre: (3,) mm sphere centre; ``radius`` in mm.
        length: arc length in mm; ``kappa`` curvature in mm^-1.

    Exact for the circular arc: with ``t`` the centre in the rolled frame, the squared
    distance along the arc is ``|c - t|^2 + R^2 - 2 R rho cos(phi - phi*)`` (``c`` the
    circle's centre, ``R = 1/kappa``), solved in closed form for ``phi``.
    """
    dx, dy, dz = centre[0] - start[0], centre[1] - start[1], centre[2] - start[2]
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = frame
    tx = dx * ax + dy * ay + dz * az
    ty = dx * bx + dy * by + dz * bz
    tz = dx * cx + dy * cy + dz * cz
    r2 = radius * radius
    if tx * tx + ty * ty + tz * tz <= r2:
        return 0.0
    if kappa * length < _STRAIGHT:
        disc = tz * tz - (tx * tx + ty * ty + tz * tz) + r2
        if disc < 0.0:
            return math.inf
        s = tz - math.sqrt(disc)
        return s / length if 0.0 <= s <= length else math.inf
    big_r = 1.0 / kappa
    a = big_r - ty
    rho = math.hypot(a, tz)
    if rho == 0.0:  # sphere centred on the circle's centre: every point at distance R
        return 0.0 if big_r * big_r <= r2 else math.inf
    w2 = tx * tx + a * a + tz * tz
    cos_limit = (w2 + big_r * big_r - r2) / (2.0 * big_r * rho)
    if cos_limit > 1.0:
        return math.inf
    phi = (math.atan2(tz, a) - math.acos(max(cos_limit, -1.0))) % (2.0 * math.pi)
    angle = kappa * length
    return phi / angle if phi <= angle else math.inf


def arc_sphere_entry_batch(
    start: np.ndarray,
    frame: np.ndarray,
    centre: np.ndarray,
    radius: float,
    length: float,
    kappa: float,
) -> np.ndarray:
    """Vectorised :func:`arc_sphere_entry`: ``start`` (N, 3), ``frame`` (N, 3, 3),
    ``centre`` (N, 3) -> (N,) fractions (``inf`` where the arc misses the sphere)."""
    d = np.asarray(centre, dtype=np.float64) - np.asarray(start, dtype=np.float64)
    t = np.einsum("ni,nij->nj", d, np.asarray(frame, dtype=np.float64))
    return arc_sphere_entry_local(t[:, 0], t[:, 1], t[:, 2], radius, length, kappa)


def arc_sphere_entry_local(
    tx: np.ndarray, ty: np.ndarray, tz: np.ndarray, radius: float, length: float, kappa: float,
) -> np.ndarray:
    """:func:`arc_sphere_entry_batch` from the sphere centres already in each step's rolled
    tip frame: ``(tx, ty, tz)`` (N,) mm each (``t = frame^T (centre - start)``) -> (N,)
    fractions (``inf`` where the arc misses the sphere). ``length`` and ``kappa`` may be (N,)
    arrays (one per step: the execution-noise form; every such step is taken as an arc, a
    curvature below 1e-9 mm^-1 as 1e-9)."""
    r2 = radius * radius
    t2 = tx * tx + ty * ty + tz * tz
    out = np.full(tx.shape[0], np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        if np.ndim(kappa) or np.ndim(length):
            _arc_entries(tx, ty, tz, r2, np.broadcast_to(length, tx.shape),
                         np.broadcast_to(np.maximum(kappa, 1e-9), tx.shape), out)
        elif kappa * length < _STRAIGHT:
            disc = tz * tz - t2 + r2
            s = tz - np.sqrt(np.where(disc >= 0.0, disc, np.nan))
            ok = (disc >= 0.0) & (s >= 0.0) & (s <= length)
            out[ok] = s[ok] / length
        else:
            _arc_entries(tx, ty, tz, r2, np.broadcast_to(length, tx.shape), np.broadcast_to(kappa, tx.shape), out)
    out[t2 <= r2] = 0.0
    return out


def _arc_entries(tx: np.ndarray, ty: np.ndarray, tz: np.ndarray, r2: float, length: np.ndarray,
                 kappa: np.ndarray, out: np.ndarray) -> None:
    """The arc case of :func:`arc_sphere_entry_local` (lengths and curvatures (N,), > 0):
    writes the entry fractions into ``out`` where the arc enters the sphere."""
    big_r = 1.0 / kappa
    a = big_r - ty
    rho = np.hypot(a, tz)
    w2 = tx * tx + a * a + tz * tz
    cos_limit = (w2 + big_r * big_r - r2) / (2.0 * big_r * rho)
    phi = np.mod(np.arctan2(tz, a) - np.arccos(np.clip(cos_limit, -1.0, 1.0)), 2.0 * np.pi)
    angle = kappa * length
    ok = (rho > 0.0) & (cos_limit <= 1.0) & (phi <= angle)
    out[ok] = phi[ok] / angle[ok]
    centred = rho == 0.0
    out[centred & (big_r * big_r <= r2)] = 0.0


def decide_termination(
    collision_fraction: float, target_fraction: float, left_volume: bool, at_max_depth: bool
) -> str | None:
    """Termination reason of a step from its events (fractions ``inf`` when absent)."""
    if target_fraction <= 1.0 and target_fraction <= collision_fraction:
        return "target"
    if collision_fraction <= 1.0:
        return "obstacle"
    if left_volume:
        return "out_of_bounds"
    if at_max_depth:
        return "max_depth"
    return None


def reward_terms(
    weights: RewardWeights, *, closer: bool, termination: str | None, tumor: bool,
    clearance: float = math.inf,
) -> dict[str, float]:
    """The five terms of one step; ``tumor`` says whether the tumor term is paid now. With
    clearance shaping on (``weights.clearance != 0``) a sixth, ``"clearance"``: see
    :func:`clearance_term` (``clearance`` is the grid clearance in mm where the step ends)."""
    terms = {
        "distance": weights.closer if closer else weights.away,
        "out_of_bounds": weights.out_of_bounds if termination == "out_of_bounds" else 0.0,
        "obstacle": weights.obstacle if termination == "obstacle" else 0.0,
        "tumor": weights.tumor if tumor else 0.0,
        "target": weights.target if termination == "target" else 0.0,
    }
    if weights.clearance != 0.0:
        terms["clearance"] = float(clearance_term(weights, clearance))
    return terms


def clearance_term(weights: RewardWeights, clearance: float | np.ndarray) -> float | np.ndarray:
    """``weights.clearance * clip(1 - clearance / margin, 0, 1)``: the clearance-shaped term
    (0 at or beyond the margin, the full weight at contact or inside)."""
    scale = np.clip(1.0 - np.asarray(clearance, dtype=np.float64) / weights.clearance_margin, 0.0, 1.0)
    return weights.clearance * scale


_RELABEL_KEYS = (
    "goal_scale", "goal_offset", "step_start", "roll", "collision_fraction", "left_volume",
    "reward_terms",
)


def _as_info_list(info: Any, n: int) -> list[Mapping[str, Any]]:
    if isinstance(info, Mapping):
        return [info] * n
    infos = list(np.asarray(info, dtype=object).reshape(-1))
    if len(infos) != n:
        raise ValueError(f"info must be a dict or {n} dicts, got {len(infos)}")
    return infos


def relabelled_reward(
    weights: RewardWeights,
    achieved_goal: np.ndarray,
    desired_goal: np.ndarray,
    info: Any,
    *,
    step_length: float,
    kappa: float,
    target_radius: float,
) -> np.ndarray:
    """Step rewards for goals (hindsight relabelling), vectorised over a batch.

    ``achieved_goal`` / ``desired_goal`` are (N, 3) (or (3,)) normalised positions
    ``(p - goal_offset) / goal_scale``; ``info`` is one info dict or N of them, each with
    ``goal_offset``, ``goal_scale``, ``step_start`` (the 7-D world pose before the step),
    ``roll``, ``collision_fraction`` and ``left_volume`` (the goal-independent events) and
    ``reward_terms["tumor"]``. The distance and target terms are recomputed for the desired
    goal (target entry by the exact arc test), the obstacle and out-of-bounds terms follow
    from the stored events with the same precedence as the environment, and the tumor term
    is taken from ``info`` (it depends on the anatomy, not on the goal).
    """
    achieved = np.asarray(achieved_goal, dtype=np.float64)
    desired = np.asarray(desired_goal, dtype=np.float64)
    single = achieved.ndim == 1
    achieved = achieved.reshape(-1, 3)
    desired = desired.reshape(-1, 3)
    if achieved.shape != desired.shape:
        raise ValueError(
            f"achieved_goal and desired_goal must have the same shape, got "
            f"{achieved.shape} and {desired.shape}"
        )
    n = achieved.shape[0]
    infos = _as_info_list(info, n)
    missing = [key for key in _RELABEL_KEYS if key not in infos[0]] if n else []
    if missing:
        raise ValueError(
            f"info lacks {missing}: relabelled rewards need each transition's info (the "
            "obstacle and out-of-bounds events do not follow from the goals); with SB3 use "
            'HerReplayBuffer with replay_buffer_kwargs={"copy_info_dict": True}'
        )
    scale = np.array([i["goal_scale"] for i in infos], dtype=np.float64)
    offset = np.array([i["goal_offset"] for i in infos], dtype=np.float64)
    start = np.array([i["step_start"] for i in infos], dtype=np.float64)
    rolls = np.array([i["roll"] for i in infos], dtype=np.float64)
    collision = np.array([i["collision_fraction"] for i in infos], dtype=np.float64)
    left = np.array([bool(i["left_volume"]) for i in infos])
    tumor = np.array([float(i["reward_terms"]["tumor"]) + float(i["reward_terms"].get("clearance", 0.0))
                      for i in infos])
    goal_mm = desired * scale + offset
    tip_mm = achieved * scale + offset
    previous = np.linalg.norm(goal_mm - start[:, :3], axis=1)
    now = np.linalg.norm(goal_mm - tip_mm, axis=1)
    c, s = np.cos(rolls), np.sin(rolls)
    rz = np.zeros((n, 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    frames = rotation_matrix(start[:, 3:]) @ rz
    entry = arc_sphere_entry_batch(start[:, :3], frames, goal_mm, target_radius, step_length, kappa)
    target = (entry <= 1.0) & (entry <= collision)
    obstacle = ~target & (collision <= 1.0)
    out = ~target & ~obstacle & left
    reward = np.where(now < previous, weights.closer, weights.away)
    reward = reward + np.where(target, weights.target, 0.0) + np.where(obstacle, weights.obstacle, 0.0)
    reward = reward + np.where(out, weights.out_of_bounds, 0.0) + tumor
    return reward[0] if single else reward
