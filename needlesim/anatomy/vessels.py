"""Blood vessels from a TOF-MRA volume by thresholding (paper, III-A2).

Default (``alignment="world"``): resample the MRA into the T1's conformed grid through both
scanner affines, scale intensities to 0-255, label voxels above ``threshold_fraction`` of the
maximum. ``alignment="origin"`` is the paper's correction instead: conform the MRA to 256^3
at 1 mm on its own centred grid, then replace the translation of its affine with the T1's so
both origins coincide. The two differ by the difference of the two fields of view's centres;
when that exceeds :data:`ALIGNMENT_WARN_MM` the distance is logged (a warning), so a user with
real data sees how far the paper's correction moves the vessels.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import logging

from needlesim.anatomy.io import AnatomyInputError, conform_intensities, format_extent, world_extent
from needlesim.anatomy.io import conformed_affine, load_image

ALIGNMENTS = ("world", "origin")
ALIGNMENT_WARN_MM = 2.0
"""Above this difference between the two alignments, ``alignment="origin"`` warns how far the vessels move."""
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VesselConfig:
    """Vessel segmentation parameters.

    Attributes:
        threshold_fraction: voxels brighter than this fraction of the conformed MRA's maximum
            are vessels (paper: 0.67).
        alignment: ``"world"`` (default): resample the MRA into the T1's conformed grid
            through both scanner affines (T1 and MRA of one session share a scanner frame);
            ``"origin"`` (the paper's correction): conform the MRA on its own grid, then set
            its affine's translation to the T1's.
    """

    threshold_fraction: float = 0.67
    alignment: str = "world"

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold_fraction < 1.0:
            raise ValueError(f"threshold_fraction must lie in (0, 1), got {self.threshold_fraction}")
        if self.alignment not in ALIGNMENTS:
            raise ValueError(f"alignment must be one of {ALIGNMENTS}, got {self.alignment!r}")


def affine_correction(mra_affine: np.ndarray, t1_affine: np.ndarray) -> np.ndarray:
    """The paper's affine correction: the MRA affine with the T1 affine's translation."""
    corrected = np.array(mra_affine, dtype=np.float64, copy=True)
    corrected[:3, 3] = t1_affine[:3, 3]
    return corrected


def threshold_vessels(mra: np.ndarray, threshold_fraction: float = 0.67, what: str = "MRA") -> np.ndarray:
    """Bool mask of voxels strictly above ``threshold_fraction`` x the volume's maximum."""
    peak = float(mra.max())
    if peak <= 0.0:
        raise AnatomyInputError(f"{what}: the maximum intensity is {peak}; no vessels can be thresholded")
    return mra > threshold_fraction * peak


def conform_mra(path: str | Path, t1_affine: np.ndarray, config: VesselConfig = VesselConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Conform an MRA onto the T1's conformed grid.

    Returns (uint8 0-255 volume, the MRA's own conformed affine, the affine the volume has on
    the T1 grid). With ``alignment="origin"`` the last is the paper's corrected affine: both
    grids are 1 mm RAS, so it equals the T1's and MRA voxel (i, j, k) is T1 voxel (i, j, k).
    """
    if config.alignment == "world":
        mra, affine, _ = conform_intensities(path, target_affine=t1_affine, what="MRA")
        return mra, affine, affine
    mra, own_affine, _ = conform_intensities(path, what="MRA")
    return mra, own_affine, affine_correction(own_affine, t1_affine)


def check_overlap(mra_path: str | Path, t1_extent: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The MRA's world extent; raises when it does not overlap the T1's (both in the message)."""
    mra_extent = world_extent(mra_path, "MRA")
    if np.any(mra_extent[1] <= t1_extent[0]) or np.any(mra_extent[0] >= t1_extent[1]):
        raise AnatomyInputError(
            f"MRA file {mra_path} does not overlap the T1 in the scanner frame: MRA covers {format_extent(mra_extent)}, "
            f"T1 covers {format_extent(t1_extent)}; are they of the same subject and session?")
    return mra_extent


def alignment_shift(mra_path: str | Path, t1_affine: np.ndarray) -> np.ndarray:
    """(3,) mm: how far the paper's origin correction moves MRA voxels relative to the
    world alignment (T1 conformed origin minus the MRA's own conformed origin)."""

    img = load_image(mra_path, "MRA")
    own = conformed_affine(np.asarray(img.affine, dtype=np.float64), img.shape[:3])
    return np.asarray(t1_affine[:3, 3] - own[:3, 3], dtype=np.float64)


def segment_vessels(path: str | Path, t1_affine: np.ndarray, config: VesselConfig = VesselConfig(),
                    t1_extent: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, object]]:
    """Vessel mask (bool, on the T1's conformed grid) and a record of what was done.

    ``t1_extent`` (the T1 file's world box, :func:`needlesim.anatomy.io.world_extent`)
    enables the overlap check: an MRA that covers none of the T1 is refused.
    """
    if t1_extent is not None:
        check_overlap(path, t1_extent)
    shift = alignment_shift(path, t1_affine)
    moved = float(np.linalg.norm(shift))
    if moved > ALIGNMENT_WARN_MM and config.alignment == "origin":
        # The paper's correction moves the vessels off the scanner frame by this much: worth a warning.
        log.warning("MRA %s: the 'origin' (paper) and 'world' alignments differ by %.1f mm (shift %s mm); "
                    "using 'origin' moves the vessels that far from where the scanner put them ('world')",
                    Path(path).name, moved, np.round(shift, 1).tolist())
    else:
        # 'world' keeps the scanner frame: a slab MRA (IXI's TOF, the phantoms') always has another
        # field-of-view origin than the T1, so the difference is expected and only recorded.
        log.debug("MRA %s: alignment 'world'; the 'origin' (paper) alignment would shift the vessels by %s mm "
                  "(%.1f mm)", Path(path).name, np.round(shift, 1).tolist(), moved)
    mra, own_affine, corrected = conform_mra(path, t1_affine, config)
    mask = threshold_vessels(mra, config.threshold_fraction, what=f"MRA file {path}")
    info = {
        "threshold_fraction": config.threshold_fraction,
        "threshold_value": float(config.threshold_fraction * float(mra.max())),
        "alignment": config.alignment,
        "origin_shift_mm": [float(v) for v in shift],
        "alignment_difference_mm": moved,
        "vessel_voxels": int(mask.sum()),
    }
    return mask, info
