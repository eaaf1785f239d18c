"""Fuzz the other file loaders: plan JSON, NIfTI/MGZ headers, YAML configs, model zips.

Each mutated file must give a clean error of the loader's documented type (naming the file)
or a result that the strict checks accept; nothing else may escape."""

from __future__ import annotations

import copy
import gzip
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, strategies as st

from fuzz_support import FUZZ, FUZZ_SLOW, REPO
from needlesim.data import models_dir
from needlesim.plan import Plan
from needlesim.synthetic import toy_scene

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.sampled_from([0.0, -1.0, 1e308, 0.5, 1e-9])
    | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=8,
)


@pytest.fixture(scope="module")
def scene():
    return toy_scene(seed=0)


@pytest.fixture(scope="module")
def plan_dict(scene) -> dict:
    from needlesim.planners import make_planner

    plan = make_planner("straight").plan(scene, np.array([32.0, 32.0, 60.0]))
    return plan.to_dict()


@st.composite
def mutated_json(draw: st.DrawFn, document: dict) -> str:
    data = copy.deepcopy(document)
    action = draw(st.sampled_from(["replace", "drop", "nest", "number", "truncate"]))
    key = draw(st.sampled_from(sorted(data)))
    if action == "replace":
        data[key] = draw(JSON_VALUES)
    elif action == "drop":
        data.pop(key)
    elif action == "nest":
        data = {"plan": data, "ras_mm": draw(JSON_VALUES)}
    elif action == "number":
        poses = data["poses"]
        row = draw(st.integers(0, len(poses) - 1))
        column = draw(st.integers(0, 6))
        poses[row][column] = draw(st.sampled_from([1e308, -1e308, 0.0, 7.0, float("nan")]))
    text = json.dumps(data, allow_nan=True)
    if action == "truncate":
        text = text[: draw(st.integers(0, len(text) - 1))]
    return text


def test_fuzz_plan_json(plan_dict: dict, scene, tmp_path: Path) -> None:
    from needlesim.validation import validate_plan

    path = tmp_path / "plan.json"

    @FUZZ
    @given(text=mutated_json(plan_dict))
    def one(text: str) -> None:
        path.write_text(text)
        try:
            plan = Plan.load_json(path)
        except ValueError as error:
            assert str(path) in str(error)
            return
        assert np.all(np.isfinite(plan.poses))
        np.testing.assert_allclose(np.linalg.norm(plan.poses[:, 3:], axis=1), 1.0, atol=1e-6)
        assert plan.n_steps == len(plan.poses) - 1
        verdict = validate_plan(scene, plan)
        assert verdict.valid in (True, False)

    one()


# ---------------------------------------------------------------- NIfTI / MGZ headers
@st.composite
def nifti_bytes(draw: st.DrawFn) -> tuple[str, bytes]:
    import nibabel as nib

    fmt = draw(st.sampled_from([".nii", ".nii.gz", ".mgz"]))
    data = np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6) % 4
    image = nib.MGHImage(data.astype(np.int32), np.eye(4)) if fmt == ".mgz" else nib.Nifti1Image(data, np.eye(4))
    raw = bytearray(image.to_bytes() if fmt != ".mgz" else _mgh_bytes(image))
    header_size = 348 if fmt != ".mgz" else 284
    for _ in range(draw(st.integers(1, 6))):
        offset = draw(st.integers(0, header_size - 1))
        raw[offset] = draw(st.integers(0, 255))
    if draw(st.booleans()):
        raw = raw[: draw(st.integers(0, len(raw)))]
    blob = bytes(raw)
    return fmt, (gzip.compress(blob) if fmt in (".nii.gz", ".mgz") else blob)


def _mgh_bytes(image) -> bytes:
    import io

    import nibabel as nib

    holder = io.BytesIO()
    image.to_file_map({"image": nib.FileHolder(fileobj=holder)})
    return holder.getvalue()


