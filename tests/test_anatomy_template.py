"""The shipped compact template is what scripts/derive_template.py derives from nilearn's
MNI152 2009a files (needs the optional ``nilearn``; reported as skipped without it)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from needlesim.anatomy.template import load_template

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "derive_template.py"


@pytest.mark.slow
def test_derive_template_reproduces_the_shipped_file(tmp_path):
    pytest.importorskip("nilearn", reason="re-deriving the template needs the optional nilearn (pip install -e '.[templates]')")
    out = tmp_path / "template.npz"
    subprocess.run([sys.executable, str(SCRIPT), "--out", str(out)], check=True, capture_output=True)
    shipped, derived = load_template(), load_template(out)
    assert np.array_equal(shipped.t1, derived.t1)
    assert np.array_equal(shipped.aseg, derived.aseg)
    assert np.array_equal(shipped.affine, derived.affine)
    assert shipped.notice == derived.notice


def _centroid_mm(t, ids):
    return t.affine[:3, :3] @ np.argwhere(np.isin(t.aseg, ids)).mean(axis=0) + t.affine[:3, 3]


def test_template_anatomy_is_plausible():
    t = load_template()

    def centroid(ids):
        return _centroid_mm(t, ids)

    stem = centroid([16])
    assert abs(stem[0]) < 2 and -40 < stem[1] < -20 and -45 < stem[2] < -25  # pons/medulla, MNI mm
    left, right = centroid([4]), centroid([43])
    assert left[0] < -5 and right[0] > 5 and left[2] > stem[2] + 30  # lateral ventricles above it
    assert centroid([15])[2] < centroid([14])[2]  # 4th ventricle below the 3rd
    voxel_ml = abs(np.linalg.det(t.affine[:3, :3])) / 1000.0
    assert 3 < (t.aseg == 4).sum() * voxel_ml < 30  # ml, a lateral ventricle of a young adult
    assert 1100 < t.brain.sum() * voxel_ml < 2100  # ml, brain inside the skull-stripped template
