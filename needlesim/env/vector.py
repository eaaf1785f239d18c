"""N needles per call in numpy: the vectorised needle-steering environment.

:class:`NeedleBatch` holds the state of N needles (each on one scene of a cohort) as arrays
and advances all of them one step: batched kinematics (:func:`needlesim.kinematics.step_batch`),
batched grid clearance (:class:`needlesim.clearance_grid.GridBank`, every scene's grids in
one buffer), the exact arc-sphere target test (:func:`~needlesim.env.rewards.arc_sphere_entry_batch`)
and the exact swept FCL check (:func:`needlesim.collision.advance`) only for the steps that
the grid's conservative bound cannot prove clear (the ball around the chord's midpoint that
holds the swept capsule). :class:`VectorNeedleEnv` wraps it as a
``gymnasium.vector.VectorEnv`` with same-step autoreset; the fast policy rollout
(:mod:`needlesim.planners.rollout`) drives a batch directly.

Sub-env ``i`` of ``VectorNeedleEnv(num_envs=N).reset(seed=s)`` draws its scenes and starts
with the generator a :class:`~needlesim.env.NeedleSteeringEnv` gets from ``reset(seed=s + i)``,
so N single envs seeded ``s, s + 1, ...`` and stepped with the same actions give the same
episodes (tests/test_env_vector.py): the same events, rewards and terminations, and
observations equal to float32 rounding (``step_batch`` and the scalar ``step`` differ in
the last bits of float64).
"""

from __future__ import annotations

import math
import os
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from needlesim.clearance_grid import GridBank
from needlesim.collision import advance
from needlesim.entry.region import StartRegion
from needlesim.fcl_objects import CapsuleProbe, capsule_transform
from needlesim.labels import LABEL_IDS
from needlesim.env.config import EnvConfig
from needlesim.env.env import NeedleSteeringEnv, _SceneContext
from needlesim.env.observations import _frame_columns_batch, batch_observations, observation_layout
from needlesim.env.rewards import TERMINATIONS, arc_sphere_entry_local, clearance_term
from needlesim.kinematics import INSERTION_QUATERNION, Pose, sagitta, step_batch_unchecked
from needlesim.labels import TUMOR
from needlesim.scene import Scene

__all__ = ["NeedleBatch", "VectorNeedleEnv", "TERMINATION_CODES"]

TERMINATION_CODES = (None,) + TERMINATIONS
"""``termination`` code -> name: 0 running, 1 target, 2 obstacle, 3 out_of_bounds, 4 max_depth."""

_TARGET, _OBSTACLE, _OUT, _DEPTH = 1, 2, 3, 4
_TWO_PI = 2.0 * math.pi


