"""The Gymnasium environment of the paper's needle-steering task (III-B2..III-B4, IV-B).

An episode draws a scene from the cohort and a start point from the start region
(:mod:`needlesim.entry.region`), puts the tip there pointing inferior (world quaternion
``INSERTION_QUATERNION``, reported as the paper's ``(0, 0, 0, 1)``), and then every step
rolls the tip as the action says and inserts ``step_length`` mm along an arc of curvature
``kappa`` (:func:`needlesim.kinematics.step`). Obstacle contact is the exact swept check
:func:`needlesim.collision.advance` (the swept check of :func:`~needlesim.collision.check_step`); the target test is the exact arc-sphere test of
:mod:`needlesim.env.rewards`. See docs/environment.md.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from needlesim.collision import advance
from needlesim.entry.region import StartRegion
from needlesim.env.clearance import GridClearance, clearance_grids
from needlesim.env.config import EnvConfig
from needlesim.env.observations import ObservationBuilder, StartFrame, observation_layout
from needlesim.env.rewards import (
    arc_sphere_entry,
    decide_termination,
    relabelled_reward,
    reward_terms,
    rolled_frame,
)
from needlesim.env.scene_sources import SCENE_CACHE_SIZE, SceneSource, load_scene, resolve_sources
from needlesim.kinematics import INSERTION_QUATERNION, Pose, arc_points, wrap_angle_scalar
from needlesim.labels import TUMOR
from needlesim.plan import Plan
from needlesim.reachability import reachable_mask
from needlesim.scene import Scene
from needlesim.reachability import solvability
from needlesim.tissue import tissue_curvature, tissue_volume

log = logging.getLogger(__name__)

__all__ = ["NeedleSteeringEnv", "GoalNeedleSteeringEnv"]

_STATUS = {
    None: "in_progress",
    "target": "reached",
    "obstacle": "collision",
    "out_of_bounds": "out_of_bounds",
    "max_depth": "max_depth",
}
_RESET_OPTIONS = ("scene", "start", "orientation", "noise_seed")


def _checked_orientation(value: Any) -> tuple[float, float, float, float]:
    """``options["orientation"]`` as a unit scalar-last quaternion, or a ValueError naming it."""
    q = np.asarray(value, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-6:
        raise ValueError(f"options['orientation'] must be a unit (4,) quaternion (x, y, z, w), got {value!r}")
    return tuple(float(v) for v in q)
_REACHABLE_CANDIDATES = 64
_INSERTION_DIRECTION = (0.0, 0.0, -1.0)  # tip_direction of INSERTION_QUATERNION


@dataclass
class _SceneContext:
    """What an episode needs of one scene, built once per scene and environment."""

    scene: Scene
    target: np.ndarray
    builder: ObservationBuilder
    clearance: GridClearance
    target_tuple: tuple[float, float, float]
    inside_box: tuple[float, ...] | None  # (x0, y0, z0, x1, y1, z1) for an axis-aligned affine
    tumor_box: tuple[float, ...] | None  # world box of the tumor voxels, None without tumor
    target_obstacle: str | None = None  # the obstacle the target centre lies inside (flagged in info)


def _axis_aligned_box(scene: Scene) -> tuple[float, ...] | None:
    """The volume's world box as plain floats when the affine is diagonal, else None."""
    linear = scene.affine[:3, :3]
    if np.count_nonzero(linear - np.diag(np.diag(linear))):
        return None
    bounds = scene.bounds
    return tuple(bounds[0].tolist() + bounds[1].tolist())


def _tumor_box(scene: Scene) -> tuple[float, ...] | None:
    """World box (x0, y0, z0, x1, y1, z1) around the tumor voxels, padded by a voxel."""
    index = np.argwhere(scene.labels == TUMOR)
    if len(index) == 0:
        return None
    corners = scene.voxel_to_world(
        np.array([[i, j, k] for i in (index[:, 0].min() - 1, index[:, 0].max() + 1)
                  for j in (index[:, 1].min() - 1, index[:, 1].max() + 1)
                  for k in (index[:, 2].min() - 1, index[:, 2].max() + 1)], dtype=np.float64)
    )
    return tuple(corners.min(axis=0).tolist() + corners.max(axis=0).tolist())


