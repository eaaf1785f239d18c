"""Compiled (numba) inner loops of the sampling planners and of ``rcs``.

Every function here is plain Python written in the subset numba compiles (scalar loops over
numpy arrays). :func:`load_kernels` compiles them once per process (``numba.njit(cache=True)``:
later processes load the machine code from ``__pycache__``) and returns them as a
:class:`Kernels` namespace; if numba is missing or a kernel fails to build, it warns once and
returns None, and the planners run their numpy code instead (same results, slower).

Why numba: the planners' state is numpy arrays already, numba compiles the same numpy-style
Python (no second language or build step for the wheel), its compiled loops run the
arithmetic of :mod:`needlesim.kinematics` and :mod:`needlesim.clearance_grid` in the same
order, and a function that fails to build can fall back to the numpy path it was written
from. Cython or a C++ extension would need a compiler at install time.

The arithmetic mirrors, operation for operation, :func:`needlesim.kinematics.step_batch_unchecked`
(one step), :meth:`needlesim.clearance_grid.ClearanceGrids.at` (the trilinear grid lookup), and
the sampling planner's ``_reachable``, ``_grid_free``, ``arc_distance`` and ``_grow``. Vectorised
numpy transcendental functions (``np.sin`` on arrays) may round differently from the scalar
libm calls numba makes in the last bit, so results agree to ~1e-15 relative, and a search is
identical step for step unless a comparison falls within that rounding (tests/test_kernels.py).

Kernels that grow a tree stop and return :data:`NEED_EXACT` when some step is not proved free
by the grid: the caller runs the exact swept FCL check on the pending steps, writes the verdicts
into the pending ``free`` array and calls again (``phase`` 1 resumes with the commit).
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from needlesim.extras import missing_extra_message

__all__ = ["DONE", "NEED_EXACT", "IMPROVED", "Kernels", "GridPack", "load_kernels", "pack_grid",
           "F_SIZE", "I_SIZE", "S_LEN"]

DONE, NEED_EXACT, IMPROVED = 0, 1, 2
"""Return codes of the resumable tree kernels."""

QUANTUM = 0.01  # needlesim.clearance_grid.QUANTUM (checked in pack_grid)


# Float parameter vector of the sampling kernels (indices; module constants, which numba
# compiles as literals).
F_L, F_KAPPA, F_RADIUS, F_MAX_INS, F_NEEDLE_R, F_ERROR, F_EXEMPTION, F_CW, F_CREF = range(9)
F_INNER0, F_INNER1, F_TARGET, F_START = 9, 12, 15, 18
F_SIZE = 21
# Int parameter vector of the sampling kernels.
I_VARIABLE, I_MAX_STEPS, I_TORUS, I_MAX_FAILURES, I_ANYTIME = range(5)
I_SIZE = 5
# Int state vector of the resumable grow/extend kernel.
S_PHASE, S_STEPS_LEFT, S_BRANCHES, S_PENDING, S_SIZE, S_GIVEN, S_IMPROVED_NODE = range(7)
S_PROPAGATIONS, S_GRID_CLEARED, S_EXACT = 7, 8, 9
S_LEN = 10


@dataclass(frozen=True)
class GridPack:
    """A scene's clearance grids as flat arrays for the kernels.

    Attributes:
        flat: every structure grid's int16 values, concatenated (C order).
        floats: (G, 16) float parameter rows (``clearance_grid._grid_params``).
        ints: (G, 11) int parameter rows (base offset into ``flat``, strides, corner offsets).
        affine: (3, 4) mm -> voxel map (rows, then offset column).
        forward: (3, 3) voxel -> mm linear map.
    """

    flat: np.ndarray
    floats: np.ndarray
    ints: np.ndarray
    affine: np.ndarray
    forward: np.ndarray


def pack_grid(grids: Any) -> GridPack:
    """Flatten a :class:`~needlesim.clearance_grid.ClearanceGrids` (or None: no obstacles,
    every lookup is +inf) into a :class:`GridPack`."""
    from needlesim.clearance_grid import QUANTUM as grid_quantum, _grid_params

    assert grid_quantum == QUANTUM
    if grids is None:
        return GridPack(np.zeros(1, np.int16), np.zeros((0, 16)), np.zeros((0, 11), np.int64),
                        np.zeros((3, 4)), np.eye(3))
    flats, floats, ints, base = [], [], [], 0
    for grid in grids.grids:
        f, i = _grid_params(grid.shape, grid.low, grid.box_low, grid.box_high, True, base)
        floats.append(f)
        ints.append(i)
        flats.append(np.ascontiguousarray(grid.values).reshape(-1))
        base += flats[-1].size
    affine = np.concatenate([np.asarray(grids.linear, float), np.asarray(grids.offset, float)[:, None]], axis=1)
    return GridPack(np.concatenate(flats), np.array(floats), np.array(ints, dtype=np.int64),
                    np.ascontiguousarray(affine), np.ascontiguousarray(np.asarray(grids.forward, float)))


# --------------------------------------------------------------------------- geometry
def corner_blend(flat, index, offsets, tx, ty, tz):
    """Trilinear blend (grid quanta) of the 8 voxel corners at ``flat[index + offsets[3:11]]``
    with fractions ``tx, ty, tz`` in [0, 1]: the interpolation of :meth:`ClearanceGrids.at`
    (``offsets`` is one grid's row of :attr:`GridPack.ints`)."""
    a0 = float(flat[index + offsets[3]])
    a1 = float(flat[index + offsets[4]])
    c0 = float(flat[index + offsets[5]])
    c1 = float(flat[index + offsets[6]])
    d0 = float(flat[index + offsets[7]])
    d1 = float(flat[index + offsets[8]])
    e0 = float(flat[index + offsets[9]])
    e1 = float(flat[index + offsets[10]])
    v00 = a0 + (a1 - a0) * tz
    v01 = c0 + (c1 - c0) * tz
    v10 = d0 + (d1 - d0) * tz
    v11 = e0 + (e1 - e0) * tz
    v0 = v00 + (v01 - v00) * ty
    v1 = v10 + (v11 - v10) * ty
    return v0 + (v1 - v0) * tx


def grid_value(flat, gf, gi, aff, fwd, x, y, z):
    """Signed clearance (mm) at one point: :meth:`ClearanceGrids.at`'s arithmetic."""
    u0 = aff[0, 0] * x + aff[0, 1] * y + aff[0, 2] * z + aff[0, 3]
    u1 = aff[1, 0] * x + aff[1, 1] * y + aff[1, 2] * z + aff[1, 3]
    u2 = aff[2, 0] * x + aff[2, 1] * y + aff[2, 2] * z + aff[2, 3]
    best = np.inf
    for g in range(gf.shape[0]):
        l0, l1, l2 = u0 - gf[g, 0], u1 - gf[g, 1], u2 - gf[g, 2]
        b0 = min(max(math.floor(l0), 0.0), gf[g, 6])
        b1 = min(max(math.floor(l1), 0.0), gf[g, 7])
        b2 = min(max(math.floor(l2), 0.0), gf[g, 8])
        tx = min(max(l0 - b0, 0.0), 1.0)
        ty = min(max(l1 - b1, 0.0), 1.0)
        tz = min(max(l2 - b2, 0.0), 1.0)
        o0 = l0 - min(max(l0, 0.0), gf[g, 3])
        o1 = l1 - min(max(l1, 0.0), gf[g, 4])
        o2 = l2 - min(max(l2, 0.0), gf[g, 5])
        index = gi[g, 0] + int(b0) * gi[g, 1] + int(b1) * gi[g, 2] + int(b2)
        value = corner_blend(flat, index, gi[g], tx, ty, tz) * QUANTUM
        if o0 != 0.0 or o1 != 0.0 or o2 != 0.0:
            dx = fwd[0, 0] * o0 + fwd[0, 1] * o1 + fwd[0, 2] * o2
            dy = fwd[1, 0] * o0 + fwd[1, 1] * o1 + fwd[1, 2] * o2
            dz = fwd[2, 0] * o0 + fwd[2, 1] * o1 + fwd[2, 2] * o2
            value = value + math.sqrt(dx * dx + dy * dy + dz * dz)
        if value < best:
            best = value
    return best


def step_one(pos, quat, roll, length, kappa, out_pos, out_quat):
    """One needle step (``kinematics.step_batch_unchecked``'s arithmetic) from ``pos`` (3,),
    ``quat`` (4,) scalar-last: roll ``roll`` rad, then ``length`` mm at curvature ``kappa``.
    Writes the end into ``out_pos`` (3,) and ``out_quat`` (4,)."""
    sb, cb = math.sin(-0.5 * kappa * length), math.cos(0.5 * kappa * length)
    angle = kappa * length
    if abs(angle) < 1e-8:
        dy, dz = 0.5 * kappa * length * length, length
    else:
        dy, dz = (1.0 - math.cos(angle)) / kappa, math.sin(angle) / kappa
    half = 0.5 * roll
    sr, cr = math.sin(half), math.cos(half)
    mx, my, mz, mw = cr * sb, sr * sb, sr * cb, cr * cb
    lx, ly, lz = -2.0 * sr * cr * dy, (cr * cr - sr * sr) * dy, dz
    qx, qy, qz, qw = quat[0], quat[1], quat[2], quat[3]
    tx = 2.0 * (qy * lz - qz * ly)
    ty = 2.0 * (qz * lx - qx * lz)
    tz = 2.0 * (qx * ly - qy * lx)
    out_pos[0] = pos[0] + lx + qw * tx + (qy * tz - qz * ty)
    out_pos[1] = pos[1] + ly + qw * ty + (qz * tx - qx * tz)
    out_pos[2] = pos[2] + lz + qw * tz + (qx * ty - qy * tx)
    nx = qw * mx + qx * mw + qy * mz - qz * my
    ny = qw * my - qx * mz + qy * mw + qz * mx
    nz = qw * mz + qx * my - qy * mx + qz * mw
    nw = qw * mw - qx * mx - qy * my - qz * mz
    norm = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    out_quat[0], out_quat[1], out_quat[2], out_quat[3] = nx / norm, ny / norm, nz / norm, nw / norm


def heading_of(quat):
    """Tip direction (local +z in the scene frame) of a scalar-last quaternion."""
    qx, qy, qz, qw = quat[0], quat[1], quat[2], quat[3]
    return 2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)


