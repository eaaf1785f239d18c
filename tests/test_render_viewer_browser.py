"""The viewer in a real browser: headless Chromium opens view.html, screenshots it, and the path's
pixels are where the page's camera projects the path (scripts/install_system_deps.sh installs chromium)."""

from __future__ import annotations

import html
import json
import re

import imageio.v3 as iio
import numpy as np
import pytest
from test_render_support import small_plan, small_scene

from needlesim.render.browser import chromium_path, dump_dom, screenshot
from needlesim.render.viewer import ViewerConfig, write_viewer

pytestmark = pytest.mark.skipif(
    chromium_path() is None,
    reason="no headless Chromium installed (run scripts/install_system_deps.sh: Debian package chromium)",
)

WINDOWS = ((800, 600), (1280, 900))
"""Two browser window sizes: the responsive page must fill both."""


@pytest.fixture(scope="module", params=WINDOWS, ids=lambda size: f"{size[0]}x{size[1]}")
def page(request, tmp_path_factory):
    width, height = request.param
    folder = tmp_path_factory.mktemp("browser")
    scene = small_scene()
    plan = small_plan(scene, planner="sac")
    out = write_viewer(scene, [plan], folder / "view.html", ViewerConfig(show_brain=False), title="small: sac")
    shot = screenshot(out, folder / "view.png", width, height)
    dom = dump_dom(out, width, height)
    found = re.search(r'<pre id="needlesim-projection"[^>]*>(.*?)</pre>', dom, re.S)
    assert found, "the page never recorded its projection: plotly did not draw the scene"
    projection = json.loads(html.unescape(found.group(1)))
    return iio.imread(shot)[..., :3], projection


def test_the_page_fills_the_window_and_is_titled(page):
    image, projection = page
    window = (projection["width"], projection["height"])
    assert image.shape[1] == window[0] and image.shape[0] >= window[1]
    plot_width, plot_height = projection["plot"]
    assert abs(plot_width - window[0]) <= 2 and abs(plot_height - window[1]) <= 2, (projection["plot"], window)
    assert projection["title"] == "small: sac"
    # the dark figure reaches the bottom-right corner: no white page margin around it
    assert image[window[1] - 3, window[0] - 3].max() < 60


def _path_colour_mask(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 45) -> np.ndarray:
    return np.all(np.abs(image.astype(int) - np.asarray(rgb)) <= tolerance, axis=-1)


def test_screenshot_is_not_blank(page):
    image, _ = page
    assert image.std() > 10.0
    assert len(np.unique(image.reshape(-1, 3)[::7], axis=0)) > 200


def test_path_pixels_are_where_the_projection_says(page):
    image, projection = page
    width = projection["width"]
    (path,) = projection["paths"]
    rgb = tuple(int(v) for v in re.findall(r"\d+", path["color"]))
    pixels = np.asarray(path["pixels"], dtype=float)
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < image.shape[0])
    assert inside.mean() > 0.9, "the initial camera should show the path"
    mask = _path_colour_mask(image, rgb)
    rows, columns = np.nonzero(mask)
    # Ignore the legend's swatch (right-hand side of the figure).
    keep = columns < 0.7 * width
    rows, columns = rows[keep], columns[keep]
    assert len(rows) > 30, "the path's colour is missing from the screenshot"
    coloured = np.stack([columns, rows], axis=1).astype(float)
    # Every projected path point has a path-coloured pixel next to it ...
    near_projection = [np.min(np.hypot(*(coloured - p).T)) for p in pixels[inside]]
    assert np.quantile(near_projection, 0.9) < 4.0, near_projection
    # ... and the path-coloured pixels lie along the projected path, not elsewhere.
    dense = np.concatenate([np.linspace(a, b, 12) for a, b in zip(pixels[inside][:-1], pixels[inside][1:])])
    off_path = np.array([np.min(np.hypot(*(dense - c).T)) for c in coloured[:: max(1, len(coloured) // 400)]])
    assert np.mean(off_path < 8.0) > 0.9
