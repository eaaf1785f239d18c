"""Prepare scenes from MRI files: one subject (explicit files) or a folder laid out as the
datasets ship (IXI + FastSurfer output + a BraTS 2020 training folder), with an index and
the paper's train/test split.
"""
from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from needlesim.anatomy.compose import LabelVolume, compose_labels, voxel_to_world
from needlesim.anatomy.io import AnatomyInputError, conform_intensities, conform_labels, world_extent
from needlesim.anatomy.segmentation import SegmentationConfig, extract_structures
from needlesim.anatomy.tumor import (
    TumorConfig, binarise_t1, conform_tumor, enhancing_mask, find_placement, place_tumor,
)
from needlesim.anatomy.vessels import VesselConfig, segment_vessels
from needlesim.atomic import atomic_write_text
from needlesim.labels import TUMOR
from needlesim.tissue import tissue_classes

log = logging.getLogger(__name__)

INDEX_FORMAT = "needlesim.prepared/1"
IXI_NAME = re.compile(r"^(IXI\d{3}-[A-Za-z]+-\d{4})-(T1|T2|PD|MRA|DTI)(?:-\d+)?\.(?:nii\.gz|nii|mgz)$")
"""IXI file names, e.g. ``IXI002-Guys-0828-T1.nii.gz``; group 1 is the subject key."""
FASTSURFER_FILES: tuple[str, ...] = ("aparc.DKTatlas+aseg.deep.mgz", "aseg.mgz", "aparc+aseg.mgz")
"""Segmentations looked for in ``<fastsurfer_dir>/<subject>/mri/``, in this order."""
BRATS_SEG_GLOB = "*_seg.nii*"


@dataclass(frozen=True)
class PrepareConfig:
    """All parameters of the pipeline (paper defaults in each part).

    Attributes:
        segmentation: FreeSurfer ids of ventricles / brain-stem.
        vessels: MRA threshold (0.67) and alignment.
        tumor: placement rule (90 % overlap) and tries.
        placement_mask: ``"t1"`` (paper, step 4: T1 > 0) or ``"aseg"`` (segmented brain, for
            T1s whose background is not exactly 0).
    """

    segmentation: SegmentationConfig = SegmentationConfig()
    vessels: VesselConfig = VesselConfig()
    tumor: TumorConfig = TumorConfig()
    placement_mask: str = "t1"

    def __post_init__(self) -> None:
        if self.placement_mask not in ("t1", "aseg"):
            raise ValueError(f"placement_mask must be 't1' or 'aseg', got {self.placement_mask!r}")


@dataclass(frozen=True)
class SubjectFiles:
    """One subject's inputs: T1, FastSurfer segmentation, MRA (paths)."""

    subject: str
    t1: Path
    aseg: Path
    mra: Path


def subject_key(path: str | Path) -> str | None:
    """The IXI subject key of a file name (``IXI002-Guys-0828``), or None if not IXI-named."""
    match = IXI_NAME.match(Path(path).name)
    return match.group(1) if match else None


def check_same_subject(files: SubjectFiles) -> None:
    """Raise if IXI-named T1 and MRA files belong to different subjects."""
    keys = {str(p): subject_key(p) for p in (files.t1, files.mra)}
    named = {k for k in keys.values() if k is not None}
    if len(named) > 1:
        raise AnatomyInputError(f"mismatched subjects: T1 {files.t1} and MRA {files.mra} are different IXI subjects ({sorted(named)})")


def pick_tumor_index(rng: np.random.Generator, n_tumors: int) -> int:
    """The random choice of a BraTS label volume (the first draw of a subject's generator)."""
    if n_tumors < 1:
        raise AnatomyInputError("no BraTS tumor segmentation given (need at least one *_seg.nii.gz)")
    return int(rng.integers(n_tumors))


