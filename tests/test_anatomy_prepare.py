"""Dataset folder discovery (IXI + FastSurfer + BraTS layouts), split, batch and index."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from needlesim.anatomy.io import AnatomyInputError
from needlesim.anatomy.prepare import (
    discover_brats, discover_ixi, prepare_batch, read_index, split_subjects, subject_key,
)
from needlesim.anatomy.testing import write_toy_subject
from needlesim.tissue import TISSUE_CLASSES, tissue_volume


def test_subject_key_of_ixi_names():
    assert subject_key("IXI002-Guys-0828-T1.nii.gz") == "IXI002-Guys-0828"
    assert subject_key("/data/IXI012-HH-1211-MRA.nii.gz") == "IXI012-HH-1211"
    assert subject_key("brain.nii.gz") is None


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    ixi, fs, brats = root / "IXI", root / "fastsurfer", root / "BraTS2020" / "MICCAI_BraTS2020_TrainingData"
    for n, name in enumerate(("IXI002-Guys-0828", "IXI012-HH-1211")):
        files, tumor = write_toy_subject(ixi, name, seed=n)
        fs.mkdir(exist_ok=True)
        shutil.move(str(ixi / name), str(fs / name))  # FastSurfer output in its own subjects dir
        case = brats / f"BraTS20_Training_00{n + 1}"
        case.mkdir(parents=True, exist_ok=True)
        shutil.copy(tumor, case / f"BraTS20_Training_00{n + 1}_seg.nii.gz")
        shutil.copy(tumor, case / f"BraTS20_Training_00{n + 1}_t1.nii.gz")  # other BraTS files are ignored
    shutil.rmtree(ixi / "BraTS")
    return ixi, fs, brats.parent


def test_discover_ixi_with_fastsurfer_folder(dataset):
    ixi, fs, _ = dataset
    subjects = discover_ixi(ixi, fs)
    assert [s.subject for s in subjects] == ["IXI002-Guys-0828", "IXI012-HH-1211"]
    assert subjects[0].aseg == fs / "IXI002-Guys-0828" / "mri" / "aparc.DKTatlas+aseg.deep.mgz"
    assert subjects[1].mra.name == "IXI012-HH-1211-MRA.nii.gz"
    with pytest.raises(AnatomyInputError, match="no FastSurfer segmentation"):
        discover_ixi(ixi)  # segmentations are not beside the IXI files


def test_discover_brats_finds_only_seg_files(dataset):
    _, _, brats = dataset
    files = discover_brats(brats)
    assert [f.name for f in files] == ["BraTS20_Training_001_seg.nii.gz", "BraTS20_Training_002_seg.nii.gz"]


def test_incomplete_and_empty_folders(tmp_path, dataset):
    ixi, fs, _ = dataset
    partial = tmp_path / "ixi"
    partial.mkdir()
    shutil.copy(ixi / "IXI002-Guys-0828-T1.nii.gz", partial)
    with pytest.raises(AnatomyInputError, match="IXI002-Guys-0828: missing MRA"):
        discover_ixi(partial, fs)
    (partial / "IXI002-Guys-0828-T1.nii.gz").unlink()
    with pytest.raises(AnatomyInputError, match="no IXI subjects"):
        discover_ixi(partial, fs)
    with pytest.raises(AnatomyInputError, match="no BraTS segmentation"):
        discover_brats(partial)
    with pytest.raises(AnatomyInputError, match="does not exist"):
        discover_ixi(tmp_path / "missing")


def test_split_is_seeded_20_68():
    names = [f"s{i:02d}" for i in range(88)]
    split = split_subjects(names, 20, seed=5)
    assert sum(v == "train" for v in split.values()) == 20 and sum(v == "test" for v in split.values()) == 68
    assert split == split_subjects(names, 20, seed=5)
    assert split != split_subjects(names, 20, seed=6)
    with pytest.raises(AnatomyInputError, match="n_train"):
        split_subjects(names[:3], 20)


def test_prepare_folder_command_writes_scenes_and_index(dataset, tmp_path):
    from needlesim.cli import main
    from needlesim.scene import Scene

    ixi, fs, brats = dataset
    out = tmp_path / "prepared"
    assert main(["prepare", "--ixi", str(ixi), "--fastsurfer", str(fs), "--brats", str(brats), "--out", str(out),
                 "--n-train", "1", "--quiet"]) == 0
    index = read_index(out / "index.json")
    assert [e["split"] for e in index["subjects"]].count("train") == 1
    for entry in index["subjects"]:
        scene = Scene.load(out / entry["scene"])
        assert scene.metadata["subject"] == entry["subject"]
        assert scene.metadata["sources"]["tumor"].endswith("_seg.nii.gz")
        classes = np.bincount(tissue_volume(scene).ravel(), minlength=len(TISSUE_CLASSES))  # issue 25
        for name in ("cerebral_white", "csf", "brainstem_cerebellum", "tumor"):
            assert classes[TISSUE_CLASSES.index(name)] > 0, name
    assert json.loads((out / "index.json").read_text())["parameters"]["tumor"]["overlap_fraction"] == 0.9
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    # a second run reuses the scenes
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    prepare_batch(discover_ixi(ixi, fs), discover_brats(brats), out, n_train=1, progress=False)
    assert mtimes == {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
