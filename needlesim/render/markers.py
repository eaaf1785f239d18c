"""Per-frame geoms added to a ``mujoco.MjvScene``: the needle's capsule chain, tip and spheres.

These are drawn on top of the static model each frame (after ``update_scene``), so a
growing needle costs no recompilation.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .gl import import_mujoco

__all__ = ["add_arrow", "add_capsule_chain", "add_sphere", "as_path"]


def as_path(points: Any, name: str = "path_points") -> np.ndarray:
    """``points`` as a finite float64 (M, 3) array; raises ValueError naming ``name`` otherwise."""
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (M, 3) in mm, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def _next_geom(scene: Any, what: str) -> Any:
    if scene.ngeom >= scene.maxgeom:
        raise ValueError(
            f"the frame holds at most {scene.maxgeom} geoms and {what} does not fit: "
            "pass fewer path points (e.g. a smaller points_per_step)"
        )
    geom = scene.geoms[scene.ngeom]
    scene.ngeom += 1
    return geom


def add_capsule_chain(scene: Any, points: np.ndarray, radius: float, rgba: Sequence[float]) -> int:
    """Append one capsule per segment of the polyline ``points`` (M, 3) mm; return how many.

    Consecutive capsules share their end spheres, so the chain reads as one smooth tube.
    Zero-length segments are skipped.
    """
    mujoco = import_mujoco()
    points = as_path(points)
    color = np.asarray(rgba, dtype=np.float32)
    zeros3, eye9 = np.zeros(3), np.eye(3).ravel()
    added = 0
    for start, end in zip(points[:-1], points[1:]):
        if np.array_equal(start, end):
            continue
        geom = _next_geom(scene, "the needle path")
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, zeros3, zeros3, eye9, color)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, float(radius), start, end)
        added += 1
    return added


def add_sphere(scene: Any, center: Sequence[float], radius: float, rgba: Sequence[float]) -> None:
    """Append a sphere of ``radius`` mm at ``center`` (3,) mm."""
    mujoco = import_mujoco()
    geom = _next_geom(scene, "a marker sphere")
    mujoco.mjv_initGeom(
        geom,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        np.array([float(radius), 0.0, 0.0]),
        np.asarray(center, dtype=np.float64),
        np.eye(3).ravel(),
        np.asarray(rgba, dtype=np.float32),
    )


def add_arrow(scene: Any, start: Sequence[float], end: Sequence[float], width: float, rgba: Sequence[float]) -> None:
    """Append an arrow of shaft radius ``width`` mm from ``start`` to ``end`` (3,) mm."""
    mujoco = import_mujoco()
    geom = _next_geom(scene, "a marker arrow")
    mujoco.mjv_initGeom(
        geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, dtype=np.float32)
    )
    mujoco.mjv_connector(
        geom, mujoco.mjtGeom.mjGEOM_ARROW, float(width), np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    )
