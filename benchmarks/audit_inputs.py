"""Audit: try bad and edge inputs across the CLI and the library, count crashes, tracebacks, hangs and
silent-wrong answers (issue 16's and issue 28's classes of defects, plus more).

Each case is expected either to fail with a clear error or to be accepted and answer
correctly (its own check says what correct is). Outcomes:

- ``clear error``: an expected failure raised ``ValueError``/``TypeError``/``FileNotFoundError``
  from needlesim's or training's own code (a CLI exits 2 with a one-line ``error:``);
- ``accepted``: an edge case that was accepted and passed its correctness check;
- ``traceback``: any other exception, or one raised from inside a library (numpy, nibabel...),
  or a CLI printing a traceback;
- ``silent-wrong``: an expected failure that succeeded, or an accepted case whose answer is wrong;
- ``crash``: the interpreter died (cases run in a worker process that the driver restarts);
- ``hang``: a case ran longer than ``--case-timeout`` seconds (default 90); the driver kills the
  worker and goes on with the next case.

The worker runs with its data segment limited to ``--memory-limit`` GiB (default 6), so an
input that allocates without bound ends in a MemoryError (a traceback) instead of taking the
shared machine's memory.

    python benchmarks/audit_inputs.py            # prints one line per case and the counts
    python benchmarks/audit_inputs.py --json audit.json
    python benchmarks/audit_inputs.py --groups errors bounds   # only some groups
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import io
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
OWN_CODE = (str(REPO / "needlesim"), str(REPO / "training"))


class SilentWrong(AssertionError):
    """An accepted input gave a wrong answer."""


@dataclass(frozen=True)
class Case:
    group: str
    name: str
    expect: str  # "error" or "accept"
    run: Callable[[Path], None]


CASES: list[Case] = []


def case(group: str, name: str, expect: str = "error") -> Callable[[Callable[[Path], None]], Callable[[Path], None]]:
    def register(function: Callable[[Path], None]) -> Callable[[Path], None]:
        CASES.append(Case(group, name, expect, function))
        return function

    return register


class CleanExit(Exception):
    """A CLI run that exited 2 with a one-line error."""


def cli_output(argv: list[str]) -> tuple[int, str, str]:
    """Run ``needlesim`` in-process: (exit code, stdout, stderr); raise CleanExit for a clean usage
    error (exit 1 or 2 with one ``error:`` line) and RuntimeError for a printed traceback."""
    from needlesim.cli import main

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = int(exit_.code or 0)
        except Exception as error:  # noqa: BLE001 - escaping main() means the user sees a traceback
            raise RuntimeError(f"traceback: {type(error).__name__}: {error}") from None
    text = err.getvalue()
    if "Traceback" in text:
        raise RuntimeError(f"traceback printed: {text[-300:]}")
    if code == 2 and "error" in text:
        raise CleanExit(text.strip().splitlines()[-1])
    return code, out.getvalue(), text


@contextlib.contextmanager
def warnings_shown():  # noqa: ANN201
    """Let warnings through while a case checks that one is printed (cases run with them off)."""
    import logging

    logging.disable(logging.NOTSET)
    try:
        yield
    finally:
        logging.disable(logging.WARNING)


def cli(argv: list[str]) -> int:
    """Run ``needlesim`` in-process; raise CleanExit for a clean usage error."""
    return cli_output(argv)[0]


def training_cli(argv: list[str]) -> int:
    from needlesim.training import sac

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = sac.main(argv)
        except SystemExit as exit_:
            if exit_.code == 2 and "error" in err.getvalue():
                raise CleanExit(err.getvalue().strip().splitlines()[-1]) from None
            raise
        except Exception as error:  # noqa: BLE001 - escaping main() means the user sees a traceback
            raise RuntimeError(f"traceback: {type(error).__name__}: {error}") from None
    if "Traceback" in err.getvalue():
        raise RuntimeError(f"traceback printed: {err.getvalue()[-300:]}")
    if code == 2 and "error" in err.getvalue():
        raise CleanExit(err.getvalue().strip().splitlines()[-1])
    return code


# ---------------------------------------------------------------------------- fixtures
def toy_path(work: Path, seed: int = 0) -> Path:
    from needlesim.synthetic import toy_scene

    path = work / f"toy{seed}.npz"
    if not path.exists():
        toy_scene(seed=seed).save(path)
    return path


def arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def corrupt(work: Path, name: str, **changes: np.ndarray | None) -> Path:
    content = arrays(toy_path(work))
    for key, value in changes.items():
        if value is None:
            content.pop(key, None)
        else:
            content[key] = value
    path = work / f"{name}.npz"
    np.savez_compressed(path, **content)
    return path


def load(path: Path):  # noqa: ANN201
    from needlesim.scene import Scene

    return Scene.load(path)


def bad_faces(work: Path) -> Path:
    faces = arrays(toy_path(work))["mesh_vessel_faces"].copy()
    faces[0, 0] = 10**6
    return corrupt(work, "faces", mesh_vessel_faces=faces)


def nan_vertex(work: Path) -> Path:
    vertices = arrays(toy_path(work))["mesh_vessel_vertices"].copy()
    vertices[5] = np.nan
    return corrupt(work, "nanvertex", mesh_vessel_vertices=vertices)


# ---------------------------------------------------------------------------- scene files
@case("scene", "out-of-range face index: Scene.load")
def _(work: Path) -> None:
    load(bad_faces(work))


@case("scene", "out-of-range face index: clearance")
def _(work: Path) -> None:
    from needlesim import distance

    distance.clearance(load(bad_faces(work)), [[30.0, 30.0, 30.0]])


@case("scene", "out-of-range face index: needlesim plan")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(bad_faces(work)), "--planner", "straight", "--start", "32", "32", "60"])


@case("scene", "out-of-range face index: needlesim evaluate")
def _(work: Path) -> None:
    cli(["evaluate", "--planners", "straight", "--scenes", str(bad_faces(work)), "--starts-per-scene", "1",
         "--workers", "0", "--no-progress", "--out", str(work / "eval-faces")])


@case("scene", "out-of-range face index: env.step")
def _(work: Path) -> None:
    from needlesim.env import NeedleSteeringEnv

    env = NeedleSteeringEnv(scenes=[str(bad_faces(work))])
    env.reset(seed=0)
    env.step(env.action_space.sample())


@case("scene", "NaN vertex: Scene.load")
def _(work: Path) -> None:
    load(nan_vertex(work))


@case("scene", "NaN vertex: needlesim plan")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(nan_vertex(work)), "--planner", "straight", "--start", "32", "32", "60"])


@case("scene", "NaN landmark")
def _(work: Path) -> None:
    values = arrays(toy_path(work))["landmark_values"].copy()
    values[0] = np.nan
    load(corrupt(work, "nanlandmark", landmark_values=values))


@case("scene", "truncated bit-packed mask")
def _(work: Path) -> None:
    from needlesim.scene import Scene

    scene = Scene.load(toy_path(work))
    path = Scene.from_labels(scene.labels, scene.affine, masks={"brain": scene.labels >= 0}).save(work / "masked.npz")
    content = arrays(path)
    content["mask_brain"] = content["mask_brain"][:100]
    np.savez_compressed(work / "shortmask.npz", **content)
    load(work / "shortmask.npz")


@case("scene", "all-zero labels with meshes")
def _(work: Path) -> None:
    load(corrupt(work, "zeros", labels=np.zeros((64, 64, 64), np.uint8)))


@case("scene", "truncated .npz")
def _(work: Path) -> None:
    data = toy_path(work).read_bytes()
    (work / "truncated.npz").write_bytes(data[: len(data) // 3])
    load(work / "truncated.npz")


@case("scene", "header claiming 4000^3 labels")
def _(work: Path) -> None:
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "|u1", "fortran_order": False, "shape": (4000,) * 3})
    with zipfile.ZipFile(work / "huge.npz", "w") as archive:
        archive.writestr("labels.npy", buffer.getvalue() + b"\0" * 100)
    load(work / "huge.npz")


for _name, _changes in {
    "float labels": {"labels": np.zeros((64, 64, 64), np.float32)},
    "2-D labels": {"labels": np.zeros((64, 64), np.uint8)},
    "label id 7": {"labels": np.full((64, 64, 64), 7, np.uint8)},
    "singular affine": {"affine": np.zeros((4, 4))},
    "NaN affine": {"affine": np.full((4, 4), np.nan)},
    "affine last row wrong": {"affine": np.ones((4, 4))},
    "missing format": {"format": None},
    "wrong format": {"format": np.array("other/1")},
    "missing labels": {"labels": None},
    "metadata not JSON": {"metadata_json": np.array("{not json")},
    "metadata a list": {"metadata_json": np.array("[1, 2]")},
    "landmark values wrong shape": {"landmark_values": np.zeros((1, 2))},
    "float faces": {"mesh_vessel_faces": np.zeros((10, 3), np.float64)},
    "2-column vertices": {"mesh_vessel_vertices": np.zeros((10, 2))},
    "faces without vertices": {"mesh_vessel_vertices": None},
    "negative face index": {"mesh_vessel_faces": -np.ones((10, 3), np.int32)},
    "infinite vertex": {"mesh_tumor_vertices": np.full((10, 3), np.inf)},
}.items():
    def _run(work: Path, name: str = _name, changes: dict = _changes) -> None:
        load(corrupt(work, name.replace(" ", "_").replace("/", "_"), **changes))

    case("scene", _name)(_run)


@case("scene", "pickled object array")
def _(work: Path) -> None:
    content = arrays(toy_path(work))
    content["labels"] = np.array([{"a": 1}], dtype=object)
    np.savez(work / "pickle.npz", **content, allow_pickle=True)
    load(work / "pickle.npz")


@case("scene", "a text file named .npz")
def _(work: Path) -> None:
    (work / "text.npz").write_text("hello")
    load(work / "text.npz")


@case("scene", "an empty file")
def _(work: Path) -> None:
    (work / "empty.npz").write_bytes(b"")
    load(work / "empty.npz")


@case("scene", "a folder as scene file")
def _(work: Path) -> None:
    (work / "folder.npz").mkdir(exist_ok=True)
    load(work / "folder.npz")


@case("scene", "tumor mesh without tumor labels")
def _(work: Path) -> None:
    labels = arrays(toy_path(work))["labels"].copy()
    labels[labels == 3] = 0
    load(corrupt(work, "notumor", labels=labels))


def _same_clearance(scene, truth) -> None:  # noqa: ANN001
    from needlesim import distance

    points = np.random.default_rng(1).uniform(0, 63, size=(30, 3))
    got, want = distance.clearance(scene, points).distance, distance.clearance(truth, points).distance
    if np.max(np.abs(got - want)) > 1.0:
        raise SilentWrong(f"clearance differs from the labels' truth by {np.max(np.abs(got - want)):.2f} mm")


@case("scene", "mesh shifted 3 voxels from its labels (rebuilt)", expect="accept")
def _(work: Path) -> None:
    vertices = arrays(toy_path(work))["mesh_vessel_vertices"] + 3.0
    _same_clearance(load(corrupt(work, "shifted", mesh_vessel_vertices=vertices)), load(toy_path(work)))


@case("scene", "mesh missing for a labelled structure (rebuilt)", expect="accept")
def _(work: Path) -> None:
    scene = load(corrupt(work, "nomesh", mesh_vessel_vertices=None, mesh_vessel_faces=None))
    if "vessel" not in scene.meshes:
        raise SilentWrong("no vessel mesh although the labels hold vessels")
    _same_clearance(scene, load(toy_path(work)))


@case("scene", "a valid scene", expect="accept")
def _(work: Path) -> None:
    _same_clearance(load(toy_path(work)), load(toy_path(work)))


# ---------------------------------------------------------------------------- NIfTI / MGZ
def lying_nifti(path: Path, shape: tuple[int, ...], compress: bool) -> Path:
    import nibabel as nib

    header = nib.Nifti1Header()
    header.set_data_dtype(np.int16)
    header.set_data_shape(shape)
    raw = header.binaryblock + b"\0" * 4 + np.ones(64, np.int16).tobytes()
    path.write_bytes(gzip.compress(raw) if compress else raw)
    return path


def read(path: Path, labels: bool = True) -> None:
    from needlesim.anatomy.io import read_intensities, read_labels

    (read_labels if labels else read_intensities)(path)


for _shape in ((768, 768, 768), (2048, 2048, 2048), (300, 300, 300)):
    for _compress in (False, True):
        def _run(work: Path, shape: tuple = _shape, compress: bool = _compress) -> None:
            read(lying_nifti(work / ("lie.nii.gz" if compress else "lie.nii"), shape, compress))

        case("nifti", f"header claims {_shape[0]}^3 ({'.nii.gz' if _compress else '.nii'})")(_run)


def save_nifti(path: Path, data: np.ndarray) -> Path:
    import nibabel as nib

    nib.save(nib.Nifti1Image(data, np.eye(4)), str(path))
    return path


@case("nifti", "truncated .nii.gz")
def _(work: Path) -> None:
    path = save_nifti(work / "ok.nii.gz", np.ones((20, 20, 20), np.int16))
    data = path.read_bytes()
    (work / "cut.nii.gz").write_bytes(data[: len(data) // 2])
    read(work / "cut.nii.gz")


@case("nifti", "4-D volume")
def _(work: Path) -> None:
    read(save_nifti(work / "4d.nii", np.ones((5, 5, 5, 3), np.int16)))


@case("nifti", "2-D volume")
def _(work: Path) -> None:
    read(save_nifti(work / "2d.nii", np.ones((5, 5), np.int16)))


@case("nifti", "NaN intensities")
def _(work: Path) -> None:
    data = np.ones((5, 5, 5), np.float32)
    data[1, 1, 1] = np.nan
    read(save_nifti(work / "nan.nii", data), labels=False)


@case("nifti", "non-integer label map")
def _(work: Path) -> None:
    read(save_nifti(work / "float.nii", np.full((5, 5, 5), 0.5, np.float32)))


@case("nifti", "unsupported suffix")
def _(work: Path) -> None:
    (work / "image.png").write_bytes(b"x")
    read(work / "image.png")


@case("nifti", "empty .nii.gz")
def _(work: Path) -> None:
    (work / "empty.nii.gz").write_bytes(b"")
    read(work / "empty.nii.gz")


@case("nifti", "a valid small .mgz", expect="accept")
def _(work: Path) -> None:
    import nibabel as nib

    from needlesim.anatomy.io import read_labels

    data = (np.arange(6 * 7 * 8).reshape(6, 7, 8) % 4).astype(np.int32)
    nib.save(nib.MGHImage(data, np.eye(4)), str(work / "ok.mgz"))
    got, _ = read_labels(work / "ok.mgz")
    if not np.array_equal(got, data):
        raise SilentWrong("labels read back differ")


# ---------------------------------------------------------------------------- outputs
@case("outputs", "plan --out .")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "32", "32", "60", "--out", "."])


@case("outputs", "plan --out an existing folder")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--out", str(work)])


@case("outputs", "plan --out below a file")
def _(work: Path) -> None:
    (work / "afile").write_text("x")
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--out", str(work / "afile" / "p.json")])


@case("outputs", "plan --slicer without .mrk.json")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--slicer", str(work / "x.json")])


@case("outputs", "prepare --out DIR (one subject)")
def _(work: Path) -> None:
    missing = str(work / "missing.nii.gz")
    cli(["prepare", "--t1", missing, "--aseg", missing, "--mra", missing, "--tumor", missing, "--out", str(work)])


@case("outputs", "evaluate --out FILE")
def _(work: Path) -> None:
    (work / "afile").write_text("x")
    cli(["evaluate", "--planners", "straight", "--scenes", str(toy_path(work)), "--out", str(work / "afile")])


@case("outputs", "evaluate --workers -1 (no starts.csv)")
def _(work: Path) -> None:
    out = work / "eval-neg"
    try:
        cli(["evaluate", "--planners", "straight", "--scenes", str(toy_path(work)), "--workers", "-1", "--out", str(out)])
    finally:
        if (out / "starts.csv").exists():
            raise SilentWrong("starts.csv written before the failure")


@case("outputs", "phantom FILE")
def _(work: Path) -> None:
    (work / "afile").write_text("x")
    cli(["phantom", str(work / "afile")])


@case("outputs", "render --out a folder")
def _(work: Path) -> None:
    cli(["render", "--scene", str(toy_path(work)), "--planner", "straight", "--out", str(work)])


@case("outputs", "render --out .txt")
def _(work: Path) -> None:
    cli(["render", "--scene", str(toy_path(work)), "--planner", "straight", "--out", str(work / "x.txt")])


@case("outputs", "training --device tpu (no config.yaml left)")
def _(work: Path) -> None:
    out = work / "run-tpu"
    try:
        training_cli(["--scenes", str(toy_path(work)), "--no-eval", "--timesteps", "100", "--device", "tpu",
                      "--no-progress", "--out", str(out)])
    finally:
        if (out / "config.yaml").exists():
            raise SilentWrong("config.yaml left behind")


@case("outputs", "training --out FILE")
def _(work: Path) -> None:
    (work / "afile").write_text("x")
    training_cli(["--scenes", str(toy_path(work)), "--no-eval", "--timesteps", "100", "--no-progress",
                  "--out", str(work / "afile")])


@case("outputs", "phantom files are 0644", expect="accept")
def _(work: Path) -> None:
    from needlesim.anatomy.phantom import save_image

    path = save_image(np.ones((4, 4, 4), np.int16), np.eye(4), work / "phantom" / "x.nii.gz")
    mask = os.umask(0)
    os.umask(mask)
    if path.stat().st_mode & 0o777 != 0o666 & ~mask:
        raise SilentWrong(f"mode {oct(path.stat().st_mode & 0o777)}")


# ---------------------------------------------------------------------------- resume
@case("resume", "evaluate: another scene under the same name", expect="accept")
def _(work: Path) -> None:
    from needlesim.synthetic import toy_scene

    folder, out = work / "same-name", work / "eval-same"
    path = toy_scene(seed=0).save(folder / "scene.npz")
    args = ["evaluate", "--planners", "straight", "--scenes", str(path), "--starts-per-scene", "2", "--workers", "0",
            "--no-progress", "--out", str(out)]
    cli(args)
    toy_scene(seed=5, shape=(72, 72, 72)).save(path)  # another scene (other start region) under the old name
    cli(args)
    fresh = work / "eval-fresh"
    cli(args[:-1] + [str(fresh)])
    from needlesim.evaluation.runner import ResultStore, comparable_rows

    a = comparable_rows(ResultStore(out / "plans.csv").load()).drop(columns=["error"])
    b = comparable_rows(ResultStore(fresh / "plans.csv").load()).drop(columns=["error"])
    if not a.equals(b):
        differ = [c for c in a.columns if not a[c].equals(b[c])]
        raise SilentWrong(f"rows of the old scene reused ({', '.join(differ)} differ from a fresh run)")


@case("resume", "training: newest checkpoint lacks its buffer, an older set is complete", expect="accept")
def _(work: Path) -> None:
    import shutil

    from needlesim.training.callbacks import checkpoint_sets

    out = work / "run-resume"
    training_cli(["--scenes", str(toy_path(work)), "--no-eval", "--timesteps", "100", "--n-envs", "1",
                  "--checkpoint-freq", "50", "--set", "learning_starts=20", "--set", "policy_kwargs.net_arch=[16]",
                  "--no-progress", "--video-episodes", "0", "--out", str(out)])
    sets = checkpoint_sets(out / "checkpoints")
    shutil.copy(sets[-1].model, out / "checkpoints" / "model_150_steps.zip")  # an old-style zip, no buffer
    code = training_cli(["--resume", str(out), "--timesteps", "200", "--no-progress", "--no-eval"])
    summary = json.loads((out / "summary.json").read_text())
    if code != 0 or summary["timesteps"] != 200:
        raise SilentWrong(f"resume ended with {code}, {summary.get('timesteps')} steps")


# ---------------------------------------------------------------------------- silent-wrong answers
@case("answers", "grid clearance 1,400 mm outside the volume", expect="accept")
def _(work: Path) -> None:
    from needlesim import distance

    scene = load(toy_path(work))
    grid = distance.clearance(scene, [[1400.0, 30.0, 30.0]], method="grid").distance[0]
    exact = distance.clearance(scene, [[1400.0, 30.0, 30.0]]).distance[0]
    if abs(grid - exact) > 1e-6:
        raise SilentWrong(f"grid says {grid:.1f} mm, exact {exact:.1f} mm")


for _method in ("label_at", "world_to_voxel", "inside_volume", "occupancy"):
    for _value in (np.nan, np.inf):
        def _run(work: Path, method: str = _method, value: float = _value) -> None:
            scene = load(toy_path(work))
            point = np.array([[10.0, value, 10.0]])
            getattr(scene, method)(point, 1) if method == "occupancy" else getattr(scene, method)(point)

        case("answers", f"{_method} with {_value}")(_run)


@case("answers", "clearance of a NaN point")
def _(work: Path) -> None:
    from needlesim import distance

    distance.clearance(load(toy_path(work)), [[np.nan, 1.0, 1.0]])


@case("answers", "path_clearance through an infinite point")
def _(work: Path) -> None:
    from needlesim import distance

    distance.path_clearance(load(toy_path(work)), [[1.0, 1.0, 1.0], [np.inf, 1.0, 1.0]])


@case("answers", "plan --start nan")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "nan", "0", "0"])


@case("answers", "clearance CLI with a NaN point")
def _(work: Path) -> None:
    cli(["clearance", "--scene", str(toy_path(work)), "--point", "nan", "0", "0"])


@case("answers", "garbage SAC model.zip in evaluate")
def _(work: Path) -> None:
    (work / "model.zip").write_bytes(b"garbage" * 50)
    cli(["evaluate", "--planners", "sac", "--planner-option", f"sac.model_path={work / 'model.zip'}", "--scenes",
         str(toy_path(work)), "--starts-per-scene", "1", "--workers", "0", "--no-progress", "--out",
         str(work / "eval-garbage")])


@case("answers", "model.zip without its policy weights")
def _(work: Path) -> None:
    from needlesim.models import check_model_file

    from needlesim.data import model_dir

    with zipfile.ZipFile(model_dir("sac") / "model.zip") as source, zipfile.ZipFile(work / "noweights.zip", "w") as out:
        for name in source.namelist():
            if name != "policy.pth":
                out.writestr(name, source.read(name))
    check_model_file(work / "noweights.zip")


@case("answers", "prepare --cohort --limit 0")
def _(work: Path) -> None:
    cli(["prepare", "--cohort", "--limit", "0"])


@case("answers", "evaluate --starts-per-scene 0")
def _(work: Path) -> None:
    cli(["evaluate", "--planners", "straight", "--scenes", str(toy_path(work)), "--starts-per-scene", "0",
         "--out", str(work / "eval-zero")])


@case("answers", "evaluate --scenes test:abc")
def _(work: Path) -> None:
    cli(["evaluate", "--planners", "straight", "--scenes", "test:abc", "--out", str(work / "eval-abc")])


def plan_file(work: Path, mutate: Callable[[dict], None] | None = None, text: str | None = None) -> Path:
    from needlesim.planners import make_planner

    base = work / "plan-base.json"
    if not base.exists():
        make_planner("straight").plan(load(toy_path(work)), np.array([32.0, 32.0, 60.0])).save_json(base)
    data = json.loads(base.read_text())
    if mutate is not None:
        mutate(data)
    path = work / "plan-case.json"
    path.write_text(text if text is not None else json.dumps(data))
    return path


@case("plans", "plan JSON with a non-unit quaternion")
def _(work: Path) -> None:
    from needlesim.plan import Plan

    Plan.load_json(plan_file(work, lambda d: d["poses"][0].__setitem__(3, 5.0)))


@case("plans", "truncated plan JSON")
def _(work: Path) -> None:
    from needlesim.plan import Plan

    text = plan_file(work).read_text()
    Plan.load_json(plan_file(work, text=text[: len(text) // 2]))


@case("plans", "plan JSON without poses")
def _(work: Path) -> None:
    from needlesim.plan import Plan

    Plan.load_json(plan_file(work, lambda d: d.pop("poses")))


@case("plans", "plan JSON with a NaN position")
def _(work: Path) -> None:
    from needlesim.plan import Plan

    Plan.load_json(plan_file(work, text=plan_file(work).read_text().replace("[32.0", "[NaN", 1)))


@case("configs", "training config: invalid YAML")
def _(work: Path) -> None:
    from needlesim.training.config import load_config

    (work / "bad.yaml").write_text("a: [1, 2\n")
    load_config("sac", work / "bad.yaml")


@case("configs", "training config: unknown key")
def _(work: Path) -> None:
    from needlesim.training.config import load_config

    (work / "unknown.yaml").write_text("NeedleSteering-v0:\n  bogus: 1\n")
    load_config("sac", work / "unknown.yaml")


@case("configs", "training --set n_timesteps=-5")
def _(work: Path) -> None:
    from needlesim.training.config import load_config

    load_config("sac", overrides=["n_timesteps=-5"])


# ---------------------------------------------------------------------------- issue 28: one error rule
for _dtype in ("float32", "bool"):
    for _command in (["clearance", "--point", "30", "30", "30"],
                     ["plan", "--planner", "straight", "--start", "32", "32", "60"], ["info"]):
        def _run(work: Path, dtype: str = _dtype, command: list = _command) -> None:
            labels = arrays(toy_path(work))["labels"].astype(dtype)
            path = corrupt(work, f"labels_{dtype}", labels=labels)
            cli([command[0], "--scene", str(path), *command[1:]])

        case("errors", f"{_dtype} labels: needlesim {_command[0]}")(_run)

for _flag in ("--fps", "--hold"):
    def _run(work: Path, flag: str = _flag) -> None:
        cli(["render", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "32", "32", "60",
             "--width", "96", "--height", "64", "--out", str(work / "inf.mp4"), flag, "inf"])

    case("errors", f"render {_flag} inf")(_run)


@case("errors", "python -m training.sac --threads 0")
def _(work: Path) -> None:
    training_cli(["--scenes", str(toy_path(work)), "--no-eval", "--timesteps", "100", "--threads", "0",
                  "--no-progress", "--out", str(work / "run-threads")])


@case("errors", "evaluate --starts-per-scene 100000000")
def _(work: Path) -> None:
    cli(["evaluate", "--planners", "straight", "--scenes", str(toy_path(work)), "--starts-per-scene", "100000000",
         "--workers", "0", "--no-progress", "--out", str(work / "eval-huge")])


@case("errors", "training --eval-starts 1e12")
def _(work: Path) -> None:
    training_cli(["--scenes", str(toy_path(work)), "--timesteps", "100", "--eval-starts", "1000000000000",
                  "--no-progress", "--out", str(work / "run-evalstarts")])


# ---------------------------------------------------------------------------- issue 28: bounds (hangs)
for _flag, _value in (("--fps", "1e9"), ("--hold", "1e9"), ("--orbit-frames", "100000000"), ("--width", "100000")):
    def _run(work: Path, flag: str = _flag, value: str = _value) -> None:
        cli(["render", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "32", "32", "60",
             "--width", "96", "--height", "64", "--out", str(work / "big.mp4"), flag, value])

    case("bounds", f"render {_flag} {_value}")(_run)


@case("bounds", "phantom --subjects 1000000000")
def _(work: Path) -> None:
    cli(["phantom", str(work / "phantom-many"), "--subjects", "1000000000", "--no-progress"])


@case("bounds", "plan --entry auto --candidates 1000000000")
def _(work: Path) -> None:
    cli(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--entry", "auto", "--candidates",
         "1000000000"])


@case("bounds", "render a video at the bounds (60 fps, 2 s hold, 36 orbit frames)", expect="accept")
def _(work: Path) -> None:
    out = work / "ok.mp4"
    code = cli(["render", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "32", "32", "60",
                "--width", "96", "--height", "64", "--fps", "60", "--hold", "2", "--orbit-frames", "36",
                "--max-triangles", "2000", "--out", str(out)])
    if code != 0 or not out.is_file() or out.stat().st_size == 0:
        raise SilentWrong(f"exit {code}, no video")


# ---------------------------------------------------------------------------- issue 28: mesh topology
def _step_verdicts(scene, count: int = 77) -> list[bool]:  # noqa: ANN001
    from needlesim.collision import check_step
    from needlesim.kinematics import INSERTION_QUATERNION, Pose

    rng = np.random.default_rng(7)
    starts = rng.uniform(8, 56, size=(count, 3))
    return [bool(check_step(scene, Pose(p, INSERTION_QUATERNION), float(r)).hit)
            for p, r in zip(starts, rng.uniform(-np.pi, np.pi, count))]


def _same_answers(scene, truth) -> None:  # noqa: ANN001
    """Clearance within 0.5 mm of the scene rebuilt from its labels at 200 points, and the same
    swept-step collision verdicts on 77 random steps."""
    from needlesim import distance

    points = np.random.default_rng(1).uniform(2, 62, size=(200, 3))
    got, want = distance.clearance(scene, points).distance, distance.clearance(truth, points).distance
    error = float(np.max(np.abs(got - want)))
    flipped = sum(a != b for a, b in zip(_step_verdicts(scene), _step_verdicts(truth)))
    if error > 0.5 or flipped:
        raise SilentWrong(f"clearance off by up to {error:.2f} mm, {flipped} of 77 step verdicts flipped")


def _garbage_mesh(work: Path, structure: str, kind: str) -> Path:
    content = arrays(toy_path(work))
    vertices, faces = content[f"mesh_{structure}_vertices"], content[f"mesh_{structure}_faces"]
    rng = np.random.default_rng(11)
    if kind == "random faces (in range)":
        changes = {f"mesh_{structure}_faces": rng.integers(0, len(vertices), faces.shape).astype(faces.dtype)}
    elif kind == "permuted vertex rows":
        changes = {f"mesh_{structure}_vertices": vertices[rng.permutation(len(vertices))]}
    elif kind == "inward winding":
        changes = {f"mesh_{structure}_faces": faces[:, ::-1].copy()}
    elif kind == "vertices scaled 1.5x about their centre":
        centre = vertices.mean(axis=0)
        changes = {f"mesh_{structure}_vertices": centre + 1.5 * (vertices - centre)}
    else:
        raise AssertionError(kind)
    return corrupt(work, f"mesh_{structure}_{kind.split()[0]}", **changes)


for _structure in ("vessel", "ventricle"):
    for _kind in ("random faces (in range)", "permuted vertex rows", "inward winding",
                  "vertices scaled 1.5x about their centre"):
        def _run(work: Path, structure: str = _structure, kind: str = _kind) -> None:
            _same_answers(load(_garbage_mesh(work, structure, kind)), load(toy_path(work)))

        case("meshes", f"{_structure} mesh: {_kind}", expect="accept")(_run)


@case("meshes", "vessel mesh with random faces: plan verdict", expect="accept")
def _(work: Path) -> None:
    from needlesim.planners import make_planner
    from needlesim.validation import validate_plan

    truth = load(toy_path(work))
    scene = load(_garbage_mesh(work, "vessel", "random faces (in range)"))
    for start in ([32.0, 32.0, 60.0], [28.0, 36.0, 60.0], [36.0, 28.0, 60.0]):
        plan = make_planner("straight").plan(scene, np.array(start))
        if plan.info["validation"]["valid"] != validate_plan(truth, plan).valid:
            raise SilentWrong(f"the plan from {start} is judged differently than on the true scene")


@case("meshes", "vertices and faces relabelled consistently (the same surface)", expect="accept")
def _(work: Path) -> None:
    content = arrays(toy_path(work))
    vertices, faces = content["mesh_vessel_vertices"], content["mesh_vessel_faces"]
    order = np.random.default_rng(2).permutation(len(vertices))
    path = corrupt(work, "relabelled", mesh_vessel_vertices=vertices[order],
                   mesh_vessel_faces=np.argsort(order)[faces].astype(faces.dtype))
    scene = load(path)
    if len(scene.meshes["vessel"].vertices) != len(vertices):
        raise SilentWrong("a stored mesh equal to the labels' surface was rebuilt")
    _same_answers(scene, load(toy_path(work)))


def _cohort_scene() -> Path | None:
    from needlesim.anatomy.cohort import cached_scene_paths, load_recipe

    scenes = cached_scene_paths(load_recipe())
    return scenes[0] if scenes else None


@case("meshes", "a cohort scene's stored meshes are kept", expect="accept")
def _(work: Path) -> None:
    import logging

    path = _cohort_scene()
    if path is None:
        return
    records: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: records.append(record.getMessage())  # type: ignore[method-assign]
    logger = logging.getLogger("needlesim.scene_checks")
    logger.addHandler(handler)
    try:
        with warnings_shown():
            load(path)
    finally:
        logger.removeHandler(handler)
    if records:
        raise SilentWrong(f"a valid cohort mesh was rebuilt: {records[0][:120]}")


# ---------------------------------------------------------------------------- issue 28: targets
def _far_target(work: Path) -> Path:
    content = arrays(toy_path(work))
    values = content["landmark_values"].copy()
    values[list(content["landmark_names"]).index("target")] = 1000.0
    return corrupt(work, "far_target", landmark_values=values)


def _vessel_target(work: Path) -> Path:
    from needlesim.labels import VESSEL

    truth = load(toy_path(work))
    labels = truth.labels
    voxel = np.argwhere(labels == VESSEL)
    inside = [v for v in voxel if np.all(labels[tuple(np.clip(v + d, 0, 63))] == VESSEL for d in np.eye(3, dtype=int))]
    point = truth.voxel_to_world(np.asarray(inside[len(inside) // 2], dtype=np.float64))
    content = arrays(toy_path(work))
    values = content["landmark_values"].copy()
    values[list(content["landmark_names"]).index("target")] = point
    return corrupt(work, "vessel_target", landmark_values=values)


@case("targets", "target landmark at (1000, 1000, 1000): env")
def _(work: Path) -> None:
    from needlesim.env import NeedleSteeringEnv

    env = NeedleSteeringEnv(scenes=[str(_far_target(work))])
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))


@case("targets", "target landmark at (1000, 1000, 1000): plan")
def _(work: Path) -> None:
    code, out, _ = cli_output(["plan", "--scene", str(_far_target(work)), "--planner", "straight", "--start", "32",
                               "32", "60"])
    if code == 1 and "outside the volume" in out:
        raise CleanExit("exit 1: no plan, the target is outside the volume")
    raise SilentWrong(f"exit {code}")


@case("targets", "target landmark at (1000, 1000, 1000): evaluate")
def _(work: Path) -> None:
    cli(["evaluate", "--planners", "straight", "--scenes", str(_far_target(work)), "--starts-per-scene", "1",
         "--workers", "0", "--no-progress", "--out", str(work / "eval-far")])
    from needlesim.evaluation.runner import ResultStore

    rows = ResultStore(work / "eval-far" / "plans.csv").load()
    if (rows["status"] == "error").all():
        raise CleanExit("every row an error")  # refused, if per plan


@case("targets", "plan --target 1000 1000 1000")
def _(work: Path) -> None:
    code, out, _ = cli_output(["plan", "--scene", str(toy_path(work)), "--planner", "straight", "--start", "32",
                               "32", "60", "--target", "1000", "1000", "1000"])
    if code == 1 and "outside the volume" in out:
        raise CleanExit("exit 1: no plan, the target is outside the volume")
    raise SilentWrong(f"exit {code}")


@case("targets", "target inside a vessel: plan --planner straight flags it", expect="accept")
def _(work: Path) -> None:
    code, out, err = cli_output(["plan", "--scene", str(_vessel_target(work)), "--planner", "straight", "--start",
                                 "32", "32", "60", "--json"])
    if json.loads(out).get("target_obstacle") != "vessel":
        raise SilentWrong(f"exit {code}, the target inside the vessel is not flagged")


@case("targets", "target inside a vessel: env info flags it", expect="accept")
def _(work: Path) -> None:
    from needlesim.env import NeedleSteeringEnv

    env = NeedleSteeringEnv(scenes=[str(_vessel_target(work))])
    _, info = env.reset(seed=0)
    if info.get("target_obstacle") != "vessel":
        raise SilentWrong("env info does not flag the target inside the vessel")


# ---------------------------------------------------------------------------- issue 28: gzip integrity
def _corrupted_gz(work: Path) -> Path:
    data = (np.arange(48 * 48 * 48).reshape(48, 48, 48) % 97).astype(np.int16)
    path = save_nifti(work / "crc.nii.gz", data)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 64] = bytes(64)
    path.write_bytes(bytes(raw))
    return path


@case("gzip", "64 bytes overwritten inside a .nii.gz (T1)")
def _(work: Path) -> None:
    read(_corrupted_gz(work), labels=False)


@case("gzip", "64 bytes overwritten inside a .nii.gz (labels)")
def _(work: Path) -> None:
    read(_corrupted_gz(work), labels=True)


@case("gzip", "64 bytes overwritten inside a .mgz")
def _(work: Path) -> None:
    import nibabel as nib

    data = (np.arange(40 * 40 * 40).reshape(40, 40, 40) % 5).astype(np.int32)
    nib.save(nib.MGHImage(data, np.eye(4)), str(work / "crc.mgz"))
    raw = bytearray((work / "crc.mgz").read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 64] = bytes(64)
    (work / "crc.mgz").write_bytes(bytes(raw))
    read(work / "crc.mgz")


@case("gzip", "trailing CRC flipped in a .nii.gz")
def _(work: Path) -> None:
    path = save_nifti(work / "crc2.nii.gz", np.ones((20, 20, 20), np.int16))
    raw = bytearray(path.read_bytes())
    raw[-8] ^= 0xFF
    path.write_bytes(bytes(raw))
    read(path)


@case("gzip", "an intact .nii.gz", expect="accept")
def _(work: Path) -> None:
    from needlesim.anatomy.io import read_labels

    data = (np.arange(30 * 31 * 32).reshape(30, 31, 32) % 4).astype(np.int16)
    got, _ = read_labels(save_nifti(work / "intact.nii.gz", data))
    if not np.array_equal(got, data):
        raise SilentWrong("labels read back differ")


# ---------------------------------------------------------------------------- issue 28: drawing plans
def _bar_scene(work: Path) -> Path:
    from needlesim.scene import Scene

    path = work / "bar.npz"
    if not path.exists():
        labels = np.zeros((40, 40, 40), np.uint8)
        labels[:, 18:23, 18:23] = 2
        labels[16:25, 16:25, 4:12] = 3
        Scene.from_labels(labels).save(path)
    return path


def _lying_plan(work: Path) -> Path:
    """A plan through the bar scene's vessel that claims "reached" with a valid verdict."""
    from needlesim.planners import make_planner

    plan = make_planner("straight").plan(load(_bar_scene(work)), np.array([20.0, 20.0, 38.0]))
    path = plan.save_json(work / "lying.json")
    data = json.loads(path.read_text())
    data["status"], data["reached_target"] = "reached", True
    data["info"]["validation"].update(valid=True, reason="ok", failure=None, step=None, structure=None)
    path.write_text(json.dumps(data))
    return path


