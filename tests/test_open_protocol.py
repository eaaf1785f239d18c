"""The open protocol: starts the oracle leaves open, shortfalls reported, the CLI and --quick."""

import argparse
import copy
import json

import numpy as np
import pandas as pd
import pytest

from needlesim.evaluation.open_protocol import load_or_screen, screen_open_starts, shortfall_lines, unplanned_lines
from needlesim.reachability import solvability
from needlesim.scene import Scene
from needlesim.synthetic import toy_scene


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """A folder with the toy scene (open starts exist) and a copy whose target sits in a bottom
    corner, far sideways of every start (none can reach it)."""
    folder = tmp_path_factory.mktemp("scenes")
    scene = toy_scene()
    scene.save(folder / "toy.npz")
    far = copy.copy(scene)
    far.landmarks["target"] = np.array([3.0, 3.0, 6.0])
    far.save(folder / "far.npz")
    return folder


def test_screening_keeps_the_first_open_starts_and_reports_a_scene_without_any(scenes):
    paths = [scenes / "toy.npz", scenes / "far.npz"]
    screened = screen_open_starts(paths, 3, seed=0, max_candidates=200)
    again = screen_open_starts(paths, 3, seed=0, max_candidates=200)
    pd.testing.assert_frame_equal(screened.starts, again.starts)
    toy = screened.starts[screened.starts["scene_id"] == "toy"]
    assert list(toy["start_index"]) == [0, 1, 2]
    scene = Scene.load(scenes / "toy.npz")
    for row in toy.itertuples():
        assert solvability(scene, np.array([row.x, row.y, row.z]), scene.landmarks["target"]).open
    assert set(screened.verdicts["oracle_status"]) <= {"connected", "unknown"}
    rows = screened.screening.set_index("scene_id")
    assert rows.loc["toy", "shortfall"] == 0 and rows.loc["far", "kept"] == 0
    assert rows.loc["far", "shortfall"] == 3 and rows.loc["far", "candidates"] == 200
    assert "no open start among 200 candidates" in rows.loc["far", "note"]
    lines = shortfall_lines(screened.screening)
    assert "3 problems on 2 scene(s)" in lines[0] and "far 0 of 3" in lines[1]
    assert unplanned_lines(screened.screening, ["toy"]) == []
    assert "1 screened scene(s) with open starts (3 problems) have no plan rows" in unplanned_lines(screened.screening, [])[0]
    with pytest.raises(ValueError, match="max_candidates"):
        screen_open_starts(paths, 3, seed=0, max_candidates=2)


def test_screening_is_saved_and_read_back(scenes, tmp_path, monkeypatch):
    paths = [scenes / "toy.npz"]
    first = load_or_screen(tmp_path, paths, 2, 0, max_candidates=200)
    import needlesim.evaluation.open_protocol as module

    monkeypatch.setattr(module, "_screen_scene", lambda *a, **k: pytest.fail("screened twice"))
    second = load_or_screen(tmp_path, paths, 2, 0, max_candidates=200)
    pd.testing.assert_frame_equal(first.starts[["x", "y", "z"]], second.starts[["x", "y", "z"]])
    with pytest.raises(ValueError, match="seed=0, not 1"):
        load_or_screen(tmp_path, paths, 2, 1, max_candidates=200)


def test_evaluate_open_protocol_reports_shortfalls(scenes, tmp_path, capsys):
    from needlesim.cli import main

    out = tmp_path / "open"
    command = ["evaluate", "--protocol", "open", "--planners", "straight", "--scenes", str(scenes),
               "--starts-per-scene", "3", "--open-candidates", "200", "--seed", "0", "--workers", "0", "--no-progress",
               "--out", str(out)]
    assert main(command) == 0
    plans = pd.read_csv(out / "plans.csv")
    assert len(plans) == 3 and set(plans["scene_id"]) == {"toy"}
    oracle = pd.read_csv(out / "oracle.csv")
    assert len(oracle) == 3 and "unreachable" not in set(oracle["oracle_status"])
    run = json.loads((out / "run.json").read_text())["runs"][-1]
    assert run["protocol"] == "open" and "--protocol open" in run["command"]
    assert run["open_screening"]["short_scenes"][0]["scene_id"] == "far"
    report = (out / "report.md").read_text()
    assert "Open protocol: 3 problems on 2 scene(s)" in report and "far 0 of 3" in report
    assert "scene far has 0 of 3 open starts" in capsys.readouterr().err
    assert main(command) == 0  # resumes: nothing new to plan
    assert len(pd.read_csv(out / "plans.csv")) == 3
    paper = ["evaluate", "--planners", "straight", "--scenes", str(scenes), "--workers", "0", "--out", str(out)]
    assert main(paper) == 2
    assert "holds a --protocol open run" in capsys.readouterr().err


def test_evaluate_open_protocol_without_any_open_start_is_an_error(scenes, tmp_path, capsys):
    from needlesim.cli import main

    assert main(["evaluate", "--protocol", "open", "--planners", "straight", "--scenes", str(scenes / "far.npz"),
                 "--open-candidates", "60", "--workers", "0", "--no-progress", "--out", str(tmp_path / "o")]) == 2
    assert "--protocol open: none of the 1 scene(s) has a start" in capsys.readouterr().err
    assert main(["evaluate", "--open-candidates", "60", "--scenes", str(scenes), "--out", str(tmp_path / "p")]) == 2
    assert "--open-candidates applies only to --protocol open" in capsys.readouterr().err


def test_quick_uses_the_open_protocol():
    from needlesim.cli.evaluate import protocol_of

    assert protocol_of(argparse.Namespace(protocol=None, quick=True)) == "open"
    assert protocol_of(argparse.Namespace(protocol=None, quick=False)) == "paper"
    assert protocol_of(argparse.Namespace(protocol="paper", quick=True)) == "paper"
