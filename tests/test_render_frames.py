"""Frames from needlesim.render.Renderer: size, content, the needle where it is projected."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_render_support import small_plan, small_scene

from needlesim.render import CameraView, Renderer, RenderStyle
from needlesim.render.camera import VIEWS, fit_distance, orbit_views
from needlesim.render.markers import thin_path
from needlesim.render.meshes import VisualMesh, decimate_to_budget


@pytest.fixture(scope="module")
def scene():
    return small_scene()


@pytest.fixture(scope="module")
def plan(scene):
    return small_plan(scene)


@pytest.fixture(scope="module")
def renderer(scene, plan):
    with Renderer(scene, width=320, height=240, frame_points=plan.positions) as r:
        yield r


def _needle_mask(frame: np.ndarray) -> np.ndarray:
    """Pixels of the default needle colour (yellow: strong red and green, little blue)."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (r > 120) & (g > 95) & (b < 60) & (np.abs(r - g) < 90)


def test_frame_has_the_size_asked_and_is_not_blank(renderer, plan):
    frame = renderer.render(plan.dense_points(), tip=plan.pose(plan.n_steps))
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 10.0
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 50


def _tip_marker_mask(frame: np.ndarray) -> np.ndarray:
    """Pixels of the default tip marker colour (magenta)."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (r > 120) & (b > 100) & (g < 0.6 * r)


def _distance_to_mask(mask: np.ndarray, pixel: np.ndarray) -> float:
    rows, columns = np.nonzero(mask)
    assert len(rows), "colour not found in the frame"
    return float(np.min(np.hypot(columns - pixel[0], rows - pixel[1])))


def test_needle_colour_is_near_the_projected_tip(renderer, plan):
    # Three steps: the tip is still outside the translucent tumor and target sphere.
    dense = plan.dense_points()[: 3 * 16 + 1]
    tip = plan.pose(3)
    behind_marker = dense[-1 - 10]  # 10 samples = 3.1 mm back from the tip
    for camera in ("lateral", "anterior", CameraView(azimuth=30.0, elevation=-20.0)):
        frame = renderer.render(dense, tip=tip, camera=camera)
        tip_pixel, needle_pixel = renderer.project(np.stack([tip.position, behind_marker]))
        assert 0 <= tip_pixel[0] < 320 and 0 <= tip_pixel[1] < 240, camera
        assert _distance_to_mask(_tip_marker_mask(frame), tip_pixel) < 2.0, camera
        assert _distance_to_mask(_needle_mask(frame), needle_pixel) < 2.5, camera


def test_needle_appears_only_when_drawn(renderer, plan):
    empty = renderer.render(None)
    drawn = renderer.render(plan.dense_points())
    assert _needle_mask(empty).sum() == 0
    assert _needle_mask(drawn).sum() > 20


def test_projection_matches_a_rendered_marker(renderer, scene):
    point = scene.landmarks["target"] + np.array([0.0, 0.0, 12.0])
    without = renderer.render(None, camera="lateral").astype(int)
    with_marker = renderer.render(point[None], camera="lateral").astype(int)
    column, row = renderer.project(point[None])[0]
    rows, columns = np.nonzero(np.abs(with_marker - without).sum(axis=2) > 60)
    assert len(rows) > 10
    assert abs(columns.mean() - column) < 1.5 and abs(rows.mean() - row) < 1.5


def test_views_differ_and_orbit_keeps_one_distance(renderer):
    frames = [renderer.render(None, camera=name) for name in VIEWS]
    for a in range(len(frames)):
        for b in range(a + 1, len(frames)):
            assert np.abs(frames[a].astype(int) - frames[b]).mean() > 1.0
    views = renderer.orbit_views(8)
    assert len({v.distance for v in views}) == 1
    assert [v.azimuth for v in views] == pytest.approx([VIEWS["lateral"].azimuth + 45.0 * i for i in range(1, 9)])


def test_fit_distance_keeps_every_point_in_view_and_no_more(renderer):
    points = np.random.default_rng(0).uniform([-80, -100, -60], [80, 100, 70], size=(200, 3))
    renderer.render(None)
    for view in orbit_views(6, "lateral") + [VIEWS["superior"]]:
        d = fit_distance(points, [view], renderer._fovy, 320 / 240, center=np.zeros(3), margin=1.0)
        view = CameraView(view.azimuth, view.elevation, lookat=(0.0, 0.0, 0.0), distance=d)
        renderer.render(None, camera=view)
        pixels = renderer.project(points)
        assert np.all((pixels >= -0.5) & (pixels <= np.array([320.5, 240.5])))
        touches = np.minimum(pixels.min(axis=0), np.array([320, 240]) - pixels.max(axis=0)).min()
        assert touches < 1.0  # some point reaches the frame's edge: the fit is tight


def test_thin_path_keeps_ends_and_spacing():
    points = np.stack([np.linspace(0, 30, 481), np.zeros(481), np.zeros(481)], axis=1)
    thinned = thin_path(points, 1.25)
    assert np.array_equal(thinned[0], points[0]) and np.array_equal(thinned[-1], points[-1])
    assert len(thinned) == 25
    assert np.allclose(np.diff(thinned[:, 0]), 1.25)


def test_decimation_respects_the_triangle_budget():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4)
    meshes = [VisualMesh(n, np.asarray(sphere.vertices), np.asarray(sphere.faces), (1, 0, 0, 1)) for n in ("a", "b")]
    kept = decimate_to_budget(meshes, 2000)
    assert sum(m.n_faces for m in kept) <= 2100
    assert decimate_to_budget(meshes, None)[0].n_faces == len(sphere.faces)


def test_renderer_budget_applies_to_scene_meshes(scene):
    full = Renderer(scene, max_triangles=None)
    small = Renderer(scene, max_triangles=3000)
    assert small.triangle_count < full.triangle_count
    assert small.triangle_count <= 3000 + 200 * len(small.meshes)
    assert {m.name for m in full.meshes} == {"ventricle", "vessel", "tumor", "brain"}
    brain = next(m for m in small.meshes if m.name == "brain")
    assert brain.n_faces <= 0.2 * 3000 + 10  # RenderStyle.brain_share of the budget


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
        ({"camera": "posterior"}, "camera"),
        ({"max_triangles": 0}, "max_triangles"),
    ],
)
def test_bad_arguments_name_themselves(scene, kwargs, message):
    with pytest.raises(ValueError, match=message):
        Renderer(scene, **kwargs)


def test_bad_path_is_refused(renderer):
    with pytest.raises(ValueError, match="path_points"):
        renderer.render(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="elevation"):
        CameraView(azimuth=0.0, elevation=120.0)


def test_importing_and_constructing_does_not_import_mujoco():
    code = (
        "import sys\n"
        "import needlesim, needlesim.render\n"
        "from needlesim.synthetic import toy_scene\n"
        "r = needlesim.render.Renderer(toy_scene(shape=(24, 24, 24)))\n"
        "assert 'mujoco' not in sys.modules and 'matplotlib' not in sys.modules, sorted(sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
