"""``needlesim view``: one self-contained, offline HTML viewer of a scene and its plans (plotly).

Why plotly: ``plotly.io.to_html(include_plotlyjs=True)`` writes a single file with plotly.js
(about 4.7 MB) embedded, so the page opens from disk with no network; ``Mesh3d`` and
``Scatter3d`` traces give per-structure legend toggles (click an entry to hide it) and hover
readouts with no JavaScript of our own; numpy arrays are stored as base64 typed arrays,
about 30 bytes a triangle. k3d (the other candidate) targets Jupyter widgets and its
standalone HTML loads its JavaScript from a CDN unless extra work is done.

The page also records, in ``<pre id="needlesim-projection">``, the pixel position of every
path point under the initial camera (plotly's own camera matrices): the browser test checks
the screenshot against it.
"""

from __future__ import annotations

import html
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from needlesim.atomic import atomic_output
from .meshes import VisualMesh, scene_meshes
from .style import RenderStyle, planner_color

__all__ = ["ViewerConfig", "build_figure", "viewer_html", "write_viewer"]

_BYTES_PER_TRIANGLE = 30.0
"""Measured HTML bytes per mesh triangle (base64 float32 vertices + int32 faces)."""


@dataclass(frozen=True)
class ViewerConfig:
    """What the viewer shows.

    Attributes:
        max_triangles: mesh triangle budget in all (None keeps every triangle).
        show_brain: draw the brain surface (translucent).
        clip_to_brain: drop obstacle triangles outside the brain mask.
        max_megabytes: refuse to write a page larger than this (MB).
        width, height: the figure's size in pixels; None (the default): the figure fills the
            browser window and follows its size (a responsive page).
        points_per_step: path samples per 5 mm step (hover readouts along the path).
    """

    max_triangles: int | None = 150_000
    show_brain: bool = True
    clip_to_brain: bool = True
    max_megabytes: float = 50.0
    width: int | None = None
    height: int | None = None
    points_per_step: int = 4

    def __post_init__(self) -> None:
        if self.max_triangles is not None and int(self.max_triangles) < 1:
            raise ValueError(f"max_triangles must be >= 1 or None, got {self.max_triangles!r}")
        if not float(self.max_megabytes) > 0:
            raise ValueError(f"max_megabytes must be > 0, got {self.max_megabytes!r}")
        if int(self.points_per_step) < 1:
            raise ValueError(f"points_per_step must be >= 1, got {self.points_per_step!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and int(value) < 100:
                raise ValueError(f"{name} must be None (fill the window) or >= 100 pixels, got {value!r}")


def _rgb(rgba: Sequence[float]) -> str:
    return "rgb({},{},{})".format(*(int(round(255 * float(c))) for c in rgba[:3]))


_LABELS = {"ventricle": "ventricles", "vessel": "vessels", "tumor": "tumor", "brain": "brain surface"}


def _mesh_trace(mesh: VisualMesh) -> Any:
    # lazy: plotly is heavy; loaded only for the HTML viewer and report
    import plotly.graph_objects as go

    opacity = float(mesh.rgba[3]) if mesh.name != "brain" else 0.15
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.int32)
    label = _LABELS.get(mesh.name, mesh.name)
    return go.Mesh3d(
        x=vertices[:, 0], y=vertices[:, 1], z=vertices[:, 2], i=faces[:, 0], j=faces[:, 1], k=faces[:, 2],
        color=_rgb(mesh.rgba), opacity=opacity, name=f"{label} ({len(faces) / 1000:.0f}k triangles)", showlegend=True,
        hovertemplate=f"{label}<extra></extra>", flatshading=False,
        lighting=dict(ambient=0.45, diffuse=0.7, specular=0.15, roughness=0.6),
    )


def _sphere_trace(center: np.ndarray, radius: float, name: str) -> Any:
    # lazy: plotly and trimesh are heavy; only the HTML viewer needs them
    import plotly.graph_objects as go
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=float(radius))
    v, f = np.asarray(sphere.vertices) + center, np.asarray(sphere.faces)
    return go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], color="white", opacity=0.35,
                     name=name, showlegend=True, hovertemplate=f"{name}<extra></extra>")