def _far_plan(work: Path) -> Path:
    data = json.loads(_lying_plan(work).read_text())
    data["poses"] = [[1e300, 20.0, 20.0 - 5 * i, *pose[3:]] for i, pose in enumerate(data["poses"])]
    (work / "far-plan.json").write_text(json.dumps(data))
    return work / "far-plan.json"


def _other_scene_plan(work: Path) -> Path:
    from needlesim.planners import make_planner
    from needlesim.synthetic import toy_scene

    path = work / "other-scene-plan.json"
    make_planner("straight").plan(toy_scene(seed=5, shape=(72, 72, 72)), np.array([60.0, 60.0, 68.0])).save_json(path)
    return path


_DRAW = {
    "render": lambda work, plan: ["render", "--scene", str(_bar_scene(work)), "--plan", str(plan), "--width", "96",
                                  "--height", "64", "--max-triangles", "2000", "--out", str(work / "drawn.png")],
    "slices": lambda work, plan: ["slices", "--scene", str(_bar_scene(work)), "--plan", str(plan), "--out",
                                  str(work / "slices.png")],
    "export": lambda work, plan: ["export", "--scene", str(_bar_scene(work)), "--plan", str(plan), "--out",
                                  str(work / "export")],
    "view": lambda work, plan: ["view", "--scene", str(_bar_scene(work)), "--plan", str(plan), "--max-triangles",
                                "2000", "--out", str(work / "view.html")],
}

