"""A real sweep on a real 2-node Ray cluster started on this machine (ray.cluster_utils.Cluster, no mocks).

Two trials of a few hundred PPO steps on toy scenes, one CPU each, on two one-CPU nodes: they
run at the same time, one on each node. Then the same sweep is run again: it resumes the
finished experiment and rewrites the same rows. The cluster is shut down whatever happens, so
no Ray process outlives the test (the suite runs with pytest-xdist).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import pytest

from needlesim.synthetic import toy_scene
from needlesim.training.sweep import build_parser, plan_from_args, run_sweep

ray = pytest.importorskip("ray", reason="the sweep needs the ray extra (pip install 'needlesim[ray]')")
pytest.importorskip("ray.tune", reason="the sweep needs Ray Tune (pip install 'needlesim[ray]')")
from ray.cluster_utils import Cluster  # noqa: E402

NODE = {"num_cpus": 1, "object_store_memory": 80 * 2**20}  # Ray's smallest object store is 75 MiB


@pytest.fixture
def cluster():
    """A head node and a second node, one CPU each; the driver is connected to the head."""
    # worker_niceness 0: the trials run at the test's priority (Ray's default adds 15, which
    # starves them while the rest of the suite runs beside them)
    nodes = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False,
                                                          "_system_config": {"worker_niceness": 0}})
    try:
        nodes.add_node(wait=False, **NODE)  # the driver connects while the second node starts
        ray.init(address=nodes.address, log_to_driver=False)
        nodes.wait_for_nodes()
        yield nodes
    finally:
        ray.shutdown()
        nodes.shutdown()


def sweep_args(tmp_path: Path) -> argparse.Namespace:
    scenes = []
    for seed in (0, 1):
        scenes.append(tmp_path / f"scene{seed}.npz")
        toy_scene(seed=seed).save(scenes[-1])
    space = tmp_path / "space.yaml"
    space.write_text("learning_rate: [3.0e-4, 1.0e-3]\n")
    argv = ["--algo", "ppo", "--space", str(space), "--search", "grid", "--seeds", "1", "--timesteps", "256",
            "--set", "n_steps=64", "--set", "n_envs=2", "--scenes", *map(str, scenes), "--val-scenes", "1",
            "--eval-starts", "2", "--reports", "2", "--checkpoint-freq", "128", "--out", str(tmp_path / "sweep"), "-q"]
    return build_parser().parse_args(argv), argv


def test_two_trial_sweep_runs_across_two_nodes_and_resumes(cluster, tmp_path: Path) -> None:
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    args, argv = sweep_args(tmp_path)
    plan = plan_from_args(args, argv)
    assert run_sweep(plan) == 0
    out = tmp_path / "sweep"
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 2 and set(trials["status"]) == {"completed"}
    assert sorted(trials["learning_rate"]) == [3e-4, 1e-3] and set(trials["seed"]) == {0}
    assert trials["node"].nunique() == 2  # one trial on each node
    assert set(trials["timesteps"]) == {256}
    for _, trial in trials.iterrows():
        run = Path(trial["run_folder"])
        assert run.parent == out / "runs" and run.name == trial["trial_id"]
        for name in ("config.yaml", "model.zip", "summary.json", "evaluation.json", "validation.csv"):
            assert (run / name).is_file(), name
        summary = json.loads((run / "summary.json").read_text())
        # the reported metric is the run's final evaluation, on the validation scene only
        assert summary["heldout"]["trained"]["success_rate"] == pytest.approx(trial["val_success"])
        evaluation = json.loads((run / "evaluation.json").read_text())
        assert evaluation["eval_scenes"] == [str(tmp_path / "scene1.npz")]
        curve = pd.read_csv(run / "validation.csv")
        assert list(curve["timesteps"]) == [128, 256]  # reported while training, then at the end
        assert list(curve["final"]) == [False, True]
    assert (out / "success_vs_budget.png").stat().st_size > 1000
    summary = (out / "summary.md").read_text()
    assert "## Best configuration" in summary and "2 trials: 2 completed" in summary
    assert len(pd.read_csv(out / "reports.csv")) == 4

    # The same command again: Tune restores the finished experiment; the rows stay the same, once each.
    assert run_sweep(plan_from_args(args, argv)) == 0
    again = pd.read_csv(out / "trials.csv")
    pd.testing.assert_frame_equal(again, trials)