def to_local(quat, vx, vy, vz):
    """Scene-frame vector in the tip frame of ``quat`` (R^T v)."""
    qx, qy, qz, qw = quat[0], quat[1], quat[2], quat[3]
    ax, ay, az = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qz * qw), 2.0 * (qx * qz - qy * qw)
    bx, by, bz = 2.0 * (qx * qy - qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qx * qw)
    cx, cy, cz = 2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)
    return ax * vx + ay * vy + az * vz, bx * vx + by * vy + bz * vz, cx * vx + cy * vy + cz * vz


def reachable_one(pos, quat, depth, fp, torus):
    """Inside the inner box and the target sphere still reachable (depth left, turning torus)."""
    for a in range(3):
        if not (pos[a] >= fp[F_INNER0 + a] and pos[a] <= fp[F_INNER1 + a]):
            return False
    ox, oy, oz = fp[F_TARGET] - pos[0], fp[F_TARGET + 1] - pos[1], fp[F_TARGET + 2] - pos[2]
    distance = math.sqrt(ox * ox + oy * oy + oz * oz)
    if not (depth * fp[F_L] + distance - fp[F_RADIUS] <= fp[F_MAX_INS] + 1e-9):
        return False
    if torus:
        hx, hy, hz = heading_of(quat)
        ahead = ox * hx + oy * hy + oz * hz
        side = math.sqrt(max(distance * distance - ahead * ahead, 0.0))
        big = 1.0 / fp[F_KAPPA]
        gap = math.sqrt(ahead * ahead + (side - big) ** 2) - big
        if not gap >= -fp[F_RADIUS]:
            return False
    return True


