"""Validation of scene files from anyone: nothing in a ``.npz`` is trusted until checked.

:func:`read_scene_arrays` reads a scene ``.npz`` without ever allocating more than the
size limit allows: every member's ``.npy`` header (shape, dtype) is read and checked
before its data. :func:`check_scene_arrays` then checks what a scene needs (shapes,
dtypes, label ids, affine, finite landmarks, bit-packed masks of exactly the right length,
finite mesh vertices, face indices in range, a 'target' landmark inside the volume) and
whether each stored mesh is the surface of the label volume it claims to describe
(:func:`mesh_strays`: closed and consistently oriented, faces within one voxel cell, within 2
voxels of the labels' marching-cubes surface and covering it to 1.5 voxels). A malformed file
is refused with a ``ValueError`` naming the file and the array; a well-formed mesh that is not
the labels' surface (garbage faces, permuted vertex rows, a shifted or partial mesh, or a
structure without a mesh) is named for rebuilding, with a warning (``Scene.load`` rebuilds it
from the labels by marching cubes, since the label volume is the scene's ground truth).

Size limit: a volume may claim at most :func:`max_voxels` voxels (default
:data:`DEFAULT_MAX_VOXELS` = 2^28, 16 times the paper's 256^3 grid; about 1 GB per float32
copy, so the whole pipeline fits a 24 GB machine comfortably). Set the environment
variable ``NEEDLESIM_MAX_VOXELS`` to change it. NIfTI/MGZ headers are checked against the
same limit before any data is read (:mod:`needlesim.anatomy.io`).
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from needlesim.labels import LABEL_IDS, OBSTACLES, STRUCTURES, validate_labels

__all__ = [
    "DEFAULT_MAX_VOXELS",
    "CheckedScene",
    "check_scene_arrays",
    "check_target_landmark",
    "check_voxel_count",
    "max_voxels",
    "mesh_strays",
    "read_scene_arrays",
    "validate_affine",
]

log = logging.getLogger(__name__)

DEFAULT_MAX_VOXELS = 2**28
"""Default limit on the voxels a header may claim (268 M, e.g. 645^3)."""

MAX_VOXELS_ENV = "NEEDLESIM_MAX_VOXELS"
BYTES_PER_VOXEL_BUDGET = 4
"""A scene file's arrays together may claim at most this many bytes per allowed voxel."""


