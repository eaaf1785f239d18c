"""Regression tests for issue 16: every defect the input audit found (scene files trusted after
loading, lying headers, outputs checked too late, fragile resume, children outliving their
parent, silent-wrong answers)."""

from __future__ import annotations

import gzip
import os
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest

from needlesim import distance
from needlesim.cli import main
from needlesim.scene import Scene
from needlesim.synthetic import toy_scene
from scene_files import arrays, rewrite, toy, toy_path  # noqa: F401 - toy, toy_path are fixtures


# ---------------------------------------------------------------- scene files are validated
def test_out_of_range_face_index_is_refused_not_a_segfault(toy_path: Path, tmp_path: Path) -> None:
    faces = arrays(toy_path)["mesh_vessel_faces"].copy()
    faces[0, 0] = 10**6
    bad = rewrite(toy_path, tmp_path / "faces.npz", mesh_vessel_faces=faces)
    with pytest.raises(ValueError, match="mesh_vessel_faces holds vertex indices"):
        Scene.load(bad)


def test_nan_vertex_is_refused(toy_path: Path, tmp_path: Path) -> None:
    vertices = arrays(toy_path)["mesh_vessel_vertices"].copy()
    vertices[3] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        Scene.load(rewrite(toy_path, tmp_path / "nan.npz", mesh_vessel_vertices=vertices))


def test_nan_landmark_is_refused(toy_path: Path, tmp_path: Path) -> None:
    values = arrays(toy_path)["landmark_values"].copy()
    values[0, 1] = np.nan
    with pytest.raises(ValueError, match="landmark .* must be a finite"):
        Scene.load(rewrite(toy_path, tmp_path / "landmark.npz", landmark_values=values))