def grid_step(flat, gf, gi, aff, fwd, start, end, kappa, fp, out):
    """Grid screen of one step ``start`` -> ``end``: writes (quarter-point clearance, end
    clearance) into ``out`` (2,) and returns whether the grid proves the step free."""
    q1 = (0.75 * start[0] + 0.25 * end[0], 0.75 * start[1] + 0.25 * end[1], 0.75 * start[2] + 0.25 * end[2])
    q2 = (0.25 * start[0] + 0.75 * end[0], 0.25 * start[1] + 0.75 * end[1], 0.25 * start[2] + 0.75 * end[2])
    value = min(grid_value(flat, gf, gi, aff, fwd, q1[0], q1[1], q1[2]),
                grid_value(flat, gf, gi, aff, fwd, q2[0], q2[1], q2[2]))
    out[0] = value
    out[1] = grid_value(flat, gf, gi, aff, fwd, end[0], end[1], end[2])
    dx, dy, dz = end[0] - start[0], end[1] - start[1], end[2] - start[2]
    chord = math.sqrt(dx * dx + dy * dy + dz * dz)
    length = fp[F_L]
    bulge = (1.0 - math.cos(0.5 * kappa * length)) / max(kappa, 1e-12)
    free = value > 0.25 * chord + fp[F_NEEDLE_R] + bulge + fp[F_ERROR]
    if fp[F_EXEMPTION] > 0.0:
        sx, sy, sz = start[0] - fp[F_START], start[1] - fp[F_START + 1], start[2] - fp[F_START + 2]
        free = free and math.sqrt(sx * sx + sy * sy + sz * sz) >= fp[F_EXEMPTION]
    return free


def step_penalty(clearance, fp):
    """Clearance penalty of one step (per mm of step): ``weight * ref / (ref + max(c, 0))``."""
    return fp[F_CW] * fp[F_CREF] / (fp[F_CREF] + max(clearance, 0.0))


# --------------------------------------------------------------------------- sampling planner
def arc_choose(positions, quaternions, open_, depths, costs, near, samples, kappa, max_steps, bounds,
               use_bounds, out_rows, out_parents, out_curvature):
    """Per sample, the candidate node (row of ``near`` (S, k)) of least arc distance (the
    sampling planner's ``_nearest``); returns how many samples have one (written to out_*)."""
    count = 0
    for s in range(near.shape[0]):
        best_length, best_node, best_curv = np.inf, -1, 0.0
        for j in range(near.shape[1]):
            node = near[s, j]
            ox = samples[s, 0] - positions[node, 0]
            oy = samples[s, 1] - positions[node, 1]
            oz = samples[s, 2] - positions[node, 2]
            distance = math.sqrt(ox * ox + oy * oy + oz * oz)
            safe = max(distance, 1e-12)
            hx, hy, hz = heading_of(quaternions[node])
            cosine = min(max((ox * hx + oy * hy + oz * hz) / safe, -1.0), 1.0)
            angle = math.acos(cosine)
            sine = math.sin(angle)
            curvature = 2.0 * sine / safe
            ratio = 1.0 if angle < 1e-6 else angle / max(sine, 1e-12)
            if cosine > 0.0:
                length = distance * ratio + (0.0 if curvature <= kappa else 1e3)
            else:
                length = np.inf
            if use_bounds and not costs[node] <= bounds[s]:
                length = length + 1e3 + costs[node]
            if not (open_[node] and depths[node] < max_steps):
                length = np.inf
            if length < best_length:
                best_length, best_node, best_curv = length, node, curvature
        if best_length < np.inf:
            out_rows[count], out_parents[count], out_curvature[count] = s, best_node, best_curv
            count += 1
    return count


def choose_controls(positions, quaternions, depths, parents, samples, needed, rolls, duty, fp, ip,
                    flat, gf, gi, aff, fwd, p_parent, p_roll, p_kappa, p_end, p_quat):
    """The sampling planner's ``_controls`` + ``_propagate`` + pick: per parent, the aimed roll
    (column 0 of ``rolls`` (P, C), overwritten) and the random ones, propagated; the control
    whose end is nearest its sample (reachable and grid-cleared ends first) is written into
    ``p_*`` row p."""
    kappa_max, length = fp[F_KAPPA], fp[F_L]
    variable = ip[I_VARIABLE] != 0
    per = rolls.shape[1]
    end = np.empty(3)
    quat = np.empty(4)
    out = np.empty(2)
    for p in range(parents.shape[0]):
        node = parents[p]
        lx, ly, lz = to_local(quaternions[node], samples[p, 0] - positions[node, 0],
                              samples[p, 1] - positions[node, 1], samples[p, 2] - positions[node, 2])
        rolls[p, 0] = math.atan2(-lx, ly)
        if variable:
            duty[p, 0] = min(max(needed[p] / kappa_max, 0.0), 1.0)
            if per > 2:
                duty[p, 1] = 0.0
        best_score = np.inf
        for c in range(per):
            kappa = duty[p, c] * kappa_max if variable else kappa_max
            step_one(positions[node], quaternions[node], rolls[p, c], length, kappa, end, quat)
            gx, gy, gz = end[0] - samples[p, 0], end[1] - samples[p, 1], end[2] - samples[p, 2]
            score = gx * gx + gy * gy + gz * gz
            score = score + (0.0 if reachable_one(end, quat, depths[node] + 1, fp, ip[I_TORUS] != 0) else 1e12)
            cleared = grid_step(flat, gf, gi, aff, fwd, positions[node], end, kappa, fp, out)
            score = score + (0.0 if cleared else 1e6)
            if score < best_score:
                best_score = score
                p_parent[p], p_roll[p], p_kappa[p] = node, rolls[p, c], duty[p, c] * kappa_max
                p_end[p, 0], p_end[p, 1], p_end[p, 2] = end[0], end[1], end[2]
                p_quat[p, 0], p_quat[p, 1], p_quat[p, 2], p_quat[p, 3] = quat[0], quat[1], quat[2], quat[3]