def _real_action(action: Any) -> np.ndarray:
    """``action`` as a flat float64 array; a complex, string or object action is refused
    (``np.asarray(..., float64)`` would drop an imaginary part with only a warning)."""
    array = np.asarray(action)
    if array.dtype.kind not in "biuf":
        raise ValueError(f"action must hold real numbers, got dtype {array.dtype}: {action!r}")
    return array.astype(np.float64).reshape(-1)


def tumor_touched(
    context: _SceneContext, start: Sequence[float], end: Sequence[float], fraction: float, step_length: float
) -> bool:
    """Whether a step's chord, up to ``fraction``, passes through a tumor voxel (label volume
    sampled every half voxel; the arc is within 0.031 mm of the chord). A chord whose box
    misses the tumor's box is rejected without sampling."""
    box = context.tumor_box
    if box is None:
        return False
    for axis in range(3):
        low, high = min(start[axis], end[axis]), max(start[axis], end[axis])
        if high < box[axis] or low > box[axis + 3]:
            return False
    scene = context.scene
    n = int(math.ceil(2.0 * step_length * fraction / scene.voxel_size.min())) + 1
    t = np.linspace(0.0, fraction, n)[:, None]
    a, b = np.asarray(start), np.asarray(end)
    return bool(np.any(scene.label_at(a + t * (b - a)) == TUMOR))


