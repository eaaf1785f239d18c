"""Regression tests for issue 28 (reliability round 3): one error rule for every command, bounded
counts and rates, scene meshes checked against their labels, target checks, gzip integrity,
plans re-validated before they are drawn, and a lock on an evaluation's output folder."""

from __future__ import annotations

import copy
import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from needlesim import distance
from needlesim.cli import main
from needlesim.scene import Scene
from scene_files import arrays, rewrite, toy, toy_path  # noqa: F401 - toy, toy_path are fixtures


def one_error_line(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    """The captured stderr, checked to be one ``error:`` line (no traceback) holding ``words``."""
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def vessel_bar_scene(target: tuple[float, float, float] | None = None) -> Scene:
    """40^3 mm: a vessel bar along x at y, z in [18, 22], a tumor block below it (z 4-11)."""
    labels = np.zeros((40, 40, 40), np.uint8)
    labels[:, 18:23, 18:23] = 2
    labels[16:25, 16:25, 4:12] = 3
    landmarks = None if target is None else {"target": np.asarray(target, dtype=np.float64)}
    return Scene.from_labels(labels, None, landmarks=landmarks)


# ---------------------------------------------------------------- one error rule
@pytest.mark.parametrize("dtype", [np.float32, bool])
@pytest.mark.parametrize("command", [
    ["clearance", "--point", "30", "30", "30"],
    ["plan", "--planner", "straight", "--start", "32", "32", "60"],
    ["info"],
])
def test_float_or_bool_labels_are_one_error_line(toy_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 dtype: type, command: list[str]) -> None:
    labels = arrays(toy_path)["labels"].astype(dtype)
    bad = rewrite(toy_path, tmp_path / "labels.npz", labels=labels)
    assert main([command[0], "--scene", str(bad), *command[1:]]) == 2
    one_error_line(capsys, str(bad), "integer")


def test_an_unexpected_exception_is_a_bug_report_with_its_traceback(monkeypatch: pytest.MonkeyPatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    import needlesim.cli.scene as scene_cli

    def broken(args):  # noqa: ANN001, ANN202
        raise AttributeError("a bug")

    monkeypatch.setattr(scene_cli, "_info", broken)
    assert main(["info", "--scene", "x.npz"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "AttributeError: a bug" in err
    assert "this is a bug in needlesim" in err and "please report it" in err


# ---------------------------------------------------------------- bounded counts and rates
@pytest.mark.parametrize("flag, value", [
    ("--fps", "inf"), ("--fps", "1e9"), ("--fps", "0"), ("--fps", "nan"), ("--hold", "inf"), ("--hold", "1e9"),
    ("--hold", "-1"), ("--orbit-frames", "100000000"), ("--width", "100000"),
])
def test_render_refuses_unbounded_rates_and_counts(toy_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   flag: str, value: str) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["render", "--scene", str(toy_path), "--planner", "straight", "--out", str(tmp_path / "v.mp4"),
              flag, value])
    assert exit_.value.code == 2
    one_error_line(capsys, flag)


def test_help_states_the_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.limits import MAX_FPS, MAX_ORBIT_FRAMES, MAX_STARTS_PER_SCENE, MAX_SUBJECTS

    for command, text in ((["render"], f"at most {MAX_FPS:g}"), (["render"], f"0-{MAX_ORBIT_FRAMES}"),
                          (["phantom"], f"1-{MAX_SUBJECTS:,}"), (["evaluate"], f"1-{MAX_STARTS_PER_SCENE:,}")):
        with pytest.raises(SystemExit):
            main([*command, "--help"])
        assert text in " ".join(capsys.readouterr().out.split())


def test_record_plan_refuses_too_many_frames(toy: Scene, tmp_path: Path) -> None:
    from needlesim.planners import make_planner
    from needlesim.render.video import record_plan

    plan = make_planner("straight").plan(toy, np.array([32.0, 32.0, 60.0]))
    with pytest.raises(ValueError, match="frames, more than the limit"):
        record_plan(toy, plan, tmp_path / "v.mp4", fps=10, orbit_frames=30_000)
    with pytest.raises(ValueError, match="fps must be in"):
        record_plan(toy, plan, tmp_path / "v.mp4", fps=float("inf"))


def test_phantom_subjects_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["phantom", str(tmp_path / "p"), "--subjects", "1000000000"])
    assert exit_.value.code == 2
    one_error_line(capsys, "--subjects")
    assert not (tmp_path / "p").exists()


def test_evaluate_starts_bounded_and_memory_checked(toy_path: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--planners", "straight", "--scenes", str(toy_path), "--starts-per-scene", "100000000",
              "--out", str(tmp_path / "e")])
    assert exit_.value.code == 2
    one_error_line(capsys, "--starts-per-scene")
    import needlesim.limits as limits

    monkeypatch.setattr(limits, "available_memory", lambda: 4096)  # 4 kB left: any run is too big
    assert main(["evaluate", "--planners", "straight", "--scenes", str(toy_path), "--starts-per-scene", "10",
                 "--workers", "0", "--no-progress", "--out", str(tmp_path / "e")]) == 2
    one_error_line(capsys, "memory")
    assert not (tmp_path / "e" / "starts.csv").exists()


def test_training_threads_zero_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.training import sac

    with pytest.raises(SystemExit) as exit_:
        sac.main(["--threads", "0", "--no-eval"])
    assert exit_.value.code == 2
    one_error_line(capsys, "--threads")


# ---------------------------------------------------------------- meshes against their labels
def _garbage(content: dict[str, np.ndarray], name: str, kind: str, rng: np.random.Generator) -> dict:
    vertices, faces = content[f"mesh_{name}_vertices"], content[f"mesh_{name}_faces"]
    if kind == "random faces":
        return {f"mesh_{name}_faces": rng.integers(0, len(vertices), faces.shape).astype(faces.dtype)}
    if kind == "permuted vertex rows":
        return {f"mesh_{name}_vertices": vertices[rng.permutation(len(vertices))]}
    if kind == "inward winding":
        return {f"mesh_{name}_faces": faces[:, ::-1].copy()}
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["random faces", "permuted vertex rows", "inward winding"])
@pytest.mark.parametrize("name", ["vessel", "ventricle"])
def test_garbage_mesh_topology_is_rebuilt_and_clearance_is_exact(toy: Scene, toy_path: Path, tmp_path: Path,
                                                                  name: str, kind: str,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    content = arrays(toy_path)
    bad = rewrite(toy_path, tmp_path / "garbage.npz", **_garbage(content, name, kind, np.random.default_rng(3)))
    scene = Scene.load(bad)
    assert f"rebuilding the {name} mesh" in caplog.text
    points = np.random.default_rng(1).uniform(2, 62, size=(60, 3))
    got = distance.clearance(scene, points).distance
    want = distance.clearance(toy, points).distance
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_a_mesh_missing_one_part_is_rebuilt(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    labels = np.zeros((40, 40, 40), np.uint8)
    labels[5:12, 5:12, 5:12] = 1
    labels[25:32, 25:32, 25:32] = 1
    labels[18:22, 18:22, 2:6] = 3
    path = Scene.from_labels(labels).save(tmp_path / "two.npz")
    content = arrays(path)
    vertices, faces = content["mesh_ventricle_vertices"], content["mesh_ventricle_faces"]
    keep = np.all(vertices[faces][:, :, 0] < 20, axis=1)  # the first block's faces only: closed, on the surface
    used = np.unique(faces[keep])
    index = np.full(len(vertices), -1)
    index[used] = np.arange(len(used))
    part = rewrite(path, tmp_path / "part.npz", mesh_ventricle_vertices=vertices[used],
                   mesh_ventricle_faces=index[faces[keep]].astype(faces.dtype))
    scene = Scene.load(part)
    assert "rebuilding the ventricle mesh" in caplog.text and "beyond the mesh" in caplog.text
    assert scene.meshes["ventricle"].volume == pytest.approx(Scene.load(path).meshes["ventricle"].volume)


@pytest.mark.parametrize("reorder", ["faces", "vertices"])
def test_reordered_but_equal_meshes_are_kept(toy_path: Path, tmp_path: Path, reorder: str,
                                             caplog: pytest.LogCaptureFixture) -> None:
    content = arrays(toy_path)
    vertices, faces = content["mesh_vessel_vertices"], content["mesh_vessel_faces"]
    rng = np.random.default_rng(0)
    if reorder == "faces":
        changes = {"mesh_vessel_faces": faces[rng.permutation(len(faces))]}
    else:
        order = rng.permutation(len(vertices))
        changes = {"mesh_vessel_vertices": vertices[order], "mesh_vessel_faces": np.argsort(order)[faces].astype(faces.dtype)}
    Scene.load(rewrite(toy_path, tmp_path / "same.npz", **changes))
    assert "rebuilding" not in caplog.text


# ---------------------------------------------------------------- targets
def test_a_target_outside_the_volume_is_refused_everywhere(toy_path: Path, tmp_path: Path, toy: Scene,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.env import NeedleSteeringEnv

    content = arrays(toy_path)
    values = content["landmark_values"].copy()
    values[list(content["landmark_names"]).index("target")] = 1000.0
    bad = rewrite(toy_path, tmp_path / "far.npz", landmark_values=values)
    with pytest.raises(ValueError, match="'target' landmark .* outside the volume"):
        Scene.load(bad)
    with pytest.raises(ValueError, match="outside the volume"):
        Scene.from_labels(toy.labels, landmarks={"target": np.array([1000.0, 1000.0, 1000.0])})
    assert main(["evaluate", "--planners", "straight", "--scenes", str(bad), "--starts-per-scene", "1",
                 "--workers", "0", "--no-progress", "--out", str(tmp_path / "e")]) == 2
    one_error_line(capsys, "outside the volume")
    assert main(["plan", "--scene", str(toy_path), "--planner", "straight", "--start", "32", "32", "60",
                 "--target", "1000", "1000", "1000"]) == 2
    one_error_line(capsys, "--target", "outside the scene volume")
    moved = copy.copy(toy)
    moved.landmarks["target"] = np.array([1000.0, 1000.0, 1000.0])
    env = NeedleSteeringEnv(scenes=[moved])
    with pytest.raises(ValueError, match="outside the scene volume"):
        env.reset(seed=0)


def test_a_target_inside_a_vessel_is_flagged(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.env import NeedleSteeringEnv

    scene = vessel_bar_scene(target=(5.0, 20.0, 20.0))
    path = scene.save(tmp_path / "vessel_target.npz")
    out = tmp_path / "plan.json"
    main(["plan", "--scene", str(path), "--planner", "straight", "--start", "5", "20", "38", "--json",
          "--out", str(out)])
    captured = capsys.readouterr()
    assert json.loads(captured.out)["target_obstacle"] == "vessel"
    assert "inside the vessel" in captured.err
    assert json.loads(out.read_text())["info"]["target_obstacle"] == "vessel"
    env = NeedleSteeringEnv(scenes=[str(path)])
    _, info = env.reset(seed=0, options={"start": [30.0, 30.0, 38.0]})
    assert info["target_obstacle"] == "vessel"
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["target_obstacle"] == "vessel"


# ---------------------------------------------------------------- gzip integrity
@pytest.mark.parametrize("reader", ["read_intensities", "read_labels"])
def test_a_corrupted_nii_gz_is_refused(tmp_path: Path, reader: str) -> None:
    import nibabel as nib

    from needlesim.anatomy import io

    data = (np.arange(40 * 40 * 40).reshape(40, 40, 40) % 7).astype(np.int16)
    path = tmp_path / "t1.nii.gz"
    nib.save(nib.Nifti1Image(data, np.eye(4)), str(path))
    raw = bytearray(path.read_bytes())
    middle = len(raw) // 2
    raw[middle:middle + 64] = bytes(64)  # 64 bytes overwritten inside the compressed stream
    path.write_bytes(bytes(raw))
    with pytest.raises(io.AnatomyInputError, match="corrupt gzip stream"):
        getattr(io, reader)(path)


def test_an_intact_nii_gz_still_reads(tmp_path: Path) -> None:
    import nibabel as nib

    from needlesim.anatomy.io import read_labels

    data = (np.arange(30 * 31 * 32).reshape(30, 31, 32) % 4).astype(np.int16)
    nib.save(nib.Nifti1Image(data, np.eye(4)), str(tmp_path / "ok.nii.gz"))
    got, _ = read_labels(tmp_path / "ok.nii.gz")
    np.testing.assert_array_equal(got, data)
    assert gzip.decompress((tmp_path / "ok.nii.gz").read_bytes())  # a real gzip stream


# ---------------------------------------------------------------- plans drawn as the validator sees them
@pytest.fixture()
def lying_plan(tmp_path: Path) -> tuple[Path, Path]:
    """A scene and a plan file through its vessel that claims "reached" and a valid verdict."""
    from needlesim.planners import make_planner

    scene = vessel_bar_scene()
    scene_path = scene.save(tmp_path / "bar.npz")
    plan = make_planner("straight").plan(scene, np.array([20.0, 20.0, 38.0]))
    assert plan.status == "collision"
    path = plan.save_json(tmp_path / "lying.json")
    data = json.loads(path.read_text())
    data["status"], data["reached_target"] = "reached", True
    data["info"]["validation"].update(valid=True, reason="ok", failure=None, step=None, structure=None)
    path.write_text(json.dumps(data))
    return scene_path, path


def test_revalidated_shows_the_verdict_not_the_claim(lying_plan: tuple[Path, Path],
                                                      caplog: pytest.LogCaptureFixture) -> None:
    from needlesim.plan import Plan
    from needlesim.validation import revalidated

    scene_path, plan_path = lying_plan
    plan = revalidated(Scene.load(scene_path), Plan.load_json(plan_path), "--plan x")
    assert plan.status == "collision" and not plan.reached_target
    assert "claims reached" in caplog.text and "touches the vessel" in caplog.text


def test_slices_and_export_warn_about_a_lying_plan(lying_plan: tuple[Path, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    scene_path, plan_path = lying_plan
    assert main(["export", "--scene", str(scene_path), "--plan", str(plan_path), "--out", str(tmp_path / "x")]) == 0
    assert "showing the validator's verdict" in capsys.readouterr().err
    assert main(["slices", "--scene", str(scene_path), "--plan", str(plan_path), "--out",
                 str(tmp_path / "s.png")]) == 0
    assert "showing the validator's verdict" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["render", "slices", "export", "view"])
def test_a_plan_outside_the_scene_is_refused(lying_plan: tuple[Path, Path], tmp_path: Path, command: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    scene_path, plan_path = lying_plan
    data = json.loads(plan_path.read_text())
    data["poses"] = [[1e300, 20.0, 20.0 - 5 * i, *pose[3:]] for i, pose in enumerate(data["poses"])]
    far = tmp_path / "far.json"
    far.write_text(json.dumps(data))
    out = {"render": "r.png", "slices": "s.png", "export": "x", "view": "v.html"}[command]
    assert main([command, "--scene", str(scene_path), "--plan", str(far), "--out", str(tmp_path / out)]) == 2
    one_error_line(capsys, str(far), "outside this scene's volume")


def test_slices_center_outside_the_volume_is_refused(toy_path: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["slices", "--scene", str(toy_path), "--center", "1e6", "30", "30", "--out",
                 str(tmp_path / "s.png")]) == 2
    one_error_line(capsys, "outside the scene volume")
    assert not (tmp_path / "s.png").exists()


def test_a_complex_action_is_refused(toy_path: Path) -> None:
    from needlesim.env import NeedleSteeringEnv

    env = NeedleSteeringEnv(scenes=[str(toy_path)])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.array([0.5 + 0.5j]))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(["0.5"])


# ---------------------------------------------------------------- concurrent evaluations
def test_a_second_evaluation_into_the_same_folder_is_refused(toy_path: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from needlesim.atomic import exclusive_folder

    out = tmp_path / "eval"
    args = ["evaluate", "--planners", "straight", "--scenes", str(toy_path), "--starts-per-scene", "1",
            "--workers", "0", "--no-progress", "--no-save-plans", "--out", str(out)]
    with exclusive_folder(out, "--out"):  # another run holds it
        assert main(args) == 2
        one_error_line(capsys, "in use by another run")
        assert not (out / "starts.csv").exists()
    assert main(args) == 0  # released: the next run works
    assert (out / "plans.csv").is_file()
