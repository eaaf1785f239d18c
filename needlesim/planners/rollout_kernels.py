"""Compiled (numba) policy rollout: observation, actor MLP, needle step, grid screen, terminations.

:func:`policy_step` advances every running needle of a batch one step per call, in the order
and with the arithmetic of the numpy path (:func:`needlesim.planners.rollout.rollout` driving
:class:`needlesim.env.vector.NeedleBatch` with :class:`~needlesim.planners.rollout.NumpyActor`):

* the ``"goal"`` observation of :func:`needlesim.env.observations.batch_observations` (tilted
  starts observed in their start frame), cast to float32 and clipped to the layout's bounds;
* the actor's layers in float32, each a BLAS product (numba's ``np.dot``) over the same row
  batches as the numpy path's (the sampled needles' observations, then the others'), so with
  one BLAS thread the actions agree to the last bits (tests/test_rollout_kernels.py); SAC's
  tanh squash or the clip to the action box, and for a sampled needle the policy's Gaussian
  with the next standard normal of a pre-drawn buffer (the numpy path draws the same values in
  the same order: step by step, over the running sampled needles in index order);
* the ``"increment"`` roll, :func:`needlesim.planners.kernels.step_one` (the kinematics), the
  exact arc-sphere target entry, the grid bound on the swept capsule (the ball around the
  chord's midpoint, else four balls along it: :meth:`NeedleBatch._collisions`' rule, on the
  tables of :class:`needlesim.clearance_grid.GridBank`) and the grid clearance at the step's end;
* the terminations (target, obstacle, out of the volume box, max depth).

A step the grid cannot prove clear stops the call with :data:`NEED_EXACT`: the caller runs the
exact swept FCL check on the pending needles (and the first-contact fraction where the step
also enters the target sphere), writes the verdicts and calls again (``state[0]`` phase 1
finishes the step), as the compiled sampling planners do (:mod:`needlesim.planners.kernels`).

Why numba: see :mod:`needlesim.planners.kernels` (the same loader, :func:`compile_module`).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable

import numpy as np

from needlesim.planners.kernels import QUANTUM, build_or_warn, compile_module, corner_blend, step_one

__all__ = ["DONE", "NEED_EXACT", "ACTIVATIONS", "load_rollout_kernel"]

DONE, NEED_EXACT = 0, 1
"""Return codes of :func:`policy_step`."""

ACTIVATIONS = {"relu": 1, "tanh": 2, "sigmoid": 3}
"""Activation name -> code in the layer table (0: none)."""

# Float parameters (indices of ``fp``).
P_LENGTH, P_KAPPA, P_MAX_ANGLE, P_RADIUS, P_MAX_INS, P_PADDING, P_TEMPERATURE, P_NOISE_STD = range(8)
P_SIZE = 8
# Int parameters (indices of ``ip``).
I_TRUNK, I_MEAN, I_LOG_STD, I_SQUASH, I_STD_KIND, I_LIMIT, I_FIRST = range(7)
I_SIZE = 7
STD_HEAD, STD_CONSTANT, STD_FIXED = 0, 1, 2
"""Where a sampled action's std comes from: SAC's log-std head, PPO's log-std vector, DDPG's ``noise_std``."""
# Int state (indices of ``state``).
S_PHASE, S_STEP, S_CURSOR, S_PENDING, S_EXACT = range(5)
S_SIZE = 5
_BALLS = 4  # needlesim.env.vector._BALLS


def bank_point(flat, gfloat, gint, gscene, s, x, y, z, out):
    """Grid value (mm, ``GridBank.__call__``) and conservative bound (``GridBank.lookup``'s
    voxel-distance bound) of one point in scene ``s``: written to ``out`` (2,)."""
    sp = gscene[s]
    u0 = sp[0] * x + sp[1] * y + sp[2] * z + sp[9]
    u1 = sp[3] * x + sp[4] * y + sp[5] * z + sp[10]
    u2 = sp[6] * x + sp[7] * y + sp[8] * z + sp[11]
    best = np.inf
    bound = np.inf
    for k in range(gfloat.shape[1]):
        f = gfloat[s, k]
        g = gint[s, k]
        l0, l1, l2 = u0 - f[0], u1 - f[1], u2 - f[2]
        b0 = min(max(math.floor(l0), 0.0), f[6])
        b1 = min(max(math.floor(l1), 0.0), f[7])
        b2 = min(max(math.floor(l2), 0.0), f[8])
        tx = min(max(l0 - b0, 0.0), 1.0)
        ty = min(max(l1 - b1, 0.0), 1.0)
        tz = min(max(l2 - b2, 0.0), 1.0)
        o0 = l0 - min(max(l0, 0.0), f[3])
        o1 = l1 - min(max(l1, 0.0), f[4])
        o2 = l2 - min(max(l2, 0.0), f[5])
        index = g[0] + int(b0) * g[1] + int(b1) * g[2] + int(b2)
        looked = corner_blend(flat, index, g, tx, ty, tz) * QUANTUM
        value = looked
        outside = o0 != 0.0 or o1 != 0.0 or o2 != 0.0
        if outside:
            dx = sp[12] * o0 + sp[13] * o1 + sp[14] * o2
            dy = sp[15] * o0 + sp[16] * o1 + sp[17] * o2
            dz = sp[18] * o0 + sp[19] * o1 + sp[20] * o2
            value = value + math.sqrt(dx * dx + dy * dy + dz * dz)
        if value < best:
            best = value
        present = f[15] > 0.0
        if present and not outside:
            slot = looked - sp[23] if looked > sp[22] else looked - sp[21]
        elif present:
            g0 = max(max(f[9] - u0, u0 - f[12]), 0.0)
            g1 = max(max(f[10] - u1, u1 - f[13]), 0.0)
            g2 = max(max(f[11] - u2, u2 - f[14]), 0.0)
            slot = sp[24] * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        else:
            slot = np.inf
        if slot < bound:
            bound = slot
    out[0] = best
    out[1] = bound


def ball_clear(flat, gfloat, gint, gscene, s, x, y, z, radius, out):
    """Whether the grid proves the ball of ``radius`` mm around a point free (``GridBank.clear_within``)."""
    bank_point(flat, gfloat, gint, gscene, s, x, y, z, out)
    return out[1] - radius > gscene[s, 25] + 1e-9


def sphere_entry(tx, ty, tz, radius, length, kappa):
    """``rewards.arc_sphere_entry_local`` of one step (scalar length and curvature): the
    fraction of the step at which the arc enters the sphere, inf where it misses."""
    r2 = radius * radius
    t2 = tx * tx + ty * ty + tz * tz
    if t2 <= r2:
        return 0.0
    out = np.inf
    if kappa * length < 1e-8:
        disc = tz * tz - t2 + r2
        if disc >= 0.0:
            s = tz - math.sqrt(disc)
            if s >= 0.0 and s <= length:
                out = s / length
        return out
    big_r = 1.0 / kappa
    a = big_r - ty
    rho = math.hypot(a, tz)
    if rho == 0.0:
        return 0.0 if big_r * big_r <= r2 else np.inf
    w2 = tx * tx + a * a + tz * tz
    cos_limit = (w2 + big_r * big_r - r2) / (2.0 * big_r * rho)
    phi = (math.atan2(tz, a) - math.acos(min(max(cos_limit, -1.0), 1.0))) % (2.0 * np.pi)
    angle = kappa * length
    if cos_limit <= 1.0 and phi <= angle:
        out = phi / angle
    return out


def dense(weights, table, row, x):
    """One linear layer (``table[row]`` = in, out, weight offset, bias offset or -1, activation
    code) of float32 rows ``x`` (B, in) -> (B, out): ``x @ W`` (BLAS, as numpy's), ``+ b``,
    then the activation (:data:`ACTIVATIONS`)."""
    n_in, n_out, w, b, act = table[row, 0], table[row, 1], table[row, 2], table[row, 3], table[row, 4]
    out = np.dot(x, weights[w:w + n_in * n_out].reshape((n_in, n_out)))
    if b >= 0:
        out = out + weights[b:b + n_out]
    if act == 1:
        out = np.maximum(out, np.float32(0.0))
    elif act == 2:
        out = np.tanh(out)
    elif act == 3:
        out = np.float32(1.0) / (np.float32(1.0) + np.exp(-out))
    return out


def actor_means(weights, table, ip, obs):
    """(B,) float64 mean actions (pre-squash) and (B,) float32 log stds (SAC's head; zeros
    otherwise) of float32 observations ``obs`` (B, D), in the layers' float32 arithmetic."""
    x = obs
    for row in range(ip[I_TRUNK]):
        x = dense(weights, table, row, x)
    mean = dense(weights, table, ip[I_MEAN], x) if ip[I_MEAN] >= 0 else x
    means = np.empty(obs.shape[0])
    log_stds = np.zeros(obs.shape[0])
    for r in range(obs.shape[0]):
        means[r] = float(mean[r, 0])
    if ip[I_STD_KIND] == STD_HEAD:
        head = dense(weights, table, ip[I_LOG_STD], x)
        for r in range(obs.shape[0]):
            log_stds[r] = float(head[r, 0])
    return means, log_stds


def box_action(ip, fp, log_std, act_low, act_high, mean, head_log_std, draw, noise):
    """A mean action -> the action box, deterministic or (``draw``) with the standard normal
    ``noise`` (NumpyActor.__call__ / .sample)."""
    value = mean
    if draw:
        if ip[I_STD_KIND] == STD_HEAD:
            std = math.exp(min(max(head_log_std, -20.0), 2.0))
        elif ip[I_STD_KIND] == STD_CONSTANT:
            std = math.exp(log_std[0])
        else:
            std = fp[P_NOISE_STD]
        value = mean + fp[P_TEMPERATURE] * std * noise
    if ip[I_SQUASH] != 0:
        return act_low[0] + 0.5 * (math.tanh(value) + 1.0) * (act_high[0] - act_low[0])
    return min(max(value, act_low[0]), act_high[0])


def goal_observation(pos, quat, target, centre, half, tilted, rot, start, conj, max_ins, low, high, out):
    """The ``"goal"`` observation (11,) float32 of one tip (``batch_observations``' arithmetic)."""
    if tilted:
        d0, d1, d2 = pos[0] - start[0], pos[1] - start[1], pos[2] - start[2]
        for a in range(3):
            v = start[a] + (rot[a, 0] * d0 + rot[a, 1] * d1 + rot[a, 2] * d2)
            out[a] = np.float32((v - centre[a]) / half[a])
    else:
        for a in range(3):
            out[a] = np.float32((pos[a] - centre[a]) / half[a])
    ax, ay, az, aw = conj[0], conj[1], conj[2], conj[3]
    bx, by, bz, bw = quat[0], quat[1], quat[2], quat[3]
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    out[3], out[4], out[5], out[6] = np.float32(x), np.float32(y), np.float32(z), np.float32(w)
    qx, qy, qz, qw = bx, by, bz, bw
    dx, dy, dz = target[0] - pos[0], target[1] - pos[1], target[2] - pos[2]
    scale = 1.0 / max_ins
    out[7] = np.float32((dx * (1.0 - 2.0 * (qy * qy + qz * qz)) + dy * (2.0 * (qx * qy + qz * qw))
                         + dz * (2.0 * (qx * qz - qy * qw))) * scale)
    out[8] = np.float32((dx * (2.0 * (qx * qy - qz * qw)) + dy * (1.0 - 2.0 * (qx * qx + qz * qz))
                         + dz * (2.0 * (qy * qz + qx * qw))) * scale)
    out[9] = np.float32((dx * (2.0 * (qx * qz + qy * qw)) + dy * (2.0 * (qy * qz - qx * qw))
                         + dz * (1.0 - 2.0 * (qx * qx + qy * qy))) * scale)
    out[10] = np.float32(math.sqrt(dx * dx + dy * dy + dz * dz) / max_ins)
    for i in range(11):
        out[i] = min(max(out[i], low[i]), high[i])


def policy_step(state, fp, ip, scene_of, sampled, tilted, rot, start_pos, conj, first,
                pos, quat, bevel, depth, term,
                targets, centres, halves, boxes, flat, gfloat, gint, gscene,
                weights, table, log_std, obs_low, obs_high, act_low, act_high, noise,
                n_pos, n_quat, n_roll, n_bevel, n_clip, n_entry, n_clear, n_free, touched, fraction, pending,
                out_poses, out_bevels, out_rolls, out_actions, out_clear, length, min_clear):
    """Advance the batch until every needle has ended (DONE) or some step needs the exact check
    (NEED_EXACT: ``pending[:state[S_PENDING]]`` lists the needles; the caller writes
    ``touched`` and, where the step also enters the target, ``fraction``, and calls again).
    Per needle ``j``: ``scene_of``, ``sampled`` (draws its actions), ``tilted``/``rot``/
    ``start_pos``/``conj`` (its start frame), ``first`` (the first action, when
    ``ip[I_FIRST]``); state ``pos``, ``quat``, ``bevel``, ``depth``, ``term`` (updated);
    ``n_*`` the pending step; ``out_*`` the records (step-major, as the numpy path's arrays)."""
    m = pos.shape[0]
    obs = np.empty((m, 11), np.float32)
    rows = np.empty(m, np.int64)
    group = np.empty(m, np.int64)
    action_of = np.zeros(m)
    out = np.empty(2)
    end_p = np.empty(3)
    end_q = np.empty(4)
    step_length, kappa, radius, padding = fp[P_LENGTH], fp[P_KAPPA], fp[P_RADIUS], fp[P_PADDING]
    while True:
        t = state[S_STEP]
        if state[S_PHASE] == 0:
            if t >= ip[I_LIMIT]:
                return DONE
            running = 0
            for j in range(m):
                if term[j] != 0:
                    continue
                if t == 0 and ip[I_FIRST] != 0:
                    action_of[j] = first[j]
                else:
                    s = scene_of[j]
                    goal_observation(pos[j], quat[j], targets[s], centres[s], halves[s], tilted[j], rot[j],
                                     start_pos[j], conj[j], fp[P_MAX_INS], obs_low, obs_high, obs[running])
                    rows[running] = j
                    running += 1
            # The actor on the sampled needles' observations in one batch, then on the others
            # (the numpy path's two batches: the same float32 products); draws in index order.
            for drawn in (True, False):
                count = 0
                for r in range(running):
                    if sampled[rows[r]] == drawn:
                        group[count] = r
                        count += 1
                if count == 0:
                    continue
                batch = np.empty((count, 11), np.float32)
                for i in range(count):
                    batch[i] = obs[group[i]]
                means, log_stds = actor_means(weights, table, ip, batch)
                for i in range(count):
                    j = rows[group[i]]
                    z = 0.0
                    if drawn:
                        z = noise[state[S_CURSOR]]
                        state[S_CURSOR] += 1
                    action_of[j] = box_action(ip, fp, log_std, act_low, act_high, means[i], log_stds[i], drawn, z)
            running = 0
            count = 0
            for j in range(m):
                if term[j] != 0:
                    continue
                running += 1
                s = scene_of[j]
                action = action_of[j]
                clipped = min(max(action, -1.0), 1.0)
                roll = clipped * fp[P_MAX_ANGLE]
                n_clip[j], n_roll[j] = clipped, roll
                n_bevel[j] = (bevel[j] + roll + np.pi) % (2.0 * np.pi) - np.pi
                step_one(pos[j], quat[j], roll, step_length, kappa, end_p, end_q)
                for a in range(3):
                    n_pos[j, a] = end_p[a]
                for a in range(4):
                    n_quat[j, a] = end_q[a]
                # the target entry along the arc, in the rolled tip frame
                qx, qy, qz, qw = quat[j, 0], quat[j, 1], quat[j, 2], quat[j, 3]
                x0, x1, x2 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qz * qw), 2.0 * (qx * qz - qy * qw)
                y0, y1, y2 = 2.0 * (qx * qy - qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qx * qw)
                z0, z1, z2 = 2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)
                dx, dy, dz = targets[s, 0] - pos[j, 0], targets[s, 1] - pos[j, 1], targets[s, 2] - pos[j, 2]
                c, si = math.cos(roll), math.sin(roll)
                tx = dx * (c * x0 + si * y0) + dy * (c * x1 + si * y1) + dz * (c * x2 + si * y2)
                ty = dx * (c * y0 - si * x0) + dy * (c * y1 - si * x1) + dz * (c * y2 - si * x2)
                tz = dx * z0 + dy * z1 + dz * z2
                n_entry[j] = sphere_entry(tx, ty, tz, radius, step_length, kappa)
                # the grid bound on the swept capsule, and the end's clearance
                cx, cy, cz = end_p[0] - pos[j, 0], end_p[1] - pos[j, 1], end_p[2] - pos[j, 2]
                chord = math.sqrt(cx * cx + cy * cy + cz * cz)
                free = ball_clear(flat, gfloat, gint, gscene, s, pos[j, 0] + 0.5 * cx, pos[j, 1] + 0.5 * cy,
                                  pos[j, 2] + 0.5 * cz, 0.5 * chord + padding, out)
                bank_point(flat, gfloat, gint, gscene, s, end_p[0], end_p[1], end_p[2], out)
                n_clear[j] = out[0]
                if not free:
                    free = True
                    small = chord / (2 * _BALLS) + padding
                    for b in range(_BALLS):
                        at = (b + 0.5) / _BALLS
                        if not ball_clear(flat, gfloat, gint, gscene, s, pos[j, 0] + at * cx, pos[j, 1] + at * cy,
                                          pos[j, 2] + at * cz, small, out):
                            free = False
                n_free[j] = free
                touched[j] = False
                fraction[j] = np.inf
                if not free:
                    pending[count] = j
                    count += 1
            if running == 0:
                return DONE
            state[S_PHASE] = 1
            if count > 0:
                state[S_PENDING] = count
                state[S_EXACT] += count
                return NEED_EXACT
        # phase 1: the verdicts are in; finish the step
        state[S_PHASE] = 0
        state[S_PENDING] = 0
        for j in range(m):
            if term[j] != 0:
                continue
            s = scene_of[j]
            entry = n_entry[j]
            reached = entry <= 1.0
            hit = touched[j]
            left = False
            for a in range(3):
                if not (boxes[s, a] <= n_pos[j, a] and n_pos[j, a] <= boxes[s, 3 + a]):
                    left = True
            new_depth = depth[j] + step_length
            if reached and (not hit or entry <= fraction[j]):
                code = 1
            elif hit:
                code = 2
            elif left:
                code = 3
            elif new_depth >= fp[P_MAX_INS] - 1e-9:
                code = 4
            else:
                code = 0
            for a in range(3):
                pos[j, a] = n_pos[j, a]
                out_poses[t + 1, j, a] = n_pos[j, a]
            for a in range(4):
                quat[j, a] = n_quat[j, a]
                out_poses[t + 1, j, 3 + a] = n_quat[j, a]
            bevel[j], depth[j] = n_bevel[j], new_depth
            out_bevels[t, j], out_rolls[t, j], out_actions[t, j], out_clear[t, j] = n_bevel[j], n_roll[j], n_clip[j], n_clear[j]
            min_clear[j] = min(min_clear[j], n_clear[j])
            length[j] += 1
            term[j] = code
        state[S_STEP] = t + 1