def prepare_subject(
    files: SubjectFiles,
    tumor_files: Sequence[str | Path],
    seed: int | Sequence[int] = 0,
    config: PrepareConfig = PrepareConfig(),
) -> LabelVolume:
    """Run the whole pipeline (III-A1 to III-A3, then composition) for one subject.

    ``seed`` seeds the subject's generator (tumor choice, then placements).
    """
    began = time.perf_counter()
    check_same_subject(files)
    rng = np.random.default_rng(seed)
    tumor_path = Path(tumor_files[pick_tumor_index(rng, len(tumor_files))])
    t1, t1_affine, _ = conform_intensities(files.t1, what="T1")
    aseg, _ = conform_labels(files.aseg, target_affine=t1_affine, what="segmentation")
    seg = extract_structures(aseg, files.aseg, config.segmentation)
    log.debug("%s: T1 %s conformed to %s; %d ventricle and %d brain voxels, brain-stem centroid voxel %s (%.1f s)",
              files.subject, files.t1.name, t1.shape, int(seg.ventricles.sum()), int(seg.brain.sum()),
              np.round(seg.brainstem_centroid_voxel, 1).tolist(), time.perf_counter() - began)
    vessels, vessel_info = segment_vessels(files.mra, t1_affine, config.vessels, t1_extent=world_extent(files.t1, "T1"))
    log.debug("%s: %d vessel voxels from %s above %.1f (%s alignment; %.1f s)", files.subject,
              vessel_info["vessel_voxels"], files.mra.name, vessel_info["threshold_value"], vessel_info["alignment"],
              time.perf_counter() - began)
    tumor_labels = conform_tumor(tumor_path)
    template = enhancing_mask(tumor_labels, tumor_path, config.tumor)
    binary = binarise_t1(t1) if config.placement_mask == "t1" else seg.brain
    placement = find_placement(template, binary, seg.brainstem_centroid_voxel, rng, config.tumor, files.subject,
                               brain=seg.brain if config.tumor.inside_brain else None)
    tumor = place_tumor(template, placement, t1.shape)
    labels = compose_labels(seg.ventricles, vessels, tumor)
    log.debug("%s: tumor %s placed at corner voxel %s after %d tries (%d rejected outside the brain), %d solid "
              "voxels; composed in %.1f s", files.subject, tumor_path.name, [int(v) for v in placement.offset],
              placement.tries, placement.rejected_outside_brain, int(tumor.sum()), time.perf_counter() - began)
    landmarks = {
        "brainstem_centroid": tuple(float(v) for v in voxel_to_world(t1_affine, seg.brainstem_centroid_voxel)),
        "tumor_centroid": tuple(float(v) for v in voxel_to_world(t1_affine, np.argwhere(tumor).mean(axis=0))),
    }
    metadata: dict[str, Any] = {
        "subject": files.subject,
        "sources": {"t1": files.t1.name, "aseg": files.aseg.name, "mra": files.mra.name, "tumor": tumor_path.name},
        "seed": list(np.atleast_1d(seed).tolist()),
        "parameters": asdict(config),
        "vessels": vessel_info,
        "tumor": {
            "corner_voxel": [int(v) for v in placement.offset],
            "overlap_voxels": placement.overlap,
            "enhancing_voxels": placement.enhancing_voxels,
            "solid_voxels": int(tumor.sum()),
            "voxels_under_obstacles": int(np.count_nonzero(tumor & (labels != TUMOR))),
            "tries": placement.tries,
            "rejected_outside_brain": placement.rejected_outside_brain,
            "voxels_outside_brain": int(np.count_nonzero(tumor & ~seg.brain)),
        },
        "brainstem_centroid_voxel": [float(v) for v in seg.brainstem_centroid_voxel],
        "label_counts": {str(k): int(v) for k, v in enumerate(np.bincount(labels.ravel(), minlength=4))},
    }
    return LabelVolume(labels, t1_affine, seg.brain, landmarks, metadata, tissue_classes(aseg, labels))


def find_segmentation(fastsurfer_dir: Path, subject: str, t1: Path) -> Path | None:
    """FastSurfer's segmentation for a subject (``<dir>/<sid>/mri/<file>``, sid = key or T1 stem)."""
    stem = t1.name.split(".")[0]
    for sid in (subject, stem):
        for name in FASTSURFER_FILES:
            candidate = fastsurfer_dir / sid / "mri" / name
            if candidate.is_file():
                return candidate
    return None