def test_truncated_mask_is_refused(toy: Scene, tmp_path: Path) -> None:
    scene = Scene.from_labels(toy.labels, toy.affine, masks={"brain": toy.labels >= 0})
    path = scene.save(tmp_path / "masked.npz")
    packed = arrays(path)["mask_brain"]
    with pytest.raises(ValueError, match="bit-packed bytes"):
        Scene.load(rewrite(path, tmp_path / "short.npz", mask_brain=packed[: packed.size // 2]))


def test_all_zero_labels_with_meshes_are_refused(toy_path: Path, tmp_path: Path) -> None:
    zeros = np.zeros_like(arrays(toy_path)["labels"])
    with pytest.raises(ValueError, match="no obstacle"):
        Scene.load(rewrite(toy_path, tmp_path / "zeros.npz", labels=zeros))


def test_mesh_of_a_structure_the_labels_lack_is_refused(toy_path: Path, tmp_path: Path) -> None:
    labels = arrays(toy_path)["labels"].copy()
    labels[labels == 3] = 0
    with pytest.raises(ValueError, match="tumor mesh but its labels have no tumor"):
        Scene.load(rewrite(toy_path, tmp_path / "notumor.npz", labels=labels))


def test_mesh_straying_from_the_labels_is_rebuilt(toy: Scene, toy_path: Path, tmp_path: Path) -> None:
    vertices = arrays(toy_path)["mesh_vessel_vertices"] + np.array([3.0, 0.0, 0.0])  # 3 voxels off
    scene = Scene.load(rewrite(toy_path, tmp_path / "shifted.npz", mesh_vessel_vertices=vertices))
    np.testing.assert_allclose(scene.meshes["vessel"].bounds, toy.meshes["vessel"].bounds)
    point = np.array([[5.0, 5.0, 5.0]])
    assert distance.clearance(scene, point).distance[0] == pytest.approx(distance.clearance(toy, point).distance[0])


def test_a_consistent_mesh_is_kept_as_stored(toy: Scene, toy_path: Path) -> None:
    loaded = Scene.load(toy_path)
    for name, mesh in toy.meshes.items():
        np.testing.assert_array_equal(loaded.meshes[name].vertices, mesh.vertices)


def test_truncated_npz_is_a_clean_error(toy_path: Path, tmp_path: Path) -> None:
    data = toy_path.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable .npz scene"):
        Scene.load(bad)


def _npy_header_member(shape: tuple[int, ...]) -> bytes:
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "|u1", "fortran_order": False, "shape": shape})
    return buffer.getvalue() + b"\0" * 64


def test_npz_claiming_4000_cubed_is_refused_before_allocation(toy_path: Path, tmp_path: Path) -> None:
    bad = tmp_path / "huge.npz"
    with zipfile.ZipFile(bad, "w") as archive:
        archive.writestr("format.npy", _npy_header_member(()))
        archive.writestr("labels.npy", _npy_header_member((4000, 4000, 4000)))
    with pytest.raises(ValueError, match="more than the limit"):
        Scene.load(bad)


def test_voxel_limit_is_configurable(toy_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NEEDLESIM_MAX_VOXELS", "1000")
    with pytest.raises(ValueError, match="NEEDLESIM_MAX_VOXELS"):
        Scene.load(toy_path)
    monkeypatch.setenv("NEEDLESIM_MAX_VOXELS", "banana")
    with pytest.raises(ValueError, match="positive integer"):
        Scene.load(toy_path)


# ---------------------------------------------------------------- NIfTI / MGZ headers
def _lying_nifti(path: Path, shape: tuple[int, int, int], compress: bool) -> Path:
    import nibabel as nib

    header = nib.Nifti1Header()
    header.set_data_dtype(np.int16)
    header.set_data_shape(shape)
    header.set_qform(np.eye(4), code=1)
    raw = header.binaryblock + b"\0" * 4 + np.ones(64, np.int16).tobytes()
    path.write_bytes(gzip.compress(raw) if compress else raw)
    return path


@pytest.mark.parametrize("shape", [(768, 768, 768), (2048, 2048, 2048), (300, 300, 300)])
@pytest.mark.parametrize("compress", [False, True])
def test_lying_nifti_headers_are_refused_before_allocation(tmp_path: Path, shape: tuple[int, int, int],
                                                           compress: bool) -> None:
    from needlesim.anatomy.io import AnatomyInputError, read_labels

    path = _lying_nifti(tmp_path / ("big.nii.gz" if compress else "big.nii"), shape, compress)
    with pytest.raises(AnatomyInputError, match="limit|truncated or its header lies"):
        read_labels(path)


# ---------------------------------------------------------------- outputs are checked first
def test_plan_out_folder_is_a_clean_error(toy_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "--scene", str(toy_path), "--planner", "straight", "--out", "."])
    assert code == 2 and "--out" in capsys.readouterr().err


def test_prepare_out_folder_is_refused_before_the_pipeline(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = str(tmp_path / "never-read.nii.gz")  # the output check comes first
    code = main(["prepare", "--t1", missing, "--aseg", missing, "--mra", missing, "--tumor", missing,
                 "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--out" in err and "folder" in err


def test_evaluate_out_file_and_negative_workers(toy_path: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert main(["evaluate", "--planners", "straight", "--scenes", str(toy_path), "--out", str(a_file)]) == 2
    assert "is a file" in capsys.readouterr().err
    out = tmp_path / "results"
    assert main(["evaluate", "--planners", "straight", "--scenes", str(toy_path), "--workers", "-1",
                 "--out", str(out)]) == 2
    assert "--workers" in capsys.readouterr().err
    assert not out.exists()  # no starts.csv written before the failure


def test_phantom_onto_a_file_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert main(["phantom", str(a_file)]) == 2
    assert "is a file" in capsys.readouterr().err


def test_prepare_cohort_limit_zero_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["prepare", "--cohort", "--limit", "0"]) == 2
    assert "--limit" in capsys.readouterr().err


def test_training_bad_device_leaves_no_run_folder(toy_path: Path, tmp_path: Path) -> None:
    from needlesim.training import sac

    out = tmp_path / "run"
    with pytest.raises(SystemExit):
        sac.main(["--scenes", str(toy_path), "--no-eval", "--timesteps", "100", "--device", "tpu",
                  "--no-progress", "--out", str(out)])
    assert not out.exists()


def test_phantom_files_are_world_readable(tmp_path: Path) -> None:
    from needlesim.anatomy.phantom import save_image

    path = save_image(np.ones((4, 4, 4), np.int16), np.eye(4), tmp_path / "x.nii.gz")
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~_umask()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.nii.gz"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ---------------------------------------------------------------- silent-wrong answers
def test_grid_clearance_far_outside_is_exact(toy: Scene) -> None:
    points = np.array([[1400.0, 30.0, 30.0], [30.0, -700.0, 30.0], [20.0, 20.0, 20.0]])
    grid = distance.clearance(toy, points, method="grid")
    exact = distance.clearance(toy, points, method="exact")
    np.testing.assert_allclose(grid.distance[:2], exact.distance[:2])
    assert grid.distance[0] > 1300
    assert abs(grid.distance[2] - exact.distance[2]) < 1.5  # inside the grid: the grid's answer


@pytest.mark.parametrize("method", ["label_at", "world_to_voxel", "inside_volume", "occupancy_at_point",
                                    "label_at_point"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_scene_coordinates_refuse_nan(toy: Scene, method: str, bad: float) -> None:
    point = np.array([10.0, bad, 10.0])
    with pytest.raises(ValueError, match="finite"):
        getattr(toy, method)(point if method.endswith("_point") else point[None])


def test_garbage_model_zip_is_refused_before_evaluation(toy_path: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "model.zip"
    model.write_bytes(b"not a zip" * 100)
    out = tmp_path / "results"
    code = main(["evaluate", "--planners", "sac", "--planner-option", f"sac.model_path={model}",
                 "--scenes", str(toy_path), "--starts-per-scene", "1", "--workers", "0", "--out", str(out)])
    assert code == 2 and "not a stable-baselines3 model" in capsys.readouterr().err
    assert not (out / "plans.csv").exists()


def test_evaluation_rows_follow_the_scene_content_not_its_name(tmp_path: Path) -> None:
    from needlesim.evaluation.problems import load_or_draw_starts, problems_from_starts
    from needlesim.evaluation.runner import PlannerSpec, ResultStore, RunConfig, make_tasks, run_tasks

    scenes, out = tmp_path / "scenes", tmp_path / "out"
    path = toy_scene(seed=0).save(scenes / "same.npz")

    def run() -> tuple[int, object]:
        starts = load_or_draw_starts(out / "starts.csv", [str(path)], 2, 7)
        tasks = make_tasks([PlannerSpec("straight")], problems_from_starts(starts))
        summary = run_tasks(tasks, out, RunConfig(workers=0, progress=False, save_plans=False))
        return summary.skipped, ResultStore(out / "plans.csv").load()

    assert run()[0] == 0
    assert run()[0] == 2  # same content: resumed
    toy_scene(seed=3, shape=(72, 72, 72)).save(path)  # another scene under the same name
    skipped, rows = run()
    assert skipped == 0 and len(rows) == 2
    fresh = out.parent / "fresh"
    starts = load_or_draw_starts(fresh / "starts.csv", [str(path)], 2, 7)
    run_tasks(make_tasks([PlannerSpec("straight")], problems_from_starts(starts)), fresh,
              RunConfig(workers=0, progress=False, save_plans=False))
    expected = ResultStore(fresh / "plans.csv").load()
    for column in ("start_x", "start_y", "final_distance_to_target_mm", "task_hash"):
        np.testing.assert_array_equal(rows[column].to_numpy(), expected[column].to_numpy())


def test_killed_writers_temporaries_are_removed_by_the_next_write(tmp_path: Path) -> None:
    from needlesim.atomic import atomic_write_text

    dead_pid = 2**22 + 12345  # above the default pid_max: never a live process
    stray = tmp_path / f".out.{dead_pid}-0123abcd.tmp.csv"
    stray.write_text("half")
    other = tmp_path / f".other.{dead_pid}-0123abcd.tmp.csv"
    other.write_text("half")
    atomic_write_text(tmp_path / "out.csv", "rows")
    assert not stray.exists() and other.exists()  # only the same output's temporaries


# ---------------------------------------------------------------- checkpoints as sets
def test_resume_takes_the_newest_complete_checkpoint(tmp_path: Path) -> None:
    from needlesim.training.callbacks import checkpoint_sets, newest_complete, remove_unfinished_sets

    folder = tmp_path / "checkpoints"
    complete = folder / "step_100"
    complete.mkdir(parents=True)
    for name in ("model.zip", "replay_buffer.pkl", "vecnormalize.pkl"):
        (complete / name).write_bytes(b"x")
    # An older version killed during the replay-buffer write: a flat model zip without buffer.
    (folder / "model_200_steps.zip").write_bytes(b"x")
    # This version killed mid-set: the staging folder never got renamed.
    staging = folder / ".step_300.0123abcd"
    staging.mkdir()
    (staging / "model.zip").write_bytes(b"x")
    assert [c.steps for c in checkpoint_sets(folder)] == [100, 200]
    assert newest_complete(folder, needs_buffer=True, needs_vecnormalize=True).steps == 100
    assert newest_complete(folder, needs_buffer=False, needs_vecnormalize=False).steps == 200
    remove_unfinished_sets(folder)
    assert not staging.exists()
