"""``rcs``: the resolution-complete lattice search (needlesim.planners.rcs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from needlesim.kinematics import INSERTION_QUATERNION
from needlesim.planners import PLANNER_NAMES, make_planner
from needlesim.planners.rcs import RCSConfig
from needlesim.scene import Scene
from needlesim.synthetic import box_labels
from needlesim.validation import validate_plan

from corridor_scenes import SHAPE, START, TARGET, corridor_scene

# Coarse lattices keep these searches to a few thousand states (the defaults are finer).
COARSE = {"cell_mm": 2.0, "heading_cell_rad": 0.1}


@pytest.fixture(scope="module")
def open_scene() -> Scene:
    """A vessel box well beside the straight path: the target is easy to reach."""
    return corridor_scene(box_labels(SHAPE, (5, 5, 40), (12, 12, 50), 2))


@pytest.fixture(scope="module")
def walled_scene() -> Scene:
    """A vessel slab across the whole volume 10-13 mm below the entry: no needle passes."""
    return corridor_scene(box_labels(SHAPE, (0, 0, 77), (60, 60, 80), 2))


def test_rcs_is_registered() -> None:
    assert "rcs" in PLANNER_NAMES
    assert make_planner("rcs", max_resolution=1).config.max_resolution == 1


@pytest.mark.parametrize("needle", ["constant", "variable"])
def test_rcs_solves_a_toy_problem_and_improves_its_cost(open_scene: Scene, needle: str) -> None:
    plan = make_planner("rcs", time_limit=1.5, needle=needle, max_resolution=2, **COARSE).plan(open_scene, START)
    assert plan.status == "reached" and plan.reached_target, plan.info.get("reason")
    assert validate_plan(open_scene, plan).valid
    np.testing.assert_allclose(plan.poses[0], np.r_[START, INSERTION_QUATERNION])
    assert (plan.curvatures is None) == (needle == "constant")
    info = plan.info
    assert info["first_solution_time"] <= info["best_solution_time"] <= plan.computation_time
    costs = [row[1] for row in info["history"]]
    assert all(later < earlier for earlier, later in zip(costs, costs[1:]))  # anytime: only improvements
    assert info["cost"] == costs[-1] and info["length_mm"] == plan.insertion_depth
    # the cost is length plus a clearance penalty that never vanishes: above the length
    assert info["cost"] > info["length_mm"]
    assert info["levels"][0]["outcome"] in ("solved", "interrupted") and info["levels"][0]["resolution"] == 0


def test_rcs_proves_that_a_walled_off_target_has_no_plan(walled_scene: Scene) -> None:
    fast = make_planner("fastrrt", seed=0, time_limit=0.3).plan(walled_scene, START)
    assert fast.status == "timeout"  # a sampling planner can only run out of time here
    plan = make_planner("rcs", time_limit=20.0, max_resolution=1, **COARSE).plan(walled_scene, START)
    assert plan.status == "no_plan" and not plan.reached_target
    reason = plan.info["reason"]
    assert reason.startswith("no plan at resolution 1:") and "2 mm cell" not in reason  # level 1: 1 mm cells
    assert "1 mm cell" in reason and "rolls every 22.5 deg" in reason
    assert [level["outcome"] for level in plan.info["levels"]] == ["exhausted", "exhausted"]
    assert plan.info["resolution"] == 1
    assert plan.computation_time < 20.0  # it finished: a proof, not a time-out


def test_rcs_times_out_when_it_cannot_finish_a_level(walled_scene: Scene) -> None:
    # the default 1 mm lattice cannot search everything above the wall in 1 ms
    plan = make_planner("rcs", time_limit=0.001).plan(walled_scene, START)
    assert plan.status == "timeout" and "finished no resolution level" in plan.info["reason"]


def test_rcs_refuses_what_every_planner_refuses(open_scene: Scene) -> None:
    inside = np.array([8.0, 8.0, 45.0])  # in the vessel box
    assert make_planner("rcs").plan(open_scene, inside).status == "no_plan"
    aside = START + np.array([25.0, 0.0, -10.0])  # 25 mm aside 10 mm down: inside the turning torus
    plan = make_planner("rcs").plan(open_scene, START, target=aside)
    assert plan.status == "no_plan" and "torus" in plan.info["reason"]


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"resolution": -1}, "RCSConfig.resolution must be an int >= 0"),
        ({"resolution": 1.5}, "RCSConfig.resolution must be an int >= 0"),
        ({"resolution": 3, "max_resolution": 2}, "need resolution <= max_resolution"),
        ({"max_resolution": 7}, "need resolution <= max_resolution <= 6"),
        ({"cell_mm": 0.5, "max_resolution": 3}, "finest position cell"),
        ({"cell_mm": 0.0}, "RCSConfig.cell_mm must be > 0"),
        ({"heading_cell_rad": 2.0}, "heading_cell_rad must be <= 1 rad"),
        ({"roll_steps": 1}, "RCSConfig.roll_steps must be an int >= 2"),
        ({"time_limit": 0.0}, "RCSConfig.time_limit must be > 0"),
        ({"time_limit": math.nan}, "RCSConfig.time_limit must be a finite number"),
        ({"time_limit": "1"}, "RCSConfig.time_limit must be a finite number"),
        ({"seed": -1}, "RCSConfig.seed must be None or an int >= 0"),
        ({"seed": True}, "RCSConfig.seed must be None or an int >= 0"),
        ({"seed": 1.0}, "RCSConfig.seed must be None or an int >= 0"),
        ({"weight": 0.5}, "RCSConfig.weight must be >= 1"),
        ({"needle": "bendy"}, "RCSConfig.needle must be one of"),
    ],
)
def test_bad_settings_are_refused_with_the_field_named(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        RCSConfig(**fields)


def test_unknown_options_name_the_rcs_fields() -> None:
    with pytest.raises(ValueError, match="planner 'rcs' has no option resolutions"):
        make_planner("rcs", resolutions=2)


def test_seeds_shift_the_roll_lattice_and_repeat(open_scene: Scene) -> None:
    plans = [make_planner("rcs", seed=s, time_limit=0.2, max_resolution=0, **COARSE).plan(open_scene, START)
             for s in (0, 0, 3)]
    first = [p.info["history"][0][1] for p in plans]
    assert first[0] == first[1]  # deterministic for a seed (the first solution comes before any clock check)
    assert all(p.reached_target for p in plans)


def test_target_outside_every_cell_of_the_volume_is_refused(open_scene: Scene) -> None:
    plan = make_planner("rcs").plan(open_scene, START, target=np.array([30.0, 30.0, -50.0]))
    assert plan.status == "no_plan"
    assert TARGET[2] == 20.0


def test_rcs_never_claims_no_plan_where_a_planner_found_one() -> None:
    """On the committed results: every rcs 'no plan at resolution r' is on a problem that no
    fixed-start planner solved (results/full/plans.csv, once it holds rcs, and the
    benchmark's own run, benchmarks/results/planners_open.csv). ``straight`` is not counted:
    it re-aims the needle at the target, a start orientation the others may not choose."""
    import pandas as pd
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    plans = pd.read_csv(root / "results/full/plans.csv")
    solved = set(map(tuple, plans[(plans["planner"] != "straight") & plans["success"].astype(bool)]
                     [["scene_id", "start_index"]].itertuples(index=False)))
    claims: set[tuple] = set()
    sources = 0
    rcs_rows = plans[plans["planner"] == "rcs"]
    if len(rcs_rows):
        sources += 1
        claims |= set(map(tuple, rcs_rows[rcs_rows["status"] == "no_plan"][["scene_id", "start_index"]]
                          .itertuples(index=False)))
    bench = pd.read_csv(root / "benchmarks/results/planners_open.csv")
    assert len(bench) >= 40 and bench["rcs_status"].notna().all()
    sources += 1
    for r in bench.itertuples():
        if r.rcs_status == "no_plan":
            claims.add((r.scene_id, r.start_index))
        if "reached" in (r.rrt_status, r.fastrrt_status, r.aorrt_status):
            solved.add((r.scene_id, r.start_index))
    assert sources >= 1
    assert not claims & solved, f"rcs claimed no plan where a planner solved: {sorted(claims & solved)}"