def _path_traces(scene: Any, plan: Any, index: int, points_per_step: int) -> list[Any]:
    # lazy: plotly is heavy; loaded only for the HTML viewer and report
    import plotly.graph_objects as go

    points = plan.dense_points(points_per_step)
    depth = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if tuple(getattr(scene, "obstacles", ()) or ()):
        # lazy: loads FCL, trimesh, scipy; needed only when this runs
        from needlesim.distance import clearance

        result = clearance(scene, points)
        distance, structure = np.asarray(result.distance), np.asarray(result.structure, dtype=str)
    else:
        distance, structure = np.full(len(points), np.nan), np.array(["-"] * len(points))
    color = _rgb(planner_color(plan.planner, index))
    status = "reached target" if plan.reached_target else plan.status.replace("_", " ")
    name = f"{plan.planner.upper()}: {status}, {plan.insertion_depth:.0f} mm"
    group = f"plan{index}"
    custom = np.stack([depth, distance], axis=1)
    path = go.Scatter3d(  # plain lists: the page's projection script reads them from gd.data
        x=points[:, 0].tolist(), y=points[:, 1].tolist(), z=points[:, 2].tolist(), mode="lines", line=dict(color=color, width=9),
        name=name, legendgroup=group, customdata=custom, text=structure,
        hovertemplate=(f"{plan.planner.upper()}<br>depth %{{customdata[0]:.1f}} mm<br>"
                       "clearance %{customdata[1]:.2f} mm (%{text})<br>"
                       "(%{x:.1f}, %{y:.1f}, %{z:.1f}) mm<extra></extra>"),
    )
    ends = go.Scatter3d(
        x=[points[0, 0], points[-1, 0]], y=[points[0, 1], points[-1, 1]], z=[points[0, 2], points[-1, 2]],
        mode="markers", marker=dict(size=[7, 5], color=[color, "magenta"], symbol=["diamond", "circle"],
                                    line=dict(color="white", width=1)),
        name=f"{plan.planner.upper()} entry / tip", legendgroup=group, showlegend=False,
        text=["entry", "tip"], hovertemplate="%{text} (%{x:.1f}, %{y:.1f}, %{z:.1f}) mm<extra></extra>",
    )
    return [path, ends]


def build_figure(
    scene: Any, plans: Sequence[Any], config: ViewerConfig = ViewerConfig(), title: str = "needlesim scene"
) -> tuple[Any, int]:
    """The plotly Figure of ``scene`` and ``plans``, and the number of mesh triangles in it."""
    # lazy: plotly is heavy; loaded only for the HTML viewer and report
    import plotly.graph_objects as go

    style = RenderStyle(show_brain=config.show_brain, clip_to_brain=config.clip_to_brain, brain_share=0.25)
    meshes = scene_meshes(scene, style, config.max_triangles)
    traces = [_mesh_trace(mesh) for mesh in meshes]
    target = None
    if plans:
        target = np.asarray(plans[0].target, dtype=np.float64)
        radius = float(plans[0].target_radius) or style.target_radius
    elif "target" in (getattr(scene, "landmarks", None) or {}):
        target, radius = np.asarray(scene.landmarks["target"], dtype=np.float64), style.target_radius
    if target is not None:
        traces.append(_sphere_trace(target, radius, f"target ({radius:g} mm)"))
    for index, plan in enumerate(plans):
        traces += _path_traces(scene, plan, index, config.points_per_step)
    figure = go.Figure(traces)
    axis = dict(backgroundcolor="rgb(12,12,16)", gridcolor="rgb(60,60,60)", color="rgb(200,200,200)")
    eye = _initial_eye(plans)
    figure.update_layout(
        title=dict(text=f"{html.escape(title)}<br><sup>drag to rotate, scroll to zoom, hover a path for its "
                        "depth and clearance</sup>", font=dict(color="white")),
        **_size(config), paper_bgcolor="rgb(12,12,16)",
        margin=dict(l=0, r=0, t=60, b=0),
        legend=dict(font=dict(color="white", size=12), bgcolor="rgba(0,0,0,0.5)", itemclick="toggle",
                    x=0.76, y=0.98, xanchor="left", yanchor="top",
                    title=dict(text="click an entry to hide / show it")),
        scene=dict(
            aspectmode="data", domain=dict(x=[0.0, 0.75], y=[0.0, 1.0]),
            xaxis=dict(title="x: R (mm)", **axis), yaxis=dict(title="y: A (mm)", **axis),
            zaxis=dict(title="z: S (mm)", **axis),
            camera=dict(eye=eye, up=dict(x=0, y=0, z=1)),
        ),
    )
    return figure, sum(mesh.n_faces for mesh in meshes)


def _size(config: ViewerConfig) -> dict[str, Any]:
    """The layout's size: fixed pixels, or autosize to the page (the viewer's default)."""
    if config.width is None or config.height is None:
        return dict(autosize=True)
    return dict(width=int(config.width), height=int(config.height))


def _initial_eye(plans: Sequence[Any]) -> dict[str, float]:
    """A three-quarter view from the side of the first plan's start (plotly's eye units)."""
    if not plans:
        return dict(x=1.5, y=1.0, z=0.6)
    start, target = np.asarray(plans[0].positions[0]), np.asarray(plans[0].target)
    side = start - target
    side[2] = 0.0
    norm = float(np.linalg.norm(side))
    side = side / norm if norm > 1e-6 else np.array([1.0, 0.0, 0.0])
    return dict(x=float(2.0 * side[0]), y=float(2.0 * side[1]), z=0.8)