def discover_ixi(ixi_dir: str | Path, fastsurfer_dir: str | Path | None = None) -> list[SubjectFiles]:
    """IXI subjects in a folder: ``*-T1.nii.gz`` beside ``*-MRA.nii.gz``, FastSurfer output in
    ``fastsurfer_dir/<subject>/mri/`` (default: the IXI folder itself). Sorted by key.

    Raises:
        AnatomyInputError: no subjects, or subjects lacking their MRA or segmentation.
    """
    ixi_dir = Path(ixi_dir)
    if not ixi_dir.is_dir():
        raise AnatomyInputError(f"IXI folder {ixi_dir} does not exist")
    fs_dir = Path(fastsurfer_dir) if fastsurfer_dir is not None else ixi_dir
    by_key: dict[str, dict[str, Path]] = {}
    for path in sorted(ixi_dir.iterdir()):
        match = IXI_NAME.match(path.name)
        if match and match.group(2) in ("T1", "MRA"):
            by_key.setdefault(match.group(1), {})[match.group(2)] = path
    subjects, problems = [], []
    for key, found in sorted(by_key.items()):
        if "T1" not in found or "MRA" not in found:
            problems.append(f"{key}: missing {'MRA' if 'T1' in found else 'T1'}")
            continue
        aseg = find_segmentation(fs_dir, key, found["T1"])
        if aseg is None:
            problems.append(f"{key}: no FastSurfer segmentation under {fs_dir / key / 'mri'} ({' / '.join(FASTSURFER_FILES)})")
            continue
        subjects.append(SubjectFiles(key, found["T1"], aseg, found["MRA"]))
    if problems:
        raise AnatomyInputError(f"incomplete subjects in {ixi_dir}:\n  " + "\n  ".join(problems))
    if not subjects:
        raise AnatomyInputError(f"no IXI subjects (IXI###-Site-####-T1.nii.gz with -MRA.nii.gz) in {ixi_dir}")
    return subjects


def discover_brats(brats_dir: str | Path) -> list[Path]:
    """BraTS 2020 segmentations (``*_seg.nii.gz``) anywhere under a folder, sorted."""
    brats_dir = Path(brats_dir)
    if not brats_dir.is_dir():
        raise AnatomyInputError(f"BraTS folder {brats_dir} does not exist")
    files = sorted(p for p in brats_dir.rglob(BRATS_SEG_GLOB) if p.is_file())
    if not files:
        raise AnatomyInputError(f"no BraTS segmentation ({BRATS_SEG_GLOB}) under {brats_dir}")
    return files


def split_subjects(subjects: Sequence[str], n_train: int = 20, seed: int = 0) -> dict[str, str]:
    """A seeded split: ``n_train`` subjects "train", the rest "test" (paper: 20 / 68 of 88)."""
    if not 0 <= n_train <= len(subjects):
        raise AnatomyInputError(f"n_train={n_train} but only {len(subjects)} subjects")
    order = np.random.default_rng(seed).permutation(len(subjects))
    train = {subjects[i] for i in order[:n_train]}
    return {s: ("train" if s in train else "test") for s in subjects}


def write_json_atomic(path: Path, content: Any) -> Path:
    """Write JSON to a temporary file beside ``path``, then rename."""
    return atomic_write_text(path, json.dumps(content, indent=1))


@dataclass(frozen=True)
class IndexEntry:
    """One prepared subject in ``index.json``."""

    subject: str
    scene: str
    split: str
    sources: dict[str, str] = field(default_factory=dict)


def prepare_batch(
    subjects: Sequence[SubjectFiles],
    tumor_files: Sequence[Path],
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_train: int = 20,
    config: PrepareConfig = PrepareConfig(),
    progress: bool = True,
) -> Path:
    """Prepare every subject into ``out_dir/<subject>.npz`` and write ``out_dir/index.json``.

    Subject ``i`` (sorted order) uses the seed ``(seed, i)``; scenes already present are
    reused (the index records what was asked). Returns the index path.
    """
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    out_dir = Path(out_dir)
    names = [s.subject for s in subjects]
    if len(set(names)) != len(names):
        raise AnatomyInputError(f"duplicate subject names: {sorted(n for n in names if names.count(n) > 1)}")
    split = split_subjects(names, n_train, seed)
    entries = []
    for i, files in enumerate(tqdm(subjects, desc="prepare", unit="subject", disable=not progress)):
        scene_path = out_dir / f"{files.subject}.npz"
        if not scene_path.is_file():
            prepare_subject(files, tumor_files, (seed, i), config).save(scene_path)
        entries.append(asdict(IndexEntry(files.subject, scene_path.name, split[files.subject],
                                         {"t1": str(files.t1), "aseg": str(files.aseg), "mra": str(files.mra)})))
    index = {
        "format": INDEX_FORMAT,
        "seed": seed,
        "n_train": n_train,
        "tumor_files": [str(p) for p in tumor_files],
        "parameters": asdict(config),
        "subjects": entries,
    }
    return write_json_atomic(out_dir / "index.json", index)


def read_index(path: str | Path) -> dict[str, Any]:
    """Read an ``index.json`` written by :func:`prepare_batch`."""
    path = Path(path)
    if not path.is_file():
        raise AnatomyInputError(f"index file {path} does not exist")
    content = json.loads(path.read_text())
    if content.get("format") != INDEX_FORMAT:
        raise AnatomyInputError(f"index file {path} is not a {INDEX_FORMAT} index")
    return content