class NeedleBatch:
    """State and one-step dynamics of N needles on the scenes of ``contexts``.

    Args:
        contexts: per-scene contexts (from :meth:`NeedleSteeringEnv._scene_context`).
        config: the task.
        n: number of needles.
        exact_fractions: bisect every contact for its exact fraction, as the single env does
            (True), or only when the step's outcome depends on it (False: a target entry or a
            tumor sample in the same step; rewards and terminations are the same either way,
            and contacts cost about 2 ms each in bisection).
        bank: the contexts' :class:`~needlesim.clearance_grid.GridBank`, if one was built
            already (building a multi-scene bank copies the grids).

    Arrays (row = needle): ``position`` (N, 3) mm, ``quaternion`` (N, 4), ``bevel`` (N,) rad,
    ``depth`` (N,) mm, ``last_action`` (N,), ``distance`` (N,) mm to the target,
    ``tumor_paid`` (N,), ``scene`` (N,) scene index, ``termination`` (N,) code.
    """

    def __init__(self, contexts: Sequence[_SceneContext], config: EnvConfig, n: int,
                 exact_fractions: bool = True, bank: GridBank | None = None) -> None:
        if n < 1:
            raise ValueError(f"the batch needs at least one needle, got n={n}")
        self.contexts = list(contexts)
        self.config = config
        self.n = int(n)
        self.exact_fractions = bool(exact_fractions)
        if config.tissue is not None:
            raise ValueError("the vector env supports tissue_model='uniform' only; use NeedleSteeringEnv for 'labels'")
        self.noise = config.noise  # None: the exact model
        self.noise_rng = np.random.default_rng(0)
        self.bank = bank if bank is not None else GridBank([c.clearance for c in self.contexts])
        self.targets = np.stack([c.target for c in self.contexts])
        self.centres = np.stack([c.builder.centre for c in self.contexts])
        self.halves = np.stack([c.builder.half for c in self.contexts])
        boxes = [c.inside_box for c in self.contexts]
        self.boxes = np.array(boxes, dtype=np.float64) if all(b is not None for b in boxes) else None
        self.tumor_boxes = np.array([c.tumor_box if c.tumor_box is not None else (np.inf,) * 3 + (-np.inf,) * 3
                                     for c in self.contexts], dtype=np.float64)
        self.observation_size = int(observation_layout(config)[2].shape[0])
        self._sagitta = sagitta(config.step_length, config.kappa)
        self.position = np.zeros((n, 3))
        self.quaternion = np.tile(np.asarray(INSERTION_QUATERNION, dtype=np.float64), (n, 1))
        self.start_position = np.zeros((n, 3))
        self.start_quaternion = self.quaternion.copy()
        self.bevel = np.zeros(n)
        self.depth = np.zeros(n)
        self.last_action = np.zeros(n)
        self.distance = np.zeros(n)
        self.tumor_paid = np.zeros(n, dtype=bool)
        self.scene = np.zeros(n, dtype=np.int64)
        self.termination = np.zeros(n, dtype=np.int64)
        self.exact_checks = 0  # steps that needed the exact swept check (for benchmarks)
        self._all = np.arange(n)
        self._voxel_min = [float(c.scene.voxel_size.min()) for c in self.contexts]
        self._tip_clearance: np.ndarray | None = None  # grid clearance at the tips after step()
        if self.noise is not None:
            self.noise_state = self.noise.start(self.noise_rng, n)
            self.tracked_position, self.tracked_quaternion = self.position.copy(), self.quaternion.copy()

    def seed_noise(self, seed: int | None) -> None:
        """Reseed the execution-noise generator (one for the whole batch)."""
        self.noise_rng = np.random.default_rng(seed)

    def _track(self, rows: np.ndarray) -> None:
        """The tracker's readings of needles ``rows`` (noisy tip poses, what they observe)."""
        if self.noise.tracks:
            p, q = self.noise.track(self.noise_rng, self.position[rows], self.quaternion[rows])
        else:
            p, q = self.position[rows], self.quaternion[rows]
        self.tracked_position[rows], self.tracked_quaternion[rows] = p, q

    # ------------------------------------------------------------------ state
    def place(self, rows: np.ndarray | Sequence[int], scenes: np.ndarray | Sequence[int], starts: np.ndarray,
              quaternions: np.ndarray | None = None, state: dict[str, np.ndarray] | None = None) -> None:
        """Start needles ``rows`` on ``scenes`` at ``starts`` (M, 3) mm in the insertion frame,
        or in ``quaternions`` (M, 4) (unit, scalar-last: tilted starts, observed in their start
        frame as the single environment's ``options["orientation"]``). With ``state`` the
        needles continue an episode from its middle (the policy-guided search continues
        episodes from its tree's nodes): ``starts`` are then the current tips and ``state``
        holds ``"quaternion"`` (M, 4), ``"bevel"`` (M,) rad, ``"depth"`` (M,) mm,
        ``"last_action"`` (M,) and the episode's start frame ``"start_position"`` (M, 3),
        ``"start_quaternion"`` (M, 4)."""
        rows = np.asarray(rows, dtype=np.int64)
        self.scene[rows] = scenes
        self.position[rows] = starts
        self.quaternion[rows] = INSERTION_QUATERNION if quaternions is None else quaternions
        self.start_position[rows] = self.position[rows]
        self.start_quaternion[rows] = self.quaternion[rows]
        self.bevel[rows] = 0.0
        self.depth[rows] = 0.0
        self.last_action[rows] = 0.0
        if state is not None:
            for name in ("quaternion", "bevel", "depth", "last_action", "start_position", "start_quaternion"):
                getattr(self, name)[rows] = state[name]
        self.tumor_paid[rows] = False
        self.termination[rows] = 0
        self._tip_clearance = None
        d = self.targets[self.scene[rows]] - self.position[rows]
        self.distance[rows] = np.sqrt(np.einsum("ij,ij->i", d, d))
        if self.noise is not None:
            self.noise_state.restart(self.noise, self.noise_rng, rows)
            self._track(rows)

    def clearance(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(M,) grid clearance (mm) of points (M, 3) that belong to needles ``rows``."""
        return self.bank(points, self.scene[rows])

    def observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        """(M, D) float32 observations of needles ``rows`` (default all)."""
        position, quaternion = ((self.position, self.quaternion) if self.noise is None
                                else (self.tracked_position, self.tracked_quaternion))
        if rows is None:
            scenes, tip = self.scene, self._tip_clearance if self.noise is None else None
            state = (position, quaternion, self.bevel, self.depth, self.last_action)
            start = (self.start_position, self.start_quaternion)
        else:
            rows = np.asarray(rows, dtype=np.int64)
            scenes, tip = self.scene[rows], None
            state = (position[rows], quaternion[rows], self.bevel[rows], self.depth[rows],
                     self.last_action[rows])
            start = (self.start_position[rows], self.start_quaternion[rows])

        def clearance(points: np.ndarray, owner: np.ndarray) -> np.ndarray:
            return self.bank(points, scenes[owner])

        return batch_observations(self.config, *state, self.centres[scenes], self.halves[scenes], self.targets[scenes],
                                  clearance, tip_clearance=tip, start_positions=start[0], start_quaternions=start[1])

    # ------------------------------------------------------------------ dynamics
    def rolls_for(self, actions: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(clipped actions, rolls, new bevel angles) of needles ``rows`` for actions in [-1, 1]."""
        value = np.asarray(actions, dtype=np.float64).reshape(len(rows), -1)
        if value.shape[1] != 1 or not np.all(np.isfinite(value)):
            raise ValueError(f"actions must be ({len(rows)}, 1) finite values in [-1, 1], got shape {np.shape(actions)}")
        clipped = np.minimum(np.maximum(value[:, 0], -1.0), 1.0)
        angle = clipped * self.config.max_angle
        if self.config.action_mode == "absolute":
            return clipped, (angle - self.bevel[rows] + math.pi) % _TWO_PI - math.pi, angle
        return clipped, angle, (self.bevel[rows] + angle + math.pi) % _TWO_PI - math.pi

    def step(self, actions: np.ndarray, rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance needles ``rows`` (default all) one step; returns per-row arrays: ``reward``,
        ``termination`` (codes), ``touched`` (the step hits an obstacle), ``collision_fraction``
        (inf: none; nan: a hit whose fraction was not needed, see ``exact_fractions``), ``hit``
        (structure name, or None where none or not computed), ``clearance`` (mm at the step's end), ``roll``, ``start`` (the (M, 7) poses
        before the step), ``tumor``; the needles' state arrays are updated in place."""
        config = self.config
        every = rows is None
        rows = self._all if every else np.asarray(rows, dtype=np.int64)
        m = len(rows)
        clipped, roll, bevel = self.rolls_for(actions, rows)
        scenes = self.scene if every else self.scene[rows]
        start_p = self.position if every else self.position[rows]
        start_q = self.quaternion if every else self.quaternion[rows]
        length, kappa = config.step_length, config.kappa
        if self.noise is not None:  # the true needles: perturbed rolls, lengths and curvatures
            roll, length, kappa = self.noise.perturb(self.noise_rng, self.noise_state, rows, roll, length,
                                                     np.full(m, kappa))
        end_p, end_q = step_batch_unchecked(start_p, start_q, roll, length, kappa)
        # Exact target entry along the arc, in the rolled tip frame (the single env's
        # rolled_frame and arc_sphere_entry arithmetic, column-wise).
        targets = self.targets[scenes]
        d = targets - start_p
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = _frame_columns_batch(*start_q.T)
        c, s = np.cos(roll), np.sin(roll)
        tx = dx * (c * x0 + s * y0) + dy * (c * x1 + s * y1) + dz * (c * x2 + s * y2)
        ty = dx * (c * y0 - s * x0) + dy * (c * y1 - s * x1) + dz * (c * y2 - s * x2)
        tz = dx * z0 + dy * z1 + dz * z2
        entry = arc_sphere_entry_local(tx, ty, tz, config.target_radius, length, kappa)
        # Tumor term candidates: chords whose box meets the tumor's box (sampled like the single env).
        weights = config.reward
        candidates = np.ones(m, dtype=bool) if weights.tumor_mode == "per_step" else ~self.tumor_paid[rows]
        tb = self.tumor_boxes[scenes]
        lo, hi = np.minimum(start_p, end_p), np.maximum(start_p, end_p)
        candidates &= ((hi >= tb[:, :3]) & (lo <= tb[:, 3:])).all(axis=1)
        reached = entry <= 1.0
        touched, collision, hit, clearance = self._collisions(start_p, start_q, end_p, roll, scenes,
                                                              reached | candidates, length, kappa)
        if self.boxes is not None:
            box = self.boxes[scenes]
            left = ~((box[:, :3] <= end_p) & (end_p <= box[:, 3:])).all(axis=1)
        else:
            left = np.array([not self.contexts[k].scene.inside_volume(p)[0] for k, p in zip(scenes, end_p)])
        depth = self.depth[rows] + config.step_length
        at_max = depth >= config.max_insertion - 1e-9
        target = reached & (~touched | (entry <= collision))
        obstacle = ~target & touched
        out = ~target & ~obstacle & left
        termination = np.where(target, _TARGET, np.where(obstacle, _OBSTACLE, np.where(out, _OUT, np.where(at_max, _DEPTH, 0))))
        tumor = np.zeros(m, dtype=bool)
        sampled = np.nonzero(candidates)[0]
        if len(sampled):
            fraction = np.minimum(np.minimum(1.0, np.where(touched[sampled], collision[sampled], np.inf)), entry[sampled])
            tumor[sampled] = self._tumor_touched(scenes[sampled], start_p[sampled], end_p[sampled], fraction)
            self.tumor_paid[rows] |= tumor
        distance = np.sqrt(np.einsum("ij,ij->i", targets - end_p, targets - end_p))
        reward = np.where(distance < self.distance[rows], weights.closer, weights.away)
        reward = reward + np.where(termination == _OUT, weights.out_of_bounds, 0.0)
        reward = reward + np.where(termination == _OBSTACLE, weights.obstacle, 0.0)
        reward = reward + np.where(tumor, weights.tumor, 0.0)
        reward = reward + np.where(termination == _TARGET, weights.target, 0.0)
        if weights.clearance != 0.0:
            reward = reward + clearance_term(weights, clearance)
        start = np.concatenate([start_p, start_q], axis=1)
        if every:  # new arrays: ``start_p``/``start_q`` keep the poses before the step
            self.position, self.quaternion, self.bevel, self.depth = end_p, end_q, bevel, depth
            self.last_action, self.distance, self.termination = clipped, distance, termination.copy()
            self._tip_clearance = clearance
        else:
            self.position[rows], self.quaternion[rows] = end_p, end_q
            self.bevel[rows], self.depth[rows], self.last_action[rows] = bevel, depth, clipped
            self.distance[rows] = distance
            self.termination[rows] = termination
            self._tip_clearance = None
        if self.noise is not None:
            self._track(rows)
        return {"reward": reward, "termination": termination, "collision_fraction": collision, "hit": hit,
                "clearance": clearance, "roll": roll, "start": start, "tumor": tumor, "left": left,
                "touched": touched}

    def _tumor_touched(self, scenes: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                       fractions: np.ndarray) -> np.ndarray:
        """(M,) bool: :func:`~needlesim.env.env.tumor_touched` of M chords (start, end (M, 3)
        mm, up to ``fractions`` (M,)) in one label lookup per scene: the same half-voxel
        samples (``numpy.linspace``'s arithmetic) and the same nearest-voxel labels."""
        touched = np.zeros(len(scenes), dtype=bool)
        step_length = self.config.step_length
        for k in (np.unique(scenes) if len(self.contexts) > 1 else (0,)):
            context = self.contexts[k]
            if context.tumor_box is None:
                continue
            rows = np.nonzero(scenes == k)[0]
            f = fractions[rows]
            count = np.ceil(2.0 * step_length * f / self._voxel_min[k]).astype(np.int64) + 1
            owner = np.repeat(np.arange(len(rows)), count)
            first = np.cumsum(count) - count
            index = np.arange(owner.size) - first[owner]
            div = np.maximum(count - 1, 1)[owner]
            step = (f / np.maximum(count - 1, 1))[owner]
            t = np.where(step == 0.0, index / div * f[owner], index * step)
            last = first + count - 1
            t[last] = np.where(count > 1, f, 0.0)
            a, b = starts[rows][owner], ends[rows][owner]
            labels = context.scene.label_at(a + t[:, None] * (b - a))
            touched[rows] = np.bincount(owner[labels == TUMOR], minlength=len(rows)) > 0
        return touched

    def _collisions(self, start_p: np.ndarray, start_q: np.ndarray, end_p: np.ndarray, roll: np.ndarray,
                    scenes: np.ndarray, need_fraction: np.ndarray, lengths: Any = None, kappas: Any = None,
                    ) -> tuple[np.ndarray, np.ndarray, list[str | None], np.ndarray]:
        """(touched (M,), first-contact fractions (M,), structures, grid clearance (M,) mm at the
        step ends) of M steps: the exact swept
        check of :func:`needlesim.collision.advance`, run only where the grid cannot prove the
        step clear. The swept capsule (radius needle + sagitta around the chord) lies in the
        ball around the chord's midpoint (radius half the chord + needle + sagitta), and in the
        union of ``_BALLS`` smaller balls on the chord: a step is cleared by the grid bound on
        the big ball, else on all the small ones.
        Fractions are ``inf`` where nothing is touched; where something is, they are exact
        (bisection, as the single env) when ``exact_fractions`` or ``need_fraction`` says so
        (a target entry or a tumor sample in the same step depends on it), else ``nan``.
        ``lengths``/``kappas``: the steps' true lengths (mm) and curvatures, scalars or (M,)
        (default: the config's; execution noise gives one per step)."""
        config = self.config
        m = len(scenes)
        lengths = config.step_length if lengths is None else lengths
        kappas = config.kappa if kappas is None else kappas
        chord = end_p - start_p
        length = np.sqrt(np.einsum("ij,ij->i", chord, chord))
        if np.ndim(kappas) == 0:
            bulge = self._sagitta
        else:  # per-step sagitta (1 - cos(kappa L / 2)) / kappa, as kinematics.sagitta
            kappas, lengths = np.broadcast_to(kappas, (m,)), np.broadcast_to(lengths, (m,))
            safe = np.maximum(kappas, 1e-12)
            bulge = np.where(kappas > 0.0, (1.0 - np.cos(0.5 * kappas * lengths)) / safe, 0.0)
        padding = config.needle_radius + bulge
        # One bank lookup: the ball around each chord's midpoint that holds its whole swept
        # capsule (it clears most steps), and the step ends (their clearance; radius inf).
        points = np.concatenate([start_p + 0.5 * chord, end_p])
        owner = np.concatenate([scenes, scenes])
        radii = np.concatenate([0.5 * length + padding, np.full(m, np.inf)])
        values, proven = self.bank.lookup(points, owner, radii)
        clear, end_clearance = proven[:m], values[m:]
        rest = np.nonzero(~clear)[0]
        if len(rest):  # the rest: _BALLS smaller balls along the chord, all of them clear
            radius = length[rest] / (2 * _BALLS) + (padding if np.ndim(padding) == 0 else padding[rest])
            centres = start_p[rest, None, :] + _BALL_AT[None, :, None] * chord[rest, None, :]
            clear[rest] = self.bank.clear_within(centres.reshape(-1, 3), np.repeat(scenes[rest], _BALLS),
                                                 np.repeat(radius, _BALLS)).reshape(-1, _BALLS).all(axis=1)
        touched = np.zeros(m, dtype=bool)
        collision = np.full(m, np.inf)
        hit: list[str | None] = [None] * m
        unproven = np.nonzero(~clear)[0]
        self.exact_checks += len(unproven)
        for j in unproven:
            scene = self.contexts[scenes[j]].scene
            a, b = start_p[j], end_p[j]
            if not _touches(scene, a, b, float(padding if np.ndim(padding) == 0 else padding[j])):
                continue
            touched[j] = True
            if not (self.exact_fractions or need_fraction[j]):
                collision[j] = math.nan
                continue
            _, contact = advance(scene, Pose.unchecked(a, start_q[j]), float(roll[j]),
                                 float(np.broadcast_to(lengths, (m,))[j]), float(np.broadcast_to(kappas, (m,))[j]),
                                 config.needle_radius)
            collision[j] = contact.fraction
            hit[j] = contact.structure
        return touched, collision, hit, end_clearance


_BALLS = 4
_BALL_AT = (np.arange(_BALLS) + 0.5) / _BALLS


def _touches(scene: Scene, start: np.ndarray, end: np.ndarray, padding: float) -> bool:
    """Whether :func:`needlesim.collision.advance` would report a contact: the start inside an
    obstacle, or the padded chord capsule touching a surface (its first two tests)."""
    occupancy = scene.occupancy_at_point(start)
    for name in scene.obstacles:
        if occupancy.get(LABEL_IDS[name], 0.0) > 0.5:
            return True
    transform, chord = capsule_transform(start.tolist(), end.tolist())
    probe = CapsuleProbe.for_scene(scene, padding, chord)
    probe.place(transform)
    return any(probe.collides(scene, name) for name in scene.obstacles)


class VectorNeedleEnv(VectorEnv):
    """``num_envs`` needle-steering episodes advanced together in numpy.

    Args:
        scenes: as :class:`~needlesim.env.NeedleSteeringEnv` (paths, a folder, ``Scene`` objects).
        config: the task (:class:`~needlesim.env.EnvConfig`).
        num_envs: number of needles.
        exact_fractions: see :class:`NeedleBatch` (False for training: the same MDP, and
            ``info["collision_fraction"]`` is ``nan`` for hits whose fraction was not needed).
        start_pool: 0 (default) draws every episode's start as the single env does; ``P > 0``
            draws ``P`` starts per scene once, at the first reset (with the first sub-env's
            generator, by :meth:`NeedleSteeringEnv.sample_starts`), and then starts every
            episode at a uniformly drawn member of its scene's pool. With
            ``start_filter="reachable"`` each fresh draw costs a solvability-oracle call per
            new voxel column (~85 ms, ~1000 columns per scene), which bounds a vector env at a
            few hundred steps/s; a pool pays that once (training only: the held-out
            evaluation draws fresh starts).

    Spaces: ``single_action_space`` ``Box(-1, 1, (1,))``, ``single_observation_space`` the
    single env's; batched forms in ``action_space`` / ``observation_space``. Autoreset is
    same-step (``metadata["autoreset_mode"] = SAME_STEP``): a sub-env that ends is reset at
    once; its last observation is in ``info["final_obs"]`` (rows where ``info["_final_obs"]``),
    and ``info["episode"]`` holds the finished episodes' return ``r`` and length ``l``.
    Per-step info arrays: ``termination`` (codes, :data:`TERMINATION_CODES`), ``is_success``,
    ``clearance`` (mm), ``collision_fraction``, ``scene_index``. Every scene's grids and
    collision objects are built once per process and shared with every other env on them.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        scenes: None | str | os.PathLike[str] | Scene | Sequence[str | os.PathLike[str] | Scene] = None,
        config: EnvConfig = EnvConfig(),
        num_envs: int = 256,
        exact_fractions: bool = True,
        start_pool: int = 0,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if isinstance(start_pool, bool) or not isinstance(start_pool, (int, np.integer)) or start_pool < 0:
            raise ValueError(f"start_pool must be an int >= 0 (starts per scene; 0: no pool), got {start_pool!r}")
        self.start_pool = int(start_pool)
        self._pool: list[np.ndarray] | None = None
        self.template = NeedleSteeringEnv(scenes, config)
        self.config = config
        self.num_envs = int(num_envs)
        contexts = []
        self._regions: dict[int, StartRegion] = {}  # scene index -> start region (cached on the scene too)
        for i in range(self.template.n_scenes):
            # The start region right after its context, while the template still holds the
            # scene (it keeps SCENE_CACHE_SIZE scenes): never reloaded for a larger cohort.
            contexts.append(self.template._scene_context(i))
            if config.start_filter == "any":
                self._regions[i] = self.template.start_region(i)
        self.batch = NeedleBatch(contexts, config, self.num_envs, exact_fractions)
        self.single_action_space = self.template.action_space
        self.single_observation_space = self.template.observation_space
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._started = False

    @property
    def n_scenes(self) -> int:
        """Number of scenes in the cohort."""
        return self.template.n_scenes

    @property
    def pool(self) -> list[np.ndarray] | None:
        """The start pool, one (P, 3) mm array per scene (copies), once drawn by the first reset;
        None without ``start_pool`` or before it."""
        return None if self._pool is None else [starts.copy() for starts in self._pool]

    def _build_pool(self, rng: np.random.Generator) -> list[np.ndarray]:
        """``start_pool`` starts (P, 3) mm per scene, drawn as single-env episodes draw them."""
        return [self.template.sample_starts(index, rng, self.start_pool) for index in range(self.n_scenes)]

    def _reset_rows(self, rows: np.ndarray) -> None:
        """Start new episodes in sub-envs ``rows``. Each draws with its own generator what
        ``NeedleSteeringEnv.reset`` draws (the scene, then its start); with
        ``start_filter="any"`` the first round of start candidates of every row is drawn per
        generator and evaluated per scene in one call (``StartRegion.candidates``), and a
        row whose round held no valid start goes on with ``StartRegion.sample``. With a start
        pool (``start_pool``), each row draws its scene, then a member of that scene's pool."""
        self._returns[rows] = 0.0
        self._lengths[rows] = 0
        k, n_scenes = len(rows), self.n_scenes
        scenes = np.empty(k, dtype=np.int64)
        starts = np.empty((k, 3))
        rngs = [self._rngs[i] for i in rows.tolist()]
        if self._pool is not None:
            for j, rng in enumerate(rngs):
                scenes[j] = int(rng.integers(n_scenes))
                pool = self._pool[int(scenes[j])]
                starts[j] = pool[int(rng.integers(len(pool)))]
            self.batch.place(rows, scenes, starts)
            return
        if self.config.start_filter != "any":
            for j, rng in enumerate(rngs):
                scenes[j] = int(rng.integers(n_scenes))
                starts[j] = self.template.sample_starts(int(scenes[j]), rng, 1)[0]
            self.batch.place(rows, scenes, starts)
            return
        m = StartRegion.round_size(1)
        u_rectangle, u_xy = np.empty((k, m)), np.empty((k, m, 2))
        for j, rng in enumerate(rngs):
            scenes[j] = int(rng.integers(n_scenes))
            u_rectangle[j], u_xy[j] = rng.random(m), rng.random((m, 2))
        for index in np.unique(scenes).tolist():
            region = self._regions[index]
            on = np.nonzero(scenes == index)[0]
            points = region.candidates(u_rectangle[on], u_xy[on])  # (rows, m, 3)
            valid = np.isfinite(points[:, :, 2])
            starts[on] = points[np.arange(len(on)), valid.argmax(axis=1)]
            for j in on[~valid.any(axis=1)].tolist():
                starts[j] = region.sample(rngs[j], 1)[0]
        self.batch.place(rows, scenes, starts)

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every sub-env; ``seed`` an int (sub-env i gets ``seed + i``) or one per sub-env."""
        if options:
            raise ValueError(f"VectorNeedleEnv.reset takes no options, got {sorted(options)}")
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
        if seed is not None or not self._started:
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
            if self.batch.noise is not None:  # one noise generator for the batch, from the first seed
                self.batch.seed_noise(None if seeds[0] is None else [int(seeds[0]), 0x6E6F697365])
            if self.start_pool:
                self._pool = self._build_pool(self._rngs[0].spawn(1)[0])
        self._started = True
        rows = np.arange(self.num_envs)
        self._reset_rows(rows)
        info = {"scene_index": self.batch.scene.copy(), "start": self.batch.position.copy()}
        return self.batch.observe(), info

    def step(self, actions: np.ndarray):
        """Advance every needle; returns ``(obs, rewards, terminated, truncated, info)``."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        events = self.batch.step(actions)
        reward = events["reward"]
        termination = events["termination"]
        terminated = termination != 0
        truncated = np.zeros(self.num_envs, dtype=bool)
        self._returns += reward
        self._lengths += 1
        info: dict[str, Any] = {
            "termination": termination,
            "is_success": termination == _TARGET,
            "clearance": events["clearance"],
            "collision_fraction": events["collision_fraction"],
            "scene_index": self.batch.scene.copy(),
        }
        obs = self.batch.observe()
        done = np.nonzero(terminated)[0]
        if len(done):
            final = np.zeros_like(obs)
            final[done] = obs[done]
            info["final_obs"], info["_final_obs"] = final, terminated.copy()
            info["episode"] = {"r": np.where(terminated, self._returns, 0.0),
                               "l": np.where(terminated, self._lengths, 0)}
            info["_episode"] = terminated.copy()
            self._reset_rows(done)
            obs[done] = self.batch.observe(done)
        return obs, reward.astype(np.float64), terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release (no renderer, no worker processes)."""
