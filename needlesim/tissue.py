"""Tissue classes and the curvature of a bevel-tip needle in each (the ``"labels"`` tissue model).

A prepared scene keeps the tissue class of every voxel, derived from the FastSurfer/FreeSurfer
segmentation (``needlesim.anatomy.prepare``), as one bool mask per class in ``scene.masks``
(``"tissue_<class>"``). With ``tissue_model="labels"`` the needle bends, on each step, at the
curvature of the tissue class at the tip (the step's start), read from a
:class:`TissueTable`; with ``"uniform"`` (the paper and the default) at the task's kappa.

Classes (:data:`TISSUE_CLASSES`) and the FreeSurferColorLUT ids they take:

========================  ==========================================================
class                     FreeSurfer ids
========================  ==========================================================
cortical_grey             3, 42 (cerebral cortex), 1000-2999 (cortical parcels)
cerebral_white            2, 41, 77, 78, 79, 251-255 (white matter, hypointensities, CC)
deep_grey                 10-13, 17, 18, 26, 28, 49-54, 58, 60 (thalamus, basal ganglia,
                          hippocampus, amygdala, accumbens, ventral DC)
brainstem_cerebellum      7, 8, 46, 47 (cerebellum), 16 (brain stem)
csf                       4, 5, 14, 15, 24, 31, 43, 44, 63, 72 (ventricles, CSF, plexus)
tumor                     the scene's tumor label (needlesim.labels.TUMOR), over any of the above
other                     every other voxel (unlabelled, outside the segmentation)
========================  ==========================================================

The default table (:data:`DEFAULT_TISSUE_TABLE`) and its sources are in docs/environment.md
("Tissue model"); every value must lie in (0, kappa_max], kappa_max = 1/R_min the needle's
largest curvature (the task's ``kappa``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from needlesim.labels import TUMOR

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = [
    "DEFAULT_TISSUE_TABLE",
    "FREESURFER_TISSUE_IDS",
    "TISSUE_CLASSES",
    "TISSUE_MASK_PREFIX",
    "TISSUE_MODELS",
    "MissingTissueError",
    "TissueTable",
    "has_tissue",
    "resolve_tissue_model",
    "tissue_classes",
    "tissue_masks",
    "tissue_volume",
    "tissue_curvature",
]

TISSUE_MODELS = ("uniform", "labels")
"""``"uniform"``: every step bends at the task's kappa (the paper); ``"labels"``: at the
curvature of the tissue class at the tip (:class:`TissueTable`)."""

TISSUE_CLASSES = ("other", "cortical_grey", "cerebral_white", "deep_grey", "brainstem_cerebellum", "csf", "tumor")
"""Class names; a class's id in :func:`tissue_classes` volumes is its index here."""

TISSUE_MASK_PREFIX = "tissue_"
"""Scene mask names of the classes: ``"tissue_" + class`` (every class but ``other``)."""

FREESURFER_TISSUE_IDS: dict[str, tuple[int, ...]] = {
    "cortical_grey": (3, 42),  # + 1000..2999, the cortical parcellation
    "cerebral_white": (2, 41, 77, 78, 79, 251, 252, 253, 254, 255),
    "deep_grey": (10, 11, 12, 13, 17, 18, 26, 28, 49, 50, 51, 52, 53, 54, 58, 60),
    "brainstem_cerebellum": (7, 8, 16, 46, 47),
    "csf": (4, 5, 14, 15, 24, 31, 43, 44, 63, 72),
}
"""FreeSurferColorLUT ids of each segmented class (tumor comes from the scene's labels)."""


class MissingTissueError(ValueError):
    """A scene without the tissue-class volume was asked for tissue curvatures."""


@dataclass(frozen=True)
class TissueTable:
    """Needle curvature (mm^-1) in each tissue class (every class required, no defaults)."""

    other: float
    cortical_grey: float
    cerebral_white: float
    deep_grey: float
    brainstem_cerebellum: float
    csf: float
    tumor: float

    def __post_init__(self) -> None:
        for name in TISSUE_CLASSES:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"tissue table: the curvature of {name} must be a finite number > 0 mm^-1, got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> "TissueTable":
        """A table from ``{class: curvature}``; raises ValueError naming a missing or unknown class."""
        missing = [name for name in TISSUE_CLASSES if name not in data]
        unknown = sorted(set(data) - set(TISSUE_CLASSES))
        if missing or unknown:
            raise ValueError(f"tissue table: missing classes {missing}, unknown classes {unknown}; "
                             f"it needs exactly {list(TISSUE_CLASSES)}")
        return cls(**{name: data[name] for name in TISSUE_CLASSES})

    def to_dict(self) -> dict[str, float]:
        """``{class: curvature}``."""
        return dataclasses.asdict(self)

    @property
    def values(self) -> np.ndarray:
        """(7,) curvatures in :data:`TISSUE_CLASSES` order, mm^-1."""
        return np.array([getattr(self, name) for name in TISSUE_CLASSES], dtype=np.float64)

    def check_limit(self, kappa_max: float) -> "TissueTable":
        """Self, after checking every curvature is at most ``kappa_max`` (1/R_min, mm^-1)."""
        for name in TISSUE_CLASSES:
            if getattr(self, name) > kappa_max * (1.0 + 1e-12):
                raise ValueError(
                    f"tissue table: the curvature of {name}, {getattr(self, name):g} mm^-1, exceeds the needle's "
                    f"largest curvature 1/R_min = {kappa_max:g} mm^-1 (the task's kappa)")
        return self


