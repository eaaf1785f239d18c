"""Cohort realism (issue #12): recipe validation, MRA/T1 overlap and alignment report, tumors
kept inside the brain, the TOF threshold keeping basal arteries, cerebellum placement, and
the cohort report on small generated data."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from needlesim.anatomy.cohort import CohortRecipe, check_recipe_fits, load_recipe
from needlesim.anatomy.io import AnatomyInputError, world_extent
from needlesim.anatomy.phantom import PhantomConfig, arterial_brightness, save_image
from needlesim.anatomy.template import load_template
from needlesim.anatomy.testing import write_toy_subject
from needlesim.anatomy.tumor import TumorConfig, TumorTemplate, find_placement, place_tumor
from needlesim.anatomy.vessels import VesselConfig, segment_vessels, threshold_vessels
from needlesim.anatomy.vesseltree import IXI_TRUNKS, VesselTreeConfig, grow_vessel_tree, render_tubes


@pytest.fixture(scope="module")
def template():
    return load_template()


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("toy")
    files, tumor = write_toy_subject(folder)
    return folder, files, tumor


@pytest.fixture(scope="module")
def toy_volume(toy):
    from needlesim.anatomy.prepare import prepare_subject

    _, files, tumor = toy
    return prepare_subject(files, [tumor], seed=1)


# ---------------------------------------------------------------- recipe validation
@pytest.mark.parametrize("field, value", [
    ("vessels", "dense"),
    ("min_vessel_radius_mm", -0.5),
    ("trunk_radius_scale", -1.0),
    ("tumor_volume_ml", (30.0, 10.0, 5.0)),
    ("tumor_volume_ml", (-1.0, 10.0, 50.0)),
    ("mra_slab_centre_mni", (0.0, 1.0)),
])
def test_impossible_recipe_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CohortRecipe(**{field: value})


def test_recipe_file_with_a_negative_radius_is_refused_naming_the_field(tmp_path):
    path = tmp_path / "recipe.json"
    path.write_text(json.dumps({"trunk_radius_scale": -2.0}))
    with pytest.raises(AnatomyInputError, match="trunk_radius_scale"):
        load_recipe(path)


def test_slab_outside_the_head_and_tumors_too_large_for_the_brain(template):
    check_recipe_fits(CohortRecipe(), template)  # the shipped defaults fit
    with pytest.raises(ValueError, match="mra_slab_centre_mni.*outside the head"):
        check_recipe_fits(CohortRecipe(mra_slab_centre_mni=(0.0, 0.0, 250.0)), template)
    with pytest.raises(ValueError, match="tumor_volume_ml.*largest ball"):
        check_recipe_fits(CohortRecipe(tumor_volume_ml=(3.0, 30.0, 2000.0)), template)


def test_vessel_and_phantom_configs_refuse_negative_values():
    with pytest.raises(ValueError, match="min_radius_mm"):
        VesselTreeConfig(min_radius_mm=-0.1)
    with pytest.raises(ValueError, match="recipe"):
        VesselTreeConfig(recipe="dense")
    with pytest.raises(ValueError, match="mra_noise"):
        PhantomConfig(mra_noise=-0.1)


# ---------------------------------------------------------------- alignment
def test_mra_that_does_not_overlap_the_t1_is_refused_with_both_extents(toy, tmp_path):
    import nibabel as nib

    from needlesim.anatomy.io import conform_intensities

    _, files, _ = toy
    img = nib.load(str(files.mra))
    far = img.affine.copy()
    far[:3, 3] += [0.0, 0.0, 400.0]
    away = save_image(np.asanyarray(img.dataobj), far, tmp_path / "IXI001-Toy-0001-MRA.nii.gz")
    _, t1_aff, _ = conform_intensities(files.t1)
    with pytest.raises(AnatomyInputError, match=r"does not overlap the T1.*MRA covers x \[.*T1 covers x \[") as info:
        segment_vessels(away, t1_aff, t1_extent=world_extent(files.t1, "T1"))
    assert str(away) in str(info.value)
    segment_vessels(files.mra, t1_aff, t1_extent=world_extent(files.t1, "T1"))  # the overlapping one is fine


def test_alignment_difference_over_2_mm_warns_only_for_the_origin_alignment(toy, caplog):
    from needlesim.anatomy.io import conform_intensities

    _, files, _ = toy  # its MRA's stored origin is shifted by (5, -3, 2) mm
    _, t1_aff, _ = conform_intensities(files.t1)
    with caplog.at_level(logging.WARNING, logger="needlesim.anatomy.vessels"):
        _, info = segment_vessels(files.mra, t1_aff)
    assert info["alignment"] == "world"
    assert info["alignment_difference_mm"] == pytest.approx(np.sqrt(38.0), abs=0.01)
    assert caplog.text == ""  # the scanner frame is kept: a slab's other origin is expected, not a warning
    with caplog.at_level(logging.WARNING, logger="needlesim.anatomy.vessels"):
        segment_vessels(files.mra, t1_aff, VesselConfig(alignment="origin"))
    assert "differ by 6.2 mm" in caplog.text and "using 'origin' moves the vessels" in caplog.text


# ---------------------------------------------------------------- tumors inside the brain
def _cube(n: int) -> TumorTemplate:
    block = np.ones((n, n, n), bool)
    return TumorTemplate(block, block, np.zeros(3, np.int64), "cube_seg.nii.gz")


def test_placements_with_tumor_outside_the_brain_mask_are_rejected_and_counted():
    binary_t1 = np.ones((48, 48, 48), bool)  # step 4 sees "brain" everywhere
    brain = np.zeros_like(binary_t1)
    brain[:, :20, :] = True  # the segmented brain is only y < 20
    found = [find_placement(_cube(6), binary_t1, np.array([24.0, 24.0, 4.0]), np.random.default_rng(s), brain=brain)
             for s in range(5)]
    for placement in found:
        assert place_tumor(_cube(6), placement, brain.shape)[~brain].sum() == 0
    assert sum(p.rejected_outside_brain for p in found) > 0
    unchecked = find_placement(_cube(6), binary_t1, np.array([24.0, 24.0, 4.0]), np.random.default_rng(0),
                               TumorConfig(inside_brain=False))
    assert unchecked.rejected_outside_brain == 0
    with pytest.raises(AnatomyInputError, match="outside the brain mask"):
        find_placement(_cube(6), binary_t1, np.array([24.0, 24.0, 4.0]), np.random.default_rng(0),
                       TumorConfig(max_tries=30), brain=np.zeros_like(brain))


def test_prepared_toy_tumor_lies_inside_the_brain(toy_volume):
    from needlesim.labels import TUMOR

    volume = toy_volume
    assert (volume.labels == TUMOR).any() and not ((volume.labels == TUMOR) & ~volume.brain).any()
    assert volume.metadata["tumor"]["voxels_outside_brain"] == 0
    assert volume.metadata["parameters"]["tumor"]["inside_brain"] is True


def test_prepare_command_can_keep_the_papers_rule_alone(toy, tmp_path):
    from needlesim.cli import main
    from needlesim.scene import Scene

    _, files, tumor = toy
    out = tmp_path / "paper.npz"
    assert main(["prepare", "--t1", str(files.t1), "--aseg", str(files.aseg), "--mra", str(files.mra),
                 "--tumor", str(tumor), "--out", str(out), "--tumor-outside-brain", "--quiet"]) == 0
    tumor_meta = Scene.load(out).metadata
    assert tumor_meta["parameters"]["tumor"]["inside_brain"] is False
    assert tumor_meta["tumor"]["rejected_outside_brain"] == 0


def test_tumor_volumes_follow_the_recipe_distribution():
    from needlesim.anatomy.phantom import TumorPhantomConfig, tumor_labels

    config = TumorPhantomConfig(volume_median_ml=8.0, volume_log_sd=0.0, volume_range_ml=(1.0, 20.0))
    solid_ml = [np.isin(tumor_labels(np.random.default_rng(s), config), (1, 4)).sum() / 1000.0 for s in range(4)]
    assert all(4.0 < v < 16.0 for v in solid_ml)  # the irregular shape spreads each one by up to ~30 %
    assert 6.5 < np.mean(solid_ml) < 10.5  # about the 8 ml asked for


# ---------------------------------------------------------------- TOF: the threshold keeps basal arteries
def test_tof_threshold_keeps_the_basal_arteries(template):
    """Render the default tree in template space (1.5 mm, no warp) with the phantom's inflow x
    calibre brightness, Rician noise and tissue, threshold at 67 % of the maximum: the voxels
    kept lie around the skull base / circle of Willis, and include the carotids and basilar."""
    rng = np.random.default_rng(4)
    tree = grow_vessel_tree(template, rng)
    config = PhantomConfig()
    voxel = 1.5
    lo = np.array([-75.0, -110.0, -75.0])
    shape = (100, 124, 110)
    to_vox = lambda p: (p - lo) / voxel  # noqa: E731
    signal = render_tubes(to_vox(tree.starts), to_vox(tree.ends), tree.radii, arterial_brightness(tree, config),
                          shape, voxel)
    signal = np.maximum(signal, config.mra_tissue * (signal >= 0))
    noisy = np.hypot(signal + config.mra_noise * rng.standard_normal(shape), config.mra_noise * rng.standard_normal(shape))
    kept = np.argwhere(threshold_vessels(noisy, 0.67)) * voxel + lo
    assert len(kept) > 100
    assert np.mean(kept[:, 2] < 10.0) > 0.9  # basal: below z = +10 MNI mm, the top of the circle of Willis region
    assert np.mean(kept[:, 2] > 40.0) < 0.01  # nothing of the convexity
    for name in ("internal carotid", "basilar", "M1"):
        waypoints = np.array(next(t[3] for t in IXI_TRUNKS if t[0] == name), float)
        mid = waypoints[len(waypoints) // 2]
        assert np.min(np.linalg.norm(kept - mid, axis=1)) < 5.0, name
    veins = tree.kind == 1
    assert arterial_brightness(tree, config)[veins].max() < config.mra_tissue  # saturation band: veins suppressed


# ---------------------------------------------------------------- cerebellum
def test_cerebellum_label_is_under_the_tentorium_behind_the_brainstem(template):
    a = template.affine
    cerebellum = np.argwhere(np.isin(template.aseg, (7, 8, 46, 47))) @ a[:3, :3].T + a[:3, 3]
    stem = (np.argwhere(template.aseg == 16) @ a[:3, :3].T + a[:3, 3]).mean(axis=0)
    temporal_base = np.abs(cerebellum[:, 0]) > 40
    assert 100.0 < len(cerebellum) / 1000.0 < 200.0  # ml
    assert cerebellum[:, 1].max() < stem[1] - 5  # behind the brain-stem
    assert cerebellum[:, 2].max() < -8 and np.all(cerebellum[temporal_base, 2] < -10 - 0.35 * 40)
    centroid = cerebellum.mean(axis=0)
    assert abs(centroid[0]) < 3 and -75 < centroid[1] < -55 and -45 < centroid[2] < -28
    # the inferior temporal lobe (lateral, in front of the cerebellum) is cerebrum, not cerebellum
    i, j, k = np.round(np.linalg.solve(a[:3, :3], np.array([-50.0, -30.0, -25.0]) - a[:3, 3])).astype(int)
    assert template.aseg[i, j, k] in (2, 3, 24, 0)


# ---------------------------------------------------------------- the cohort report
def test_cohort_report_on_the_toy_scene(toy_volume, tmp_path, capsys):
    from needlesim.cli import main

    path = toy_volume.save(tmp_path / "toy.npz")
    out = tmp_path / "report.json"
    assert main(["cohort-report", str(path), "--starts", "20", "--json", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "vessel volume by thirds" in text and "BraTS 2020" in text
    content = json.loads(out.read_text())
    (row,) = content["scenes"]
    assert content["summary"]["scenes"] == 1
    assert row["vessel_ml"] > 0 and sum(row["vessel_thirds_ml"]) == pytest.approx(row["vessel_ml"])
    assert row["tumor_inside_brain"] == 1.0 and 0.0 <= row["reachable_fraction"] <= 1.0
    assert row["tumor_ml"] == pytest.approx(toy_volume.metadata["tumor"]["solid_voxels"] / 1000.0)
    assert len(row["start_clearance_mm"]) == 3  # p10 / median / p90 of the 20 starts
    assert main(["cohort-report", str(tmp_path / "missing.npz"), "--quiet"]) == 2


# ---------------------------------------------------------------- generator v4: arteries out of the brain tissue
def test_subarachnoid_trunks_leave_the_brain_tissue(template):
    """Generator v4 (the shipped cohort) moves the trunk centrelines out of brain tissue; v3
    keeps its waypoint polylines, which cut through white matter and the brain-stem."""
    from scipy import ndimage

    from needlesim.anatomy.vesseltree import _Field, _ixi_trunks, _polyline

    inv = np.linalg.inv(template.affine)
    tissue = _Field(template, template.tissue_depth)

    def deep_fraction(flag):
        chunks, _ = _ixi_trunks(np.random.default_rng(3), VesselTreeConfig(subarachnoid_trunks=flag), tissue if flag else None)
        pts = np.concatenate([_polyline(np.stack([a, b]), 0.5) for c in chunks for a, b in zip(c[0], c[1])])
        depth = ndimage.map_coordinates(template.tissue_depth, (pts @ inv[:3, :3].T + inv[:3, 3]).T, order=1)
        return float(np.mean(depth > 2.0)), chunks

    v3, v3_chunks = deep_fraction(False)
    v4, v4_chunks = deep_fraction(True)
    assert v3 > 0.2  # about a quarter of the v3 trunk length lies more than 2 mm inside tissue
    assert v4 < 0.03
    # a vessel that never enters tissue (the left vertebral artery, outside the brain) is left as it was
    np.testing.assert_array_equal(v4_chunks[2][0], v3_chunks[2][0])
    # the whole tree grows with the same random draws after the trunks
    trees = [grow_vessel_tree(template, np.random.default_rng(3), VesselTreeConfig(subarachnoid_trunks=f)) for f in (False, True)]
    assert len(trees[1].starts) > 0 and trees[1].kind.sum() == trees[0].kind.sum()  # same veins
    assert load_recipe().generator_version == 4 and load_recipe().phantom_config().vessels.subarachnoid_trunks is True
    assert CohortRecipe(generator_version=3).phantom_config().vessels.subarachnoid_trunks is False  # the old cohort rebuilds
