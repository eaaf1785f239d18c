"""Sweep inputs and outputs without Ray: search spaces, bad command lines, the summary's statistics."""

from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from needlesim.synthetic import toy_scene
from needlesim.training.config import ConfigError, load_config
from needlesim.training.search_space import check_on_config, load_space, parse_space, trial_config
from needlesim.training.sweep import main
from needlesim.training.sweep_results import SweepInfo, TrialRecord, config_table, mean_ci, summary_markdown, trials_frame


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_space_reads_zoo_names_and_every_range_kind() -> None:
    space = parse_space({"learning_rate": {"loguniform": [1e-4, 1e-2]}, "gae_lambda": {"uniform": [0.9, 0.99]},
                         "n_epochs": {"int": [3, 5]}, "batch_size": [64, 128],
                         "policy_kwargs.log_std_init": {"choice": [-2.0, -1.0]}}, "ppo")
    assert space.names == ("learning_rate", "gae_lambda", "n_epochs", "batch_size", "policy_kwargs.log_std_init")
    points = space.random(200, seed=3)
    assert points == space.random(200, seed=3)  # the same seed draws the same configurations
    lr = np.array([p["learning_rate"] for p in points])
    assert lr.min() >= 1e-4 and lr.max() <= 1e-2 and np.median(np.log10(lr)) == pytest.approx(-3, abs=0.3)
    assert {p["n_epochs"] for p in points} == {3, 4, 5}
    assert {p["batch_size"] for p in points} == {64, 128}
    cfg = trial_config("ppo", "needlesim/NeedleSteering-v0", load_config("ppo").to_mapping(), points[0])
    assert cfg.hyperparams["learning_rate"] == points[0]["learning_rate"]
    assert cfg.policy_kwargs["log_std_init"] == points[0]["policy_kwargs.log_std_init"]
    assert cfg.policy_kwargs["net_arch"] == {"pi": [64, 64], "vf": [64, 64]}  # the base's other keys stay


def test_grid_is_the_product_of_the_lists_and_refuses_ranges() -> None:
    space = parse_space({"learning_rate": [1e-4, 1e-3], "n_epochs": [5, 10, 20]}, "ppo")
    grid = space.grid()
    assert len(grid) == space.grid_size() == 6
    assert grid[0] == {"learning_rate": 1e-4, "n_epochs": 5} and grid[-1] == {"learning_rate": 1e-3, "n_epochs": 20}
    with pytest.raises(ConfigError, match="'gamma' is a uniform range; --search grid needs a list"):
        parse_space({"gamma": {"uniform": [0.9, 0.99]}}, "ppo").grid()


@pytest.mark.parametrize("data, message", [
    ({"lr": [1e-3]}, "unknown hyperparameter 'lr' for PPO; valid names: .*batch_size.*learning_rate.*n_epochs"),
    ({"buffer_size": [1000]}, "unknown hyperparameter 'buffer_size' for PPO"),  # an off-policy key
    (None, "the search space is empty"),
    ({}, "the search space is empty"),
    ({"n_timesteps": [1000]}, "cannot be searched: the budget of every trial is --timesteps"),
    ({"gamma": {"uniform": [0.99, 0.9]}}, "low < high"),
    ({"learning_rate": {"loguniform": [0, 1e-3]}}, "positive bounds"),
    ({"n_epochs": {"int": [1.5, 4]}}, "integer bounds"),
    ({"gamma": {"normal": [0, 1]}}, "must be a list of values or one of"),
    ({"gamma": []}, "choice needs a non-empty list"),
])
def test_bad_spaces_name_the_problem(data, message) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_space(data, "ppo")


def test_values_are_checked_on_the_config_before_any_trial(tmp_path: Path) -> None:
    space = load_space(write(tmp_path / "s.yaml", "gamma: [0.99, 1.5]\n"), "ppo")
    with pytest.raises(ConfigError, match=r"s.yaml: gamma = 1.5: option 'gamma': invalid value 1.5"):
        check_on_config(space, "ppo", "needlesim/NeedleSteering-v0", load_config("ppo").to_mapping())


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    folder = tmp_path_factory.mktemp("scenes")
    paths = [folder / "a.npz", folder / "b.npz"]
    for seed, path in enumerate(paths):
        toy_scene(seed=seed).save(path)
    return [str(p) for p in paths]


def closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("extra, space, message", [
    (["--samples", "0"], "learning_rate: [1.0e-3]\n", "--samples must be a positive number, got 0"),
    (["--seeds", "0"], "learning_rate: [1.0e-3]\n", "--seeds must be a positive number, got 0"),
    ([], "lr: [1.0e-3]\n", "unknown hyperparameter 'lr' for PPO; valid names: .*learning_rate"),
    ([], "# nothing\n", "the search space is empty"),
    (["--search", "grid", "--samples", "3"], "learning_rate: [1.0e-3, 3.0e-4]\n", "the grid of .* has only 2 points"),
    (["--val-scenes", "2"], "learning_rate: [1.0e-3]\n", "--val-scenes 2: needs more scenes than that"),
    (["--ray-address", "nonsense"], "learning_rate: [1.0e-3]\n", "expected auto or HOST:PORT"),
])
def test_bad_command_lines_fail_in_one_line(tmp_path, scenes, capsys, extra, space, message) -> None:
    argv = ["--algo", "ppo", "--space", str(write(tmp_path / "space.yaml", space)), "--scenes", *scenes,
            "--val-scenes", "1", "--out", str(tmp_path / "sweep"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("python -m training.sweep: error: ")
    assert re.search(message, err), err
    assert not (tmp_path / "sweep").exists()  # nothing written before the arguments are good


def test_unreachable_ray_address_fails_fast_in_one_line(tmp_path, scenes, capsys) -> None:
    address = f"127.0.0.1:{closed_port()}"
    argv = ["--algo", "ppo", "--space", str(write(tmp_path / "space.yaml", "learning_rate: [1.0e-3]\n")),
            "--scenes", *scenes, "--val-scenes", "1", "--ray-address", address, "--connect-timeout", "3",
            "--out", str(tmp_path / "sweep")]
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 10  # bounded: no Ray retry loop
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"--ray-address {address}: no Ray cluster reachable there" in err and "within 3 s" in err


def test_mean_ci_is_students_t_interval() -> None:
    values = [0.6, 0.7, 0.75]
    mean, low, high = mean_ci(values)
    expected = stats.t.interval(0.95, 2, loc=np.mean(values), scale=stats.sem(values))
    assert mean == pytest.approx(np.mean(values)) and (low, high) == pytest.approx(expected)
    assert np.isnan(mean_ci([0.5])[1]) and mean_ci([0.4, 0.4]) == (0.4, 0.4, 0.4)


def record(trial_id: str, lr: float, seed: int, status: str, success: float | None) -> TrialRecord:
    return TrialRecord(trial_id, {"learning_rate": lr}, seed, status, 100 if success is not None else None,
                       success, 0.0, 10.0, "node", f"/runs/{trial_id}")


def test_summary_names_the_best_config_with_its_seeds_ci() -> None:
    records = [record("t0", 1e-3, 0, "completed", 0.6), record("t1", 1e-3, 1, "completed", 0.8),
               record("t2", 3e-4, 0, "completed", 0.5), record("t3", 3e-4, 1, "completed", 0.55),
               record("t4", 1e-2, 0, "stopped", 0.9), record("t5", 1e-2, 1, "unfinished", None)]
    points = [{"learning_rate": 3e-4}, {"learning_rate": 1e-3}, {"learning_rate": 1e-2}]
    trials = trials_frame(records, ["learning_rate"], points)
    assert list(trials["config"]) == ["c0", "c0", "c1", "c1", "c2", "c2"]  # labelled by the grid's order
    assert trials["timesteps"].isna().sum() == 1
    table = config_table(trials, ["learning_rate"])
    c1 = table.set_index("config").loc["c1"]
    assert c1["completed"] == 2 and c1["mean_success"] == pytest.approx(0.7)
    assert (c1["ci_low"], c1["ci_high"]) == pytest.approx(mean_ci([0.6, 0.8])[1:])
    info = SweepInfo("ppo", ("learning_rate",), 100, 2, "grid", "asha", 4, 10)
    text = summary_markdown(trials, info)
    # c2's one stopped trial (90 % at an earlier budget) is not a completed seed: c1 is the best
    assert "**c1** (learning_rate=0.001): mean validation success **70.0 %**" in text
    assert "| c2 | 0.01 | 0/2 | n/a |" in text
    assert "6 trials: 4 completed, 1 stopped, 0 error, 1 unfinished" in text


def test_report_only_rewrites_the_summary_from_trials_csv_without_ray(tmp_path, scenes, capsys) -> None:
    from needlesim.training.sweep import build_parser, claim_folder, plan_from_args
    from needlesim.training.sweep_results import write_csv

    space = write(tmp_path / "space.yaml", "learning_rate: [3.0e-4, 1.0e-3]\n")
    argv = ["--algo", "ppo", "--space", str(space), "--search", "grid", "--seeds", "2", "--scenes", *scenes,
            "--val-scenes", "1", "--out", str(tmp_path / "sweep")]
    plan = plan_from_args(build_parser().parse_args(argv), argv)
    assert claim_folder(plan) is False and claim_folder(plan) is True  # written once, then recognised
    records = [record("a_0", 3e-4, 0, "completed", 0.25), record("a_1", 1e-3, 0, "completed", 0.5),
               record("a_2", 3e-4, 1, "completed", 0.35), record("a_3", 1e-3, 1, "unfinished", None)]
    write_csv(plan.out / "trials.csv", trials_frame(records, plan.space.names, plan.points))
    assert main([*argv, "--report-only"]) == 130  # one trial is unfinished: the command resumes it
    text = (plan.out / "summary.md").read_text()
    assert "**c0** (learning_rate=0.0003): mean validation success **30.0 %**" in text
    assert "--report-only" not in text
    assert (plan.out / "success_vs_budget.png").is_file()
    assert "1 trials unfinished; run the same command again to resume" in capsys.readouterr().out
    other = ["--algo", "ppo", "--space", str(space), "--search", "grid", "--seeds", "3", "--scenes", *scenes,
             "--val-scenes", "1", "--out", str(tmp_path / "sweep"), "--report-only"]
    assert main(other) == 2
    assert "holds another sweep (it differs in: seeds)" in capsys.readouterr().err