def grow_extend(positions, quaternions, parents, rolls, kappas, depths, costs, clearances, open_, failures,
                flat, gf, gi, aff, fwd, fp, ip, best, state, branches, bsamples,
                p_parent, p_roll, p_kappa, p_end, p_quat, p_branch, p_keep, p_free, p_need, p_values):
    """The sampling planner's ``_grow`` and ``_extend``, resumable (module docstring).

    ``state`` (S_LEN,) int64 holds the phase, the steps left, the branch count, the pending
    count and the tree size; ``best`` (1,) the best cost so far. ``branches`` / ``bsamples``
    are the open branch ends and their samples. With ``state[GIVEN]`` the pending rows are
    proposals made by the caller (:func:`choose_controls`): they are grown first, then the
    new branches are extended ``state[STEPS_LEFT]`` aimed steps. Returns DONE, NEED_EXACT
    (run the exact check on every pending row with ``p_need`` and write ``p_free``) or
    IMPROVED (a cheaper solution, node ``state[IMPROVED_NODE]``; call again to go on)."""
    length, kappa_max, radius = fp[F_L], fp[F_KAPPA], fp[F_RADIUS]
    variable, max_steps, torus = ip[I_VARIABLE] != 0, ip[I_MAX_STEPS], ip[I_TORUS] != 0
    anytime = ip[I_ANYTIME] != 0
    out = np.empty(2)
    while True:
        if state[S_PHASE] == 0:
            if state[S_GIVEN] == 0:
                if state[S_STEPS_LEFT] <= 0 or state[S_BRANCHES] == 0:
                    return DONE
                kept = 0
                for b in range(state[S_BRANCHES]):
                    node = branches[b]
                    lx, ly, lz = to_local(quaternions[node], bsamples[b, 0] - positions[node, 0],
                                          bsamples[b, 1] - positions[node, 1], bsamples[b, 2] - positions[node, 2])
                    distance = math.sqrt(lx * lx + ly * ly + lz * lz)
                    if lz > 0.0 and distance > 0.5 * length and depths[node] < max_steps:
                        branches[kept] = node
                        bsamples[kept, 0], bsamples[kept, 1], bsamples[kept, 2] = (
                            bsamples[b, 0], bsamples[b, 1], bsamples[b, 2])
                        needed = 2.0 * math.hypot(lx, ly) / (distance * distance)
                        p_parent[kept] = node
                        p_branch[kept] = kept
                        p_roll[kept] = math.atan2(-lx, ly)
                        p_kappa[kept] = min(max(needed / kappa_max, 0.0), 1.0) * kappa_max if variable else kappa_max
                        step_one(positions[node], quaternions[node], p_roll[kept], length, p_kappa[kept],
                                 p_end[kept], p_quat[kept])
                        kept += 1
                state[S_BRANCHES] = kept
                state[S_PENDING] = kept
                state[S_PROPAGATIONS] += kept
                if kept == 0:
                    return DONE
            n = state[S_PENDING]
            need = False
            for j in range(n):
                node = p_parent[j]
                p_keep[j] = reachable_one(p_end[j], p_quat[j], depths[node] + 1, fp, torus)
                p_need[j] = False
                if p_keep[j]:
                    p_free[j] = grid_step(flat, gf, gi, aff, fwd, positions[node], p_end[j], p_kappa[j], fp, out)
                    p_values[j, 0], p_values[j, 1] = out[0], out[1]
                    if p_free[j]:
                        state[S_GRID_CLEARED] += 1
                    else:
                        p_need[j] = True
                        state[S_EXACT] += 1
                        need = True
                else:
                    p_free[j] = False
            state[S_PHASE] = 1
            if need:
                return NEED_EXACT
        # ---- phase 1: commit the pending steps
        n = state[S_PENDING]
        n_ok = 0
        for j in range(n):
            p_keep[j] = p_keep[j] and p_free[j]
            if p_keep[j]:
                n_ok += 1
        if ip[I_MAX_FAILURES] > 0 and n_ok < n:
            for j in range(n):
                if not p_keep[j]:
                    failures[p_parent[j]] += 1
            for j in range(n):
                if not p_keep[j]:
                    node = p_parent[j]
                    open_[node] = open_[node] and failures[node] < ip[I_MAX_FAILURES]
            open_[0] = True
        size = state[S_SIZE]
        improved = -1
        reached_best = -1
        new_branches = 0
        for j in range(n):
            if not p_keep[j]:
                continue
            node = p_parent[j]
            clearance = min(p_values[j, 0], p_values[j, 1]) - fp[F_NEEDLE_R]
            cost = costs[node] + length * (1.0 + step_penalty(clearance, fp))
            tx, ty, tz = p_end[j, 0] - fp[F_TARGET], p_end[j, 1] - fp[F_TARGET + 1], p_end[j, 2] - fp[F_TARGET + 2]
            distance = math.sqrt(tx * tx + ty * ty + tz * tz)
            if anytime and best[0] < np.inf and not cost + max(distance - radius, 0.0) < best[0]:
                continue
            reached = distance <= radius
            positions[size, 0], positions[size, 1], positions[size, 2] = p_end[j, 0], p_end[j, 1], p_end[j, 2]
            for a in range(4):
                quaternions[size, a] = p_quat[j, a]
            parents[size], rolls[size], kappas[size] = node, p_roll[j], p_kappa[j]
            depths[size], costs[size] = depths[node] + 1, cost
            clearances[size] = min(clearances[node], clearance)
            open_[size] = not reached
            if reached:
                if reached_best < 0 or cost < costs[reached_best]:
                    reached_best = size
            else:
                branches[new_branches] = size
                b = p_branch[j]
                bsamples[new_branches, 0], bsamples[new_branches, 1], bsamples[new_branches, 2] = (
                    bsamples[b, 0], bsamples[b, 1], bsamples[b, 2])
                new_branches += 1
            size += 1
        state[S_SIZE] = size
        state[S_BRANCHES] = new_branches
        state[S_PHASE] = 0
        if state[S_GIVEN] != 0:
            state[S_GIVEN] = 0
        else:
            state[S_STEPS_LEFT] -= 1
        if reached_best >= 0 and costs[reached_best] < best[0]:
            best[0] = costs[reached_best]
            improved = reached_best
        if improved >= 0:
            state[S_IMPROVED_NODE] = improved
            return IMPROVED


