"""The entry-quality map: the start region seen from above, the picture a surgeon looks at first.

:func:`entry_map` judges a regular grid of entry columns over the region with the
solvability oracle (for the planner's needle), runs the planner's entry search
(:func:`needlesim.entry.search.search_entries`) and :func:`draw_entry_map` draws, over the
brain-surface height map in the scene's x-y plane (RAS: x left-right, y posterior-anterior):

- grey dots: entries the oracle proves cannot reach the target; light blue dots: entries it
  leaves open;
- the planned candidates: filled circles coloured by the minimum clearance beyond the first
  3 mm (mm, colour bar) where the plan succeeded, red crosses where it failed;
- a star on the best entry, the tumor's outline (its projection on x-y, in the tumor colour
  of every picture), the target (+) and the region's rectangles.

The map is oriented as the axial slice of ``needlesim slices`` (radiological): the patient's
right (+x) on the left, anterior up, with R/L/A/P letters at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from needlesim.entry.region import StartRegion
from needlesim.entry.search import EntrySearchConfig, EntrySearchResult, oracle_verdicts, planner_model, resolve_region
from needlesim.atomic import atomic_write_bytes
from needlesim.entry.search import check_target, search_entries
from needlesim.kinematics import INSERTION_QUATERNION, Pose
from needlesim.labels import TUMOR
from needlesim.reachability import reachable_mask
from needlesim.render.style import RenderStyle
import io

if TYPE_CHECKING:
    from needlesim.scene import Scene

__all__ = ["EntryMap", "draw_entry_map", "entry_map"]


@dataclass(frozen=True)
class EntryMap:
    """What the map shows.

    Attributes:
        region: the searched region.
        grid_points: (G, 3) mm, the judged grid of entry columns.
        grid_open: (G,) bool, the oracle leaves that entry open.
        search: the planner's entry search (None: no planner, oracle only).
        target: (3,) mm.
    """

    region: StartRegion
    grid_points: np.ndarray
    grid_open: np.ndarray
    search: EntrySearchResult | None
    target: np.ndarray


def grid_columns(region: StartRegion, spacing_mm: float) -> np.ndarray:
    """(G, 3) mm: the region's surface columns on a regular ``spacing_mm`` grid."""
    if not np.isfinite(spacing_mm) or spacing_mm <= 0:
        raise ValueError(f"map grid spacing must be > 0 mm, got {spacing_mm!r}")
    columns = region.column_points()
    cells = np.floor(columns[:, :2] / spacing_mm).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return columns[np.sort(first)]


def entry_map(scene: "Scene", planner: Any = None, target: Any = None, *, config: EntrySearchConfig = EntrySearchConfig(),
              grid_mm: float = 3.0, progress: bool = False) -> EntryMap:
    """Judge the region's grid with the oracle and (with a planner) run its entry search."""

    centre = check_target(scene, target)
    region = resolve_region(scene, config.region)
    points = grid_columns(region, grid_mm)
    model = planner_model(planner) if planner is not None else planner_model(None)
    if model.reaims:
        candidates = np.ones(len(points), dtype=bool)
    else:
        candidates = reachable_mask(points, (0.0, 0.0, -1.0), centre, model.kappa, model.target_radius,
                                    model.max_insertion)
    is_open = np.zeros(len(points), dtype=bool)
    indices = np.nonzero(candidates)[0]
    if progress:
        # lazy: tqdm is needed only for progress bars
        from tqdm.auto import tqdm

        indices = tqdm(indices, desc="oracle map", unit="entry")
    for i in indices:
        verdict = oracle_verdicts(scene, [Pose(points[i], INSERTION_QUATERNION)], centre, model, config.cell_voxels,
                                  region.midline)[0]
        is_open[i] = verdict.open
    search = search_entries(scene, planner, centre, config) if planner is not None else None
    return EntryMap(region, points, is_open, search, centre)


