"""The start region (paper III-B4, Fig. 3) on a brain-sized synthetic scene."""

from __future__ import annotations

import numpy as np
import pytest

from needlesim.entry.region import StartRegion, sample_start_points
from needlesim.labels import SAFE, TUMOR, VENTRICLE, VESSEL
from needlesim.scene import Scene
from needlesim.env.column_scenes import column_scene
from needlesim.synthetic import toy_scene

SHAPE = (160, 200, 120)
ORIGIN = np.array([-80.0, -100.0, -60.0])
BRAINSTEM = np.array([0.0, -20.0, -40.0])
VESSEL_PATCH = ((28.0, 36.0), (-20.0, -10.0))  # (x range, y range) mm on the surface


def _grid():
    i, j, k = np.indices(SHAPE)
    return i + ORIGIN[0], j + ORIGIN[1], k + ORIGIN[2]


@pytest.fixture(scope="module")
def brain_scene():
    x, y, z = _grid()
    brain = (x / 70.0) ** 2 + (y / 90.0) ** 2 + (z / 50.0) ** 2 <= 1.0
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[(x / 10) ** 2 + (y / 20) ** 2 + (z / 8) ** 2 <= 1] = VENTRICLE
    labels[((x + 20) / 8) ** 2 + ((y - 10) / 8) ** 2 + ((z + 5) / 8) ** 2 <= 1] = TUMOR
    (x0, x1), (y0, y1) = VESSEL_PATCH
    patch = brain & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z > 0)
    labels[patch] = VESSEL  # covers the surface of these columns
    affine = np.eye(4)
    affine[:3, 3] = ORIGIN
    return Scene.from_labels(labels, affine, landmarks={"brainstem_centroid": BRAINSTEM}, masks={"brain": brain})


def test_points_lie_in_the_paper_region(brain_scene):
    points = sample_start_points(brain_scene, 3000, np.random.default_rng(0))
    assert points.shape == (3000, 3)
    offset = np.abs(points[:, 0] - BRAINSTEM[0])
    assert np.all((offset >= 15.0) & (offset <= 50.0))
    assert np.all(np.abs(points[:, 1] - BRAINSTEM[1]) <= 50.0)
    # Both sides are used, about equally (equal areas).
    right = np.mean(points[:, 0] > 0)
    assert 0.45 < right < 0.55
    # Uniform in (x, y): the region's area is filled, not a few columns.
    assert points[:, 1].min() < BRAINSTEM[1] - 45 and points[:, 1].max() > BRAINSTEM[1] + 45
    assert np.std(offset) == pytest.approx(35.0 / np.sqrt(12.0), rel=0.1)


def test_points_are_on_the_brain_surface_outside_obstacles(brain_scene):
    points = sample_start_points(brain_scene, 2000, np.random.default_rng(1))
    assert np.all(brain_scene.label_at(points) == SAFE)
    ijk = np.rint(brain_scene.world_to_voxel(points)).astype(int)
    brain = brain_scene.masks["brain"]
    assert np.all(brain[ijk[:, 0], ijk[:, 1], ijk[:, 2]])
    assert not np.any(brain[ijk[:, 0], ijk[:, 1], ijk[:, 2] + 1])  # nothing of the brain above
    (x0, x1), (y0, y1) = VESSEL_PATCH
    in_patch = (points[:, 0] > x0 + 0.5) & (points[:, 0] < x1 - 0.5) & (points[:, 1] > y0 + 0.5) & (points[:, 1] < y1 - 0.5)
    assert not np.any(in_patch)


@pytest.mark.parametrize("side, sign", [("left", -1), ("right", 1), ("tumor", -1)])
def test_sides(brain_scene, side, sign):
    region = StartRegion.from_scene(brain_scene, side)
    points = region.sample(np.random.default_rng(2), 500)
    assert np.all(sign * (points[:, 0] - BRAINSTEM[0]) >= 15.0)
    assert np.all(region.contains(points))
    assert region.side == ("left" if side == "tumor" else side)