# --------------------------------------------------------------------------- rcs
# Extra float parameters of the rcs kernel (after the sampling kernels' F_SIZE).
F_CELL, F_HEADING_N, F_ROLL_PHASE, F_WEIGHT, F_ORIGIN, F_INSIDE = 21, 22, 23, 24, 25, 28
F_RCS_SIZE = 29
# Extra int parameters of the rcs kernel.
I_ROLLS, I_DUTIES = 5, 6
I_RCS_SIZE = 7
# Int state of the rcs kernel.
R_PHASE, R_SIZE, R_HEAP, R_HASHED, R_PENDING, R_EXPANDING, R_BEST_NODE, R_EXPANSIONS, R_BUDGET = range(9)
R_EXACT, R_CLEARED, R_PROPAGATIONS, R_REOPENED, R_HITS, R_FIRST_CHILD, R_UNION_FREED = 9, 10, 11, 12, 13, 14, 15
R_LEN = 16
BUDGET, NEED_UNION = 3, 4
"""Return codes of :func:`rcs_search`: ``state[R_EXPANSIONS]`` reached ``state[R_BUDGET]`` (call
again); the children of ``state[R_EXPANDING]`` from ``state[R_FIRST_CHILD]`` need the union
capsule test (write its verdict into ``p_free[0]``, call again)."""


def cone_reachable(pos, quat, depth, fp):
    """Whether the target sphere can lie within the chord cone of the insertion left.

    A curve of length s and curvature <= kappa leaving along h has unit tangents t(u) within
    angle kappa u of h, so its chord c satisfies c . h >= sin(kappa s) / kappa and |c| <= s:
    the chord makes an angle at most acos(sin(kappa s) / (kappa s)) with h (kappa s <= pi/2).
    The sphere (radius R, centre at distance d and angle theta from h) needs a chord within
    theta - asin(R / d) of the centre's direction. (Exact for the continuous needle; every
    lattice path is one of its paths.)"""
    s = fp[F_MAX_INS] - depth * fp[F_L]
    x = fp[F_KAPPA] * s
    if x <= 0.0 or x > 0.5 * math.pi:
        return x > 0.0
    ox, oy, oz = fp[F_TARGET] - pos[0], fp[F_TARGET + 1] - pos[1], fp[F_TARGET + 2] - pos[2]
    d = math.sqrt(ox * ox + oy * oy + oz * oz)
    if d <= fp[F_RADIUS]:
        return True
    hx, hy, hz = heading_of(quat)
    theta = math.acos(min(max((ox * hx + oy * hy + oz * hz) / d, -1.0), 1.0))
    spread = math.acos(min(math.sin(x) / x, 1.0))
    return theta - math.asin(fp[F_RADIUS] / d) <= spread + 1e-9


def in_obstacle_voxel(crop, low, shape, inv, ids, x, y, z):
    """Whether a point's occupancy of some obstacle label exceeds 0.5 (``Scene.occupancy_at_point``'s
    trilinear sum over the 8 voxels around it, with a 1e-9 margin): the validator's test of a
    step's start and of the tip's end. ``crop`` is the scene's label box from voxel ``low``,
    ``shape`` the volume's, ``inv`` (3, 4) its mm -> voxel map, ``ids`` the obstacle labels."""
    c0 = inv[0, 0] * x + inv[0, 1] * y + inv[0, 2] * z + inv[0, 3]
    c1 = inv[1, 0] * x + inv[1, 1] * y + inv[1, 2] * z + inv[1, 3]
    c2 = inv[2, 0] * x + inv[2, 1] * y + inv[2, 2] * z + inv[2, 3]
    b0, b1, b2 = math.floor(c0), math.floor(c1), math.floor(c2)
    f0, f1, f2 = c0 - b0, c1 - b1, c2 - b2
    for label in ids:
        total = 0.0
        for di in range(2):
            i = int(b0) + di
            if i < 0 or i >= shape[0]:
                continue
            wi = f0 if di else 1.0 - f0
            for dj in range(2):
                j = int(b1) + dj
                if j < 0 or j >= shape[1]:
                    continue
                wj = wi * (f1 if dj else 1.0 - f1)
                for dk in range(2):
                    k = int(b2) + dk
                    if k < 0 or k >= shape[2]:
                        continue
                    li, lj, lk = i - low[0], j - low[1], k - low[2]
                    if 0 <= li < crop.shape[0] and 0 <= lj < crop.shape[1] and 0 <= lk < crop.shape[2]:
                        if crop[li, lj, lk] == label:
                            total += wj * (f2 if dk else 1.0 - f2)
        if total > 0.5 + 1e-9:
            return True
    return False


def cell_key(pos, quat, fp):
    """The state cell of a pose: position cells of ``fp[F_CELL]`` mm from ``fp[F_ORIGIN]`` and
    the heading's cell on a cube map with ``fp[F_HEADING_N]`` cells per face edge, as one int64."""
    c = fp[F_CELL]
    ix = int(math.floor((pos[0] - fp[F_ORIGIN]) / c))
    iy = int(math.floor((pos[1] - fp[F_ORIGIN + 1]) / c))
    iz = int(math.floor((pos[2] - fp[F_ORIGIN + 2]) / c))
    hx, hy, hz = heading_of(quat)
    ax, ay, az = abs(hx), abs(hy), abs(hz)
    if ax >= ay and ax >= az:
        face, u, v = (0 if hx > 0 else 1), hy / ax, hz / ax
    elif ay >= az:
        face, u, v = (2 if hy > 0 else 3), hx / ay, hz / ay
    else:
        face, u, v = (4 if hz > 0 else 5), hx / az, hy / az
    n = int(fp[F_HEADING_N])
    iu = min(max(int((u + 1.0) * 0.5 * n), 0), n - 1)
    iv = min(max(int((v + 1.0) * 0.5 * n), 0), n - 1)
    return ((((ix * 4096 + iy) * 4096 + iz) * 8 + face) * 1024 + iu) * 1024 + iv