for _command in _DRAW:
    def _run_far(work: Path, command: str = _command) -> None:
        cli(_DRAW[command](work, _far_plan(work)))

    def _run_other(work: Path, command: str = _command) -> None:
        cli(_DRAW[command](work, _other_scene_plan(work)))

    def _run_lying(work: Path, command: str = _command) -> None:
        with warnings_shown():
            code, _, err = cli_output(_DRAW[command](work, _lying_plan(work)))
        if "validator" not in err:
            raise SilentWrong(f"exit {code}: drawn as the file claims (reached), without a warning")

    case("drawing", f"{_command}: a plan at 1e300 mm")(_run_far)
    case("drawing", f"{_command}: a plan from another (larger) scene")(_run_other)
    case("drawing", f"{_command}: a plan claiming 'reached' through a vessel", expect="accept")(_run_lying)


@case("drawing", "slices --center 1e6 30 30")
def _(work: Path) -> None:
    cli(["slices", "--scene", str(toy_path(work)), "--center", "1e6", "30", "30", "--out", str(work / "c.png")])


@case("drawing", "slices of a valid plan", expect="accept")
def _(work: Path) -> None:
    with warnings_shown():
        code, _, err = cli_output(["slices", "--scene", str(toy_path(work)), "--plan", str(plan_file(work)), "--out",
                                   str(work / "ok-slices.png")])
    if code != 0 or "validator" in err:
        raise SilentWrong(f"exit {code}: {err[-200:]}")