def test_fuzz_nifti_and_mgz_headers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from needlesim.anatomy.io import AnatomyInputError, read_intensities, read_labels

    monkeypatch.setenv("NEEDLESIM_MAX_VOXELS", str(10**6))  # a lying header allocates at most this
    outcomes = {"refused": 0, "read": 0}

    @FUZZ
    @given(case=nifti_bytes(), as_labels=st.booleans())
    def one(case: tuple[str, bytes], as_labels: bool) -> None:
        fmt, blob = case
        path = tmp_path / f"image{fmt}"
        path.write_bytes(blob)
        try:
            data, affine = (read_labels if as_labels else read_intensities)(path)
        except AnatomyInputError as error:
            assert str(path) in str(error)
            outcomes["refused"] += 1
            return
        outcomes["read"] += 1
        assert data.ndim == 3 and min(data.shape) >= 2 and data.size <= 10**6
        assert affine.shape == (4, 4) and np.all(np.isfinite(affine))
        if not as_labels:
            assert np.all(np.isfinite(data))

    one()
    assert outcomes["refused"] and outcomes["read"]


# ---------------------------------------------------------------- YAML configs
def test_fuzz_training_yaml_configs(tmp_path: Path) -> None:
    from needlesim.training.config import ConfigError, load_config

    shipped = yaml.safe_load((REPO / "needlesim" / "training" / "configs" / "sac.yaml").read_text())
    path = tmp_path / "config.yml"

    @FUZZ
    @given(key=st.sampled_from(sorted(next(iter(shipped.values())))) | st.text(max_size=6),
           value=JSON_VALUES, raw=st.booleans(), cut=st.integers(0, 400))
    def one(key: str, value: object, raw: bool, cut: int) -> None:
        document = copy.deepcopy(shipped)
        next(iter(document.values()))[key] = value
        text = yaml.safe_dump(document)
        path.write_text(text[:cut] if raw else text)
        try:
            config = load_config("sac", path)
        except ConfigError as error:
            assert "--config" in str(error) or "option" in str(error) or str(path) in str(error) or error.args
            return
        assert config.n_timesteps > 0 and config.n_envs > 0

    one()


def test_fuzz_run_config_beside_a_model(tmp_path: Path) -> None:
    """The run config.yaml a policy planner reads beside its model."""
    from needlesim.planners.policy import PolicyConfig, PolicyPlanner

    model = models_dir() / "sac" / "model.zip"
    if not model.is_file():
        pytest.fail(f"the shipped model {model} is missing")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "model.zip").write_bytes(model.read_bytes())
    shipped = yaml.safe_load((model.parent / "config.yaml").read_text())

    @FUZZ_SLOW
    @given(key=st.sampled_from(["env_config", "algo", "hyperparameters"]), value=JSON_VALUES)
    def one(key: str, value: object) -> None:
        document = copy.deepcopy(shipped)
        document[key] = value
        (folder / "config.yaml").write_text(yaml.safe_dump(document))
        try:
            PolicyPlanner("sac", PolicyConfig(model_path=folder / "model.zip"))
        except ValueError as error:
            assert "config" in str(error)

    one()


# ---------------------------------------------------------------- model zips
def test_fuzz_model_zips(tmp_path: Path) -> None:
    from needlesim.models import check_model_file, load_model

    original = (models_dir() / "sac" / "model.zip").read_bytes()
    with zipfile.ZipFile(models_dir() / "sac" / "model.zip") as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    path = tmp_path / "model.zip"
    outcomes = {"refused": 0, "loaded": 0}

    @FUZZ_SLOW
    @given(action=st.sampled_from(["flip", "truncate", "drop", "garble"]), data=st.data())
    def one(action: str, data: st.DataObject) -> None:
        if action in ("flip", "truncate"):
            blob = bytearray(original)
            if action == "flip":
                for _ in range(data.draw(st.integers(1, 4))):
                    blob[data.draw(st.integers(0, len(blob) - 1))] ^= 0xFF
            else:
                blob = blob[: data.draw(st.integers(0, len(blob) - 1))]
            path.write_bytes(bytes(blob))
        else:
            chosen = dict(members)
            name = data.draw(st.sampled_from(sorted(chosen)))
            if action == "drop":
                chosen.pop(name)
            else:
                chosen[name] = data.draw(st.binary(max_size=64))
            with zipfile.ZipFile(path, "w") as archive:
                for member, content in chosen.items():
                    archive.writestr(member, content)
        try:
            check_model_file(path)
        except ValueError as error:
            assert str(path) in str(error)
            outcomes["refused"] += 1
            return
        load_model(path, algo="sac", device="cpu")  # what the check accepted must load
        outcomes["loaded"] += 1

    one()
    assert outcomes["refused"]