def hash_slot(hkeys, key):
    """Slot of ``key`` in the open-addressing table ``hkeys`` (-1 = empty; size a power of 2):
    the slot holding it, or the empty slot where it goes."""
    mask = hkeys.shape[0] - 1
    x = key ^ (key >> 24) ^ (key >> 48)
    i = ((((x & 0xFFFFFF) * 2654435761) >> 12) ^ (x >> 24)) & mask  # no int64 overflow
    while hkeys[i] != -1 and hkeys[i] != key:
        i = (i + 1) & mask
    return i


def heap_push(hf, hn, count, f, node):
    """Push (f, node) on the binary min-heap ``hf``/``hn`` holding ``count`` items; returns the new count."""
    i = count
    while i > 0:
        up = (i - 1) // 2
        if hf[up] <= f:
            break
        hf[i], hn[i] = hf[up], hn[up]
        i = up
    hf[i], hn[i] = f, node
    return count + 1


def heap_pop(hf, hn, count):
    """Remove the heap's smallest item (the caller reads ``hf[0]``, ``hn[0]`` first); returns the new count."""
    count -= 1
    f, node = hf[count], hn[count]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= count:
            break
        if child + 1 < count and hf[child + 1] < hf[child]:
            child += 1
        if hf[child] >= f:
            break
        hf[i], hn[i] = hf[child], hn[child]
        i = child
    if count > 0:
        hf[i], hn[i] = f, node
    return count


