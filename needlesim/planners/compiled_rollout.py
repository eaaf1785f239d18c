"""The compiled policy rollout's driver: tables for the kernel, the exact checks, the records.

:func:`compiled_rollout` returns what :func:`needlesim.planners.rollout.rollout` returns (one
record per needle and the wall time) from :func:`needlesim.planners.rollout_kernels.policy_step`:
the same rollouts as the numpy path to float rounding (tests/test_rollout_kernels.py), with
the per-step numpy work (about 15 array calls per step of the batch) replaced by one compiled
loop that comes back to Python only for the exact swept FCL check of steps the grid cannot
prove clear. :func:`unsupported` says why a configuration runs the numpy path instead.

Random draws: a sampled needle's action uses the next standard normal of the rollout's
generator in the numpy path's order (step by step, over the running sampled needles in index
order). The driver draws an upper bound of them in one call, and afterwards puts the
generator where the numpy path leaves it (its state restored, then exactly the used number
drawn again), so a fixed seed gives the same rollouts, and the same later draws, either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from needlesim.kinematics import INSERTION_QUATERNION, Pose, rotation_matrix, sagitta
from needlesim.planners import rollout_kernels as rk

__all__ = ["ActorTables", "BankTables", "actor_tables", "bank_tables", "compiled_rollout", "unsupported"]


@dataclass(frozen=True)
class ActorTables:
    """A :class:`~needlesim.planners.rollout.NumpyActor` as the kernel reads it.

    Attributes:
        weights: every weight and bias, float32, concatenated (weights (in, out) row-major).
        table: (L, 5) int64 rows ``(in, out, weight offset, bias offset or -1, activation code)``:
            the trunk's layers, then the mean head, then the log-std head (where present).
        ints: the kernel's int parameters ``I_TRUNK``, ``I_MEAN``, ``I_LOG_STD``, ``I_SQUASH``,
            ``I_STD_KIND`` (the rest set per call).
        log_std: (1,) PPO's state-independent log std (0 otherwise).
        low, high: (1,) the action box.
    """

    weights: np.ndarray
    table: np.ndarray
    ints: np.ndarray
    log_std: np.ndarray
    low: np.ndarray
    high: np.ndarray


@dataclass(frozen=True)
class BankTables:
    """A :class:`~needlesim.clearance_grid.GridBank` as the kernel reads it: ``flat`` every
    grid's int16 values, ``floats`` (S, slots, 16), ``ints`` (S, slots, 11) with offsets into
    ``flat``, ``scene`` (S, 26) per-scene parameters (the bank's own tables, scene-major)."""

    flat: np.ndarray
    floats: np.ndarray
    ints: np.ndarray
    scene: np.ndarray


def actor_tables(actor: Any, activations: dict[Any, str]) -> ActorTables | str:
    """The kernel's tables of a :class:`~needlesim.planners.rollout.NumpyActor` with one action
    (``activations``: its layer functions -> :data:`~needlesim.planners.rollout_kernels.ACTIVATIONS`
    names), or why it has none (a string)."""
    if actor.low.size != 1:
        return f"the actor has {actor.low.size} actions (the kernel handles 1)"
    pieces: list[np.ndarray] = []
    rows: list[list[int]] = []
    offset = 0

    def add(values: np.ndarray) -> int:
        nonlocal offset
        pieces.append(np.ascontiguousarray(values, dtype=np.float32).reshape(-1))
        start = offset
        offset += pieces[-1].size
        return start

    def layers(sequence: list[tuple[str, Any]]) -> int | str:
        count = 0
        for kind, value in sequence:
            if kind == "linear":
                weight, bias = value
                rows.append([weight.shape[0], weight.shape[1], add(weight), -1 if bias is None else add(bias), 0])
                count += 1
                continue
            name = activations.get(value)
            if name is None:
                return "the actor has an activation the kernel does not evaluate"
            if not rows or rows[-1][4] != 0 or count == 0:
                return "the actor has an activation that does not follow a linear layer"
            rows[-1][4] = rk.ACTIVATIONS[name]
        return count

    trunk = layers(actor.layers)
    if isinstance(trunk, str):
        return trunk

    def head(sequence: list[tuple[str, Any]] | None, what: str) -> int | str:
        """The row of a one-linear-layer head (-1 when there is none), or why it is not one."""
        if not sequence:
            return -1
        before = len(rows)
        result = layers(sequence)
        if isinstance(result, str):
            return result
        return before if result == 1 else f"the actor's {what} head is not one linear layer"

    mean = head(actor.mean_head, "mean")
    if isinstance(mean, str):
        return mean
    log_std_row = head(actor._log_std_head, "log-std")
    if isinstance(log_std_row, str):
        return log_std_row
    kind = rk.STD_HEAD if log_std_row >= 0 else rk.STD_CONSTANT if actor._log_std is not None else rk.STD_FIXED
    ints = np.zeros(rk.I_SIZE, dtype=np.int64)
    ints[[rk.I_TRUNK, rk.I_MEAN, rk.I_LOG_STD, rk.I_SQUASH, rk.I_STD_KIND]] = (
        trunk, mean, log_std_row, int(actor.squash), kind)
    log_std = np.zeros(1) if actor._log_std is None else np.asarray(actor._log_std, dtype=np.float64).reshape(-1)[:1]
    return ActorTables(np.concatenate(pieces) if pieces else np.zeros(1, np.float32),
                       np.array(rows, dtype=np.int64).reshape(-1, 5), ints, log_std,
                       np.asarray(actor.low, dtype=np.float64).reshape(1), np.asarray(actor.high, dtype=np.float64).reshape(1))


def bank_tables(bank: Any) -> BankTables:
    """The kernel's tables of ``bank`` (a one-scene bank's grids are concatenated: a copy of
    that scene's grids; a multi-scene bank's buffer is used as it is)."""
    floats = np.ascontiguousarray(np.transpose(bank._float, (2, 0, 1)))
    ints = np.ascontiguousarray(np.transpose(bank._int, (2, 0, 1)))
    if bank.single:
        flat = np.concatenate([piece.reshape(-1) for piece in bank.flats])
        sizes = [piece.size for piece in bank.flats]
        ints[0, :, 0] = np.cumsum([0] + sizes[:-1])
    else:
        flat = bank.flats[0]
    return BankTables(flat, floats, ints, np.ascontiguousarray(bank._scene.T))


def unsupported(config: Any, actor: Any, contexts: Sequence[Any]) -> str | None:
    """Why the compiled rollout cannot run this task, actor and scenes (None: it can)."""
    from needlesim.env.observations import OBSERVATION_MODES, resolve_features

    if resolve_features(config.observation) != OBSERVATION_MODES["goal"]:
        return f"observation {config.observation!r} (the kernel builds 'goal' observations)"
    if config.action_mode != "increment":
        return f"action_mode {config.action_mode!r} (the kernel steps 'increment' actions)"
    if config.noise is not None or config.tissue is not None or config.curvature_model != "constant":
        return "execution noise, a tissue model or variable curvature"
    if any(c.inside_box is None for c in contexts):
        return "a scene whose affine is not axis-aligned"
    if not hasattr(type(actor), "kernel_tables"):
        return f"the actor is a {type(actor).__name__}, not a NumpyActor"
    tables = actor.kernel_tables
    return tables if isinstance(tables, str) else None


def compiled_rollout(kernel: Any, tables: ActorTables, grids: BankTables, contexts: Sequence[Any],
                     scene_of: np.ndarray, starts: np.ndarray, config: Any, actor: Any, sampled: np.ndarray,
                     rng: np.random.Generator | None, quaternions: np.ndarray | None,
                     state: dict[str, np.ndarray] | None, first_actions: np.ndarray | None,
                     ) -> tuple[list[dict[str, Any]], float, int]:
    """:func:`~needlesim.planners.rollout.rollout` on the compiled kernel (the arguments as
    there; ``kernel`` from :func:`~needlesim.planners.rollout_kernels.load_rollout_kernel`).
    Returns the records, the wall time (s) and the number of exact swept checks."""
    # lazy: FCL and trimesh load with the collision modules; needed only when this runs
    from needlesim.collision import advance
    from needlesim.env.observations import observation_layout
    from needlesim.env.vector import _touches

    began = time.perf_counter()
    m = len(scene_of)
    limit = config.max_steps + 1
    pos = np.array(starts, dtype=np.float64).reshape(m, 3)
    quat = (np.tile(np.asarray(INSERTION_QUATERNION, dtype=np.float64), (m, 1)) if quaternions is None
            else np.array(quaternions, dtype=np.float64).reshape(m, 4))
    bevel, depth = np.zeros(m), np.zeros(m)
    start_pos, start_quat = pos.copy(), quat.copy()
    if state is not None:
        quat[:] = state["quaternion"]
        bevel[:], depth[:] = state["bevel"], state["depth"]
        start_pos[:], start_quat[:] = state["start_position"], state["start_quaternion"]
    tilted = np.any(start_quat != np.asarray(INSERTION_QUATERNION), axis=1)
    rot = np.zeros((m, 3, 3))
    if tilted.any():
        rot[tilted] = rotation_matrix(INSERTION_QUATERNION) @ np.swapaxes(rotation_matrix(start_quat[tilted]), -1, -2)
    conj = np.concatenate([-start_quat[:, :3], start_quat[:, 3:]], axis=1)
    draws = int(sampled.sum()) * limit
    if draws:
        saved = rng.bit_generator.state  # type: ignore[union-attr]
        noise = rng.standard_normal(draws)  # type: ignore[union-attr]
    else:
        noise = np.zeros(1)
    first = np.zeros(m) if first_actions is None else np.array(first_actions, dtype=np.float64).reshape(m)
    fp = np.zeros(rk.P_SIZE)
    fp[[rk.P_LENGTH, rk.P_KAPPA, rk.P_MAX_ANGLE, rk.P_RADIUS, rk.P_MAX_INS, rk.P_PADDING, rk.P_TEMPERATURE,
        rk.P_NOISE_STD]] = (config.step_length, config.kappa, config.max_angle, config.target_radius,
                            config.max_insertion, config.needle_radius + sagitta(config.step_length, config.kappa),
                            actor.temperature, actor.noise_std)
    ip = tables.ints.copy()
    ip[rk.I_LIMIT], ip[rk.I_FIRST] = limit, int(first_actions is not None)
    _, _, low, high = observation_layout(config)
    targets = np.stack([np.asarray(c.target, dtype=np.float64) for c in contexts])
    centres = np.stack([c.builder.centre for c in contexts])
    halves = np.stack([c.builder.half for c in contexts])
    boxes = np.array([c.inside_box for c in contexts], dtype=np.float64)
    ks = np.zeros(rk.S_SIZE, dtype=np.int64)
    n_pos, n_quat = np.zeros((m, 3)), np.zeros((m, 4))
    n_roll, n_bevel, n_clip, n_entry, n_clear = (np.zeros(m) for _ in range(5))
    n_free, touched = np.zeros(m, dtype=np.bool_), np.zeros(m, dtype=np.bool_)
    fraction, pending = np.full(m, np.inf), np.zeros(m, dtype=np.int64)
    poses = np.empty((limit + 1, m, 7))
    poses[0, :, :3], poses[0, :, 3:] = pos, quat
    bevels, rolls, actions, clearances = (np.empty((limit, m)) for _ in range(4))
    length = np.zeros(m, dtype=np.int64)
    min_clearance = np.full(m, np.inf)
    term = np.zeros(m, dtype=np.int64)
    padding = float(fp[rk.P_PADDING])
    # every array C-contiguous and writable (but a multi-scene bank's grids): the types the kernel was warmed with
    arguments = (ks, fp, ip, np.array(scene_of, dtype=np.int64), np.array(sampled, dtype=np.bool_), tilted, rot,
                 start_pos, conj, first, pos, quat, bevel, depth, term, targets, centres, halves, boxes,
                 grids.flat, grids.floats, grids.ints, grids.scene, tables.weights, tables.table, tables.log_std,
                 low, high, tables.low, tables.high, noise, n_pos, n_quat, n_roll, n_bevel, n_clip, n_entry, n_clear,
                 n_free, touched, fraction, pending, poses, bevels, rolls, actions, clearances, length, min_clearance)
    while kernel(*arguments) == rk.NEED_EXACT:
        for j in pending[:ks[rk.S_PENDING]].tolist():
            scene = contexts[int(scene_of[j])].scene
            if not _touches(scene, pos[j], n_pos[j], padding):
                continue
            touched[j] = True
            if n_entry[j] <= 1.0:  # the target entry and the contact race: the exact fraction
                _, contact = advance(scene, Pose.unchecked(pos[j].copy(), quat[j].copy()), float(n_roll[j]),
                                     float(config.step_length), float(config.kappa), config.needle_radius)
                fraction[j] = contact.fraction
    if draws:  # leave the generator where the numpy path leaves it
        rng.bit_generator.state = saved  # type: ignore[union-attr]
        rng.standard_normal(int(ks[rk.S_CURSOR]))  # type: ignore[union-attr]
    elapsed = time.perf_counter() - began
    records = [
        {"poses": poses[: length[j] + 1, j].copy(), "bevels": bevels[: length[j], j].copy(),
         "rolls": rolls[: length[j], j].copy(), "actions": actions[: length[j], j].copy(),
         "clearances": clearances[: length[j], j].copy(), "termination": int(term[j]),
         "min_clearance": float(min_clearance[j])}
        for j in range(m)
    ]
    return records, elapsed, int(ks[rk.S_EXACT])
