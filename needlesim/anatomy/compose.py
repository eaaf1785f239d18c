"""Composition of the scene label volume (paper, III-B2) and its landmarks and metadata."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from needlesim.labels import SAFE, TUMOR, VENTRICLE, VESSEL
from needlesim.tissue import tissue_masks


def compose_labels(ventricles: np.ndarray, vessels: np.ndarray, tumor: np.ndarray) -> np.ndarray:
    """One uint8 volume: 0 safe, 1 ventricle, 2 vessel, 3 tumor.

    Where structures overlap the obstacles win (vessel over ventricle over tumor), so a
    vessel running through a tumor stays an obstacle.
    """
    if not (ventricles.shape == vessels.shape == tumor.shape):
        raise ValueError(f"mask shapes differ: ventricles {ventricles.shape}, vessels {vessels.shape}, tumor {tumor.shape}")
    labels = np.full(ventricles.shape, SAFE, dtype=np.uint8)
    labels[tumor] = TUMOR
    labels[ventricles] = VENTRICLE
    labels[vessels] = VESSEL
    return labels


def voxel_to_world(affine: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """Voxel (3,) -> world mm (3,) through a (4, 4) affine."""
    return affine[:3, :3] @ np.asarray(ijk, dtype=np.float64) + affine[:3, 3]


@dataclass(frozen=True)
class LabelVolume:
    """A prepared subject before it becomes a :class:`needlesim.scene.Scene`.

    Attributes:
        labels: (256, 256, 256) uint8, RAS voxel order (+k superior), ids of ``needlesim.labels``.
        affine: (4, 4) voxel -> scanner RAS mm of the conformed T1 (the scene frame).
        brain: bool mask of the brain (same shape).
        landmarks: ``"brainstem_centroid"`` and ``"tumor_centroid"`` in scene-frame mm.
        metadata: JSON-able provenance: source files, parameters, placement record.
        tissue: uint8 tissue-class volume (same shape; ids of :data:`needlesim.tissue.TISSUE_CLASSES`,
            from the segmentation), kept in the scene as the ``"tissue_<class>"`` masks; None
            leaves them out (a scene without tissue classes, as before they were kept).
    """

    labels: np.ndarray
    affine: np.ndarray
    brain: np.ndarray
    landmarks: dict[str, tuple[float, float, float]]
    metadata: dict[str, Any] = field(default_factory=dict)
    tissue: np.ndarray | None = None

    def to_scene(self) -> Any:
        """Build the collision scene (meshes) with the core's ``Scene.from_labels``."""
        # lazy: loads FCL, trimesh, scipy; needed only when this runs
        from needlesim.scene import Scene

        return Scene.from_labels(
            self.labels,
            affine=self.affine,
            landmarks={k: np.asarray(v, dtype=np.float64) for k, v in self.landmarks.items()},
            masks={"brain": self.brain, **({} if self.tissue is None else tissue_masks(self.tissue))},
            metadata=self.metadata,
        )

    def save(self, path: str | Path) -> Path:
        """Write the prepared scene (``Scene.save``: ``.npz``, temp file then rename)."""
        return self.to_scene().save(path)