DEFAULT_TISSUE_TABLE = TissueTable(
    other=0.01,
    cortical_grey=0.0073,
    cerebral_white=0.01,
    deep_grey=0.0073,
    brainstem_cerebellum=0.0085,
    csf=0.002,
    tumor=0.0085,
)
"""The ``"labels"`` default (docs/environment.md, "Tissue model"): white matter bends at the
paper's 0.01 mm^-1 (R = 100 mm, its calibration); grey matter at 0.01 x 1.389/1.895 (the
grey/white stiffness ratio measured by indentation, Budday et al. 2015), the bevel force
scaling with the tissue's stiffness (Misra et al. IJRR 2010); deep grey as cortical grey,
brain stem / cerebellum and tumor between the two, CSF nearly straight (R = 500 mm): these
four are assumptions; ``other`` (outside the segmentation) as white matter."""


def resolve_tissue_model(spec: Any, kappa_max: float) -> TissueTable | None:
    """None for ``"uniform"``; the table for ``"labels"`` (the default table), a mapping
    ``{class: curvature}`` or a TissueTable, checked against ``kappa_max`` (mm^-1).

    Raises:
        ValueError: for an unknown model name, a table missing a class, or a curvature
            outside (0, kappa_max].
    """
    if isinstance(spec, str):
        if spec not in TISSUE_MODELS:
            raise ValueError(f"tissue_model must be one of {TISSUE_MODELS} or a table {{class: curvature}}, got {spec!r}")
        return None if spec == "uniform" else DEFAULT_TISSUE_TABLE.check_limit(kappa_max)
    if isinstance(spec, TissueTable):
        return spec.check_limit(kappa_max)
    if isinstance(spec, Mapping):
        return TissueTable.from_mapping(spec).check_limit(kappa_max)
    raise ValueError(f"tissue_model must be one of {TISSUE_MODELS} or a table {{class: curvature}}, got {spec!r}")


def tissue_classes(aseg: np.ndarray, labels: np.ndarray | None = None) -> np.ndarray:
    """uint8 class volume (ids = :data:`TISSUE_CLASSES` indices) of a conformed aseg; the
    scene ``labels``' tumor voxels, when given, become ``tumor``."""
    aseg = np.asarray(aseg)
    classes = np.zeros(aseg.shape, dtype=np.uint8)
    classes[(aseg >= 1000) & (aseg < 3000)] = TISSUE_CLASSES.index("cortical_grey")
    for name, ids in FREESURFER_TISSUE_IDS.items():
        classes[np.isin(aseg, ids)] = TISSUE_CLASSES.index(name)
    if labels is not None:
        classes[np.asarray(labels) == TUMOR] = TISSUE_CLASSES.index("tumor")
    return classes


def tissue_masks(classes: np.ndarray) -> dict[str, np.ndarray]:
    """Scene masks (``"tissue_<class>"`` -> bool volume) of a class volume (``other`` is implied)."""
    return {TISSUE_MASK_PREFIX + name: classes == index for index, name in enumerate(TISSUE_CLASSES) if index}


def has_tissue(scene: "Scene") -> bool:
    """Whether ``scene`` holds the tissue-class masks (scenes prepared before they were kept do not)."""
    return any(name.startswith(TISSUE_MASK_PREFIX) for name in scene.masks)


def tissue_volume(scene: "Scene") -> np.ndarray:
    """The scene's uint8 class volume (built once from its masks, cached on the scene).

    Raises:
        MissingTissueError: when the scene has no tissue masks (prepared before they were kept).
    """
    if not has_tissue(scene):
        source = scene.metadata.get("subject") or "this scene"
        raise MissingTissueError(
            f"{source} holds no tissue-class volume (scenes prepared before needlesim kept it): re-prepare it "
            "(needlesim prepare ...; the cohort: delete its cached scene) or use tissue_model='uniform'")

    def build() -> np.ndarray:
        volume = np.zeros(scene.shape, dtype=np.uint8)
        for index, name in enumerate(TISSUE_CLASSES):
            mask = scene.masks.get(TISSUE_MASK_PREFIX + name)
            if index and mask is not None:
                volume[mask] = index
        volume.setflags(write=False)
        return volume

    return scene.cached(("needlesim.tissue.volume",), build)


def tissue_curvature(scene: "Scene", table: TissueTable, points: np.ndarray) -> np.ndarray:
    """(N,) curvature (mm^-1) of the tissue class at each point (N, 3) mm (nearest voxel;
    outside the volume: ``other``)."""
    volume = tissue_volume(scene)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ijk = np.rint(scene.world_to_voxel(points)).astype(np.int64)
    shape = np.asarray(volume.shape)
    inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
    classes = np.zeros(points.shape[0], dtype=np.int64)
    i, j, k = ijk[inside].T
    classes[inside] = volume[i, j, k]
    return table.values[classes]
