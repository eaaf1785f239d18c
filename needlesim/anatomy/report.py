"""Cohort realism report: what a set of prepared scenes looks like, measured.

For each scene (``Scene.load``-able ``.npz``) :func:`scene_figures` measures

* vessel volume (ml) in the bottom / middle / top third of the brain's height (the
  ``"brain"`` mask's z extent) and the fraction of vessel voxels outside the brain mask. The
  scene's ``"brain"`` mask is every non-zero label of the segmentation (the aseg's voxels);
  beside it the report gives the fraction outside a FastSurfer-style brain mask built from it
  (``needlesim.anatomy.segmentation.fastsurfer_brain_mask``: FastSurfer's ``mask.mgz`` recipe,
  dilate 5 / erode 4 / largest component), which is what FastSurfer users call the brain mask;
* the clearance (mm, signed, to every obstacle; ``needlesim.distance`` grid method) of
  start points drawn from the paper's start region (``needlesim.entry.region.StartRegion``);
* the solid tumor volume (ml) and equivalent diameter (mm), and the fraction of its voxels
  inside the brain mask;
* the fraction of the start region's surface columns that pass the necessary reachability
  test for the target (``needlesim.reachability.reachable_mask``, insertion direction -z,
  kappa 0.01 mm^-1, target radius 5 mm, 150 mm insertion: the paper's task).

:func:`cohort_report` aggregates them and :func:`format_report` prints a text table.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from needlesim.anatomy.segmentation import fastsurfer_brain_mask
from needlesim.labels import TUMOR, VESSEL
from needlesim.task import PAPER_TASK
from needlesim.reachability import reachable_mask

INSERTION_DIRECTION = (0.0, 0.0, -1.0)
"""Start orientation of the paper's task (the needle points inferior)."""

BRATS_TUMOR_CORE_REFERENCE = {
    "median_ml": 30.0, "q25_ml": 16.0, "q75_ml": 55.0,
    "source": "the generator's target for BraTS 2020 tumor cores (labels 1 + 4): approximate figures, "
              "not a verified published table (none was found by search; see docs/data.md)",
}
"""Reference tumor-core volume distribution printed beside the cohort's (see docs/data.md)."""


@dataclass(frozen=True)
class ReportConfig:
    """What the report measures.

    Attributes:
        starts_per_scene: start points drawn per scene for the clearance distribution.
        seed: seed of those draws.
        kappa, target_radius, max_insertion: the task of the reachability test (mm^-1, mm, mm).
    """

    starts_per_scene: int = 200
    seed: int = 0
    kappa: float = PAPER_TASK.kappa
    target_radius: float = PAPER_TASK.target_radius
    max_insertion: float = PAPER_TASK.max_insertion

    def __post_init__(self) -> None:
        if self.starts_per_scene < 1:
            raise ValueError(f"starts_per_scene must be >= 1, got {self.starts_per_scene}")


@dataclass(frozen=True)
class SceneFigures:
    """One scene's measurements (volumes in ml, lengths in mm, fractions in [0, 1])."""

    scene: str
    brain_ml: float
    vessel_ml: float
    vessel_thirds_ml: tuple[float, float, float]
    vessel_outside_brain: float
    vessel_outside_brain_above_stem: float
    vessel_outside_fastsurfer_mask: float
    start_clearance_mm: tuple[float, ...]
    tumor_ml: float
    tumor_diameter_mm: float
    tumor_inside_brain: float
    reachable_fraction: float

    @property
    def vessel_top_fraction(self) -> float:
        """Share of the vessel volume in the top third of the brain."""
        return self.vessel_thirds_ml[2] / self.vessel_ml if self.vessel_ml > 0 else 0.0

    @property
    def vessel_bottom_fraction(self) -> float:
        """Share of the vessel volume in the bottom third of the brain."""
        return self.vessel_thirds_ml[0] / self.vessel_ml if self.vessel_ml > 0 else 0.0


def vessel_thirds(scene, voxel_ml: float) -> tuple[tuple[float, float, float], float, float]:
    """(vessel ml in the bottom/middle/top third of the brain's z extent, fraction of vessel
    voxels outside the brain, fraction that are outside the brain and above the brain-stem
    centroid, where tumors and paths are).

    Vessel voxels below/above the brain's extent count in the bottom/top third.
    """
    brain = scene.masks["brain"]
    vessel = scene.labels == VESSEL
    z_brain = scene.voxel_to_world(np.argwhere(brain))[:, 2]
    lo, hi = float(z_brain.min()), float(z_brain.max())
    idx = np.argwhere(vessel)
    if len(idx) == 0:
        return (0.0, 0.0, 0.0), 0.0, 0.0
    z = scene.voxel_to_world(idx)[:, 2]
    third = np.clip(((z - lo) / max(hi - lo, 1e-9) * 3.0).astype(int), 0, 2)
    counts = np.bincount(third, minlength=3) * voxel_ml
    out = ~brain[tuple(idx.T)]
    stem = scene.landmarks.get("brainstem_centroid")
    stem_z = float(stem[2]) if stem is not None else -np.inf
    above = float(np.count_nonzero(out & (z > stem_z))) / len(idx)
    return (float(counts[0]), float(counts[1]), float(counts[2])), float(out.mean()), above


