"""Three orthogonal MRI slices (axial, coronal, sagittal) with labels and trajectories (PNG).

What a neurosurgeon checks: the slices through the target, the ventricles, vessels and
tumor coloured over the image (a T1 volume when given, else the brain mask), each
trajectory projected onto every slice (dashed), drawn solid where it passes within
``slab_mm / 2`` of that slice, with its entry and tip marked.

Display follows the radiological convention: the patient's right on the image left in
the axial and coronal views, anterior on the left in the sagittal view, with letters at
the edges. Plot coordinates are scene-frame mm when the affine is axis-aligned (as in
every conformed scene), else voxel indices.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from needlesim.atomic import atomic_output
from .style import RenderStyle, planner_color
from needlesim.labels import STRUCTURES

__all__ = ["SLICE_VIEWS", "SliceView", "slice_views"]


@dataclass(frozen=True)
class SliceView:
    """One orthogonal plane: the volume axis it cuts (``normal``), its plot axes, edge letters."""

    name: str
    normal: int
    horizontal: int
    vertical: int
    flip_horizontal: bool
    letters: tuple[str, str, str, str]  # left, right, top, bottom


SLICE_VIEWS: tuple[SliceView, ...] = (
    SliceView("axial", normal=2, horizontal=0, vertical=1, flip_horizontal=True, letters=("R", "L", "A", "P")),
    SliceView("coronal", normal=1, horizontal=0, vertical=2, flip_horizontal=True, letters=("R", "L", "S", "I")),
    SliceView("sagittal", normal=0, horizontal=1, vertical=2, flip_horizontal=True, letters=("A", "P", "S", "I")),
)
"""The three views, axis 0 = x (right), 1 = y (anterior), 2 = z (superior) of a RAS volume."""

_AXIS_NAMES = ("x", "y", "z")


def _label_rgba(labels: np.ndarray, style: RenderStyle, alpha: float = 0.6) -> np.ndarray:

    rgba = np.zeros(labels.shape + (4,), dtype=np.float32)
    for label, name in STRUCTURES.items():
        rgba[labels == label] = (*style.structure_color(name)[:3], alpha)
    return rgba


def _background(scene: Any, image: np.ndarray | None) -> np.ndarray:
    if image is not None:
        image = np.asarray(image, dtype=np.float32)
        if image.shape != tuple(scene.shape):
            raise ValueError(f"image has shape {image.shape}, expected the scene's {tuple(scene.shape)}")
        low, high = np.percentile(image[np.isfinite(image)], [1.0, 99.5])
        return np.clip((image - low) / max(high - low, 1e-6), 0.0, 1.0)
    brain = (getattr(scene, "masks", None) or {}).get("brain")
    if brain is not None:
        return np.asarray(brain, dtype=np.float32) * 0.35
    return np.zeros(tuple(scene.shape), dtype=np.float32)


def _view_box(scene: Any, paths: Sequence[np.ndarray], grid: "_PlotGrid", margin_mm: float = 8.0) -> np.ndarray:
    """The (2, 3) plot-coordinate box shown: the brain (else all labels, else the volume) and every path."""
    brain = (getattr(scene, "masks", None) or {}).get("brain")
    region = brain if brain is not None and np.any(brain) else np.asarray(scene.labels) > 0
    if np.any(region):
        others = [tuple(a for a in range(3) if a != axis) for axis in range(3)]
        ends = [np.flatnonzero(np.any(region, axis=other))[[0, -1]] for other in others]
        corners = np.array([[i, j, k] for i in ends[0] for j in ends[1] for k in ends[2]], dtype=np.float64)
    else:
        corners = np.array([[0.0, 0.0, 0.0], np.asarray(grid.shape, dtype=np.float64) - 1.0])
    stacked = np.concatenate([grid.voxels_to_plot(corners)] + [p for p in paths if len(p)])
    pad = margin_mm if grid.in_mm else margin_mm / float(np.mean(np.linalg.norm(grid.affine[:3, :3], axis=0)))
    return np.stack([stacked.min(axis=0) - pad, stacked.max(axis=0) + pad])


def _is_axis_aligned(affine: np.ndarray) -> bool:
    linear = np.asarray(affine, dtype=np.float64)[:3, :3]
    return bool(np.allclose(linear, np.diag(np.diag(linear)), atol=1e-9 * max(1.0, np.abs(linear).max())))


def slice_views(
    scene: Any,
    plans: Sequence[Any] = (),
    out_path: str | os.PathLike[str] = "slices.png",
    *,
    center: Sequence[float] | None = None,
    image: np.ndarray | None = None,
    slab_mm: float = 4.0,
    style: RenderStyle | None = None,
    title: str | None = None,
) -> Path:
    """Write axial, coronal and sagittal slices through ``center`` with labels and ``plans`` as a PNG.

    Args:
        scene: a ``needlesim.scene.Scene``.
        plans: ``needlesim.plan.Plan`` trajectories to overlay, each in its planner's colour.
        out_path: PNG path, written atomically.
        center: (3,) mm the slices pass through; default the target landmark (else the
            first plan's target, else the volume centre).
        image: optional (X, Y, Z) intensity volume of the scene's shape (e.g. the T1) as
            background; default the brain mask in grey.
        slab_mm: a trajectory is drawn solid where it is within ``slab_mm / 2`` of a slice.
        style: colours (``RenderStyle``); ``target_radius`` sizes the target circle.
        title: figure title (default names the slice position).
    """
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".png":
        raise ValueError(f"out_path {out_path} must end with .png")
    if not float(slab_mm) > 0:
        raise ValueError(f"slab_mm must be > 0, got {slab_mm!r}")
    style = style or RenderStyle()
    plans = list(plans)
    target = (getattr(scene, "landmarks", None) or {}).get("target")
    if target is None and plans:
        target = plans[0].target
    if center is None:
        center = target if target is not None else np.asarray(scene.bounds, dtype=np.float64).mean(axis=0)
    center = np.asarray(center, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center must be a finite (3,) point in mm, got {center!r}")
    if not bool(scene.inside_volume(center)[0]):
        raise ValueError(f"center {np.round(center, 3).tolist()} mm lies outside the scene volume "
                         f"{np.round(scene.bounds, 1).tolist()} mm: its slices would be empty")
    grid = _PlotGrid(np.asarray(scene.affine, dtype=np.float64), tuple(int(n) for n in scene.shape))
    voxel = np.clip(np.rint(scene.world_to_voxel(center)).astype(int), 0, np.asarray(grid.shape) - 1)
    background = _background(scene, image)
    labels = np.asarray(scene.labels)
    paths = [
        (plan.planner.upper(), grid.to_plot(plan.dense_points(style.points_per_step)), planner_color(plan.planner, i))
        for i, plan in enumerate(plans)
    ]
    view_box = _view_box(scene, [path for _, path, _ in paths], grid)
    target_plot = None if target is None else grid.to_plot(np.asarray(target, dtype=np.float64)[None])[0]

    # lazy: matplotlib is heavy; loaded only when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    figure = Figure(figsize=(15.0, 6.0), facecolor="black")
    FigureCanvasAgg(figure)
    for column, view in enumerate(SLICE_VIEWS):
        axes = figure.add_subplot(1, 3, column + 1)
        index: list[Any] = [slice(None)] * 3
        index[view.normal] = int(voxel[view.normal])
        _draw_slice(axes, view, grid, background[tuple(index)], _label_rgba(labels[tuple(index)], style))
        center_plot = grid.to_plot(center[None])[0]
        for _, points, color in paths:
            _draw_path(axes, view, points, color, center_plot[view.normal], 0.5 * float(slab_mm))
        if target_plot is not None:
            _draw_target(axes, view, target_plot, style.target_radius)
        low_h, high_h = view_box[:, view.horizontal]
        axes.set_xlim((high_h, low_h) if view.flip_horizontal else (low_h, high_h))
        axes.set_ylim(*view_box[:, view.vertical])
        axes.set_title(f"{view.name}  {_AXIS_NAMES[view.normal]} = {center_plot[view.normal]:.0f} {grid.unit}",
                       color="white", fontsize=11)
    handles = [Patch(color=style.structure_color(name)[:3], label=name) for name in ("ventricle", "vessel", "tumor")]
    handles += [Line2D([], [], color=color[:3], lw=2.6, label=name) for name, _, color in paths]
    handles += _marker_handles(Line2D, float(slab_mm), style.target_radius, target_plot is not None, bool(paths))
    figure.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=min(len(handles), 7),
                  frameon=False, labelcolor="white", fontsize=10)
    default_title = f"Slices through ({center[0]:.0f}, {center[1]:.0f}, {center[2]:.0f}) mm"
    figure.suptitle(title or default_title, color="white", fontsize=13)
    figure.tight_layout(rect=(0, 0.12, 1, 0.96))
    with atomic_output(out_path) as tmp:
        figure.savefig(tmp, format="png", dpi=100, facecolor="black")
    return out_path


@dataclass(frozen=True)
class _PlotGrid:
    """Plot coordinates of a volume: scene mm for an axis-aligned affine, voxel indices otherwise."""

    affine: np.ndarray
    shape: tuple[int, int, int]

    @property
    def in_mm(self) -> bool:
        return _is_axis_aligned(self.affine)

    @property
    def unit(self) -> str:
        return "mm" if self.in_mm else "voxel"

    def to_plot(self, points: np.ndarray) -> np.ndarray:
        """Scene mm (N, 3) -> plot coordinates (N, 3)."""
        points = np.asarray(points, dtype=np.float64)
        if self.in_mm:
            return points
        inverse = np.linalg.inv(self.affine)
        return points @ inverse[:3, :3].T + inverse[:3, 3]

    def voxels_to_plot(self, ijk: np.ndarray) -> np.ndarray:
        """Voxel coordinates (N, 3) -> plot coordinates (N, 3)."""
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3] if self.in_mm else ijk

    def extent(self, axis: int) -> tuple[float, float]:
        """Plot coordinates of the outer edges of the first and last voxel along ``axis``."""
        low, high = self.voxels_to_plot(np.array([[-0.5] * 3, [n - 0.5 for n in self.shape]]))[:, axis]
        return float(low), float(high)


def _draw_slice(axes: Any, view: SliceView, grid: _PlotGrid, gray: np.ndarray, overlay: np.ndarray) -> None:
    """The background slice and its label overlay, with axis labels and edge letters."""
    order = (1, 0) if view.horizontal < view.vertical else (0, 1)  # image rows = vertical axis
    extent = (*grid.extent(view.horizontal), *grid.extent(view.vertical))
    axes.imshow(np.transpose(gray, order), cmap="gray", vmin=0.0, vmax=1.0, origin="lower", extent=extent,
                interpolation="nearest")
    axes.imshow(np.transpose(overlay, order + (2,)), origin="lower", extent=extent, interpolation="nearest")
    places = (
        (0.02, 0.5, "left", "center"), (0.98, 0.5, "right", "center"),
        (0.5, 0.98, "center", "top"), (0.5, 0.02, "center", "bottom"),
    )
    for (x, y, ha, va), letter in zip(places, view.letters):
        axes.text(x, y, letter, transform=axes.transAxes, ha=ha, va=va, color="yellow", fontsize=11, weight="bold")
    axes.set_xlabel(f"{_AXIS_NAMES[view.horizontal]} ({grid.unit})", color="0.8")
    axes.set_ylabel(f"{_AXIS_NAMES[view.vertical]} ({grid.unit})", color="0.8")
    axes.tick_params(colors="0.7", labelsize=8)
    axes.set_facecolor("black")


def _draw_path(axes: Any, view: SliceView, points: np.ndarray, color: Any, plane: float, half_slab: float) -> None:
    """A trajectory projected on the slice (dashed), solid within ``half_slab`` of it; entry dot, tip triangle."""
    h, v = points[:, view.horizontal], points[:, view.vertical]
    rgb = color[:3]
    axes.plot(h, v, color=rgb, lw=1.0, ls="--", alpha=0.8)
    near = np.abs(points[:, view.normal] - plane) <= half_slab
    axes.plot(np.where(near, h, np.nan), np.where(near, v, np.nan), color=rgb, lw=2.6)
    axes.plot(h[:1], v[:1], "o", color=rgb, ms=5)
    axes.plot(h[-1:], v[-1:], "^", color=rgb, ms=7, mec="white", mew=0.8)


def _marker_handles(line: Any, slab_mm: float, target_radius: float, target: bool, paths: bool) -> list[Any]:
    """Legend entries of the markers :func:`_draw_path` and :func:`_draw_target` draw."""
    handles = []
    if paths:
        handles += [
            line([], [], color="white", lw=2.6, label=f"path within {slab_mm / 2:g} mm of the slice"),
            line([], [], color="white", lw=1.0, ls="--", label="path projected"),
            line([], [], marker="o", ls="none", color="white", ms=5, label="entry"),
            line([], [], marker="^", ls="none", color="white", ms=7, label="tip"),
        ]
    if target:
        handles.append(line([], [], marker="+", ls=":", color="white", ms=9, lw=1.0,
                            label=f"target (+) and its {target_radius:g} mm sphere"))
    return handles


def _draw_target(axes: Any, view: SliceView, target: np.ndarray, radius: float) -> None:
    """The target centre (cross) and its sphere's section through the target (dotted circle)."""
    # lazy: matplotlib is heavy; loaded only when a figure is drawn
    from matplotlib.patches import Circle

    point = (target[view.horizontal], target[view.vertical])
    axes.add_patch(Circle(point, radius, fill=False, ec="white", lw=1.0, ls=":"))
    axes.plot([point[0]], [point[1]], "+", color="white", ms=9)
