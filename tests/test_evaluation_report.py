"""Tables, plots and the report from plan rows; the ``needlesim evaluate`` command end to end."""

import numpy as np
import pandas as pd
import pytest

from needlesim.evaluation.report import ReportConfig, select_population, write_outputs
from needlesim.evaluation.runner import ROW_COLUMNS, ResultStore
from needlesim.evaluation.specs import METRICS
from needlesim.evaluation.tables import markdown_table, quantile_table


def synthetic_plans(seed=0, n=40):
    """Rows shaped like plans.csv for three planners with known distributions."""
    rng = np.random.default_rng(seed)
    rows = []
    for planner, length_mean, rotation in (("rrt", 74.0, 350.0), ("ddpg", 73.0, 0.0), ("ppo", 66.0, 1800.0)):
        for i in range(n):
            row = {c: np.nan for c in ROW_COLUMNS}
            row.update(planner=planner, scene_id=f"s{i // 10}", start_index=i % 10, status="reached",
                       success=i % 8 != 0, valid=i % 8 != 0, reachable=True, error="", nearest_obstacle="vessel",
                       validation_reason="ok", validation_failure="",
                       path_length_mm=5.0 * round(rng.normal(length_mean, 8.0) / 5.0),
                       computation_time_s=abs(rng.normal(16.0 if planner == "rrt" else 0.04, 1.0)),
                       min_obstacle_distance_mm=rng.normal(9.0, 4.0), length_inside_tumor_mm=rng.normal(19.0, 5.0),
                       total_rotation_deg=0.0 if planner == "ddpg" else abs(rng.normal(rotation, 100.0)))
            rows.append(row)
    return pd.DataFrame(rows, columns=ROW_COLUMNS)


def test_quantile_table_matches_numpy():
    plans = synthetic_plans()
    table = quantile_table(plans, "path_length_mm", order=["rrt", "ddpg", "ppo", "sac"])
    values = plans.loc[plans.planner == "ppo", "path_length_mm"].to_numpy()
    assert table.loc["ppo", "25%"] == pytest.approx(np.quantile(values, 0.25))
    assert table.loc["ppo", "50%"] == pytest.approx(np.median(values))
    assert table.loc["ppo", "mean"] == pytest.approx(values.mean())
    assert table.loc["ppo", "min"] == values.min() and table.loc["ppo", "n"] == 40
    assert table.loc["sac", "n"] == 0 and np.isnan(table.loc["sac", "mean"])
    text = markdown_table(table, decimals=2, index_label="planner")
    assert text.splitlines()[0] == "| planner | 25% | 50% | 75% | mean | min | n |"
    assert "| sac | – | – | – | – | – | 0 |" in text


def test_write_outputs_writes_every_file_and_cites_the_paper(tmp_path):
    plans = synthetic_plans()
    written = write_outputs(plans, tmp_path, ReportConfig(provenance=("command: test",)))
    for spec in METRICS:
        assert (tmp_path / "tables" / f"{spec.key}.csv").is_file()
        assert (tmp_path / "tables" / f"{spec.key}.md").is_file()
    for name in ("report.md", "tables.md", "statistics.csv", "statistics.md", "pairwise.csv", "success.csv",
                 "figures/fig5_boxplots.png", "figures/extra_boxplots.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert written["report_md"] == tmp_path / "report.md"
    report = (tmp_path / "report.md").read_text()
    assert "73.81" in report and "15.960" in report  # the paper's RRT path length and time beside ours
    assert "command: test" in report and "Cochran" in report
    stats = pd.read_csv(tmp_path / "statistics.csv").set_index("metric")
    assert stats.loc["total_rotation_deg", "omnibus"] == "Welch ANOVA"  # DDPG's constant 0
    assert stats.loc["total_rotation_deg", "posthoc"] == "Games-Howell"
    success = pd.read_csv(tmp_path / "success.csv").set_index("planner")
    assert success.loc["rrt", "n"] == 40 and success.loc["rrt", "successes"] == 35
    assert success.loc["rrt", "ci_low"] < 35 / 40 < success.loc["rrt", "ci_high"]
    # tables use the successful plans only (the default population)
    table = pd.read_csv(tmp_path / "tables" / "path_length_mm.csv").set_index("planner")
    assert table.loc["rrt", "n"] == 35
    assert len(select_population(plans, "all")) == 120
    plans.loc[(plans.planner == "ppo") & (plans.start_index == 1), "success"] = False
    common = select_population(plans, "common")
    assert len(common) == 3 * (35 - 4) and set(common.groupby("planner").size()) == {31}


def test_empty_plans_raise(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        write_outputs(pd.DataFrame(columns=ROW_COLUMNS), tmp_path)
    with pytest.raises(ValueError, match="population"):
        ReportConfig(population="some")


def test_evaluate_command_end_to_end(tmp_path):
    from needlesim.cli import main
    from needlesim.synthetic import toy_scene

    scenes = tmp_path / "scenes"
    for seed in (0, 1):
        toy_scene(seed).save(scenes / f"toy{seed}.npz")
    out = tmp_path / "out"
    argv = ["evaluate", "--planners", "straight", "--scenes", str(scenes), "--starts-per-scene", "2",
            "--workers", "0", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    plans = ResultStore(out / "plans.csv").load()
    assert len(plans) == 4 and set(plans["planner"]) == {"straight"}
    assert (out / "starts.csv").is_file() and (out / "report.md").is_file() and (out / "run.json").is_file()
    assert main(argv) == 0  # resumes: nothing left to run, outputs rebuilt
    assert len(ResultStore(out / "plans.csv").load()) == 4
    with pytest.raises(SystemExit) as exit_:  # an argparse usage error (the planner name's type)
        main(["evaluate", "--planners", "nosuch", "--scenes", str(scenes), "--out", str(out)])
    assert exit_.value.code == 2
    assert main(["evaluate", "--report-only", "--planners", "straight", "--out", str(out)]) == 0


def test_planner_options_and_specs():
    from needlesim.cli.evaluate import parse_option, planner_specs

    assert parse_option("sac.model_path=models/sac.zip") == ("sac", "model_path", "models/sac.zip")
    assert parse_option("rrt.time_limit=2.5") == ("rrt", "time_limit", 2.5)
    with pytest.raises(ValueError, match="NAME.KEY=VALUE"):
        parse_option("time_limit=3")
    specs = planner_specs(["rrt", "straight"], rrt_time_limit=3.0, seed=9, options=["straight.aim_directions=0"])
    assert dict(specs[0].options) == {"seed": 9, "time_limit": 3.0}
    assert dict(specs[1].options) == {"aim_directions": 0}
    with pytest.raises(ValueError, match="unknown"):
        planner_specs(["rrt", "astar"], rrt_time_limit=None, seed=0, options=[])
    with pytest.raises(ValueError, match="not in --planners"):
        planner_specs(["rrt"], rrt_time_limit=None, seed=0, options=["sac.device=cpu"])
    with pytest.raises(ValueError, match="twice"):
        planner_specs(["rrt", "rrt"], rrt_time_limit=None, seed=0, options=[])