_KERNELS = ("corner_blend", "step_one", "bank_point", "ball_clear", "sphere_entry", "dense", "actor_means", "box_action",
            "goal_observation", "policy_step")


def _warm(kernel: Callable[..., int]) -> None:
    """Run the kernel on a one-needle, two-step problem with the argument types the driver
    passes (a one-scene bank's writable grid buffer and a multi-scene bank's read-only one),
    so it is compiled, or loaded from numba's cache, before any timed rollout."""
    rng = np.random.default_rng(0)
    layers = [(11, 4, 1), (4, 1, 0), (4, 1, 0)]  # trunk, mean head, log-std head: (in, out, activation)
    pieces, rows, offset = [], [], 0
    for n_in, n_out, act in layers:
        pieces += [rng.standard_normal(n_in * n_out).astype(np.float32), np.zeros(n_out, np.float32)]
        rows.append([n_in, n_out, offset, offset + n_in * n_out, act])
        offset += n_in * n_out + n_out
    ip = np.array([1, 1, 2, 1, STD_HEAD, 2, 0], dtype=np.int64)
    fp = np.array([5.0, 0.01, np.pi, 5.0, 150.0, 0.03, 1.0, 0.1])
    scene = np.zeros((1, 26))
    scene[0, [0, 4, 8]] = 1.0
    scene[0, [12, 16, 20]] = 1.0
    scene[0, 21:26] = (1.4, 1.7, 0.9, 1.0, 1.3)
    floats = np.zeros((1, 1, 16))
    floats[0, 0, 3:6], floats[0, 0, 6:9], floats[0, 0, 9:12], floats[0, 0, 12:15], floats[0, 0, 15] = 1, 0, -9, -8, 1
    ints = np.array([[[0, 4, 2, 0, 1, 2, 3, 4, 5, 6, 7]]], dtype=np.int64)
    for writable in (True, False):
        flat = np.full(8, 30000, dtype=np.int16)
        flat.setflags(write=writable)
        m, limit = 1, 2
        pos, quat = np.array([[0.0, 0.0, 100.0]]), np.array([[1.0, 0.0, 0.0, 0.0]])
        arguments = (np.zeros(S_SIZE, np.int64), fp, ip, np.zeros(m, np.int64), np.ones(m, np.bool_),
                     np.zeros(m, np.bool_), np.zeros((m, 3, 3)), pos.copy(), np.array([[-1.0, 0.0, 0.0, 0.0]]),
                     np.zeros(m), pos, quat, np.zeros(m), np.zeros(m), np.zeros(m, np.int64),
                     np.array([[0.0, 0.0, 0.0]]), np.zeros((1, 3)), np.full((1, 3), 200.0),
                     np.array([[-500.0, -500.0, -500.0, 500.0, 500.0, 500.0]]), flat, floats, ints, scene,
                     np.concatenate(pieces), np.array(rows, dtype=np.int64), np.zeros(1),
                     np.full(11, -3.0, np.float32), np.full(11, 3.0, np.float32), np.full(1, -1.0), np.ones(1),
                     rng.standard_normal(m * limit), np.zeros((m, 3)), np.zeros((m, 4)), np.zeros(m), np.zeros(m),
                     np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m, np.bool_), np.zeros(m, np.bool_),
                     np.full(m, np.inf), np.zeros(m, np.int64), np.zeros((limit + 1, m, 7)), np.zeros((limit, m)),
                     np.zeros((limit, m)), np.zeros((limit, m)), np.zeros((limit, m)), np.zeros(m, np.int64),
                     np.full(m, np.inf))
        while kernel(*arguments) == NEED_EXACT:  # a step the toy grid cannot clear: call it free
            pass


@functools.lru_cache(maxsize=None)
def load_rollout_kernel() -> Callable[..., int] | None:
    """The compiled :func:`policy_step`, or None (with a RuntimeWarning, once per process) when
    numba is not installed, ``NEEDLESIM_NO_NUMBA`` is set or the kernel fails to build or to
    run on its warm-up problem; the rollout then uses its numpy path."""
    def build() -> Callable[..., int]:
        namespace: dict[str, Any] = dict(globals())
        namespace["step_one"] = step_one
        kernel = compile_module(namespace, _KERNELS)["policy_step"]
        _warm(kernel)
        return kernel

    return build_or_warn(build, "compiled policy rollout", "the policy planners use the numpy rollout (same results, slower)")