@case("drawing", "env.step with a complex action")
def _(work: Path) -> None:
    from needlesim.env import NeedleSteeringEnv

    env = NeedleSteeringEnv(scenes=[str(toy_path(work))])
    env.reset(seed=0)
    env.step(np.array([0.5 + 0.5j]))


# ---------------------------------------------------------------------------- issue 28: concurrency
@case("concurrency", "two needlesim evaluate runs into the same --out", expect="accept")
def _(work: Path) -> None:
    out = work / "eval-twice"
    command = [sys.executable, "-m", "needlesim", "evaluate", "--planners", "straight", "--scenes",
               str(toy_path(work)), str(toy_path(work, seed=1)), "--starts-per-scene", "3", "--workers", "0",
               "--no-progress", "--no-save-plans", "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    runs = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            for _ in range(2)]
    results = [(run.wait(timeout=600), run.stderr.read()) for run in runs]
    for code, err in results:
        if "Traceback" in err:
            raise RuntimeError(f"traceback printed: {err[-300:]}")
        if code not in (0, 2) or (code == 2 and "in use" not in err):
            raise SilentWrong(f"exit {code}: {err.strip().splitlines()[-1:]}")
    from needlesim.evaluation.runner import ResultStore

    rows = ResultStore(out / "plans.csv").load()
    if len(rows) != 6 or rows.duplicated(subset=[c for c in ("scene_id", "start_index", "planner") if c in rows]).any():
        raise SilentWrong(f"plans.csv holds {len(rows)} rows, not the 6 problems once each")
    if sorted(code for code, _ in results) != [0, 2]:
        raise SilentWrong(f"exit codes {[code for code, _ in results]}: both ran into the same folder")


# ---------------------------------------------------------------------------- running
def run_cases(indices: list[int], work: Path, memory_gib: float) -> None:
    """Worker: run the cases ``indices``, printing BEGIN/END lines (a crash or hang leaves a BEGIN)."""
    import resource

    if memory_gib > 0:
        limit = int(memory_gib * 2**30)
        resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))
    for index in indices:
        item = CASES[index]
        print(f"BEGIN {index}", flush=True)
        outcome, detail = classify(item, work)
        print(f"END {index} {json.dumps([outcome, detail])}", flush=True)


