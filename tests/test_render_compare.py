"""needlesim compare: the Fig. 4 command (panels from one start, titles, the combined view, bad input)."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
from test_render_support import small_plan, small_scene

from needlesim.cli import main
from needlesim.plan import Plan
from needlesim.render.compare import plan_caption, same_path_groups


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory):
    return small_scene().save(tmp_path_factory.mktemp("compare") / "scene.npz")


def test_compare_plans_each_planner_from_one_start(scene_path, tmp_path, capsys):
    scene = small_scene()
    start = scene.landmarks["target"] + np.array([0.0, 0.0, 20.0])
    out = tmp_path / "fig4.png"
    code = main(["compare", "--scene", str(scene_path), "--planners", "straight", "rrt",
                 "--start", *map(str, start), "--planner-option", "rrt.time_limit=2", "--planner-option", "rrt.seed=1",
                 "--width", "160", "--height", "120", "--save-plans", str(tmp_path / "plans"), "--out", str(out)])
    assert code == 0
    image = iio.imread(out)
    assert image.shape[1] > 2.5 * image.shape[0]  # two panels and the combined view side by side
    plans = [Plan.load_json(tmp_path / "plans" / f"{name}.json") for name in ("straight", "rrt")]
    assert all(np.allclose(p.positions[0], start) for p in plans)
    printed = capsys.readouterr().out
    assert "straight:" in printed and "rrt:" in printed


def test_unknown_planner_lists_the_known_ones(scene_path, tmp_path, capsys):
    out = tmp_path / "fig4.png"
    with pytest.raises(SystemExit) as exit_:  # an argparse usage error (the planner name's type)
        main(["compare", "--scene", str(scene_path), "--planners", "sac", "dqn", "--out", str(out)])
    assert exit_.value.code == 2
    message = capsys.readouterr().err
    assert "dqn" in message and "choose from rrt, est, kpiece, sac, ppo, ddpg, sac-sampled" in message
    assert not out.exists()


def test_compare_needs_a_png(scene_path, tmp_path, capsys):
    assert main(["compare", "--scene", str(scene_path), "--planners", "straight", "--out", str(tmp_path / "x.jpg")]) != 0
    assert "must end with .png" in capsys.readouterr().err


def test_caption_has_status_length_clearance_and_time():
    scene = small_scene()
    plan = small_plan(scene)
    caption = plan_caption(scene, plan, plan.dense_points())
    assert caption.startswith("SAC: reached target\nlength 30 mm, min clearance ")
    assert caption.endswith(", 0.00 s")


def test_identical_paths_are_named():
    scene = small_scene()
    a, b = small_plan(scene, planner="rrt"), small_plan(scene, planner="sac")
    c = small_plan(scene, n_steps=5, planner="ppo")
    assert same_path_groups([a, b, c]) == ["RRT = SAC"]