def draw_entry_map(scene: "Scene", data: EntryMap, path: str | Path, *, title: str | None = None) -> Path:
    """Draw ``data`` to a PNG at ``path`` (written atomically); returns the path."""
    # lazy: matplotlib is heavy; loaded only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    # lazy: matplotlib is heavy; loaded only when a figure is drawn
    import matplotlib.pyplot as plt


    style = RenderStyle()  # the structure colours of every other picture
    region = data.region
    nx, ny = region.surface_z.shape
    x = region.origin[0] + region.spacing[0] * np.arange(nx)
    y = region.origin[1] + region.spacing[1] * np.arange(ny)
    extent = [x.min() - 0.5, x.max() + 0.5, y.min() - 0.5, y.max() + 0.5]
    figure, axes = plt.subplots(figsize=(7.5, 7.0), dpi=120)
    height = np.ma.masked_invalid(region.surface_z.T)
    axes.imshow(height, origin="lower", extent=extent, cmap="Greys", alpha=0.35, aspect="equal")
    tumor = (scene.labels == TUMOR).any(axis=2).T.astype(float)
    if tumor.any():
        axes.contour(x, y, tumor, levels=[0.5], colors=[style.tumor[:3]], linewidths=1.6)
        axes.plot([], [], color=style.tumor[:3], lw=1.6, label="tumor outline (from above)")
    for low, high in region.rectangles:
        axes.add_patch(plt.Rectangle(low, *(high - low), fill=False, edgecolor="black", linestyle="--", linewidth=1))
    points, is_open = data.grid_points, data.grid_open
    axes.scatter(points[~is_open, 0], points[~is_open, 1], s=6, color="0.6", label="oracle: cannot reach")
    axes.scatter(points[is_open, 0], points[is_open, 1], s=10, color="tab:cyan", label="oracle: open")
    search = data.search
    if search is not None:
        planned = [c for c in search.candidates if c.plan is not None]
        solved = [c for c in planned if c.solved]
        failed = [c for c in planned if not c.solved]
        if failed:
            xy = np.array([c.pose.position[:2] for c in failed])
            axes.scatter(xy[:, 0], xy[:, 1], marker="x", s=36, color="tab:red", label=f"{search.planner}: failed")
        if solved:
            xy = np.array([c.pose.position[:2] for c in solved])
            clearance = np.array([c.objective["clearance_beyond_mm"] for c in solved])
            clearance = np.where(np.isfinite(clearance), clearance, np.nan)
            dots = axes.scatter(xy[:, 0], xy[:, 1], c=clearance, cmap="viridis", s=55, edgecolors="black",
                                linewidths=0.5, label=f"{search.planner}: solved", zorder=3)
            figure.colorbar(dots, ax=axes, shrink=0.8, label="min clearance beyond 3 mm (mm)")
        best = search.best
        if best is not None:
            axes.scatter([best.pose.position[0]], [best.pose.position[1]], marker="*", s=320, color="gold",
                         edgecolors="black", linewidths=1.0, zorder=4, label="best entry")
    axes.scatter([data.target[0]], [data.target[1]], marker="+", s=120, color="black", linewidths=2,
                 label="target", zorder=4)
    low = np.minimum(region.rectangles[:, 0].min(axis=0), data.target[:2]) - 10
    high = np.maximum(region.rectangles[:, 1].max(axis=0), data.target[:2]) + 10
    # Oriented as the axial slice of `needlesim slices` (radiological): the patient's right (+x in
    # RAS) on the image's left, anterior up, with the same edge letters.
    axes.set_xlim(high[0], low[0])
    axes.set_ylim(low[1], high[1])
    for (u, v, ha, va), letter in zip(((0.02, 0.5, "left", "center"), (0.98, 0.5, "right", "center"),
                                       (0.5, 0.98, "center", "top"), (0.5, 0.02, "center", "bottom")), "RLAP"):
        axes.text(u, v, letter, transform=axes.transAxes, ha=ha, va=va, fontsize=12, weight="bold", color="black")
    axes.set_xlabel("x (mm; the patient's right on the left, as in the axial slice)")
    axes.set_ylabel("y (mm, posterior-anterior)")
    axes.set_title(title or "Entry-quality map (seen from above; tumor outlined)", fontsize=10)
    axes.legend(loc="upper left", fontsize=7, framealpha=0.85)
    figure.tight_layout()

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    return atomic_write_bytes(path, buffer.getvalue())