def classify(item: Case, work: Path) -> tuple[str, str]:
    import logging

    logging.disable(logging.WARNING)
    try:
        item.run(work)
    except CleanExit as error:
        return ("clear error" if item.expect == "error" else "silent-wrong"), str(error)[:160]
    except SilentWrong as error:
        return "silent-wrong", str(error)[:160]
    except (ValueError, TypeError, FileNotFoundError) as error:
        frames = traceback.extract_tb(error.__traceback__)
        own = bool(frames) and frames[-1].filename.startswith(OWN_CODE)
        if not own:
            return "traceback", f"{type(error).__name__} from {frames[-1].filename if frames else '?'}: {error}"[:200]
        return ("clear error" if item.expect == "error" else "silent-wrong"), f"{type(error).__name__}: {error}"[:160]
    except BaseException as error:  # noqa: BLE001 - every other exception is a defect to count
        return "traceback", f"{type(error).__name__}: {error}"[:200]
    return ("accepted", "") if item.expect == "accept" else ("silent-wrong", "accepted a bad input")


def _worker_lines(process: subprocess.Popen) -> "queue.Queue[str | None]":
    """A queue of the worker's stdout lines (None at its end); stderr is drained and dropped."""
    lines: "queue.Queue[str | None]" = queue.Queue()

    def pump() -> None:
        for line in process.stdout:  # type: ignore[union-attr]
            lines.put(line.rstrip("\n"))
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    threading.Thread(target=lambda: process.stderr.read(), daemon=True).start()  # type: ignore[union-attr]
    return lines


