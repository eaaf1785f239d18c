"""The start region of the needle (paper III-B4, Fig. 3).

The paper: 1) take the brainstem centroid; 2) project it superiorly onto the skull to find
the midline; 3) leave 15 mm free on each side of the midline; 4) draw start points on a
35 mm x 100 mm region left or right of it. needlesim reads this as follows, in the RAS
scene frame (x left-right, y posterior-anterior, z inferior-superior):

- the midline is the sagittal plane ``x = brainstem_centroid.x``; the region's
  anterior-posterior centre is ``brainstem_centroid.y`` (the projected point), shifted by
  ``ap_offset`` mm if asked;
- the right rectangle is ``x in [mid + gap, mid + gap + width]``, the left one its mirror
  ``[mid - gap - width, mid - gap]``, both ``y in [centre - length/2, centre + length/2]``,
  clipped to the volume; ``width`` 35, ``length`` 100, ``gap`` 15 mm by default;
- a start point is drawn uniformly in (x, y) over the chosen rectangle(s) and put on the
  brain surface: ``z`` is the centre of the most superior voxel of ``scene.masks["brain"]``
  in that (x, y) column. Columns whose surface voxel is not safe tissue (an obstacle or the
  tumor) or that hold no brain are rejected and redrawn, so a start is never inside an
  obstacle;
- a scene without a ``"brain"`` mask uses the whole volume box as the brain (the surface is
  the top slice); one without a ``"brainstem_centroid"`` landmark uses the centre of the
  brain mask's bounding box (the volume's centre without a mask) for the midline and the
  anterior-posterior centre.

``side="tumor"`` is the paper's future-work item (1): the side of the midline holding the
tumor centroid (landmark ``"tumor_centroid"``, else ``"target"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needlesim.labels import SAFE
from needlesim.reachability import cached_solvability, reachable_mask
from needlesim.scene import Scene
from needlesim.task import PAPER_TASK

__all__ = ["SIDES", "START_LANDMARK", "StartRegion", "open_start", "sample_start_points", "scene_start", "surface_source"]

SIDES = ("either", "left", "right", "tumor")

START_LANDMARK = "start"
"""A scene's default start point (mm), where it has one: the shipped default scene holds a
start the needle can reach the target from (scripts/make_default_scene.py)."""

_MAX_ROUNDS = 1000


def _axis_aligned(affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(spacing (3,), origin (3,)) of a diagonal affine; raises for a rotated one."""
    linear = affine[:3, :3]
    diagonal = np.diag(linear)
    if not np.allclose(linear - np.diag(diagonal), 0.0, atol=1e-6 * np.abs(diagonal).max()):
        raise ValueError(
            "scene affine must be axis-aligned (a RAS-conformed volume) to find the brain "
            f"surface along z, got 3x3 part {linear.tolist()}"
        )
    return diagonal.copy(), affine[:3, 3].copy()


