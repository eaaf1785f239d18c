"""needlesim export: label map + color table + LPS meshes + markups, checked as Slicer reads them."""

import json
from pathlib import Path

import jsonschema
import nibabel as nib
import numpy as np
import pytest

from needlesim.cli import main
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.labels import STRUCTURES, TUMOR, VENTRICLE, VESSEL
from needlesim.planners.export import load_slicer_points, plan_views
from needlesim.scene import Scene
from needlesim.render.slicer import SLICER_STL_HEADER, lps_from_ras, read_stl

SCHEMA = Path(__file__).parent / "data" / "slicer" / "markups-schema-v1.0.3.json"


@pytest.fixture(scope="module")
def scene() -> Scene:
    """An asymmetric scene with anisotropic voxels, a flipped x axis and an offset origin, so a
    mesh in the wrong frame (RAS read as LPS, or voxel indices) cannot line up by accident."""
    labels = np.zeros((20, 24, 30), dtype=np.uint8)
    labels[2:6, 3:9, 4:10] = VENTRICLE
    labels[:, 15, :] = VESSEL
    labels[11:16, 4:10, 18:26] = TUMOR
    affine = np.array([[-1.5, 0, 0, 40.0], [0, 1.2, 0, -25.0], [0, 0, 2.0, 12.0], [0, 0, 0, 1]])
    return Scene.from_labels(labels, affine)


@pytest.fixture(scope="module")
def exported(scene, tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    scene_path = scene.save(folder / "subject.npz")
    env = NeedleSteeringEnv([scene], EnvConfig(kappa=0.0))
    start = scene.voxel_to_world(np.array([[13.0, 7.0, 29.0]]))[0]
    env.reset(seed=0, options={"start": start})
    for _ in range(3):
        *_, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        if terminated or truncated:
            break
    plan = env.trajectory_plan()
    plan_path = plan.save_json(folder / "plan.json", views=plan_views(plan, scene))
    out = folder / "slicer"
    assert main(["export", "--scene", str(scene_path), "--out", str(out), "--plan", str(plan_path)]) == 0
    return out, plan


def test_export_writes_every_file(exported):
    out, _ = exported
    names = sorted(p.name for p in out.iterdir())
    assert names == ["subject_label.nii.gz", "subject_labels.ctbl", "subject_plan.mrk.json",
                     "subject_tumor.stl", "subject_ventricle.stl", "subject_vessel.stl"]


def test_label_map_holds_the_labels_in_the_scene_frame(scene, exported):
    image = nib.load(exported[0] / "subject_label.nii.gz")
    assert np.array_equal(np.asarray(image.dataobj), scene.labels)
    np.testing.assert_allclose(image.affine, scene.affine)
    assert int(image.header["qform_code"]) == 1 and int(image.header["sform_code"]) == 1


def test_color_table_names_the_structures(exported):
    lines = (exported[0] / "subject_labels.ctbl").read_text().splitlines()
    assert lines[0].startswith("# Color table file")
    rows = [line.split() for line in lines if not line.startswith("#")]
    names = {int(row[0]): row[1] for row in rows}
    assert names == {0: "background", 1: "ventricle", 2: "vessel", 3: "tumor"}
    assert all(len(row) == 6 and all(0 <= int(v) <= 255 for v in row[2:]) for row in rows)


def _boundary_violations(vertices_voxel: np.ndarray, labels: np.ndarray, label: int) -> int:
    """Vertices that are not where marching cubes at level 0.5 puts them: on the edge between
    a voxel of ``label`` and one without it (one coordinate half-integer, the others integer)."""
    bad = 0
    padded = np.pad(labels, 1)
    for v in vertices_voxel + 1.0:
        frac = np.abs(v - np.round(v))
        half = np.isclose(frac, 0.5, atol=1e-3)
        if half.sum() != 1 or not np.allclose(frac[~half], 0.0, atol=1e-3):
            bad += 1
            continue
        low = np.round(v - 0.5 * half).astype(int)
        high = low + half.astype(int)
        inside = [padded[tuple(low)] == label, padded[tuple(high)] == label]
        bad += int(inside[0] == inside[1])
    return bad


@pytest.mark.parametrize("structure", sorted(STRUCTURES.values()))
def test_meshes_are_lps_with_slicers_header_and_lie_on_the_label_boundaries(exported, structure):
    out, _ = exported
    header, triangles = read_stl(out / f"subject_{structure}.stl")
    assert header == SLICER_STL_HEADER and "SPACE=LPS" in header
    image = nib.load(out / "subject_label.nii.gz")
    labels = np.asarray(image.dataobj)
    to_voxel = np.linalg.inv(image.affine)
    lps = triangles.reshape(-1, 3)
    ras = lps_from_ras(lps)  # what Slicer does on reading SPACE=LPS
    voxel = ras @ to_voxel[:3, :3].T + to_voxel[:3, 3]
    label = {name: i for i, name in STRUCTURES.items()}[structure]
    assert _boundary_violations(voxel, labels, label) == 0
    # The same check fails for the file read without the LPS -> RAS flip: the test can tell.
    wrong = lps @ to_voxel[:3, :3].T + to_voxel[:3, 3]
    assert _boundary_violations(wrong, labels, label) > 0.5 * len(wrong)


def test_markups_follow_slicers_schema_and_the_plan(exported):
    out, plan = exported
    document = json.loads((out / "subject_plan.mrk.json").read_text())
    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft7Validator.check_schema(schema)
    jsonschema.validate(document, schema, cls=jsonschema.Draft7Validator)
    np.testing.assert_allclose(load_slicer_points(out / "subject_plan.mrk.json"), plan.positions)
    bad = json.loads(json.dumps(document))
    bad["markups"][0]["coordinateSystem"] = "XYZ"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema, cls=jsonschema.Draft7Validator)


def test_export_refuses_a_file_as_out_folder(scene, tmp_path, capsys):
    path = scene.save(tmp_path / "s.npz")
    (tmp_path / "file").write_text("x")
    assert main(["export", "--scene", str(path), "--out", str(tmp_path / "file")]) == 2
    assert "--out" in capsys.readouterr().err