class NeedleSteeringEnv(gym.Env):
    """Steer a bevel-tip needle from the brain surface to a tumor (FNPG-NH, III-B).

    Args:
        scenes: ``None`` (the small prepared scene shipped in the package), ``"cohort"``
            or ``"cohort:<split>"`` (the synthetic cohort's train / test / all split,
            generated and cached on first use), a scene file, a directory of scene files, a
            ``Scene``, or a sequence of paths / scenes. Paths are loaded lazily, once per
            process, and are what a vector environment should pass.
        config: the task (:class:`~needlesim.env.config.EnvConfig`, the paper's defaults).
        render_mode: ``None`` or ``"rgb_array"`` (delegates to ``needlesim.render``).

    Spaces: the action is ``Box(-1, 1, (1,), float32)``, scaled by ``config.max_angle``
    (pi: the bevel angle in [-pi, pi]); with ``config.curvature_model == "variable"`` it is
    ``Box(-1, 1, (2,))``, the second component the duty cycle ``u = (a + 1) / 2`` of the
    step's curvature ``u * kappa``; the observation is the ``Box`` of
    ``config.observation`` (the paper's 7-D state by default).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenes: None | str | os.PathLike[str] | Scene | Sequence[str | os.PathLike[str] | Scene] = None,
        config: EnvConfig = EnvConfig(),
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig, got {type(config).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.config = config
        self.render_mode = render_mode
        self.sources: list[SceneSource] = resolve_sources(scenes)
        self._variable = config.curvature_model == "variable"
        self._tissue = config.tissue  # None: uniform curvature (the paper)
        self._noise = config.noise  # None: the exact model (the paper)
        self._noise_rng: np.random.Generator | None = None
        self._noise_state: Any = None
        self._tracked: tuple[np.ndarray, np.ndarray] | None = None  # observed (position, quaternion)
        self._lengths: list[float] = []
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2 if self._variable else 1,), dtype=np.float32)
        _, _, low, high = observation_layout(config)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._contexts: OrderedDict[int, _SceneContext] = OrderedDict()
        self._context: _SceneContext | None = None
        self._renderer: Any = None
        self._renderer_scene: Scene | None = None
        self.scene: Scene | None = None
        self.scene_index: int | None = None
        self.pose: Pose | None = None
        self._start_frame: StartFrame | None = None
        self._termination: str | None = None
        self._poses: list[np.ndarray] = []
        self._actions: list[float] = []
        self._rolls: list[float] = []
        self._curvatures: list[float] = []
        self._started = 0.0

    # ------------------------------------------------------------------ scenes
    @property
    def n_scenes(self) -> int:
        """Number of scenes in the cohort."""
        return len(self.sources)

    def get_scene(self, index: int) -> Scene:
        """Scene ``index`` of the cohort (loaded on first use, then reused in this process)."""
        source = self.sources[self._index(index)]
        return source if isinstance(source, Scene) else load_scene(source)

    def _index(self, index: Any, name: str = "scene index") -> int:
        """``index`` as an int in [0, n_scenes), or a ValueError naming ``name``."""
        if isinstance(index, (bool, float, np.floating)) or not isinstance(index, (int, np.integer)) \
                or not 0 <= int(index) < self.n_scenes:
            raise ValueError(f"{name} must be an int in [0, {self.n_scenes}), got {index!r}")
        return int(index)

    def _scene_context(self, index: int) -> _SceneContext:
        """What episodes on scene ``index`` need (grids, observation builder), kept for the
        ``SCENE_CACHE_SIZE`` most recently used scenes."""
        index = self._index(index)
        context = self._contexts.get(index)
        if context is not None:
            self._contexts.move_to_end(index)
            return context
        scene = self.get_scene(index)
        if "target" not in scene.landmarks:
            raise ValueError(f"scene {index} ({self.sources[index]}) has no 'target' landmark (and no tumor)")
        if self._tissue is not None:
            tissue_volume(scene)  # tissue_model "labels": a clear error now for a scene without classes
        target = np.array(scene.landmarks["target"], dtype=np.float64)
        target_obstacle = scene.target_obstacle(target, f"the target of scene {index} ({self.sources[index]})")
        if target_obstacle is not None:
            log.warning("scene %d (%s): the target %s mm lies inside the %s; episodes flag it in "
                        "info['target_obstacle']", index, self.sources[index], np.round(target, 2).tolist(),
                        target_obstacle)
        clearance = clearance_grids(scene)
        context = _SceneContext(
            scene=scene,
            target=target,
            builder=ObservationBuilder(self.config, scene.bounds, target, clearance),
            clearance=clearance,
            target_tuple=tuple(target.tolist()),
            inside_box=_axis_aligned_box(scene),
            tumor_box=_tumor_box(scene),
            target_obstacle=target_obstacle,
        )
        self._contexts[index] = context
        while len(self._contexts) > SCENE_CACHE_SIZE:
            self._contexts.popitem(last=False)
        return context

    def start_region(self, index: int) -> StartRegion:
        """The start region of scene ``index`` for ``config.start_side`` (paper III-B4),
        built on first use and cached on the scene (needs no grids: cheap for a whole
        cohort)."""
        config = self.config
        scene = self.get_scene(index)
        landmarks = tuple(sorted((name, tuple(point.tolist())) for name, point in scene.landmarks.items()))
        return scene.cached(
            ("needlesim.env.start_region", config.start_side, config.start_width,
             config.start_length, config.midline_gap, landmarks),
            lambda: StartRegion.from_scene(
                scene, config.start_side, width=config.start_width,
                length=config.start_length, gap=config.midline_gap,
            ),
        )

    def sample_starts(self, index: int, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 3) start points of scene ``index`` drawn with ``rng`` as episodes draw them:
        from the start region (paper III-B4), keeping only starts that can reach the target
        when ``config.start_filter == "reachable"`` (64 candidates per start; a scene whose
        region holds too few reachable starts is topped up with the paper's draws)."""
        config = self.config
        region = self.start_region(index)
        if config.start_filter == "any":
            return region.sample(rng, n)
        candidates = region.sample(rng, _REACHABLE_CANDIDATES * n)
        target = self._scene_context(index).target
        ok = reachable_mask(
            candidates, _INSERTION_DIRECTION, target, config.kappa,
            config.target_radius, config.max_insertion,
        )
        found = 0
        for row in np.nonzero(ok)[0]:
            if found >= n:
                ok[row:] = False  # not judged: ranked after the judged ones
                break
            ok[row] = self._column_open(index, region, candidates[row], target)
            found += bool(ok[row])
        order = np.concatenate([np.nonzero(ok)[0], np.nonzero(~ok)[0]])
        return candidates[order[:n]]

    def _column_open(self, index: int, region: StartRegion, point: np.ndarray, target: np.ndarray) -> bool:
        """Whether the solvability oracle leaves the start ``point``'s voxel column open
        (judged once per scene and column, at the column's surface centre, with 4-voxel
        grid cells: a training heuristic that costs one oracle call per column)."""

        config = self.config
        scene = self.get_scene(index)
        ij = tuple(np.rint((point[:2] - region.origin[:2]) / region.spacing[:2]).astype(int).tolist())
        verdicts = scene.cached(("needlesim.env.column_oracle", tuple(np.round(target, 6).tolist()), config.kappa,
                                 config.target_radius, config.needle_radius, config.max_insertion,
                                 config.step_length), dict)
        if ij not in verdicts:
            centre = np.array([region.origin[0] + region.spacing[0] * ij[0], region.origin[1] + region.spacing[1] * ij[1],
                               region.surface_z[ij]])
            if not np.isfinite(centre[2]):
                centre = np.asarray(point, dtype=np.float64)
            verdicts[ij] = solvability(
                scene, centre, target, target_radius=config.target_radius, needle_radius=config.needle_radius,
                kappa=config.kappa, step_length=config.step_length, max_insertion=config.max_insertion,
                cell_voxels=4, whole_steps=False).open  # the episode ends when the arc enters the sphere
        return bool(verdicts[ij])

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        """Drop per-process caches (FCL objects, grids, renderer); rebuilt on unpickling."""
        state = self.__dict__.copy()
        state["_contexts"] = OrderedDict()
        state["_context"] = None
        state["_renderer"] = None
        state["_renderer_scene"] = None
        state["scene"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self.scene_index is not None:
            self._context = self._scene_context(self.scene_index)
            self.scene = self._context.scene

    # ------------------------------------------------------------------ episode
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode. ``options``: ``"scene"`` (int index into the cohort) and/or
        ``"start"`` ((3,) mm start point) pin what is otherwise drawn from ``np_random``;
        ``"orientation"`` ((4,) unit world quaternion, scalar-last; default the insertion
        frame) starts the tip tilted, observed in its start frame
        (:class:`~needlesim.env.observations.StartFrame`); with execution noise, ``"noise_seed"``
        (int >= 0) seeds the episode's noise (default: drawn from ``np_random`` after the start,
        so ``reset(seed=s)`` fixes it too)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(_RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; known: {list(_RESET_OPTIONS)}")
        if options.get("scene") is None:
            index = int(self.np_random.integers(self.n_scenes))
        else:
            index = self._index(options["scene"], "options['scene']")
        context = self._scene_context(index)
        start = options.get("start")
        if start is None:
            start = self.sample_starts(index, self.np_random, 1)[0]
        else:
            start = self._validate_start(context, start)
        self._context = context
        self.scene = context.scene
        self.scene_index = index
        orientation = options.get("orientation")
        orientation = INSERTION_QUATERNION if orientation is None else _checked_orientation(orientation)
        self.pose = Pose(start, orientation)
        self._start_frame = StartFrame.of(start, orientation)
        self._bevel = 0.0
        self._depth = 0.0
        self._last_action = 0.0
        self._tumor_paid = False
        self._termination = None
        self._distance = float(np.linalg.norm(context.target - self.pose.position))
        self._poses = [self.pose.as_array()]
        self._actions = []
        self._rolls = []
        self._curvatures = []
        self._lengths = []
        self._episode_reward = 0.0
        self._started = time.perf_counter()
        if self._noise is not None:
            self._start_noise(options.get("noise_seed"))
        elif options.get("noise_seed") is not None:
            raise ValueError("options['noise_seed'] needs execution noise (config.execution_noise is 'none')")
        clearance = context.clearance.at(self.pose.position)
        info = self._info(
            dict.fromkeys(("distance", "out_of_bounds", "obstacle", "tumor", "target"), 0.0),
            clearance, 0.0, math.inf, False, self._poses[0].copy(),
        )
        info["scene_index"] = index
        info["start"] = self.pose.position.copy()
        if self._tracked is not None:
            info["tracked_pose"] = np.concatenate(self._tracked)
        return self._observe(), info

    def _start_noise(self, seed: Any) -> None:
        """Seed this episode's noise generator, draw the insertion's curvature scale and
        the first tracked pose."""
        if seed is None:
            seed = int(self.np_random.integers(2**63))
        elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"options['noise_seed'] must be an int >= 0, got {seed!r}")
        self._noise_rng = np.random.default_rng(int(seed))
        self._noise_state = self._noise.start(self._noise_rng, 1)
        self._track()

    def _track(self) -> None:
        """Read the tip pose through the tracker (noisy when the noise tracks)."""
        if not self._noise.tracks:
            self._tracked = (self.pose.position.copy(), self.pose.quaternion.copy())
            return
        p, q = self._noise.track(self._noise_rng, self.pose.position[None, :], self.pose.quaternion[None, :])
        self._tracked = (p[0], q[0])

    @property
    def termination(self) -> str | None:
        """How the episode ended (``"target"``, ``"obstacle"``, ``"out_of_bounds"``,
        ``"max_depth"``), None while it runs."""
        return self._termination

    @property
    def insertion_depth(self) -> float:
        """Commanded insertion so far, mm (steps x ``step_length``)."""
        return self._depth

    @property
    def target(self) -> np.ndarray:
        """(3,) mm target centre of the current scene."""
        if self._context is None:
            raise RuntimeError("call reset() before target")
        return self._context.target.copy()

    @property
    def tracked_pose(self) -> Pose:
        """The tip pose the controller observes: the true pose without execution noise, the
        tracker's noisy reading of it with (what the observation is built from)."""
        if self.pose is None:
            raise RuntimeError("call reset() before tracked_pose")
        if self._tracked is None:
            return self.pose
        return Pose(self._tracked[0], self._tracked[1] / np.linalg.norm(self._tracked[1]))

    def _validate_start(self, context: _SceneContext, start: Any) -> np.ndarray:
        point = np.asarray(start, dtype=np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"options['start'] must be a finite (3,) point in mm, got {start!r}")
        if not context.scene.inside_volume(point)[0]:
            raise ValueError(f"options['start'] {point.tolist()} lies outside the scene volume")
        inside = context.scene.obstacle_at(point)[0]
        if inside is not None:
            raise ValueError(
                f"options['start'] {point.tolist()} lies inside an obstacle, the {inside} "
                "(trilinear occupancy > 0.5, the inside test the collision meshes follow)"
            )
        return point

    def _observe(self) -> np.ndarray:
        assert self._context is not None and self.pose is not None
        if self._tracked is not None:
            position, quaternion = self._tracked
            return self._context.builder(position, quaternion, self._bevel, self._depth, self._last_action,
                                         self._start_frame)
        return self._context.builder(
            self.pose.position, self.pose.quaternion, self._bevel, self._depth, self._last_action,
            self._start_frame,
        )

    def _curvature_for(self, action: Any) -> float:
        """The step's curvature (mm^-1): ``kappa``, or ``u * kappa`` for the variable needle
        with duty cycle ``u = (a + 1) / 2`` from the action's second component ``a``."""
        if not self._variable:
            return self.config.kappa
        duty = 0.5 * (min(max(float(_real_action(action)[1]), -1.0), 1.0) + 1.0)
        return duty * self.config.kappa

    def _roll_for(self, action: Any) -> tuple[float, float]:
        """(roll, new bevel angle) in rad for an action in [-1, 1]."""
        value = _real_action(action)
        size = 2 if self._variable else 1
        if value.shape != (size,) or not np.all(np.isfinite(value)):
            what = "two finite values (bevel, duty cycle)" if self._variable else "one finite value"
            raise ValueError(f"action must be {what} in [-1, 1], got {action!r}")
        value = float(value[0])
        self._last_action = min(max(value, -1.0), 1.0)
        angle = self._last_action * self.config.max_angle
        if self.config.action_mode == "absolute":
            return wrap_angle_scalar(angle - self._bevel), angle
        return angle, wrap_angle_scalar(self._bevel + angle)

    def _inside(self, position: list[float]) -> bool:
        box = self._context.inside_box
        if box is None:
            return bool(self._context.scene.inside_volume(np.asarray(position))[0])
        x, y, z = position
        return box[0] <= x <= box[3] and box[1] <= y <= box[4] and box[2] <= z <= box[5]

    def _tumor_touched(self, start: list[float], end: list[float], fraction: float, length: float) -> bool:
        return tumor_touched(self._context, start, end, fraction, length)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Roll as ``action`` says, insert one step; returns the Gymnasium 5-tuple.

        ``terminated`` is True on a terminal state of the task: target reached, obstacle hit,
        volume left, or ``max_insertion`` reached (``info["termination"] == "max_depth"``, step
        ``config.max_steps``: the needle is fully inserted). The environment never truncates;
        ``truncated`` is True only from a shorter ``max_episode_steps`` a user adds."""
        if self.pose is None:
            raise RuntimeError("call reset() before step()")
        if self._termination is not None:
            raise RuntimeError(f"the episode ended ({self._termination}); call reset()")
        config = self.config
        context = self._context
        roll, bevel = self._roll_for(action)
        kappa = self._curvature_for(action)
        before = self.pose
        length = config.step_length
        if self._tissue is not None:  # the tissue at the tip sets the needle's curvature
            kappa *= float(tissue_curvature(context.scene, self._tissue, before.position)[0]) / config.kappa
        if self._noise is not None:  # the true needle: perturbed roll, length and curvature
            rolls, lengths, kappas = self._noise.perturb(
                self._noise_rng, self._noise_state, np.zeros(1, dtype=np.int64), np.array([roll]), length,
                np.array([kappa]))
            roll, length, kappa = float(rolls[0]), float(lengths[0]), float(kappas[0])
        after, contact = advance(
            context.scene, before, roll, length, kappa, config.needle_radius
        )
        collision_fraction = contact.fraction if contact.hit else math.inf
        start, end = before.position.tolist(), after.position.tolist()
        target_fraction = arc_sphere_entry(
            start, rolled_frame(before.quaternion.tolist(), roll), context.target_tuple,
            config.target_radius, length, kappa,
        )
        left = not self._inside(end)
        self._depth += config.step_length
        termination = decide_termination(
            collision_fraction, target_fraction, left, self._depth >= config.max_insertion - 1e-9
        )
        tumor = False
        if context.tumor_box is not None and (config.reward.tumor_mode == "per_step" or not self._tumor_paid):
            tumor = self._tumor_touched(start, end, min(1.0, collision_fraction, target_fraction), length)
            self._tumor_paid |= tumor
        distance = math.dist(context.target_tuple, end)
        clearance = context.clearance.at(after.position)
        terms = reward_terms(
            config.reward, closer=distance < self._distance, termination=termination, tumor=tumor,
            clearance=clearance,
        )
        self._distance = distance
        self._bevel = bevel
        self.pose = after
        self._termination = termination
        step_start = self._poses[-1].copy()  # info never shares arrays (Gymnasium's checker)
        self._poses.append(after.as_array())
        self._actions.append(bevel)
        self._rolls.append(roll)
        self._curvatures.append(kappa)
        self._lengths.append(length)
        reward = float(sum(terms.values()))
        self._episode_reward += reward
        info = self._info(terms, clearance, roll, collision_fraction, left, step_start)
        info["curvature"] = kappa
        if self._noise is not None:
            self._track()
            info["step_length"] = length
            info["tracked_pose"] = np.concatenate(self._tracked)
        if contact.hit:
            info["hit_structure"] = contact.structure
        # The insertion limit is a terminal state of the task (the needle is fully inserted;
        # paper III-B3), not a time limit: terminated, and nothing to bootstrap through. The
        # observation modes without the depth cannot tell it apart from mid-episode states,
        # and treating it as a truncation made SAC learn to run to the limit (docs/design-notes.md).
        return self._observe(), reward, termination is not None, False, info

    def _info(
        self, terms: dict[str, float], clearance: float, roll: float,
        collision_fraction: float, left: bool, step_start: np.ndarray,
    ) -> dict[str, Any]:
        return {
            "reward_terms": terms,
            "termination": self._termination,
            "is_success": self._termination == "target",
            "clearance": clearance,
            "insertion_depth": self._depth,
            "distance_to_target": self._distance,
            "bevel_angle": self._bevel,
            "roll": roll,
            "collision_fraction": collision_fraction,
            "left_volume": left,
            "step_start": step_start,
            "target_obstacle": None if self._context is None else self._context.target_obstacle,
        }

    # ------------------------------------------------------------------ records
    def trajectory_plan(self, planner: str = "env") -> Plan:
        """The episode so far as a :class:`needlesim.plan.Plan` (scene frame, mm, rad)."""
        if self.pose is None or self._context is None:
            raise RuntimeError("call reset() before trajectory_plan()")
        source = self.sources[self.scene_index]
        return Plan(
            poses=np.asarray(self._poses),
            actions=np.asarray(self._actions, dtype=np.float64),
            rolls=np.asarray(self._rolls, dtype=np.float64),
            target=self._context.target,
            step_length=self.config.step_length,
            kappa=self.config.kappa,
            curvatures=(np.asarray(self._curvatures, dtype=np.float64)
                        if self._variable or self._tissue is not None or self._noise is not None else None),
            planner=planner,
            computation_time=time.perf_counter() - self._started,
            reached_target=self._termination == "target",
            status=_STATUS[self._termination],
            target_radius=self.config.target_radius,
            info={
                "scene_index": self.scene_index,
                "scene": str(source) if not isinstance(source, Scene) else None,
                "episode_reward": self._episode_reward,
                "action_mode": self.config.action_mode,
                **self._noise_info(),
            },
        )

    def path_points(self, points_per_step: int = 8) -> np.ndarray:
        """(n * points_per_step + 1, 3) mm: the episode's true path so far, each step's arc
        sampled at its true roll, length and curvature (with execution noise or the tissue
        model these differ from the commanded ones)."""
        if self.pose is None:
            raise RuntimeError("call reset() before path_points()")
        lengths = self._lengths if self._lengths else [self.config.step_length] * len(self._rolls)
        points = [self._poses[0][:3][None, :]]
        for pose, roll, length, kappa in zip(self._poses[:-1], self._rolls, lengths, self._curvatures):
            points.append(arc_points(Pose.from_array(pose), roll, length, kappa, points_per_step)[1:])
        return np.concatenate(points)

    def _noise_info(self) -> dict[str, Any]:
        """Plan info of a noisy episode: the noise and the true step lengths (such a plan's
        poses are the true path, which the exact kinematics with these rolls do not replay
        when the lengths differ from ``step_length``)."""
        if self._noise is None:
            return {}
        return {"execution_noise": self._noise.to_dict(), "true_step_lengths": list(self._lengths)}

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) uint8 of the scene and the path so far, by
        ``needlesim.render.Renderer``; ``None`` unless ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            return None
        if self.pose is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None or self._renderer_scene is not self.scene:
            from needlesim.render import Renderer  # lazy: MuJoCo loads only when rendering

            self.close()
            self._renderer = Renderer(self.scene, self.config.render_width, self.config.render_height)
            self._renderer_scene = self.scene
        points = self.trajectory_plan().dense_points()
        return self._renderer.render(points, tip=self.pose)

    def close(self) -> None:
        """Release the renderer, if one was made."""
        if self._renderer is not None:
            closer = getattr(self._renderer, "close", None)
            if callable(closer):
                closer()
            self._renderer = None
            self._renderer_scene = None


class GoalNeedleSteeringEnv(NeedleSteeringEnv):
    """Goal-conditioned form for hindsight experience replay (SB3 ``HerReplayBuffer``).

    The observation is a ``Dict``: ``"observation"`` (the configured features),
    ``"achieved_goal"`` (the tip position) and ``"desired_goal"`` (the target), both
    normalised like the ``position`` feature, ``(p - c) / h`` (float64, clipped to
    [-1.5, 1.5]). ``info`` carries ``goal_offset`` (c) and ``goal_scale`` (h) in mm so
    :meth:`compute_reward` can work in mm. The step reward *is* ``compute_reward`` of the
    step's goals (see :func:`needlesim.env.rewards.relabelled_reward`): the distance and
    target terms follow the goal, obstacle and out-of-bounds terms the stored events, the
    tumor term the anatomy.
    """

    def __init__(self, scenes: Any = None, config: EnvConfig = EnvConfig(), render_mode: str | None = None) -> None:
        if config.curvature_model != "constant":
            raise ValueError(
                "GoalNeedleSteeringEnv supports curvature_model 'constant' only: hindsight relabelling "
                "replays each step at the config's kappa"
            )
        super().__init__(scenes, config, render_mode)
        goal = spaces.Box(-1.5, 1.5, shape=(3,), dtype=np.float64)
        self.observation_space = spaces.Dict(
            {"observation": self.observation_space, "achieved_goal": goal, "desired_goal": goal}
        )

    def _goal_obs(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        builder = self._context.builder
        achieved = np.clip(builder.normalise_position(self.pose.position), -1.5, 1.5)
        desired = np.clip(builder.normalise_position(self._context.target), -1.5, 1.5)
        return {"observation": observation, "achieved_goal": achieved, "desired_goal": desired}

    def _add_goal_info(self, info: dict[str, Any]) -> dict[str, Any]:
        info["goal_offset"] = self._context.builder.centre.copy()
        info["goal_scale"] = self._context.builder.half.copy()
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        observation, info = super().reset(seed=seed, options=options)
        return self._goal_obs(observation), self._add_goal_info(info)

    def step(self, action: Any):  # type: ignore[override]
        observation, _, terminated, truncated, info = super().step(action)
        obs = self._goal_obs(observation)
        info = self._add_goal_info(info)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        self._episode_reward += reward - float(sum(info["reward_terms"].values()))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """Rewards of (N, 3) or (3,) normalised goals; ``info`` one dict or N dicts."""
        config = self.config
        return relabelled_reward(
            config.reward, achieved_goal, desired_goal, info,
            step_length=config.step_length, kappa=config.kappa, target_radius=config.target_radius,
        )