@dataclass(frozen=True)
class StartRegion:
    """Where start points are drawn: rectangles in (x, y) over a brain-surface height map.

    Attributes:
        side: the side it was built for (``"left"``, ``"right"`` or ``"either"``; a
            ``"tumor"`` request resolves to the tumor's side).
        midline: x of the sagittal midline, mm.
        rectangles: (R, 2, 2) ``[[x_min, y_min], [x_max, y_max]]`` mm, clipped to the volume.
        surface_z: (X, Y) z in mm of the brain surface per voxel column, NaN where the column
            is not a valid start (no brain, or its surface voxel is not safe tissue).
        spacing, origin: (3,) the axis-aligned affine: x = origin + spacing * ijk.
        columns: optional (X, Y) bool of the voxel columns allowed (a brain-surface mask
            region, :meth:`from_mask`); None: every column inside the rectangles.
    """

    side: str
    midline: float
    rectangles: np.ndarray
    surface_z: np.ndarray
    spacing: np.ndarray
    origin: np.ndarray
    columns: np.ndarray | None = None

    @classmethod
    def from_scene(
        cls,
        scene: Scene,
        side: str = "either",
        *,
        width: float = 35.0,
        length: float = 100.0,
        gap: float = 15.0,
        ap_offset: float = 0.0,
    ) -> "StartRegion":
        """The paper's start region of ``scene`` (defaults: III-B4's 35 x 100 mm, 15 mm gap).

        Raises:
            ValueError: for an unknown ``side``, non-positive sizes, a rotated affine, a
                ``"tumor"`` side without a tumor landmark, or a region with no valid start.
        """
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        for name, value in (("width", width), ("length", length)):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number of mm, got {value!r}")
        if not np.isfinite(gap) or gap < 0:
            raise ValueError(f"gap must be >= 0 mm, got {gap!r}")
        if not np.isfinite(ap_offset):
            raise ValueError(f"ap_offset must be finite, got {ap_offset!r}")
        spacing, origin = _axis_aligned(scene.affine)
        brain = scene.masks.get("brain")
        if brain is None:
            brain = np.ones(scene.shape, dtype=bool)
        surface_z = _surface_heights(brain, scene.labels, spacing, origin)
        reference = scene.landmarks.get("brainstem_centroid")
        if reference is None:
            reference = _box_centre(brain, spacing, origin)
        midline, ap_centre = float(reference[0]), float(reference[1]) + ap_offset
        if side == "tumor":
            side = _tumor_side(scene, midline)
        bounds = scene.bounds
        y_range = (ap_centre - length / 2.0, ap_centre + length / 2.0)
        x_ranges = {
            "right": (midline + gap, midline + gap + width),
            "left": (midline - gap - width, midline - gap),
        }
        chosen = ("left", "right") if side == "either" else (side,)
        rectangles = []
        for name in chosen:
            low = np.maximum([x_ranges[name][0], y_range[0]], bounds[0, :2])
            high = np.minimum([x_ranges[name][1], y_range[1]], bounds[1, :2])
            if np.all(high > low):
                rectangles.append([low, high])
        if not rectangles:
            raise ValueError(
                f"start region ({side}) lies outside the volume: midline x={midline:.1f} mm, "
                f"volume x in [{bounds[0, 0]:.1f}, {bounds[1, 0]:.1f}] mm"
            )
        region = cls(side, midline, np.asarray(rectangles, dtype=np.float64), surface_z, spacing, origin)
        region._require_columns(scene, f"start region ({side})")
        return region

    @classmethod
    def from_rectangle(cls, scene: Scene, x_range: tuple[float, float], y_range: tuple[float, float]) -> "StartRegion":
        """A user's rectangle ``x in x_range, y in y_range`` (mm) over the brain surface.

        Raises:
            ValueError: for a reversed or non-finite range, or a rectangle holding no brain
                surface outside the obstacles (the message gives its extent and the brain's).
        """
        values = [float(v) for v in (*x_range, *y_range)]
        if not all(np.isfinite(values)) or values[1] <= values[0] or values[3] <= values[2]:
            raise ValueError(f"region rectangle must be x0 < x1, y0 < y1 (finite mm), got x {x_range}, y {y_range}")
        spacing, origin = _axis_aligned(scene.affine)
        surface_z = _surface_heights(_brain(scene), scene.labels, spacing, origin)
        rectangles = np.array([[[values[0], values[2]], [values[1], values[3]]]])
        midline = float(_reference(scene, spacing, origin)[0])
        region = cls("custom", midline, rectangles, surface_z, spacing, origin)
        region._require_columns(scene, "region rectangle")
        return region

    @classmethod
    def from_mask(cls, scene: Scene, mask: np.ndarray) -> "StartRegion":
        """The voxel columns of ``mask``: an (X, Y) bool over the scene's columns, or an
        (X, Y, Z) bool volume (e.g. a brain-surface patch) whose columns are used.

        Raises:
            ValueError: for a mask of the wrong shape, or one holding no valid start column.
        """
        mask = np.asarray(mask)
        if mask.dtype != bool:
            raise ValueError(f"region mask must be boolean, got dtype {mask.dtype}")
        if mask.shape == scene.shape:
            mask = mask.any(axis=2)
        if mask.shape != scene.shape[:2]:
            raise ValueError(f"region mask must have shape {scene.shape[:2]} (columns) or {scene.shape}, got {mask.shape}")
        if not mask.any():
            raise ValueError("region mask is empty: it selects no column")
        spacing, origin = _axis_aligned(scene.affine)
        surface_z = _surface_heights(_brain(scene), scene.labels, spacing, origin)
        i, j = np.nonzero(mask)
        corners = origin[:2] + spacing[:2] * np.array([[i.min() - 0.5, j.min() - 0.5], [i.max() + 0.5, j.max() + 0.5]])
        rectangles = np.sort(corners, axis=0)[None]
        midline = float(_reference(scene, spacing, origin)[0])
        region = cls("mask", midline, rectangles, surface_z, spacing, origin, columns=mask.copy())
        region._require_columns(scene, "region mask")
        return region

    def _require_columns(self, scene: Scene, what: str) -> None:
        if len(self.column_points()):
            return
        low, high = self.rectangles[:, 0].min(axis=0), self.rectangles[:, 1].max(axis=0)
        extent = brain_surface_extent(self.surface_z, self.spacing, self.origin)
        brain = ("no column of the scene has safe brain surface" if extent is None else
                 f"the brain surface spans x [{extent[0, 0]:.1f}, {extent[1, 0]:.1f}], y [{extent[0, 1]:.1f}, "
                 f"{extent[1, 1]:.1f}] mm")
        raise ValueError(
            f"{what} x [{low[0]:.1f}, {high[0]:.1f}], y [{low[1]:.1f}, {high[1]:.1f}] mm holds no brain-surface "
            f"column outside the obstacles (it is empty or off the brain surface); {brain}; {surface_source(scene)}"
        )

    def column_points(self) -> np.ndarray:
        """(N, 3) mm: the centre of every valid start column of the region, on the surface."""
        xy = self._grid_points()
        z = self._column_heights(xy)
        good = np.isfinite(z)
        return np.column_stack([xy[good], z[good]])

    def _grid_points(self) -> np.ndarray:
        """Voxel-column centres inside the rectangles (to check the region is not empty)."""
        xs = self.origin[0] + self.spacing[0] * np.arange(self.surface_z.shape[0])
        ys = self.origin[1] + self.spacing[1] * np.arange(self.surface_z.shape[1])
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        points = np.stack([gx.ravel(), gy.ravel()], axis=1)
        return points[self.contains_xy(points)]

    def contains_xy(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: whether (N, 2) mm points lie in one of the rectangles."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        inside = np.zeros(xy.shape[0], dtype=bool)
        for low, high in self.rectangles:
            inside |= np.all((xy >= low) & (xy <= high), axis=1)
        if self.columns is not None:
            ij = np.rint((xy - self.origin[:2]) / self.spacing[:2]).astype(np.int64)
            shape = np.asarray(self.columns.shape)
            ok = np.all((ij >= 0) & (ij < shape), axis=1)
            allowed = np.zeros(xy.shape[0], dtype=bool)
            allowed[ok] = self.columns[ij[ok, 0], ij[ok, 1]]
            inside &= allowed
        return inside

    def _column_heights(self, xy: np.ndarray) -> np.ndarray:
        ij = np.rint((xy - self.origin[:2]) / self.spacing[:2]).astype(np.int64)
        shape = np.asarray(self.surface_z.shape)
        ok = np.all((ij >= 0) & (ij < shape), axis=1)
        heights = np.full(xy.shape[0], np.nan)
        heights[ok] = self.surface_z[ij[ok, 0], ij[ok, 1]]
        return heights

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` start points (n, 3) in mm, uniform in (x, y) over the region, on the surface.

        Raises:
            TypeError: if ``rng`` is not a ``numpy.random.Generator``.
            ValueError: if ``n`` is negative.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        n = int(n)
        found: list[np.ndarray] = []
        count = 0
        for _ in range(_MAX_ROUNDS):
            if count >= n:
                break
            m = self.round_size(n - count)
            points = self.candidates(rng.random(m), rng.random((m, 2)))
            points = points[np.isfinite(points[:, 2])]
            found.append(points)
            count += len(points)
        else:  # pragma: no cover - the region was checked non-empty at construction
            raise RuntimeError("start region rejected every candidate point")
        return np.concatenate(found)[:n] if found else np.empty((0, 3))

    @staticmethod
    def round_size(missing: int) -> int:
        """Candidates :meth:`sample` draws in a round while ``missing`` points are still needed."""
        return 2 * missing + 8

    def candidates(self, u_rectangle: np.ndarray, u_xy: np.ndarray) -> np.ndarray:
        """(..., 3) candidate starts (mm) from uniforms in [0, 1): ``u_rectangle`` (...,) picks
        a rectangle by area (as ``rng.choice(R, p=areas / areas.sum())`` does with its
        uniform), ``u_xy`` (..., 2) the point in it; z is the surface height, NaN where the
        column is not a valid start. :meth:`sample` keeps the valid ones of each round, so a
        caller holding many generators can draw their uniforms and evaluate them together."""
        areas = np.prod(self.rectangles[:, 1] - self.rectangles[:, 0], axis=1)
        cdf = (areas / areas.sum()).cumsum()
        cdf /= cdf[-1]
        which = cdf.searchsorted(u_rectangle, side="right")
        low, high = self.rectangles[which, 0], self.rectangles[which, 1]
        xy = low + u_xy * (high - low)
        z = self._column_heights(xy.reshape(-1, 2)).reshape(xy.shape[:-1])
        return np.concatenate([xy, z[..., None]], axis=-1)

    def contains(self, points: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
        """(N,) bool: whether (N, 3) points are valid starts (in a rectangle, on the surface)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        z = self._column_heights(points[:, :2])
        with np.errstate(invalid="ignore"):
            on_surface = np.abs(points[:, 2] - z) <= tolerance
        return self.contains_xy(points[:, :2]) & on_surface


def _surface_heights(
    brain: np.ndarray, labels: np.ndarray, spacing: np.ndarray, origin: np.ndarray
) -> np.ndarray:
    """(X, Y) world z of the most superior brain voxel per column (NaN: none or unsafe)."""
    # Superior is +z of the scene frame; with a negative z spacing it is voxel index 0.
    ordered = brain if spacing[2] > 0 else brain[:, :, ::-1]
    has_brain = ordered.any(axis=2)
    top = ordered.shape[2] - 1 - np.argmax(ordered[:, :, ::-1], axis=2)
    k = top if spacing[2] > 0 else ordered.shape[2] - 1 - top
    i, j = np.indices(has_brain.shape)
    safe = labels[i, j, k] == SAFE
    heights = origin[2] + spacing[2] * k.astype(np.float64)
    heights[~(has_brain & safe)] = np.nan
    return heights


def _brain(scene: Scene) -> np.ndarray:
    brain = scene.masks.get("brain")
    return np.ones(scene.shape, dtype=bool) if brain is None else brain


def _reference(scene: Scene, spacing: np.ndarray, origin: np.ndarray) -> np.ndarray:
    reference = scene.landmarks.get("brainstem_centroid")
    return _box_centre(_brain(scene), spacing, origin) if reference is None else np.asarray(reference)


def surface_source(scene: Scene) -> str:
    """How the brain surface of ``scene`` is taken (a sentence for messages and reports)."""
    if "brain" in scene.masks:
        return "the surface is the most superior voxel of the scene's 'brain' mask in each column"
    top = float(scene.bounds[1, 2] - 0.5 * abs(float(scene.voxel_size[2])))
    return (f"the scene has no 'brain' mask, so the whole volume is taken as the brain and the surface is the "
            f"top slice of the volume (z = {top:.1f} mm)")


def brain_surface_extent(surface_z: np.ndarray, spacing: np.ndarray, origin: np.ndarray) -> np.ndarray | None:
    """(2, 2) ``[[x_min, y_min], [x_max, y_max]]`` mm of the valid surface columns, or None."""
    i, j = np.nonzero(np.isfinite(surface_z))
    if not len(i):
        return None
    xy = origin[:2] + spacing[:2] * np.column_stack([i, j])
    return np.stack([xy.min(axis=0), xy.max(axis=0)])


def _box_centre(brain: np.ndarray, spacing: np.ndarray, origin: np.ndarray) -> np.ndarray:
    index = np.argwhere(brain)
    centre = (index.min(axis=0) + index.max(axis=0)) / 2.0 if len(index) else (np.asarray(brain.shape) - 1) / 2.0
    return origin + spacing * centre


def _tumor_side(scene: Scene, midline: float) -> str:
    tumor = scene.landmarks.get("tumor_centroid", scene.landmarks.get("target"))
    if tumor is None:
        raise ValueError('side="tumor" needs a "tumor_centroid" or "target" landmark in the scene')
    if tumor[0] > midline:
        return "right"
    if tumor[0] < midline:
        return "left"
    return "either"


def sample_start_points(
    scene: Scene, n: int, rng: np.random.Generator, side: str = "either"
) -> np.ndarray:
    """``n`` start points (n, 3) mm from the paper's start region of ``scene`` (III-B4)."""
    return StartRegion.from_scene(scene, side).sample(rng, n)


def open_start(scene: Scene, target: np.ndarray | None = None, *, seed: int = 0, draws: int = 200,
               side: str = "either") -> np.ndarray:
    """(3,) mm: the first of ``draws`` start points drawn from the start region with ``seed``
    that the solvability oracle (:func:`needlesim.reachability.cached_solvability`, paper task)
    does not prove unsolvable; ``target`` defaults to the scene's ``"target"`` landmark.

    Raises:
        ValueError: if every drawn start is proved unsolvable.
    """
    points = sample_start_points(scene, draws, np.random.default_rng(seed), side)
    centre = np.asarray(scene.landmarks["target"] if target is None else target, dtype=np.float64)
    task = PAPER_TASK
    passes = reachable_mask(points, (0.0, 0.0, -1.0), centre, kappa=task.kappa, target_radius=task.target_radius,
                            max_insertion=task.max_insertion)  # the closed-form tests first: microseconds
    for point in points[passes]:
        if cached_solvability(scene, point, centre, target_radius=task.target_radius, kappa=task.kappa,
                              max_insertion=task.max_insertion).open:
            return point
    raise ValueError(f"none of {draws} start points drawn with seed {seed} can reach the target")


def scene_start(scene: Scene, target: np.ndarray | None = None, *, seed: int = 0, draws: int = 200) -> np.ndarray:
    """(3,) mm: the scene's :data:`START_LANDMARK` when it has one and no other ``target`` is
    asked for, else :func:`open_start`."""
    if START_LANDMARK in scene.landmarks and target is None:
        return np.asarray(scene.landmarks[START_LANDMARK], dtype=np.float64)
    return open_start(scene, target, seed=seed, draws=draws)
