"""Reading and conforming volumes (needlesim.anatomy.io) and bad input files."""
from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest

from needlesim.anatomy.io import (
    CONFORMED_SHAPE, AnatomyInputError, conform_intensities, conform_labels, conformed_affine,
    read_intensities, read_labels, resample_to_grid, scale_to_uint8,
)
from needlesim.anatomy.phantom import grid_affine, save_image


def _marker_volume(axes: str, shape, voxel, marker_mm, value=7, dtype=np.int16):
    affine = grid_affine(axes, shape, voxel, np.zeros(3))
    data = np.zeros(shape, dtype)
    ijk = np.rint(np.linalg.solve(affine[:3, :3], np.asarray(marker_mm) - affine[:3, 3])).astype(int)
    data[tuple(ijk)] = value
    world = affine[:3, :3] @ ijk + affine[:3, 3]
    return data, affine, world


@pytest.mark.parametrize("axes,voxel,suffix", [("LPS", (1.0, 1.0, 1.0), ".nii.gz"), ("PSR", (0.9375, 0.9375, 1.2), ".nii"),
                                               ("LIA", (1.0, 1.0, 1.0), ".mgz")])
def test_conform_labels_orientation_shape_spacing(tmp_path, axes, voxel, suffix):
    data, affine, marker_world = _marker_volume(axes, (40, 36, 30), voxel, (10.0, -8.0, 6.0))
    data[0, 0, 0] = 3  # a second label keeps the map a real label map
    path = save_image(data, affine, tmp_path / f"labels{suffix}")
    labels, conf = conform_labels(path)
    assert labels.shape == CONFORMED_SHAPE
    assert np.issubdtype(labels.dtype, np.integer)
    assert set(np.unique(labels).tolist()) <= {0, 3, 7}
    np.testing.assert_allclose(conf[:3, :3], np.eye(3))  # 1 mm, RAS
    assert nib.aff2axcodes(conf) == ("R", "A", "S")
    (found,) = np.argwhere(labels == 7)
    np.testing.assert_allclose(conf[:3, :3] @ found + conf[:3, 3], marker_world, atol=0.75)


def test_conform_centre_is_freesurfer_c_ras():
    affine = grid_affine("LIA", (256, 256, 256), (1, 1, 1), np.array([3.0, -4.0, 5.0]))
    conf = conformed_affine(affine, (256, 256, 256))
    np.testing.assert_allclose(conf[:3, 3] + 128.0, [3.0, -4.0, 5.0])


def test_exact_reorder_equals_interpolated_path():
    rng = np.random.default_rng(0)
    data = rng.integers(0, 5, (30, 30, 30)).astype(np.int32)
    affine = grid_affine("LIA", (30, 30, 30), (1, 1, 1), np.zeros(3))
    target = conformed_affine(affine, data.shape)
    exact = resample_to_grid(data, affine, target, order=0)
    # the same map with a tiny rotation forces the general (affine_transform) path
    tilted = affine.copy()
    tilted[:3, :3] = affine[:3, :3] @ np.array([[1, 1e-7, 0], [-1e-7, 1, 0], [0, 0, 1]])
    general = resample_to_grid(data, tilted, target, order=0)
    assert np.array_equal(exact, general)


def test_float_stored_integer_labels_are_accepted_but_fractions_refused(tmp_path):
    data = np.zeros((8, 8, 8), np.float32)
    data[2, 2, 2] = 4.0
    ok = save_image(data, np.eye(4), tmp_path / "ok.nii.gz")
    labels, _ = read_labels(ok)
    assert labels.dtype == np.int32 and labels[2, 2, 2] == 4
    data[3, 3, 3] = 2.5
    bad = save_image(data, np.eye(4), tmp_path / "bad.nii.gz")
    with pytest.raises(AnatomyInputError, match="non-integer"):
        read_labels(bad)


def test_intensities_scaled_to_0_255(tmp_path):
    data = np.zeros((20, 20, 20), np.float32)
    data[5:15, 5:15, 5:15] = 1000.0
    data[8:12, 8:12, 8:12] = 3000.0
    path = save_image(data, np.diag([1.1, 1.1, 1.1, 1.0]), tmp_path / "t1.nii.gz")
    t1, conf, raw_max = conform_intensities(path)
    assert t1.dtype == np.uint8 and t1.shape == CONFORMED_SHAPE
    assert t1.max() == 255 and t1.min() == 0
    assert float(raw_max) == 3000.0
    assert scale_to_uint8(np.array([2.0, 4.0, 6.0])).tolist() == [0, 128, 255]


@pytest.mark.parametrize("shape,match", [((8, 8, 8, 2), "4-D"), ((8, 8), "2-D")])
def test_bad_dimensions(tmp_path, shape, match):
    path = tmp_path / "v.nii.gz"
    nib.save(nib.Nifti1Image(np.ones(shape, np.float32), np.eye(4)), str(path))
    with pytest.raises(AnatomyInputError, match=match) as info:
        read_intensities(path, "T1")
    assert str(path) in str(info.value)


def test_singleton_fourth_dimension_is_accepted(tmp_path):
    path = tmp_path / "v.nii.gz"
    nib.save(nib.Nifti1Image(np.ones((6, 6, 6, 1), np.float32), np.eye(4)), str(path))
    data, _ = read_intensities(path)
    assert data.shape == (6, 6, 6)


def test_missing_empty_corrupt_and_unsupported_files(tmp_path):
    with pytest.raises(AnatomyInputError, match="does not exist"):
        read_intensities(tmp_path / "nope.nii.gz", "T1")
    empty = tmp_path / "empty.nii.gz"
    empty.write_bytes(b"")
    with pytest.raises(AnatomyInputError, match="empty"):
        read_intensities(empty, "T1")
    corrupt = tmp_path / "corrupt.mgz"
    corrupt.write_bytes(b"not an image at all")
    with pytest.raises(AnatomyInputError, match="cannot be read"):
        read_labels(corrupt)
    other = tmp_path / "volume.png"
    other.write_bytes(b"x")
    with pytest.raises(AnatomyInputError, match="unsupported format"):
        read_labels(other)


def test_nan_intensities(tmp_path):
    data = np.ones((8, 8, 8), np.float32)
    data[1, 2, 3] = np.nan
    path = save_image(data, np.eye(4), tmp_path / "mra.nii.gz")
    with pytest.raises(AnatomyInputError, match="NaN") as info:
        read_intensities(path, "MRA")
    assert "mra.nii.gz" in str(info.value)