def validate_affine(affine: Any, name: str = "affine") -> np.ndarray:
    """Return ``affine`` as a (4, 4) float64 array, or raise naming what is wrong."""
    if affine is None:
        return np.eye(4)
    array = np.asarray(affine, dtype=np.float64)
    if array.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    if not np.allclose(array[3], (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f"{name} last row must be (0, 0, 0, 1), got {array[3].tolist()}")
    if abs(np.linalg.det(array[:3, :3])) < 1e-9:
        raise ValueError(f"{name} is singular (its 3x3 part has determinant ~0)")
    return array


def check_target_landmark(landmarks: Mapping[str, np.ndarray], shape: tuple[int, ...], affine: np.ndarray,
                          where: str) -> None:
    """Raise ``ValueError`` when the ``"target"`` landmark (mm) lies outside the volume of
    ``shape`` voxels (voxel -> mm ``affine``): no planner, environment or evaluation can use it."""
    target = landmarks.get("target")
    if target is None:
        return
    ijk = np.linalg.solve(affine, np.append(np.asarray(target, dtype=np.float64), 1.0))[:3]
    if np.any(ijk < -0.5) or np.any(ijk > np.asarray(shape) - 0.5):
        raise ValueError(f"{where}: the 'target' landmark {np.round(target, 3).tolist()} mm lies outside the "
                         f"volume (voxel {np.round(ijk, 1).tolist()} of a {shape} grid)")


def max_voxels() -> int:
    """The voxel limit: ``$NEEDLESIM_MAX_VOXELS`` if set (a positive integer), else the default."""
    raw = os.environ.get(MAX_VOXELS_ENV)
    if raw is None or raw.strip() == "":
        return DEFAULT_MAX_VOXELS
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{MAX_VOXELS_ENV}={raw!r} must be a positive integer") from None
    if value < 1:
        raise ValueError(f"{MAX_VOXELS_ENV}={raw!r} must be a positive integer")
    return value


def check_voxel_count(shape: tuple[int, ...], what: str, limit: int | None = None) -> None:
    """Raise ``ValueError`` if a volume of ``shape`` claims more voxels than the limit."""
    limit = max_voxels() if limit is None else limit
    count = 1
    for n in shape:
        count *= int(n)
    if count > limit:
        dims = " x ".join(str(int(n)) for n in shape)
        raise ValueError(
            f"{what} claims a {dims} volume ({count:,} voxels), more than the limit of {limit:,} "
            f"(set {MAX_VOXELS_ENV} to raise it)"
        )


def _member_header(handle: Any) -> tuple[tuple[int, ...], np.dtype]:
    version = np.lib.format.read_magic(handle)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    return tuple(int(n) for n in shape), np.dtype(dtype)


def read_scene_arrays(path: Path, limit: int | None = None) -> dict[str, np.ndarray]:
    """Every array of a ``.npz`` file, after checking each member's header against the limit.

    Raises:
        ValueError: the file is not a zip of ``.npy`` arrays, is truncated or corrupt, holds
            pickled objects, or claims more data than the limit allows.
    """
    limit = max_voxels() if limit is None else limit
    budget = BYTES_PER_VOXEL_BUDGET * limit
    try:
        with zipfile.ZipFile(path) as archive:
            claimed = 0
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    raise ValueError(f"member {info.filename!r} is not a .npy array")
                with archive.open(info) as handle:
                    shape, dtype = _member_header(handle)
                if dtype.hasobject:
                    raise ValueError(f"member {info.filename!r} holds Python objects (pickles are never loaded)")
                if info.filename == "labels.npy":
                    check_voxel_count(shape, "its labels", limit)
                count = 1
                for n in shape:
                    count *= n
                claimed += count * dtype.itemsize
                if claimed > budget:
                    raise ValueError(
                        f"its arrays claim more than {budget:,} bytes (the limit for {limit:,} voxels; "
                        f"set {MAX_VOXELS_ENV} to raise it)"
                    )
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except MemoryError:
        raise ValueError(f"scene file {path}: not enough memory to read it") from None
    except Exception as error:  # zipfile, zlib, numpy and OS errors all mean "unreadable"
        reason = str(error) or type(error).__name__
        raise ValueError(f"scene file {path} is not a readable .npz scene: {reason}") from None


@dataclass(frozen=True)
class CheckedScene:
    """The parts of a scene file after validation (inputs of ``Scene.__init__``)."""

    labels: np.ndarray
    affine: np.ndarray
    landmarks: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    metadata: dict[str, Any]
    meshes: dict[str, Any]
    rebuild: tuple[str, ...]
    """Structures whose stored mesh is missing or strays from the labels: the caller rebuilds
    them from the labels (``needlesim.scene.mesh_from_mask``)."""


def _string_list(content: Mapping[str, np.ndarray], key: str, where: str) -> list[str]:
    array = content[key]
    if array.ndim != 1 or array.dtype.kind != "U":
        raise ValueError(f"{where}: {key} must be a 1-D array of strings, got {array.dtype} {array.shape}")
    names = [str(n) for n in array.tolist()]
    if len(set(names)) != len(names) or any(not n for n in names):
        raise ValueError(f"{where}: {key} holds empty or repeated names")
    return names


def _landmarks(content: Mapping[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    names = _string_list(content, "landmark_names", where)
    values = content["landmark_values"]
    if values.dtype.kind not in "fiu" or values.shape != (len(names), 3):
        raise ValueError(
            f"{where}: landmark_values must be a ({len(names)}, 3) number array, got {values.dtype} {values.shape}"
        )
    values = values.astype(np.float64)
    for name, point in zip(names, values):
        if not np.all(np.isfinite(point)):
            raise ValueError(f"{where}: landmark {name!r} must be a finite (3,) point in mm, got {point.tolist()}")
    return {name: point.copy() for name, point in zip(names, values)}


def _masks(content: Mapping[str, np.ndarray], shape: tuple[int, ...], where: str) -> dict[str, np.ndarray]:
    count = int(np.prod(shape))
    expected = (count + 7) // 8
    masks = {}
    for name in _string_list(content, "mask_names", where):
        key = f"mask_{name}"
        if key not in content:
            raise ValueError(f"{where}: mask {name!r} is listed but the array {key} is missing")
        packed = content[key]
        if packed.dtype != np.uint8 or packed.ndim != 1 or packed.size != expected:
            raise ValueError(
                f"{where}: mask {name!r} must be {expected} bit-packed bytes (uint8) for the labels' "
                f"shape {shape}, got {packed.dtype} {packed.shape}"
            )
        masks[name] = np.unpackbits(packed, count=count).astype(bool).reshape(shape)
    return masks


def _mesh_arrays(content: Mapping[str, np.ndarray], name: str, where: str) -> tuple[np.ndarray, np.ndarray] | None:
    vkey, fkey = f"mesh_{name}_vertices", f"mesh_{name}_faces"
    if vkey not in content and fkey not in content:
        return None
    if vkey not in content or fkey not in content:
        raise ValueError(f"{where}: mesh {name!r} needs both {vkey} and {fkey}")
    vertices, faces = content[vkey], content[fkey]
    if vertices.dtype.kind != "f" or vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise ValueError(f"{where}: {vkey} must be a (V >= 4, 3) float array, got {vertices.dtype} {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(vertices), axis=1)))
        raise ValueError(f"{where}: {vkey} holds {bad} vertices with NaN or infinite coordinates")
    if faces.dtype.kind not in "iu" or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) < 4:
        raise ValueError(f"{where}: {fkey} must be an (F >= 4, 3) integer array, got {faces.dtype} {faces.shape}")
    low, high = int(faces.min()), int(faces.max())
    if low < 0 or high >= len(vertices):
        raise ValueError(
            f"{where}: {fkey} holds vertex indices in [{low}, {high}], outside the {len(vertices)} vertices"
        )
    return vertices.astype(np.float64), faces.astype(np.int64)


MESH_VERTEX_TOLERANCE = 1.0
"""Voxels: how far a mesh vertex may lie from the labels' surface (the 0.5 level of the mask's
trilinear interpolant, where marching cubes puts its vertices)."""

MESH_CELL_SPAN = 1.0
"""Voxels: how far apart, along each voxel axis, two vertices of one face may lie (marching
cubes keeps every face inside one voxel cell, so its spans are at most 1)."""

MESH_COVER_TOLERANCE = 1.0
"""Voxels: how far the centre of every boundary voxel of the labels (a labelled voxel with an
unlabelled face neighbour) may lie from the nearest mesh vertex (0.5 for marching cubes)."""


def _orientation_problem(faces: np.ndarray, n_vertices: int) -> str | None:
    """Why ``faces`` do not form a closed, consistently oriented surface, or None.

    Closed and consistently oriented: every directed edge ``a -> b`` of the faces is matched by
    as many ``b -> a`` (each undirected edge is then used an even number of times, twice on a
    manifold edge, four times where two voxels of the labels touch along an edge, which
    marching cubes produces), so the surface bounds a volume and its normals agree.
    """
    if np.any(faces[:, 0] == faces[:, 1]) or np.any(faces[:, 1] == faces[:, 2]) or np.any(faces[:, 0] == faces[:, 2]):
        return "some faces repeat a vertex"
    heads, tails = faces.ravel(), faces[:, [1, 2, 0]].ravel()
    forward = np.sort(heads * n_vertices + tails)
    backward = np.sort(tails * n_vertices + heads)
    if not np.array_equal(forward, backward):
        unmatched = int(np.count_nonzero(forward != backward))
        return (f"its faces do not form a closed, consistently oriented surface ({unmatched} of {len(forward)} "
                "directed edges are not matched by a reversed one)")
    return None


def _boundary_voxels(inside: np.ndarray) -> np.ndarray:
    """(N, 3) indices of the voxels of the boolean volume ``inside`` that have a face neighbour
    outside it (or lie on its border): six shifted ANDs, a few times faster than an erosion."""
    interior = inside.copy()
    for axis in range(3):
        later, earlier, first, last = ([slice(None)] * 3 for _ in range(4))
        later[axis], earlier[axis], first[axis], last[axis] = slice(1, None), slice(None, -1), 0, -1
        interior[tuple(later)] &= inside[tuple(earlier)]
        interior[tuple(earlier)] &= inside[tuple(later)]
        interior[tuple(first)] = False
        interior[tuple(last)] = False
    return np.argwhere(inside & ~interior)


def mesh_strays(mesh: Any, labels: np.ndarray, label: int, affine: np.ndarray, voxels: int) -> str | None:
    """Why ``mesh`` is not the surface of the mask ``labels == label`` (``voxels`` voxels, voxel ->
    mm ``affine``) to within the stated tolerances (None if it is).

    A mesh is accepted when, in voxel coordinates:

    1. its faces form a closed, consistently oriented surface (:func:`_orientation_problem`);
    2. every face fits one voxel cell: its vertices lie at most :data:`MESH_CELL_SPAN` apart
       along each axis;
    3. every vertex lies within :data:`MESH_VERTEX_TOLERANCE` of the labels' surface: the
       occupancy at the vertex, at the six points one voxel away along the axes and at the
       eight corners of the voxel-sized cube around it are not all on one side of 0.5;
    4. every boundary voxel of the mask lies within :data:`MESH_COVER_TOLERANCE` of a vertex;
    5. it encloses the mask's voxel volume within its area times one voxel edge, with
       outward normals (positive volume).

    Together: every point of the mesh lies within 2 voxels of the labels' marching-cubes
    surface (1 from a vertex, by 3, plus at most 1 inside a face whose edges are at most
    sqrt(3) voxels long, by 2), and every point of that surface within 1.5 voxels of the mesh
    (a boundary voxel centre lies half a voxel from it, plus 4). Random faces, permuted vertex
    rows, dropped or foreign parts fail one of the tests; the caller then rebuilds the mesh.
    """
    from scipy.ndimage import map_coordinates  # lazy: scipy is heavy; anatomy.io imports this module
    from scipy.spatial import cKDTree

    inverse = np.linalg.inv(affine)
    ijk = np.asarray(mesh.vertices) @ inverse[:3, :3].T + inverse[:3, 3]
    faces = np.asarray(mesh.faces, dtype=np.int64)
    shape = np.asarray(labels.shape)
    if np.any(ijk < -1.0) or np.any(ijk > shape):
        return "vertices lie outside the volume"
    reason = _orientation_problem(faces, len(ijk))
    if reason is not None:
        return reason
    first, second, third = ijk[faces[:, 0]], ijk[faces[:, 1]], ijk[faces[:, 2]]
    span = max(float(np.abs(first - second).max()), float(np.abs(second - third).max()),
               float(np.abs(third - first).max()))
    if span > MESH_CELL_SPAN + 1e-6:
        return (f"a face spans {span:.1f} voxels, more than the {MESH_CELL_SPAN:g} of one voxel cell "
                "(faces or vertex rows do not belong together)")
    low = np.maximum(np.floor(ijk.min(axis=0)).astype(np.int64) - 2, 0)
    high = np.minimum(np.ceil(ijk.max(axis=0)).astype(np.int64) + 3, shape)
    inside = labels[tuple(slice(a, b) for a, b in zip(low, high))] == label
    window = inside.astype(np.float32)
    local = (ijk - low).T
    offsets = [sign * axis for axis in np.eye(3) for sign in (-1.0, 1.0)]
    offsets += [np.array(corner) - 0.5 for corner in np.ndindex(2, 2, 2)]
    probes = [local] + [local + MESH_VERTEX_TOLERANCE * offset[:, None] for offset in offsets]
    values = np.stack([map_coordinates(window, p, order=1, mode="constant", cval=0.0) for p in probes])
    tolerance = 1e-6
    crossing = (values.min(axis=0) <= 0.5 + tolerance) & (values.max(axis=0) >= 0.5 - tolerance)
    stray = int(np.count_nonzero(~crossing))
    if stray:
        return f"{stray} of {len(ijk)} vertices lie more than one voxel from the labels' surface"
    covered = int(np.count_nonzero(inside))
    if covered != voxels:
        return f"{voxels - covered} of the {voxels} labelled voxels lie beyond the mesh's extent"
    boundary = _boundary_voxels(inside) + low
    gap, _ = cKDTree(ijk).query(boundary, distance_upper_bound=MESH_COVER_TOLERANCE + 1e-6)
    uncovered = int(np.count_nonzero(~np.isfinite(gap)))
    if uncovered:
        return (f"{uncovered} of the labels' {len(boundary)} boundary voxels lie more than "
                f"{MESH_COVER_TOLERANCE:g} voxel from the mesh")
    voxel_volume = abs(float(np.linalg.det(affine[:3, :3])))
    edge = float(np.linalg.norm(affine[:3, :3], axis=0).max())
    labelled = float(voxels) * voxel_volume
    enclosed = float(mesh.volume)  # mm^3; scene meshes are wound outward in mm (mesh_from_mask)
    if enclosed <= 0:
        return "its faces are wound inward (negative enclosed volume)"
    if abs(enclosed - labelled) > edge * float(mesh.area) + voxel_volume:
        return f"it encloses {enclosed:.1f} mm^3 where the labels hold {labelled:.1f} mm^3"
    return None


def check_scene_arrays(content: Mapping[str, np.ndarray], where: str) -> CheckedScene:
    """Validate the arrays of a scene file (see the module docstring); ``where`` names it in errors.

    Raises:
        ValueError: for anything malformed, a float or boolean label volume included (bad
            file content, not a caller's type error).
    """
    import trimesh  # lazy: trimesh is heavy, and anatomy.io imports this module for its size limit

    try:
        try:
            labels = validate_labels(content["labels"], name=f"labels in {where}")
        except TypeError as error:  # float/bool labels: bad file content, reported as bad input
            raise ValueError(str(error)) from None
        check_voxel_count(labels.shape, f"{where}: its labels")
        affine = validate_affine(content["affine"], name=f"affine in {where}")
        landmarks = _landmarks(content, where)
        check_target_landmark(landmarks, labels.shape, affine, where)
        masks = _masks(content, labels.shape, where)
        metadata_text = content["metadata_json"]
        if metadata_text.ndim != 0 or metadata_text.dtype.kind != "U":
            raise ValueError(f"{where}: metadata_json must be one string")
        try:
            metadata = json.loads(str(metadata_text))
        except json.JSONDecodeError as error:
            raise ValueError(f"{where}: metadata_json is not valid JSON ({error})") from None
        if not isinstance(metadata, dict):
            raise ValueError(f"{where}: metadata_json must hold a JSON object")
        counts = np.bincount(labels.ravel(), minlength=len(STRUCTURES) + 1)
        present = {name for label, name in STRUCTURES.items() if counts[label]}
        if not any(name in present for name in OBSTACLES):
            raise ValueError(f"{where}: its labels hold no obstacle (ventricle 1 or vessel 2 voxels)")
        meshes: dict[str, Any] = {}
        rebuilt: list[str] = []
        for name in STRUCTURES.values():
            arrays = _mesh_arrays(content, name, where)
            if name not in present:
                if arrays is not None:
                    raise ValueError(f"{where}: it holds a {name} mesh but its labels have no {name} voxel")
                continue
            label = LABEL_IDS[name]
            reason = "the file has no mesh for it"
            if arrays is not None:
                mesh = trimesh.Trimesh(vertices=arrays[0], faces=arrays[1], process=False)
                reason = mesh_strays(mesh, labels, label, affine, int(counts[label]))
                if reason is None:
                    meshes[name] = mesh
                    continue
            log.warning("%s: rebuilding the %s mesh from the labels (%s)", where, name, reason)
            rebuilt.append(name)
    except KeyError as error:
        raise ValueError(f"scene file {where} lacks the array {error}") from None
    return CheckedScene(labels, affine, landmarks, masks, metadata, meshes, tuple(rebuilt))