def drive(work: Path, indices: list[int], case_timeout: float, memory_gib: float) -> list[dict]:
    """Run the cases ``indices`` in worker processes; a worker that dies or hangs in a case is
    replaced and the next case goes on."""
    results: dict[int, tuple[str, str]] = {}
    env = dict(os.environ, PYTHONPATH=str(REPO), MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
    pending = list(indices)
    while pending:
        process = subprocess.Popen(
            [sys.executable, __file__, "--worker", ",".join(map(str, pending)), "--work", str(work),
             "--memory-limit", str(memory_gib)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
        lines = _worker_lines(process)
        current, started = None, 0.0
        while True:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                if current is not None and time.monotonic() - started > case_timeout:
                    os.killpg(process.pid, signal.SIGKILL)
                    results[current] = ("hang", f"still running after {case_timeout:g} s")
                    current = None
                    break
                continue
            if line is None:
                break
            if line.startswith("BEGIN "):
                current, started = int(line.split()[1]), time.monotonic()
            elif line.startswith("END "):
                _, index, payload = line.split(" ", 2)
                results[int(index)] = tuple(json.loads(payload))  # type: ignore[assignment]
                current = None
        process.wait()
        if current is not None:
            results[current] = ("crash", f"interpreter died (exit {process.returncode})")
        left = [i for i in pending if i not in results]
        if left and len(left) == len(pending):
            raise RuntimeError(f"audit worker failed outside a case (exit {process.returncode})")
        pending = left
    rows = []
    for index in indices:
        item = CASES[index]
        outcome, detail = results[index]
        rows.append({"group": item.group, "case": item.name, "expect": item.expect, "outcome": outcome,
                     "detail": detail})
    return rows


OUTCOMES = ("clear error", "accepted", "crash", "traceback", "hang", "silent-wrong")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, default=None, help="also write every case's outcome here")
    parser.add_argument("--groups", nargs="+", default=None, help="only the cases of these groups")
    parser.add_argument("--case-timeout", type=float, default=90.0, help="seconds before a case counts as a hang")
    parser.add_argument("--memory-limit", type=float, default=6.0, help="worker data limit, GiB (0: none)")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        run_cases([int(i) for i in args.worker.split(",")], args.work, args.memory_limit)
        return 0
    indices = [i for i, item in enumerate(CASES) if args.groups is None or item.group in args.groups]
    with tempfile.TemporaryDirectory(prefix="needlesim-audit-") as folder:
        rows = drive(Path(folder), indices, args.case_timeout, args.memory_limit)
    for row in rows:
        print(f"[{row['outcome']:>12}] {row['group']:<11} {row['case']}" + (f"  ({row['detail']})" if row["outcome"]
              not in ("clear error", "accepted") else ""))
    counts = {name: sum(r["outcome"] == name for r in rows) for name in OUTCOMES}
    groups = sorted({r["group"] for r in rows}, key=[c.group for c in CASES].index)
    print("| group | inputs | clear errors | rightly accepted | crashes / tracebacks / hangs / silent-wrong |")
    print("|---|---|---|---|---|")
    for group in groups + [None]:
        chosen = [r for r in rows if group is None or r["group"] == group]
        c = {name: sum(r["outcome"] == name for r in chosen) for name in OUTCOMES}
        label = "**total**" if group is None else group
        print(f"| {label} | {len(chosen)} | {c['clear error']} | {c['accepted']} | "
              f"{c['crash']} / {c['traceback']} / {c['hang']} / {c['silent-wrong']} |")
    if args.json is not None:
        args.json.write_text(json.dumps({"counts": counts, "cases": rows}, indent=1))
    return 0 if counts["crash"] + counts["traceback"] + counts["hang"] + counts["silent-wrong"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