def vessel_outside_fraction(scene, mask: np.ndarray) -> float:
    """Fraction of the scene's vessel voxels outside ``mask`` ((X, Y, Z) bool on the scene grid); 0 without vessels."""
    vessel = scene.labels == VESSEL
    n = int(np.count_nonzero(vessel))
    return float(np.count_nonzero(vessel & ~mask)) / n if n else 0.0


def scene_figures(path: str | Path, config: ReportConfig = ReportConfig()) -> SceneFigures:
    """Measure one prepared scene (see the module docstring)."""
    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim import distance
    from needlesim.entry.region import StartRegion
    from needlesim.scene import Scene

    scene = Scene.load(path)
    if "brain" not in scene.masks:
        raise ValueError(f"scene {path} has no 'brain' mask; the cohort report needs prepared scenes")
    voxel_ml = float(np.prod(scene.voxel_size)) / 1000.0
    brain = scene.masks["brain"]
    thirds, outside, outside_above = vessel_thirds(scene, voxel_ml)
    outside_fastsurfer = vessel_outside_fraction(scene, fastsurfer_brain_mask(brain))
    region = StartRegion.from_scene(scene, "either")
    starts = region.sample(np.random.default_rng((config.seed, 1)), config.starts_per_scene)
    clear = distance.clearance(scene, starts, method="grid").distance
    tumor = scene.labels == TUMOR
    solid = int(scene.metadata.get("tumor", {}).get("solid_voxels", int(tumor.sum())))
    tumor_ml = solid * voxel_ml
    inside = float(np.count_nonzero(tumor & brain)) / max(int(tumor.sum()), 1)
    columns = region._grid_points()
    heights = region._column_heights(columns)
    ok = np.isfinite(heights)
    points = np.column_stack([columns[ok], heights[ok]])
    target = np.asarray(scene.landmarks.get("target", scene.landmarks.get("tumor_centroid")), float)
    reach = reachable_mask(points, INSERTION_DIRECTION, target, config.kappa, config.target_radius, config.max_insertion)
    return SceneFigures(
        scene=Path(path).stem,
        brain_ml=float(brain.sum()) * voxel_ml,
        vessel_ml=float(sum(thirds)),
        vessel_thirds_ml=thirds,
        vessel_outside_brain=outside,
        vessel_outside_brain_above_stem=outside_above,
        vessel_outside_fastsurfer_mask=outside_fastsurfer,
        start_clearance_mm=tuple(float(v) for v in clear),
        tumor_ml=tumor_ml,
        tumor_diameter_mm=float((6.0 * tumor_ml * 1000.0 / np.pi) ** (1.0 / 3.0)),
        tumor_inside_brain=inside,
        reachable_fraction=float(reach.mean()) if len(reach) else 0.0,
    )


def _quantiles(values: Sequence[float]) -> str:
    v = np.asarray(values, float)
    if v.size == 0:
        return "n/a"
    q = np.percentile(v, [0, 10, 25, 50, 75, 90, 100])
    return "min {:.2f} | p10 {:.2f} | p25 {:.2f} | median {:.2f} | p75 {:.2f} | p90 {:.2f} | max {:.2f}".format(*q)


def cohort_report(paths: Iterable[str | Path], config: ReportConfig = ReportConfig(), progress: bool = True) -> list[SceneFigures]:
    """Measure every scene of ``paths`` (a tqdm bar unless ``progress=False``)."""
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    paths = list(paths)
    if not paths:
        raise ValueError("cohort report: no scenes given")
    return [scene_figures(p, config) for p in tqdm(paths, desc="cohort report", unit="scene", disable=not progress)]