_PROJECTION_SCRIPT = """
(function () {
  var gd = document.getElementById('{plot_id}');
  function mul(m, v) {
    var out = [0, 0, 0, 0];
    for (var i = 0; i < 4; ++i) { for (var j = 0; j < 4; ++j) { out[j] += m[4 * i + j] * v[i]; } }
    return out;
  }
  function record() {
    var layout = gd._fullLayout, scene = layout && layout.scene && layout.scene._scene;
    if (!scene || !scene.glplot || !scene.glplot.cameraParams) { setTimeout(record, 200); return; }
    var cam = scene.glplot.cameraParams, scale = scene.dataScale;
    var box = scene.container.getBoundingClientRect(), paths = [];
    gd.data.forEach(function (trace) {
      if (trace.type !== 'scatter3d' || trace.mode !== 'lines') { return; }
      var pts = [];
      for (var n = 0; n < trace.x.length; ++n) {
        var p = mul(cam.projection, mul(cam.view, mul(cam.model,
                    [trace.x[n] * scale[0], trace.y[n] * scale[1], trace.z[n] * scale[2], 1])));
        pts.push([box.left + 0.5 * box.width * (1 + p[0] / p[3]), box.top + 0.5 * box.height * (1 - p[1] / p[3])]);
      }
      paths.push({name: trace.name, color: trace.line.color, pixels: pts});
    });
    var pre = document.getElementById('needlesim-projection');
    if (!pre) { pre = document.createElement('pre'); pre.id = 'needlesim-projection'; pre.style.display = 'none';
                document.body.appendChild(pre); }
    pre.textContent = JSON.stringify({width: window.innerWidth, height: window.innerHeight,
                                      plot: [gd.clientWidth, gd.clientHeight], title: document.title, paths: paths});
  }
  gd.on('plotly_relayout', record);
  setTimeout(record, 100);
})();
"""


_PAGE_STYLE = "<style>html, body {margin: 0; height: 100%; overflow: hidden; background: rgb(12,12,16);}</style>"
"""The page fills the window: no body margin, no scroll bars, the figure's background behind it."""


def viewer_html(figure: Any, page_title: str = "needlesim viewer") -> str:
    """The complete offline HTML page of ``figure`` (plotly.js embedded, no external scripts),
    titled ``page_title``. A figure without a fixed size fills the window and follows it."""
    # lazy: plotly is heavy; loaded only for the HTML viewer and report
    import plotly.io as pio

    page = pio.to_html(figure, include_plotlyjs=True, full_html=True, post_script=_PROJECTION_SCRIPT,
                       config={"displaylogo": False, "responsive": True}, default_width="100%",
                       default_height="100vh")
    head = f"<head><title>{html.escape(page_title)}</title>{_PAGE_STYLE}"
    return page.replace("<head>", head, 1)


def write_viewer(
    scene: Any,
    plans: Sequence[Any],
    out_path: str | os.PathLike[str],
    config: ViewerConfig = ViewerConfig(),
    *,
    title: str = "needlesim scene",
    plan_names: Sequence[str] | None = None,
) -> Path:
    """Write the viewer of ``scene`` and ``plans`` to ``out_path`` (.html, atomically); return the path.

    Raises:
        ValueError: for a plan whose start is outside the scene's volume (another scene's
            plan), an output that does not end with .html, or a page larger than
            ``config.max_megabytes`` (the message says which ``max_triangles`` fits).
    """
    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--out {out_path} must end with .html")
    names = list(plan_names) if plan_names is not None else [f"plan {i + 1}" for i in range(len(plans))]
    # lazy: the plan check lives with the validator (FCL), which a viewer does not otherwise need
    from needlesim.validation import check_plan_in_scene

    for plan, name in zip(plans, names):
        check_plan_in_scene(scene, plan, name)
    figure, triangles = build_figure(scene, plans, config, title)
    page = viewer_html(figure, title)
    megabytes = len(page.encode("utf-8")) / 1e6
    if megabytes > float(config.max_megabytes):
        per_triangle = max(_BYTES_PER_TRIANGLE, (megabytes - 5.0) * 1e6 / max(triangles, 1))
        fits = int(max(1.0, (float(config.max_megabytes) * 0.8 - 5.0) * 1e6 / per_triangle))
        raise ValueError(
            f"the viewer would be {megabytes:.0f} MB (limit {config.max_megabytes:g} MB) with {triangles:,} "
            f"mesh triangles: decimate with --max-triangles {fits} (about {per_triangle:.0f} bytes a triangle), "
            "or leave out the brain surface with --no-brain"
        )
    with atomic_output(out_path) as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
    return out_path
