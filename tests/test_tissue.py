"""The tissue model (issue 25): classes from the segmentation, the curvature table's checks,
the curvature used where the tip is (env, fastrrt, validator), old scenes without classes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from needlesim.env.config import EnvConfig
from needlesim.env.env import NeedleSteeringEnv
from needlesim.kinematics import INSERTION_QUATERNION, Pose
from needlesim.planners import make_planner
from needlesim.scene import Scene
from needlesim.synthetic import toy_scene
from needlesim.tissue import (
    DEFAULT_TISSUE_TABLE, TISSUE_CLASSES, MissingTissueError, TissueTable, resolve_tissue_model, tissue_classes,
    tissue_curvature, tissue_masks,
)
from needlesim.validation import validate_plan

START = np.array([40.0, 36.0, 58.0])
CSF_ABOVE_Z = 52.0  # the toy scene's tissue: csf above this height, white matter below


@pytest.fixture(scope="module")
def layered_scene() -> Scene:
    """The toy scene with tissue classes: a CSF layer over white matter (tumor over both)."""
    base = toy_scene()
    aseg = np.full(base.shape, 2, dtype=np.int32)  # cerebral white matter
    z = base.voxel_to_world(np.argwhere(np.ones(base.shape, bool)))[:, 2].reshape(base.shape)
    aseg[z > CSF_ABOVE_Z] = 24  # CSF
    classes = tissue_classes(aseg, base.labels)
    return Scene.from_labels(base.labels, base.affine, landmarks=dict(base.landmarks), masks=tissue_masks(classes))


def test_classes_from_freesurfer_ids():
    aseg = np.array([0, 2, 41, 3, 42, 1035, 10, 49, 16, 8, 47, 4, 24, 999])
    classes = [TISSUE_CLASSES[i] for i in tissue_classes(aseg)]
    assert classes == ["other", "cerebral_white", "cerebral_white", "cortical_grey", "cortical_grey",
                       "cortical_grey", "deep_grey", "deep_grey", "brainstem_cerebellum", "brainstem_cerebellum",
                       "brainstem_cerebellum", "csf", "csf", "other"]
    labels = np.array([0, 3] + [0] * 12)
    assert TISSUE_CLASSES[tissue_classes(aseg, labels)[1]] == "tumor"


@pytest.mark.parametrize("spec, message", [
    ({k: v for k, v in DEFAULT_TISSUE_TABLE.to_dict().items() if k != "csf"}, r"missing classes \['csf'\]"),
    ({**DEFAULT_TISSUE_TABLE.to_dict(), "bone": 0.01}, r"unknown classes \['bone'\]"),
    ({**DEFAULT_TISSUE_TABLE.to_dict(), "csf": 0.0}, "csf must be a finite number > 0"),
    ({**DEFAULT_TISSUE_TABLE.to_dict(), "tumor": 0.02}, "exceeds the needle's largest curvature"),
    ("stiff", "tissue_model must be one of"),
])
def test_bad_tissue_tables_are_refused(spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_tissue_model(spec, 0.01)
    with pytest.raises(ValueError, match=message):
        EnvConfig(tissue_model=spec)


def test_the_default_table_fits_the_paper_needle_and_round_trips():
    assert max(DEFAULT_TISSUE_TABLE.values) <= 0.01 and min(DEFAULT_TISSUE_TABLE.values) > 0
    with pytest.raises(ValueError, match="exceeds"):
        EnvConfig(tissue_model="labels", kappa=0.005)
    table = {**DEFAULT_TISSUE_TABLE.to_dict(), "csf": 0.004}
    config = EnvConfig(tissue_model=table)
    assert isinstance(config.tissue_model, TissueTable) and EnvConfig.from_dict(config.to_dict()) == config


def test_the_env_bends_at_the_curvature_of_the_tissue_at_the_tip(layered_scene, tmp_path):
    path = layered_scene.save(tmp_path / "layered.npz")
    reloaded = Scene.load(path)
    env = NeedleSteeringEnv([reloaded], EnvConfig(tissue_model="labels"))
    env.reset(options={"scene": 0, "start": START})
    seen = []
    for _ in range(6):
        z = env.pose.position[2]
        info = env.step(np.array([0.0]))[4]
        seen.append((z, info["curvature"]))
        if info["termination"]:
            break
    for z, kappa in seen:
        expected = DEFAULT_TISSUE_TABLE.csf if z > CSF_ABOVE_Z + 0.5 else DEFAULT_TISSUE_TABLE.cerebral_white
        if abs(z - CSF_ABOVE_Z) > 0.5:
            assert kappa == expected
    assert {k for _, k in seen} >= {DEFAULT_TISSUE_TABLE.csf, DEFAULT_TISSUE_TABLE.cerebral_white}
    plan = env.trajectory_plan()
    assert validate_plan(reloaded, plan, tissue_model="labels").failure != "kinematics"
    uniform = NeedleSteeringEnv([reloaded], EnvConfig())
    uniform.reset(options={"scene": 0, "start": START})
    uniform.step(np.array([0.0]))
    assert not np.allclose(uniform.pose.position, Pose.from_array(plan.poses[1]).position)


def test_old_scenes_without_classes_say_so():
    env = NeedleSteeringEnv([toy_scene()], EnvConfig(tissue_model="labels"))
    with pytest.raises(MissingTissueError, match="no tissue-class volume .* re-prepare it"):
        env.reset(options={"scene": 0, "start": START})
    with pytest.raises(MissingTissueError):
        make_planner("fastrrt", seed=1, tissue_model="labels").plan(toy_scene(), START)


def test_fastrrt_and_the_validator_follow_the_tissue(layered_scene):
    plan = make_planner("fastrrt", seed=2, tissue_model="labels", time_limit=5.0).plan(layered_scene, START)
    assert plan.reached_target and plan.info["validation"]["valid"]
    expected = tissue_curvature(layered_scene, DEFAULT_TISSUE_TABLE, plan.positions[:-1])
    assert np.array_equal(plan.curvatures, expected)
    uniform = make_planner("fastrrt", seed=2, time_limit=5.0).plan(layered_scene, START)
    verdict = validate_plan(layered_scene, uniform, tissue_model="labels")
    assert not verdict.valid and verdict.failure == "kinematics" and "tissue" in verdict.reason
    wrong = dataclasses.replace(plan, curvatures=np.full(plan.n_steps, 0.01))
    assert validate_plan(layered_scene, wrong, tissue_model="labels").failure == "kinematics"
    assert Pose(START, INSERTION_QUATERNION).position.tolist() == plan.positions[0].tolist()
