"""Entry search, the solvability oracle and plan_candidates on small constructed scenes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from needlesim.entry.search import (
    EntryObjective,
    EntrySearchConfig,
    candidate_poses,
    parse_region,
    resolve_region,
    search_entries,
)
from needlesim.kinematics import INSERTION_QUATERNION, Pose
from needlesim.labels import VESSEL
from needlesim.planners import make_planner
from needlesim.planners.base import plan_candidates
from needlesim.reachability import solvability
from needlesim.scene import Scene

SHAPE = (48, 48, 48)
TARGET = np.array([24.0, 24.0, 10.0])


def _grid(shape=SHAPE):
    return np.indices(shape).astype(float)


def _scene(labels: np.ndarray, *, brain: bool = True, target=TARGET) -> Scene:
    masks = {"brain": np.ones(labels.shape, dtype=bool)} if brain else {}
    return Scene.from_labels(labels, None, landmarks={"target": np.asarray(target, dtype=float)}, masks=masks)


@pytest.fixture(scope="module")
def column_scene() -> Scene:
    """One vessel column (radius 3 mm, z 18-40) standing right above the target."""
    i, j, k = _grid()
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[((i - 24) ** 2 + (j - 24) ** 2 <= 9) & (k >= 18) & (k <= 40)] = VESSEL
    return _scene(labels)


@pytest.fixture(scope="module")
def open_scene() -> Scene:
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[:3, :3, :3] = VESSEL  # an obstacle far from everything
    return _scene(labels)


SHELL_TARGET = np.array([24.0, 24.0, 20.0])


def _shell_scene(radius: float = 9.0, thickness: float = 3.0, hole: float = 0.0) -> Scene:
    """A closed vessel shell around the target (wholly inside the volume); ``hole`` > 0 opens
    a vertical shaft of that radius above the target."""
    i, j, k = _grid()
    t = SHELL_TARGET
    distance = np.sqrt((i - t[0]) ** 2 + (j - t[1]) ** 2 + (k - t[2]) ** 2)
    shell = (distance >= radius) & (distance <= radius + thickness)
    if hole > 0:
        shell &= ~(((i - t[0]) ** 2 + (j - t[1]) ** 2 <= hole**2) & (k > t[2]))
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[shell] = VESSEL
    return _scene(labels, target=t)


# ---------------------------------------------------------------------- the oracle
def test_oracle_proves_an_enclosed_target_unreachable():
    verdict = solvability(_shell_scene(), np.array([24.0, 24.0, 47.0]), SHELL_TARGET, cell_voxels=1)
    assert verdict.status == "unreachable" and verdict.test == "connectivity"
    assert "no free corridor" in verdict.reason


def test_certain_interior_lies_inside_the_meshes():
    """Random points in the cubes the oracle calls certainly inside are inside the marching-
    cubes mesh (trimesh's ray test), on a brain-like toy scene with ventricles and vessels."""
    from needlesim.labels import LABEL_IDS
    from needlesim.reachability import certain_interior
    from needlesim.synthetic import toy_scene

    scene = toy_scene(seed=2, shape=(64, 64, 64))
    rng = np.random.default_rng(0)
    for name in scene.obstacles:
        certain = certain_interior(scene.labels == LABEL_IDS[name])
        index = np.argwhere(certain)
        assert len(index) > 50
        picked = index[rng.integers(len(index), size=1500)]
        points = scene.voxel_to_world(picked + rng.uniform(-0.49, 0.49, size=picked.shape))
        assert scene.meshes[name].contains(points).all()


def test_a_one_voxel_sheet_blocks_and_a_thin_shell_encloses():
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[:, :, 30] = VESSEL  # a sheet across the whole volume between start and target
    sheet = _scene(labels)
    verdict = solvability(sheet, np.array([24.0, 24.0, 47.0]), TARGET, cell_voxels=1)
    assert verdict.status == "unreachable" and verdict.test == "connectivity"
    thin = _shell_scene(thickness=1.5)
    assert solvability(thin, np.array([24.0, 24.0, 47.0]), SHELL_TARGET, cell_voxels=1).status == "unreachable"


def test_oracle_leaves_a_shaft_open_and_the_needle_radius_can_close_it():
    scene = _shell_scene(hole=2.5)
    start = np.array([24.0, 24.0, 47.0])
    assert solvability(scene, start, SHELL_TARGET, cell_voxels=1).open
    # the shaft is about 5 mm wide; the oracle keeps about a voxel of margin, so 4.5 mm proves it
    closed = solvability(scene, start, SHELL_TARGET, cell_voxels=1, needle_radius=4.5)
    assert closed.status == "unreachable"


def test_oracle_finds_a_clear_corridor_and_uses_the_closed_form_tests(open_scene):
    assert solvability(open_scene, np.array([24.0, 24.0, 47.0]), TARGET).status == "connected"
    sideways = solvability(open_scene, np.array([4.0, 24.0, 47.0]), np.array([44.0, 24.0, 30.0]))
    assert sideways.status == "unreachable" and sideways.test == "torus"
    outside = solvability(open_scene, np.array([24.0, 24.0, 47.0]), np.array([24.0, 24.0, -20.0]))
    assert outside.status == "unreachable" and outside.test == "target"


def test_oracle_is_sound_where_a_plan_exists():
    """Every problem a validated plan solves is left open (here: the straight shaft, planned
    by the straight needle, which needs no curvature)."""
    scene = _shell_scene(hole=2.5)
    start = np.array([24.0, 24.0, 47.0])
    plan = make_planner("straight").plan(scene, start)
    assert plan.reached_target
    for cell in (1, 2, 3):
        assert solvability(scene, start, SHELL_TARGET, cell_voxels=cell).open


def test_rrt_with_the_oracle_returns_no_plan_at_once_on_an_enclosed_target():
    planner = make_planner("rrt", time_limit=5.0, seed=0)
    plan = planner.plan(_shell_scene(thickness=5.0), np.array([24.0, 24.0, 47.0]))  # 2-voxel cells see it
    assert plan.status == "no_plan" and "solvability oracle" in plan.info["reason"]
    assert plan.info["oracle"]["test"] == "connectivity"


# ---------------------------------------------------------------------- the search
def test_best_entry_beside_one_column_is_the_farthest_reachable_point(column_scene):
    """Lines from (x, 24, 47) to the target pass the column's bottom edge at a horizontal
    distance of (x - 24) * 8 / 37 mm from its axis: the clearance grows with x, so the best
    entry is the farthest point of the region."""
    config = EntrySearchConfig(region=(26.0, 44.0, 22.0, 26.0), candidates=40)
    result = search_entries(column_scene, make_planner("straight"), config=config)
    assert result.best is not None
    solved = [c for c in result.candidates if c.solved]
    farthest = max(c.pose.position[0] for c in solved)
    assert result.best.pose.position[0] == farthest >= 43.0
    clearances = [(c.pose.position[0], c.objective["clearance_beyond_mm"]) for c in solved]
    by_x = sorted(clearances)
    assert all(b[1] >= a[1] - 0.3 for a, b in zip(by_x, by_x[1:]) if b[0] - a[0] >= 2)  # clearance rises with x
    assert result.tried == 40 and result.solved == len(solved)


def test_search_ranks_by_the_objective_and_the_order_is_configurable(column_scene):
    config = EntrySearchConfig(region=(26.0, 44.0, 22.0, 26.0), candidates=12,
                               objective=EntryObjective(order=("length", "clearance")))
    result = search_entries(column_scene, make_planner("straight"), config=config)
    solved = [c for c in result.candidates if c.solved]
    lengths = [c.objective["length_mm"] for c in solved]
    assert lengths == sorted(lengths)
    assert "minimise the path length" in result.to_dict()["objective"]["description"]


def test_the_cone_tilts_candidates_toward_the_target_and_fixed_orientation_planners_refuse_it(open_scene):
    region = resolve_region(open_scene, (34.0, 44.0, 20.0, 28.0))
    poses = candidate_poses(open_scene, region, TARGET, 20.0, 8)
    assert len(poses) == 8
    from needlesim.kinematics import tip_direction

    angles = [math.degrees(math.acos(float(np.clip(-tip_direction(p)[2], -1, 1)))) for p in poses]
    assert max(angles) == pytest.approx(20.0, abs=1e-6) and min(angles) == pytest.approx(0.0, abs=1e-9)

    class FakePolicy:
        name = "sac"
        env_config = object()
        fixed_orientation = True

    with pytest.raises(ValueError, match="insertion frame"):
        search_entries(open_scene, FakePolicy(), config=EntrySearchConfig(cone_deg=10.0, region=(34, 44, 20, 28)))


# ---------------------------------------------------------------------- bad input
def test_bad_regions_cones_counts_and_targets_are_refused(open_scene):
    with pytest.raises(ValueError, match=r"region rectangle x \[100.0, 120.0\].*brain surface spans x \[0.0, 47.0\]"):
        resolve_region(open_scene, (100.0, 120.0, 0.0, 10.0))
    with pytest.raises(ValueError, match="x0 < x1"):
        resolve_region(open_scene, (10.0, 5.0, 0.0, 10.0))
    with pytest.raises(ValueError, match="region mask is empty"):
        resolve_region(open_scene, np.zeros(SHAPE[:2], dtype=bool))
    with pytest.raises(ValueError, match="between 0 and 90"):
        EntrySearchConfig(cone_deg=95.0)
    with pytest.raises(ValueError, match="between 0 and 90"):
        EntrySearchConfig(cone_deg=-1.0)
    with pytest.raises(ValueError, match="K must be an integer >= 1"):
        EntrySearchConfig(candidates=0)
    with pytest.raises(ValueError, match="outside the volume"):
        search_entries(open_scene, make_planner("straight"), target=[24.0, 24.0, 90.0])
    with pytest.raises(ValueError, match="entry region must be"):
        parse_region("somewhere")


def test_a_scene_without_a_brain_mask_says_how_the_surface_was_taken():
    labels = np.zeros(SHAPE, dtype=np.uint8)
    labels[:3, :3, :3] = VESSEL
    scene = _scene(labels, brain=False)
    result = search_entries(scene, make_planner("straight"),
                            config=EntrySearchConfig(region=(20.0, 28.0, 20.0, 28.0), candidates=4))
    assert "no 'brain' mask" in result.surface_note and "top slice" in result.surface_note
    assert all(c.pose.position[2] == pytest.approx(47.0) for c in result.candidates)


def test_a_mask_region_uses_only_its_columns(open_scene):
    mask = np.zeros(SHAPE[:2], dtype=bool)
    mask[30:33, 10:12] = True
    region = resolve_region(open_scene, mask)
    points = region.column_points()
    assert len(points) == 6 and set(points[:, 0]) == {30.0, 31.0, 32.0}


# ---------------------------------------------------------------------- plan_candidates
class _Looping:
    name = "looping"

    def __init__(self) -> None:
        self.calls = 0

    def plan(self, scene, start, target=None):
        self.calls += 1
        return make_planner("straight").plan(scene, start, target)


def test_plan_candidates_loops_without_plan_many_and_batches_with_it(open_scene):
    starts = [np.array([24.0, 24.0, 47.0]), np.array([30.0, 20.0, 47.0]), np.array([0.0, 0.0, 0.0])]
    looping = _Looping()
    plans = plan_candidates(looping, open_scene, starts)
    assert looping.calls == 3 and len(plans) == 3
    straight = make_planner("straight")
    batched = plan_candidates(straight, open_scene, starts)
    for one, many in zip(plans, batched):
        assert one.status == many.status
        np.testing.assert_allclose(one.poses, many.poses)

    class Broken:
        name = "broken"

        def plan_many(self, scene, starts, target=None):
            return []

    with pytest.raises(ValueError, match="returned 0 plans for 3 starts"):
        plan_candidates(Broken(), open_scene, starts)


def test_ompl_plan_many_plans_every_start_within_one_budget(open_scene):
    planner = make_planner("rrt", time_limit=4.0, seed=1)
    starts = [Pose(np.array([24.0, 24.0, 47.0]), INSERTION_QUATERNION), Pose(np.array([4.0, 24.0, 47.0]))]
    plans = planner.plan_many(open_scene, starts)
    assert plans[0].reached_target and plans[0].info["batch"] == 1
    assert plans[1].status == "no_plan"  # out of the turning torus's reach: screened before the budget


# ---------------------------------------------------------------------- command line
def test_plan_entry_auto_round_trip_and_entry_map(tmp_path, column_scene, capsys):
    from needlesim.cli import main
    from needlesim.plan import Plan

    scene_path = column_scene.save(tmp_path / "column.npz")
    out = tmp_path / "plan.json"
    code = main(["plan", "--scene", str(scene_path), "--planner", "straight", "--entry", "auto",
                 "--entry-region", "26,44,22,26", "--candidates", "10", "--out", str(out), "--slicer"])
    assert code == 0
    record = json.loads(out.read_text())
    search = record["views"]["entry_search"]  # derived data beside the plan (Plan.save_json views)
    assert search["candidates_tried"] == 10 and search["candidates_solved"] >= 1
    assert search["chosen"]["entry_mm"][0] >= 40.0
    assert len(search["candidates"]) == 10
    plan = Plan.load_json(out)
    assert plan.reached_target and np.allclose(plan.positions[0], search["chosen"]["entry_mm"], atol=1e-3)
    assert (tmp_path / "plan.mrk.json").exists()

    with pytest.raises(SystemExit) as exit_:  # a usage error of the parser: the bound is in --help
        main(["plan", "--scene", str(scene_path), "--planner", "straight", "--entry", "auto", "--candidates", "0"])
    assert exit_.value.code == 2
    assert "--candidates: 0 is out of range" in capsys.readouterr().err
    assert main(["plan", "--scene", str(scene_path), "--planner", "straight", "--entry-cone", "5"]) == 2
    assert "only with --entry auto" in capsys.readouterr().err

    png = tmp_path / "map.png"
    assert main(["entry-map", "--scene", str(scene_path), "--planner", "straight", "--entry-region", "26,44,22,26",
                 "--candidates", "6", "--grid", "4", "--out", str(png), "--no-progress"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_entry_protocol_and_oracle_columns(tmp_path, column_scene):
    from needlesim.cli import main

    scenes = tmp_path / "scenes"
    scenes.mkdir()
    column_scene.save(scenes / "column.npz")
    entry = tmp_path / "entry"
    assert main(["evaluate", "--protocol", "entry", "--planners", "straight", "--scenes", str(scenes),
                 "--entry-region", "26,44,22,26", "--candidates", "6", "--workers", "0", "--no-progress",
                 "--out", str(entry)]) == 0
    import pandas as pd

    rows = pd.read_csv(entry / "entry.csv")
    assert len(rows) == 1 and bool(rows.loc[0, "success"]) and bool(rows.loc[0, "scene_open"])
    assert "Success per scene" in (entry / "entry_report.md").read_text()
    assert rows.loc[0, "oracle_screening_s"] >= 0.0
    (entry / "entry_report.md").unlink()
    assert main(["evaluate", "--protocol", "entry", "--report-only", "--out", str(entry)]) == 0
    report = (entry / "entry_report.md").read_text()
    assert "1 searches in" in report and "searches/s on serial with 1 worker(s)" in report

    fixed = tmp_path / "fixed"
    assert main(["evaluate", "--planners", "straight", "--scenes", str(scenes), "--starts-per-scene", "2",
                 "--workers", "0", "--no-progress", "--out", str(fixed)]) == 0
    oracle = pd.read_csv(fixed / "oracle.csv")
    assert len(oracle) == 2 and set(oracle["oracle_status"]) <= {"unreachable", "unknown", "connected"}
    success = pd.read_csv(fixed / "success.csv")
    assert "open_rate" in success.columns
    assert "solvability oracle" in (fixed / "report.md").read_text()


def test_screening_once_makes_the_searchs_oracle_a_lookup(open_scene, monkeypatch):
    """The entry protocol screens each scene's candidates before timing the search; the search
    must then reuse those verdicts (memoised on the scene) instead of judging them again."""
    import needlesim.reachability as reachability
    from needlesim.entry.search import EntrySearchConfig, screen_candidates, search_entries
    from needlesim.planners import make_planner

    config = EntrySearchConfig(region="26,44,22,26", candidates=4)
    planner = make_planner("straight")
    *_, screened, seconds = screen_candidates(open_scene, planner, config=config)
    assert len(screened) == 4 and seconds >= 0.0

    def judged_again(*args, **kwargs):
        raise AssertionError("the search judged a candidate the screening had already judged")

    monkeypatch.setattr(reachability, "solvability", judged_again)
    result = search_entries(open_scene, planner, config=config)
    assert [c.solvability for c in sorted(result.candidates, key=lambda c: c.index)] == screened


def test_the_straight_needle_keeps_to_the_targets_side_of_the_midline():
    """A re-aimed straight line from the other rectangle would cross the falx: never solved."""
    scene = Scene.load("default")  # the shipped scene: a tumor left of the midline
    result = search_entries(scene, make_planner("straight"), config=EntrySearchConfig(candidates=16))
    midline = resolve_region(scene, "paper").midline
    side = np.sign(result.target[0] - midline)
    across = [c for c in result.candidates if np.sign(c.pose.position[0] - midline) != side]
    assert across and result.solved > 0
    assert all(not c.solved and "crosses the midline" in c.solvability.reason for c in across)