def rcs_search(positions, quaternions, parents, rolls, kappas, depths, costs, clearances, keys, checked, union,
               hf, hn, hkeys, hvals, flat, gf, gi, aff, fwd, crop, low, shape, inv, ids, fp, ip, best, state, p_free):
    """Resolution-complete best-first search over the control lattice (``rcs``), resumable.

    Pops the open node of least ``cost + weight * max(0, distance to target - radius)`` and
    expands it with every lattice control (``ip[I_ROLLS]`` rolls from ``fp[F_ROLL_PHASE]``,
    x ``ip[I_DUTIES]`` duty cycles for the variable needle) plus the roll aimed at the target
    centre. A child is kept when it stays in the box, does not end in an obstacle voxel
    (:func:`in_obstacle_voxel`, the validator's rule), can still reach the target (depth
    turning torus, the chord cone of :func:`cone_reachable`), is cheaper than the best
    solution's bound, and no cheaper checked
    state holds its cell (:func:`cell_key`). Collision checking is lazy: a child the grid
    proves free is checked at once; any other is checked exactly (by the caller) only when it
    is popped, and enters its cell only if free (a grid value below ``fp[F_INSIDE]`` at a
    chord point proves a hit without the exact check). A checked child inside the target
    sphere is a solution (not expanded).

    When some children of a node are not proved free by the grid, the caller first tests one
    capsule around the node's straight step that holds every child's arc (``union``: 0 not
    tested, 1 free, 2 not free; NEED_UNION): if it touches nothing, all the children are
    free at once; otherwise each is checked alone when popped.

    Returns DONE (the open list is empty: every lattice state was searched), NEED_EXACT (the
    caller checks the step into node ``state[R_EXPANDING]`` exactly, writes ``p_free[0]``,
    calls again), NEED_UNION, IMPROVED (a cheaper solution, ``state[R_BEST_NODE]``) or BUDGET."""
    length, kappa_max, radius = fp[F_L], fp[F_KAPPA], fp[F_RADIUS]
    variable, torus = ip[I_VARIABLE] != 0, ip[I_TORUS] != 0
    n_rolls, n_duties = ip[I_ROLLS], ip[I_DUTIES]
    tx, ty, tz = fp[F_TARGET], fp[F_TARGET + 1], fp[F_TARGET + 2]
    out = np.empty(2)
    while True:
        node = -1
        if state[R_PHASE] == 3:
            state[R_PHASE] = 2
            return NEED_UNION
        if state[R_PHASE] == 2:  # the union capsule's verdict on a node's children
            state[R_PHASE] = 0
            parent = state[R_EXPANDING]
            union[parent] = 1 if p_free[0] else 2
            improved = False
            if p_free[0]:
                for child in range(state[R_FIRST_CHILD], state[R_SIZE]):
                    if checked[child]:
                        continue
                    slot = hash_slot(hkeys, keys[child])
                    if hkeys[slot] == keys[child] and costs[hvals[slot]] <= costs[child]:
                        continue  # stays unchecked: skipped when popped
                    if hkeys[slot] == keys[child]:
                        state[R_REOPENED] += 1
                    else:
                        state[R_HASHED] += 1
                    hkeys[slot], hvals[slot] = keys[child], child
                    checked[child] = True
                    state[R_UNION_FREED] += 1
                    dx, dy, dz = positions[child, 0] - tx, positions[child, 1] - ty, positions[child, 2] - tz
                    if math.sqrt(dx * dx + dy * dy + dz * dz) <= radius and costs[child] < best[0]:
                        best[0] = costs[child]
                        state[R_BEST_NODE] = child
                        improved = True
            if improved:
                return IMPROVED
            continue
        if state[R_PHASE] == 1:  # the exact verdict on a popped node
            state[R_PHASE] = 0
            candidate = state[R_EXPANDING]
            if p_free[0]:
                slot = hash_slot(hkeys, keys[candidate])
                if hkeys[slot] == keys[candidate]:
                    state[R_REOPENED] += 1
                else:
                    state[R_HASHED] += 1
                hkeys[slot], hvals[slot] = keys[candidate], candidate
                checked[candidate] = True
                dx, dy, dz = positions[candidate, 0] - tx, positions[candidate, 1] - ty, positions[candidate, 2] - tz
                if math.sqrt(dx * dx + dy * dy + dz * dz) <= radius:
                    if costs[candidate] < best[0]:
                        best[0] = costs[candidate]
                        state[R_BEST_NODE] = candidate
                        return IMPROVED
                    continue
                node = candidate
        if node < 0:
            if state[R_EXPANSIONS] >= state[R_BUDGET]:
                return BUDGET
            while state[R_HEAP] > 0:
                candidate = hn[0]
                state[R_HEAP] = heap_pop(hf, hn, state[R_HEAP])
                dx, dy, dz = positions[candidate, 0] - tx, positions[candidate, 1] - ty, positions[candidate, 2] - tz
                distance = math.sqrt(dx * dx + dy * dy + dz * dz)
                if costs[candidate] + max(distance - radius, 0.0) >= best[0]:
                    continue
                slot = hash_slot(hkeys, keys[candidate])
                if checked[candidate]:
                    if hvals[slot] != candidate or distance <= radius:
                        continue  # a cheaper state of its cell came later, or a solution
                    node = candidate
                    break
                if hkeys[slot] == keys[candidate] and costs[hvals[slot]] <= costs[candidate]:
                    continue  # its cell already holds a state as cheap
                state[R_EXPANDING] = candidate
                state[R_EXACT] += 1
                state[R_PHASE] = 1
                return NEED_EXACT
            if node < 0:
                return DONE
        state[R_EXPANSIONS] += 1
        # the controls: the aimed roll first, then the lattice
        lx, ly, lz = to_local(quaternions[node], tx - positions[node, 0], ty - positions[node, 1],
                              tz - positions[node, 2])
        distance2 = lx * lx + ly * ly + lz * lz
        aimed_duty = min(max(2.0 * math.hypot(lx, ly) / max(distance2, 1e-12) / kappa_max, 0.0), 1.0)
        improved = False
        first = state[R_SIZE]
        uncertain = False
        total = 1 + (n_rolls * (n_duties - 1) + 1 if variable else n_rolls)
        for c in range(total):
            if c == 0:
                roll = math.atan2(-lx, ly)
                duty = aimed_duty if variable else 1.0
            elif variable and c == total - 1:
                roll, duty = 0.0, 0.0  # the straight step (any roll)
            else:
                i = c - 1
                roll = -math.pi + 2.0 * math.pi * (i % n_rolls + fp[F_ROLL_PHASE]) / n_rolls
                duty = (i // n_rolls + 1) / (n_duties - 1) if variable else 1.0
            kappa = duty * kappa_max
            size = state[R_SIZE]
            state[R_PROPAGATIONS] += 1
            step_one(positions[node], quaternions[node], roll, length, kappa, positions[size], quaternions[size])
            if not reachable_one(positions[size], quaternions[size], depths[node] + 1, fp, torus):
                continue
            if not cone_reachable(positions[size], quaternions[size], depths[node] + 1, fp):
                continue
            if in_obstacle_voxel(crop, low, shape, inv, ids, positions[size, 0], positions[size, 1], positions[size, 2]):
                state[R_HITS] += 1  # the validator rejects a step ending in an obstacle voxel
                continue
            free = grid_step(flat, gf, gi, aff, fwd, positions[node], positions[size], kappa, fp, out)
            if not free and min(out[0], out[1]) < fp[F_INSIDE]:
                state[R_HITS] += 1  # a chord point certainly inside an obstacle: a hit
                continue
            clearance = min(out[0], out[1]) - fp[F_NEEDLE_R]
            cost = costs[node] + length * (1.0 + step_penalty(clearance, fp))
            ex, ey, ez = positions[size, 0] - tx, positions[size, 1] - ty, positions[size, 2] - tz
            distance = math.sqrt(ex * ex + ey * ey + ez * ez)
            if cost + max(distance - radius, 0.0) >= best[0]:
                continue
            key = cell_key(positions[size], quaternions[size], fp)
            slot = hash_slot(hkeys, key)
            if hkeys[slot] == key and costs[hvals[slot]] <= cost:
                continue
            parents[size], rolls[size], kappas[size], depths[size] = node, roll, kappa, depths[node] + 1
            costs[size], clearances[size], keys[size], checked[size] = cost, min(clearances[node], clearance), key, free
            state[R_SIZE] = size + 1
            if free:
                state[R_CLEARED] += 1
                if hkeys[slot] == key:
                    state[R_REOPENED] += 1
                else:
                    state[R_HASHED] += 1
                hkeys[slot], hvals[slot] = key, size
                if distance <= radius:
                    if cost < best[0]:
                        best[0] = cost
                        state[R_BEST_NODE] = size
                        improved = True
                    continue
            else:
                uncertain = True
            h = max(distance - radius, 0.0)
            state[R_HEAP] = heap_push(hf, hn, state[R_HEAP], cost + fp[F_WEIGHT] * h, size)
        if uncertain and union[node] == 0 and fp[F_EXEMPTION] <= 0.0:
            state[R_EXPANDING], state[R_FIRST_CHILD] = node, first
            if improved:
                state[R_PHASE] = 3  # the union test is asked for on the next call
                return IMPROVED
            state[R_PHASE] = 2
            return NEED_UNION
        if improved:
            return IMPROVED


_KERNELS = ("corner_blend", "grid_value", "step_one", "heading_of", "to_local", "reachable_one", "grid_step", "step_penalty",
            "arc_choose", "choose_controls", "grow_extend", "cone_reachable", "in_obstacle_voxel", "cell_key", "hash_slot",
            "heap_push", "heap_pop",
            "rcs_search")


@dataclass(frozen=True)
class Kernels:
    """The kernels by name: numba dispatchers (``compiled``) or the plain Python functions."""

    arc_choose: Callable[..., int]
    choose_controls: Callable[..., None]
    grow_extend: Callable[..., int]
    rcs_search: Callable[..., int]
    compiled: bool


def python_kernels() -> Kernels:
    """The kernels as plain Python (the same arithmetic, about 100x slower than compiled):
    the fallback of planners that have no numpy path of their own (``rcs``)."""
    return Kernels(arc_choose, choose_controls, grow_extend, rcs_search, False)


def compile_module(namespace: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """Compile ``names`` of ``namespace`` (a module's globals) with numba, in order.

    Each function is rebuilt over a copy of the namespace in which the names compiled so far
    are their numba dispatchers, so compiled kernels call compiled helpers (numba resolves
    a function's globals when it compiles it)."""
    # lazy: numba (and LLVM) load only when a compiled planner runs
    import types

    import numba

    scope = dict(namespace)
    compiled: dict[str, Any] = {}
    for name in names:
        source = namespace[name]
        function = types.FunctionType(source.__code__, scope, name, source.__defaults__, source.__closure__)
        function.__qualname__ = source.__qualname__
        function.__module__ = source.__module__
        compiled[name] = numba.njit(cache=True, nogil=True)(function)
        scope[name] = compiled[name]
    return compiled


def _warm(k: Kernels) -> None:
    """Run each kernel once on a tiny problem (compiles it or loads it from the cache)."""
    pack = GridPack(np.zeros(8, np.int16), np.array([[0.0] * 3 + [1.0] * 3 + [0.0] * 3 + [0.0] * 6 + [1.0]]),
                    np.array([[0, 4, 2, 0, 1, 2, 3, 4, 5, 6, 7]], dtype=np.int64), np.eye(3, 4), np.eye(3))
    grid = (pack.flat, pack.floats, pack.ints, pack.affine, pack.forward)
    fp = np.zeros(F_SIZE)
    fp[[F_L, F_KAPPA, F_RADIUS, F_MAX_INS, F_CREF]] = (5.0, 0.01, 5.0, 150.0, 5.0)
    fp[F_INNER0:F_INNER0 + 3], fp[F_INNER1:F_INNER1 + 3], fp[F_TARGET + 2] = -100.0, 100.0, 50.0
    ip = np.array([0, 30, 1, 16, 0], dtype=np.int64)
    cap = 64
    tree = (np.zeros((cap, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (cap, 1)), np.full(cap, -1), np.zeros(cap),
            np.zeros(cap), np.zeros(cap, np.int64), np.zeros(cap), np.full(cap, 9.0), np.ones(cap, bool),
            np.zeros(cap, np.int64))
    rows, parents, curv = np.empty(1, np.int64), np.empty(1, np.int64), np.empty(1)
    samples = np.array([[0.0, 0.0, 20.0]])
    k.arc_choose(tree[0], tree[1], tree[8], tree[5], tree[6], np.zeros((1, 1), np.int64), samples, 0.01, 30,
                 np.zeros(1), False, rows, parents, curv)
    b = 4
    pend = (np.zeros(b, np.int64), np.zeros(b), np.zeros(b), np.zeros((b, 3)), np.zeros((b, 4)))
    k.choose_controls(tree[0], tree[1], tree[5], np.zeros(1, np.int64), samples, np.zeros(1), np.zeros((1, 2)),
                      np.ones((1, 2)), fp, ip, *grid, *pend)
    state = np.zeros(S_LEN, np.int64)
    state[S_SIZE], state[S_STEPS_LEFT], state[S_BRANCHES] = 1, 2, 1
    extra = (np.zeros(b, np.int64), np.zeros(b, bool), np.zeros(b, bool), np.zeros(b, bool), np.zeros((b, 2)))
    k.grow_extend(*tree, *grid, fp, ip, np.array([np.inf]), state, np.zeros(b, np.int64), np.tile(samples, (b, 1)),
                  *pend, *extra)
    rfp = np.zeros(F_RCS_SIZE)
    rfp[:F_SIZE] = fp
    rfp[[F_CELL, F_HEADING_N, F_WEIGHT, F_INSIDE]] = (4.0, 10.0, 1.0, -np.inf)
    rfp[F_ORIGIN:F_ORIGIN + 3] = -100.0
    rip = np.array([0, 30, 1, 0, 0, 2, 2], dtype=np.int64)
    keys, hkeys, hvals = np.zeros(cap, np.int64), np.full(64, -1, np.int64), np.zeros(64, np.int64)
    hf, hn = np.zeros(cap), np.zeros(cap, np.int64)
    keys[0] = cell_key(tree[0][0], tree[1][0], rfp)
    slot = hash_slot(hkeys, keys[0])
    hkeys[slot], hvals[slot] = keys[0], 0
    rstate = np.zeros(R_LEN, np.int64)
    rstate[R_SIZE], rstate[R_HEAP], rstate[R_BUDGET] = 1, 1, 1
    labels = (np.zeros((2, 2, 2), np.uint8), np.zeros(3, np.int64), np.array([4, 4, 4], np.int64), np.eye(3, 4),
              np.array([1, 2], np.int64))
    k.rcs_search(*tree[:8], keys, np.ones(cap, bool), np.zeros(cap, np.int8), hf, hn, hkeys, hvals, *grid, *labels,
                 rfp, rip, np.array([np.inf]), rstate, np.zeros(1, bool))


@functools.lru_cache(maxsize=None)
def load_kernels() -> Kernels | None:
    """The compiled kernels, or None (with a RuntimeWarning, once per process) when numba is
    not installed, ``NEEDLESIM_NO_NUMBA`` is set, or a kernel fails to build or to run on
    its warm-up problem; callers then use their numpy path."""
    def build() -> Kernels:
        compiled = compile_module(globals(), _KERNELS)
        kernels = Kernels(compiled["arc_choose"], compiled["choose_controls"], compiled["grow_extend"],
                          compiled["rcs_search"], True)
        _warm(kernels)
        return kernels

    return build_or_warn(build, "compiled planner kernels", "the planners use their numpy path (same results, slower)")


def build_or_warn(build: Callable[[], Any], what: str, fallback: str) -> Any | None:
    """``build()`` (compile and warm some kernels), or None with one RuntimeWarning naming
    ``what`` and the ``fallback`` when ``NEEDLESIM_NO_NUMBA`` is set (None, silently) or the
    build fails (numba missing: the message names the ``fast`` extra)."""
    if os.environ.get("NEEDLESIM_NO_NUMBA"):
        return None
    try:
        return build()
    except Exception as error:  # noqa: BLE001 -- any build failure means "use numpy"
        extra = missing_extra_message(error, "this")  # names the 'fast' extra
        warnings.warn(f"needlesim: {what} unavailable ({extra or f'{type(error).__name__}: {error}'}); {fallback}",
                      RuntimeWarning, stacklevel=3)
        return None