def summary(figures: Sequence[SceneFigures]) -> dict[str, float]:
    """Cohort-level numbers (the targets of issue #12 among them)."""
    total = sum(f.vessel_ml for f in figures)
    thirds = np.sum([f.vessel_thirds_ml for f in figures], axis=0)
    clear = np.concatenate([f.start_clearance_mm for f in figures])
    tumor = np.array([f.tumor_ml for f in figures])
    return {
        "scenes": len(figures),
        "brain_ml_median": float(np.median([f.brain_ml for f in figures])),
        "vessel_ml_median": float(np.median([f.vessel_ml for f in figures])),
        "vessel_bottom_third": float(thirds[0] / total) if total else 0.0,
        "vessel_middle_third": float(thirds[1] / total) if total else 0.0,
        "vessel_top_third": float(thirds[2] / total) if total else 0.0,
        "vessel_outside_brain": float(np.sum([f.vessel_outside_brain * f.vessel_ml for f in figures]) / total) if total else 0.0,
        "vessel_outside_brain_above_stem": float(np.sum([f.vessel_outside_brain_above_stem * f.vessel_ml for f in figures]) / total)
        if total else 0.0,
        "vessel_outside_fastsurfer_mask": float(np.sum([f.vessel_outside_fastsurfer_mask * f.vessel_ml for f in figures]) / total)
        if total else 0.0,
        "start_clearance_median_mm": float(np.median(clear)),
        "start_clearance_p10_mm": float(np.percentile(clear, 10)),
        "start_clearance_p90_mm": float(np.percentile(clear, 90)),
        "tumor_ml_median": float(np.median(tumor)),
        "tumor_ml_q25": float(np.percentile(tumor, 25)),
        "tumor_ml_q75": float(np.percentile(tumor, 75)),
        "tumor_diameter_median_mm": float(np.median([f.tumor_diameter_mm for f in figures])),
        "tumors_fully_inside_brain": int(sum(f.tumor_inside_brain >= 1.0 for f in figures)),
        "tumor_inside_brain_min": float(min(f.tumor_inside_brain for f in figures)),
        "reachable_fraction_median": float(np.median([f.reachable_fraction for f in figures])),
    }


def format_report(figures: Sequence[SceneFigures]) -> str:
    """A plain-text report: per-scene rows, then the cohort's distributions and targets."""
    header = (f"{'scene':<20} {'brain ml':>8} {'vessel ml':>9} {'bot/mid/top %':>15} {'out %':>6} {'out FS %':>8} "
              f"{'clear med':>9} {'tumor ml':>8} {'diam':>5} {'in brain':>8} {'reach':>6}")
    lines = [header, "-" * len(header)]
    for f in figures:
        shares = [100.0 * t / f.vessel_ml if f.vessel_ml else 0.0 for t in f.vessel_thirds_ml]
        lines.append(f"{f.scene:<20} {f.brain_ml:8.0f} {f.vessel_ml:9.2f} {shares[0]:4.0f}/{shares[1]:4.0f}/{shares[2]:4.0f} "
                     f"{100 * f.vessel_outside_brain:6.1f} {100 * f.vessel_outside_fastsurfer_mask:8.1f} {np.median(f.start_clearance_mm):9.2f} {f.tumor_ml:8.1f} "
                     f"{f.tumor_diameter_mm:5.1f} {100 * f.tumor_inside_brain:7.1f}% {100 * f.reachable_fraction:5.1f}%")
    s = summary(figures)
    ref = BRATS_TUMOR_CORE_REFERENCE
    clear = np.concatenate([f.start_clearance_mm for f in figures])
    lines += [
        "",
        f"scenes: {s['scenes']}; brain volume median {s['brain_ml_median']:.0f} ml",
        f"vessel volume by thirds of brain height: bottom {100 * s['vessel_bottom_third']:.1f} % | "
        f"middle {100 * s['vessel_middle_third']:.1f} % | top {100 * s['vessel_top_third']:.1f} % (target: top <= 15 %)",
        f"vessel voxels outside the brain mask (aseg > 0, column 'out %'): {100 * s['vessel_outside_brain']:.1f} % (target: <= 5 %); "
        f"vessel volume per scene median {s['vessel_ml_median']:.2f} ml",
        f"vessel voxels outside the brain mask and above the brain-stem centroid: {100 * s['vessel_outside_brain_above_stem']:.1f} %",
        f"vessel voxels outside a FastSurfer-style brain mask (mask.mgz recipe: aseg > 0, dilate 5, erode 4, "
        f"largest component; column 'out FS %'): {100 * s['vessel_outside_fastsurfer_mask']:.1f} %",
        f"start-point clearance to obstacles (mm, {len(clear)} starts): {_quantiles(clear)}",
        f"solid tumor volume (ml): {_quantiles([f.tumor_ml for f in figures])}",
        f"  BraTS 2020 tumor-core reference (approximate, see docs/data.md): median {ref['median_ml']:.0f} ml, "
        f"IQR {ref['q25_ml']:.0f}-{ref['q75_ml']:.0f} ml",
        f"tumor equivalent diameter (mm): {_quantiles([f.tumor_diameter_mm for f in figures])}",
        f"tumor inside the brain mask: {s['tumors_fully_inside_brain']} of {s['scenes']} entirely; "
        f"lowest fraction {100 * s['tumor_inside_brain_min']:.1f} %",
        f"fraction of the start region that can reach the target: {_quantiles([100 * f.reachable_fraction for f in figures])} (%)",
    ]
    return "\n".join(lines)


def figures_to_json(figures: Sequence[SceneFigures]) -> dict:
    """JSON-able per-scene figures and the summary (start clearances as quantiles only)."""
    rows = []
    for f in figures:
        row = asdict(f)
        row["start_clearance_mm"] = [float(q) for q in np.percentile(f.start_clearance_mm, [10, 50, 90])]
        rows.append(row)
    return {"summary": summary(figures), "scenes": rows}