def test_seeded_sampling_is_reproducible(brain_scene):
    region = StartRegion.from_scene(brain_scene)
    a = region.sample(np.random.default_rng(7), 20)
    b = region.sample(np.random.default_rng(7), 20)
    c = region.sample(np.random.default_rng(8), 20)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(a, sample_start_points(brain_scene, 20, np.random.default_rng(7)))
    assert region.sample(np.random.default_rng(0), 0).shape == (0, 3)


def test_region_sizes_are_parameters(brain_scene):
    region = StartRegion.from_scene(brain_scene, "right", width=10.0, length=20.0, gap=5.0, ap_offset=10.0)
    points = region.sample(np.random.default_rng(3), 300)
    assert np.all((points[:, 0] >= 5.0) & (points[:, 0] <= 15.0))
    assert np.all((points[:, 1] >= -20.0) & (points[:, 1] <= 0.0))


def test_fallbacks_without_brain_mask_or_brainstem():
    scene = column_scene((64, 40, 30))
    region = StartRegion.from_scene(scene, "right", width=10.0, gap=5.0)
    points = region.sample(np.random.default_rng(0), 100)
    # Midline at the volume's centre (x = 31.5); the surface is the top slice.
    assert region.midline == pytest.approx(31.5)
    assert np.all(points[:, 0] >= 36.5) and np.all(points[:, 2] == 29.0)


def test_bad_arguments_raise(brain_scene):
    with pytest.raises(ValueError, match="side"):
        StartRegion.from_scene(brain_scene, "top")
    with pytest.raises(ValueError, match="width"):
        StartRegion.from_scene(brain_scene, width=0.0)
    region = StartRegion.from_scene(brain_scene)
    with pytest.raises(TypeError, match="rng"):
        region.sample(np.random.RandomState(0), 3)
    with pytest.raises(ValueError, match="n must be"):
        region.sample(np.random.default_rng(0), -1)
    with pytest.raises(ValueError, match="tumor"):
        StartRegion.from_scene(_no_tumor_scene(), "tumor")
    with pytest.raises(ValueError, match="outside the volume"):
        StartRegion.from_scene(column_scene((20, 20, 20)), "right")


def _no_tumor_scene() -> Scene:
    labels = np.zeros((40, 40, 20), dtype=np.uint8)
    labels[:3, :3, :3] = VENTRICLE
    return Scene.from_labels(labels)


def test_rotated_affine_is_refused():
    labels = np.zeros((40, 40, 20), dtype=np.uint8)
    labels[:3, :3, :3] = VENTRICLE
    angle = 0.3
    affine = np.eye(4)
    affine[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    with pytest.raises(ValueError, match="axis-aligned"):
        StartRegion.from_scene(Scene.from_labels(labels, affine))


@pytest.mark.parametrize("side", ["either", "left"])
def test_sample_draws_the_rectangles_as_rng_choice_does(side):
    """StartRegion.sample draws rectangles from their cdf; the points (and the generator's
    state after) are those of the former ``rng.choice(..., p=areas / areas.sum())`` draws."""
    scene = toy_scene(seed=0)
    region = StartRegion.from_scene(scene, side, width=20, length=30, gap=5)
    areas = np.prod(region.rectangles[:, 1] - region.rectangles[:, 0], axis=1)
    for seed in range(40):
        for n in (1, 5):
            mine, reference = np.random.default_rng(seed), np.random.default_rng(seed)
            points = region.sample(mine, n)
            found, count = [], 0
            while count < n:
                m = 2 * (n - count) + 8
                which = reference.choice(len(areas), size=m, p=areas / areas.sum())
                low, high = region.rectangles[which, 0], region.rectangles[which, 1]
                xy = low + reference.random((m, 2)) * (high - low)
                z = region._column_heights(xy)
                found.append(np.column_stack([xy[np.isfinite(z)], z[np.isfinite(z)]]))
                count += int(np.isfinite(z).sum())
            assert np.array_equal(points, np.concatenate(found)[:n])
            assert mine.random() == reference.random()
