"""The collision scene: a label volume turned into one watertight mesh and one FCL BVH per
structure (paper, III-B2).

``Scene.from_labels`` runs marching cubes (scikit-image) on each structure's padded mask,
maps the vertices through the affine into scene-frame millimetres, and keeps the meshes as
``trimesh.Trimesh``. FCL objects and signed-distance grids are built lazily, the first time
a collision or distance query needs them, and are cached on the scene (one scene per
process; they are dropped when a scene is pickled).

FCL meshes are surfaces, not solids (docs/design-notes.md): inside/outside always comes
from the label volume (:meth:`Scene.in_obstacle`), FCL gives exact distances to and
contacts with the surfaces.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Hashable, Mapping, TypeVar

import numpy as np
import trimesh

from needlesim.atomic import atomic_output
from needlesim.data import resolve_scene_alias
from needlesim.cropped_volume import CroppedVolume, CroppedVolumes
from needlesim.scene_checks import check_scene_arrays, check_target_landmark, read_scene_arrays, validate_affine
from needlesim.labels import GOAL, LABEL_IDS, OBSTACLES, STRUCTURES, validate_labels

__all__ = ["Scene", "mesh_from_mask", "scene_files", "validate_affine"]

T = TypeVar("T")
CacheKey = tuple[Hashable, ...]
"""Key of :meth:`Scene.cached`: ``(owner name, *what the value depends on)``."""

SCENE_FORMAT = "needlesim.scene/1"
SCENE_SUFFIX = ".npz"


def scene_files(entry: str | os.PathLike[str]) -> list[Path]:
    """The scene files an argument names: a ``.npz`` file itself, a folder's ``*.npz``
    files sorted by name, or ``"default"``: the shipped default scene.

    Raises:
        FileNotFoundError: if ``entry`` does not exist.
        ValueError: if it is a folder without scene files.
    """
    path = resolve_scene_alias(entry)
    if path.is_dir():
        found = sorted(path.glob(f"*{SCENE_SUFFIX}"))
        if not found:
            raise ValueError(f"scenes folder {path} holds no {SCENE_SUFFIX} scene files")
        return found
    if path.is_file():
        return [path]
    raise FileNotFoundError(f"scene path {path} does not exist")


def mesh_from_mask(mask: np.ndarray, affine: np.ndarray | None = None) -> trimesh.Trimesh:
    """Watertight surface of a boolean volume, vertices in mm through ``affine``.

    Marching cubes (level 0.5) runs on the mask cropped to its bounding box and padded by
    one voxel, so the surface is closed even where the mask touches the volume border.
    Faces are wound so normals point outward (positive volume), also for an affine with a
    negative determinant.

    Raises:
        ValueError: if the mask is not 3-D or is empty.
    """
    # lazy: scikit-image is heavy; needed only for marching cubes
    from skimage.measure import marching_cubes

    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 3:
        raise ValueError(f"mask must be 3-D, got shape {mask.shape}")
    if not mask.any():
        raise ValueError("mask is empty: no voxel to build a surface from")
    affine = validate_affine(affine)
    nonzero = np.nonzero(mask.any(axis=(1, 2)))[0], np.nonzero(mask.any(axis=(0, 2)))[0], np.nonzero(
        mask.any(axis=(0, 1))
    )[0]
    low = np.array([axis[0] for axis in nonzero])
    high = np.array([axis[-1] + 1 for axis in nonzero])
    crop = mask[low[0] : high[0], low[1] : high[1], low[2] : high[2]]
    padded = np.pad(crop, 1).astype(np.float32)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    vertices = vertices + (low - 1)
    vertices = vertices @ affine[:3, :3].T + affine[:3, 3]
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _finite_points(points: Any, name: str = "points") -> np.ndarray:
    """``points`` as a float64 array of shape (..., 3), or ``ValueError`` for NaN/infinity or a wrong shape."""
    array = np.asarray(points, dtype=np.float64)
    if array.ndim == 0 or array.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3) in mm, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (found NaN or infinity)")
    return array


def _finite_point(point: Any) -> tuple[float, float, float]:
    x, y, z = point.tolist() if isinstance(point, np.ndarray) else point
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"point must be finite (found NaN or infinity): {[x, y, z]}")
    return x, y, z


def _pack_mask(mask: np.ndarray) -> np.ndarray:
    return np.packbits(np.asarray(mask, dtype=bool).ravel())



class Scene:
    """A prepared needle-steering scene.

    Attributes:
        labels: (X, Y, Z) uint8 label volume (0 safe, 1 ventricle, 2 vessel, 3 tumor),
            read-only. Held as the box of its non-zero voxels (:mod:`needlesim.cropped_volume`,
            about 1 MB instead of 16.8 for a cohort scene): reading ``labels`` rebuilds the
            whole array, so keep it if you need it more than once; the point lookups below
            read the box.
        affine: (4, 4) voxel -> scene-frame mm (RAS in prepared scenes).
        landmarks: name -> (3,) mm, e.g. ``"target"``, ``"tumor_centroid"``,
            ``"brainstem_centroid"``.
        masks: name -> bool volume of the labels' shape (e.g. ``"brain"``), a read-only
            mapping held as boxes like ``labels`` (reading an item rebuilds it).
        metadata: JSON-able provenance (source files, parameters).
        meshes: structure name -> ``trimesh.Trimesh`` in scene-frame mm.

    Build with :meth:`from_labels` or :meth:`load`; treat as read-only.
    """

    def __init__(
        self,
        labels: np.ndarray,
        affine: np.ndarray,
        landmarks: Mapping[str, np.ndarray],
        masks: Mapping[str, np.ndarray],
        metadata: Mapping[str, Any],
        meshes: Mapping[str, trimesh.Trimesh],
    ) -> None:
        self._labels = CroppedVolume(labels)
        self.affine = affine
        self.inverse_affine = np.linalg.inv(affine)
        self._inverse_rows = tuple(tuple(row) for row in self.inverse_affine[:3].tolist())
        self.landmarks = {name: np.asarray(value, dtype=np.float64) for name, value in landmarks.items()}
        self.masks = CroppedVolumes(dict(masks))
        self.metadata = dict(metadata)
        self.meshes = dict(meshes)
        for mesh in self.meshes.values():
            # Drop the per-face arrays the mesh checks derived (triangles, cross products,
            # areas: ~6 MB for a cohort scene's three meshes); trimesh rebuilds them on demand.
            mesh._cache.clear()
        self._cache: dict[CacheKey, Any] = {}

    # ------------------------------------------------------------------ building
    @classmethod
    def from_labels(
        cls,
        labels: np.ndarray,
        affine: np.ndarray | None = None,
        *,
        landmarks: Mapping[str, Any] | None = None,
        masks: Mapping[str, np.ndarray] | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> "Scene":
        """Build the scene's meshes from a label volume.

        Args:
            labels: (X, Y, Z) integer volume with ids 0-3 and at least one obstacle voxel.
            affine: (4, 4) voxel -> mm; ``None`` puts voxel (i, j, k) at (i, j, k) mm.
            landmarks: name -> (3,) mm. ``"target"`` and ``"tumor_centroid"`` default to
                the tumor's centroid when the volume has a tumor.
            masks: name -> bool volume of the same shape (e.g. ``"brain"``).
            metadata: JSON-able provenance.
        """
        labels = validate_labels(labels)
        affine = validate_affine(affine)
        present = {STRUCTURES[int(v)] for v in np.unique(labels) if int(v) in STRUCTURES}
        if not any(name in present for name in OBSTACLES):
            raise ValueError(
                "labels hold no obstacle: a scene needs ventricle (1) or vessel (2) voxels"
            )
        checked_masks = {}
        for name, mask in (masks or {}).items():
            mask = np.asarray(mask)
            if mask.shape != labels.shape:
                raise ValueError(
                    f"mask {name!r} has shape {mask.shape}, expected the labels' {labels.shape}"
                )
            checked_masks[name] = mask.astype(bool, copy=False)
        checked_landmarks = {}
        for name, value in (landmarks or {}).items():
            point = np.asarray(value, dtype=np.float64)
            if point.shape != (3,) or not np.all(np.isfinite(point)):
                raise ValueError(f"landmark {name!r} must be a finite (3,) point in mm, got {value!r}")
            checked_landmarks[name] = point
        meshes = {}
        for label, name in STRUCTURES.items():
            if name in present:
                meshes[name] = mesh_from_mask(labels == label, affine)
        if GOAL in present:
            centroid_voxel = np.argwhere(labels == LABEL_IDS[GOAL]).mean(axis=0)
            centroid = affine[:3, :3] @ centroid_voxel + affine[:3, 3]
            checked_landmarks.setdefault("tumor_centroid", centroid)
            checked_landmarks.setdefault("target", checked_landmarks["tumor_centroid"])
        check_target_landmark(checked_landmarks, labels.shape, affine, "Scene.from_labels")
        json.dumps(dict(metadata or {}))  # fail early on metadata that cannot be saved
        return cls(labels, affine, checked_landmarks, checked_masks, metadata or {}, meshes)

    # ------------------------------------------------------------------ geometry
    @property
    def labels(self) -> np.ndarray:
        """(X, Y, Z) uint8 label volume, rebuilt from its stored box on each access (read-only)."""
        return self._labels.full()

    @property
    def labels_nbytes(self) -> int:
        """Bytes the label volume and the masks hold (their boxes)."""
        return self._labels.nbytes + self.masks.nbytes

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape of the label volume (voxels)."""
        return self._labels.shape  # type: ignore[return-value]

    @property
    def structures(self) -> tuple[str, ...]:
        """Names of the structures present (ventricle, vessel, tumor order)."""
        return tuple(name for name in STRUCTURES.values() if name in self.meshes)

    @property
    def obstacles(self) -> tuple[str, ...]:
        """Names of the obstacle structures present."""
        return tuple(name for name in OBSTACLES if name in self.meshes)

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) voxel edge lengths in mm (column norms of the affine)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) scene-frame box (min, max) in mm enclosing the whole volume."""
        corners = np.array(
            [[i, j, k] for i in (-0.5, self.shape[0] - 0.5) for j in (-0.5, self.shape[1] - 0.5)
             for k in (-0.5, self.shape[2] - 0.5)]
        )
        world = self.voxel_to_world(corners)
        return np.stack([world.min(axis=0), world.max(axis=0)])

    def voxel_to_world(self, ijk: np.ndarray) -> np.ndarray:
        """Voxel coordinates (..., 3) -> scene-frame mm (..., 3); ``ValueError`` for NaN/infinity."""
        ijk = _finite_points(ijk, "voxel coordinates")
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def world_to_voxel(self, xyz: np.ndarray) -> np.ndarray:
        """Scene-frame mm (..., 3) -> continuous voxel coordinates (..., 3); ``ValueError`` for NaN/infinity."""
        xyz = _finite_points(xyz)
        return xyz @ self.inverse_affine[:3, :3].T + self.inverse_affine[:3, 3]

    def inside_volume(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each scene-frame point (N, 3) lies inside the volume's voxels."""
        ijk = self.world_to_voxel(np.atleast_2d(points))
        upper = np.asarray(self.shape) - 0.5
        return np.all((ijk >= -0.5) & (ijk <= upper), axis=-1)

    def label_at_point(self, point: np.ndarray) -> int:
        """Label of the nearest voxel to one (3,) point (0 outside the volume); the fast
        scalar form of :meth:`label_at` for per-step loops; ``ValueError`` for NaN/infinity."""
        x, y, z = _finite_point(point)
        index = []
        for row, size in zip(self._inverse_rows, self._labels.shape):
            value = round(row[0] * x + row[1] * y + row[2] * z + row[3])
            if value < 0 or value >= size:
                return 0
            index.append(value)
        return self._labels.value_at(index[0], index[1], index[2])

    def occupancy(self, points: np.ndarray, label: int) -> np.ndarray:
        """(N,) trilinear interpolation of the mask ``labels == label`` at points (N, 3).

        Marching cubes places a structure's surface on the 0.5 level of this interpolant,
        so ``occupancy > 0.5`` is the inside test that agrees with the meshes (the nearest
        voxel's label can disagree with them by up to half a voxel near edges and corners).
        Points outside the volume have occupancy 0.
        """
        ijk = self.world_to_voxel(np.atleast_2d(points))
        base = np.floor(ijk).astype(np.int64)
        frac = ijk - base
        shape = np.asarray(self.shape)
        total = np.zeros(ijk.shape[0])
        for corner in np.ndindex(2, 2, 2):
            index = base + corner
            valid = np.all((index >= 0) & (index < shape), axis=-1)
            weight = np.prod(np.where(corner, frac, 1.0 - frac), axis=-1)
            hit = valid & (self._labels.values_at(index) == label)
            total += weight * hit
        return total

    def occupancy_at_point(self, point: np.ndarray) -> dict[int, float]:
        """Occupancy of every label present around one (3,) point: the scalar, all-label
        form of :meth:`occupancy` for per-step loops (labels absent around it are omitted);
        ``ValueError`` for NaN/infinity."""
        x, y, z = _finite_point(point)
        coordinates = [row[0] * x + row[1] * y + row[2] * z + row[3] for row in self._inverse_rows]
        base = [math.floor(c) for c in coordinates]
        frac = [c - b for c, b in zip(coordinates, base)]
        totals: dict[int, float] = {}
        sx, sy, sz = self._labels.shape
        value_at = self._labels.value_at
        for di in (0, 1):
            i = base[0] + di
            if i < 0 or i >= sx:
                continue
            wi = frac[0] if di else 1.0 - frac[0]
            for dj in (0, 1):
                j = base[1] + dj
                if j < 0 or j >= sy:
                    continue
                wj = wi * (frac[1] if dj else 1.0 - frac[1])
                for dk in (0, 1):
                    k = base[2] + dk
                    if k < 0 or k >= sz:
                        continue
                    label = value_at(i, j, k)
                    if label:
                        totals[label] = totals.get(label, 0.0) + wj * (frac[2] if dk else 1.0 - frac[2])
        return totals

    def inside_structure(self, points: np.ndarray, label: int) -> np.ndarray:
        """(N,) bool: whether points (N, 3) lie inside structure ``label``'s surface."""
        return self.occupancy(points, label) > 0.5

    def obstacle_at(self, points: np.ndarray) -> list[str | None]:
        """The obstacle (ventricle, vessel) each point (N, 3) lies inside, or None per point.

        The inside test is :meth:`inside_structure` (occupancy > 0.5, the one that agrees
        with the meshes and the swept collision check); the first obstacle in
        :data:`needlesim.labels.OBSTACLES` order wins where two overlap.
        """
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        found: list[str | None] = [None] * points.shape[0]
        for name in reversed(self.obstacles):
            for index in np.nonzero(self.inside_structure(points, LABEL_IDS[name]))[0]:
                found[index] = name
        return found

    def target_obstacle(self, target: Any, what: str = "target") -> str | None:
        """The obstacle a target centre (3,) mm lies inside (:meth:`obstacle_at`), or None.

        Raises:
            ValueError: naming ``what``, for a target that is not a finite (3,) point or lies
                outside the volume (no plan can reach it).
        """
        point = np.asarray(target, dtype=np.float64).reshape(-1)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"{what} must be a finite (3,) point in mm, got {np.asarray(target).tolist()}")
        if not bool(self.inside_volume(point)[0]):
            raise ValueError(f"{what} {np.round(point, 3).tolist()} mm lies outside the scene volume "
                             f"{np.round(self.bounds, 1).tolist()} mm")
        return self.obstacle_at(point)[0]

    def in_obstacle(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each point (N, 3) lies inside an obstacle (ventricle or vessel)
        by the mesh-consistent occupancy test (trilinear occupancy > 0.5, :meth:`obstacle_at`).

        Every start check (environment, planners, validator, collision) uses this test.
        """
        return np.array([name is not None for name in self.obstacle_at(points)], dtype=bool)

    def label_at(self, points: np.ndarray) -> np.ndarray:
        """(N,) uint8 label of the nearest voxel to each point (N, 3); 0 outside the volume."""
        ijk = np.rint(self.world_to_voxel(np.atleast_2d(points))).astype(np.int64)
        shape = np.asarray(self.shape)
        valid = np.all((ijk >= 0) & (ijk < shape), axis=-1)
        out = np.zeros(ijk.shape[0], dtype=np.uint8)
        out[valid] = self._labels.values_at(ijk[valid])
        return out

    # ------------------------------------------------------------------ lazy caches
    def cached(self, key: CacheKey, build: Callable[[], T]) -> T:
        """Return the value stored under ``key``, building it with ``build()`` the first time.

        The per-scene store of derived objects (FCL BVHs, distance grids, start regions).
        ``key`` is a tuple whose first item names the owner (e.g. ``("sdf", "vessel")``,
        ``("needlesim.env.start_region", ...)``) and whose other items are everything the
        value depends on besides the geometry. A shallow copy (``copy.copy``, e.g. a scene
        with another ``"target"`` landmark) shares the store, so a value that depends on
        the landmarks or metadata must put them in its key. Dropped when pickled.
        """
        if not isinstance(key, tuple) or not key or not isinstance(key[0], str):
            raise TypeError(f"a Scene cache key is a tuple starting with its owner's name, got {key!r}")
        if key not in self._cache:
            self._cache[key] = build()
        return self._cache[key]

    def __copy__(self) -> "Scene":
        """A shallow copy that shares the arrays, meshes and the :meth:`cached` store (so
        FCL objects and grids are not rebuilt), with its own ``landmarks``/``metadata`` dicts."""
        copied = object.__new__(type(self))
        copied.__dict__.update(self.__dict__)
        copied.landmarks = dict(self.landmarks)
        copied.metadata = dict(self.metadata)
        return copied

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_cache"] = {}
        return state

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the scene (labels, affine, landmarks, masks, metadata, meshes) as ``.npz``.

        The file holds only plain arrays (no pickle) and is written to a temporary file
        then renamed, so a killed run never leaves a half-written scene.
        """
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(SCENE_FORMAT),
            "labels": self.labels,
            "affine": self.affine,
            "metadata_json": np.array(json.dumps(self.metadata)),
            "landmark_names": np.array(sorted(self.landmarks), dtype=np.str_),
            "landmark_values": np.array(
                [self.landmarks[name] for name in sorted(self.landmarks)], dtype=np.float64
            ).reshape(-1, 3),
            "mask_names": np.array(sorted(self.masks), dtype=np.str_),
        }
        for name, mask in self.masks.items():
            arrays[f"mask_{name}"] = _pack_mask(mask)
        for name, mesh in self.meshes.items():
            arrays[f"mesh_{name}_vertices"] = np.asarray(mesh.vertices, dtype=np.float64)
            arrays[f"mesh_{name}_faces"] = np.asarray(mesh.faces, dtype=np.int32)
        with atomic_output(path) as tmp, open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Scene":
        """Read a scene written by :meth:`save` (never unpickles anything); ``"default"`` is
        the shipped default scene (:func:`needlesim.data.resolve_scene_alias`).

        Every array is validated first (:mod:`needlesim.scene_checks`): the size each array
        claims, shapes, dtypes, label ids, affine, finite landmarks and vertices, mask bit
        lengths, face indices; a mesh that strays more than a voxel from the labels is
        rebuilt from them. A scene file from anyone is therefore safe to open.

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            ValueError: if it is not a valid needlesim scene file (the message names the
                file and the array).
            TypeError: if its labels are not integers.
        """
        path = resolve_scene_alias(path)
        if not path.is_file():
            raise FileNotFoundError(f"scene file {path} does not exist")
        content = read_scene_arrays(path)
        format_tag = content.get("format")
        if format_tag is None or format_tag.ndim != 0 or str(format_tag) != SCENE_FORMAT:
            raise ValueError(f"scene file {path} is not a {SCENE_FORMAT} file")
        checked = check_scene_arrays(content, str(path))
        meshes = dict(checked.meshes)
        for name in checked.rebuild:
            meshes[name] = mesh_from_mask(checked.labels == LABEL_IDS[name], checked.affine)
        meshes = {name: meshes[name] for name in STRUCTURES.values() if name in meshes}
        return cls(checked.labels, checked.affine, checked.landmarks, checked.masks, checked.metadata, meshes)

    def __repr__(self) -> str:
        faces = ", ".join(f"{name}: {len(mesh.faces)} faces" for name, mesh in self.meshes.items())
        return f"Scene(shape={self.shape}, {faces})"

