"""needlesim.training.curves (mean and band over seeds) and needlesim.training.run_table on small generated run folders."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from needlesim.training import curves, run_table


def _run(folder, seed: int, success: float, steps=(1000, 2000, 3000), rates=(0.0, 0.5, 1.0), load=None):
    folder.mkdir()
    pd.DataFrame({"time/total_timesteps": steps, "needle/success_rate": rates,
                  "needle/collision_rate": [0.1] * len(steps)}).to_csv(folder / "progress_0.csv", index=False)
    summary = {"algo": "ppo", "seed": seed, "observation": "goal", "timesteps": 3000, "train_wall_time_s": 60.0,
               "steps_per_s": 50.0,
               "heldout": {"episodes": 100, "trained": {"success_rate": success, "collision_rate": 0.1},
                           "random": {"success_rate": 0.1, "collision_rate": 0.2}}}
    if load is not None:
        summary["load_average"] = load
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_group_curve_is_the_mean_and_range_on_the_common_steps(tmp_path):
    a = curves.read_progress(_run(tmp_path / "a", 0, 0.8))
    b = curves.read_progress(_run(tmp_path / "b", 1, 0.6, steps=(1500, 2500, 3500), rates=(0.2, 0.4, 0.6)))
    curve = curves.group_curve([a, b], "needle/success_rate", points=3)
    assert curve["step"].tolist() == [1500.0, 2250.0, 3000.0]
    # a at 1500: 0.25, b: 0.2; at 3000 a: 1.0, b: 0.5
    assert curve["mean"].tolist() == pytest.approx([0.225, (0.625 + 0.35) / 2, 0.75])
    assert curve["low"].tolist() == pytest.approx([0.2, 0.35, 0.5])
    assert curve["high"].tolist() == pytest.approx([0.25, 0.625, 1.0])
    assert curves.group_curve([a], "no/such_column") is None


def test_curves_cli_writes_a_png_and_names_a_bad_folder(tmp_path, capsys):
    runs = [_run(tmp_path / f"s{i}", i, 0.5) for i in range(2)]
    out = tmp_path / "c.png"
    assert curves.main([str(r) for r in runs] + ["--labels", "x", "x", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        curves.main([str(tmp_path), "--out", str(tmp_path / "d.png")])
    assert "no progress_*.csv" in capsys.readouterr().err


def test_run_table_groups_seeds(tmp_path, capsys):
    runs = [_run(tmp_path / f"s{i}", i, rate, load=[1.5, 2.25] if i == 0 else None)
            for i, rate in enumerate((0.8, 0.6, 0.7))]
    out = tmp_path / "t"
    assert run_table.main([str(r) for r in runs] + ["--labels", "A", "A", "A", "--out", str(out)]) == 0
    table = pd.read_csv(out.with_suffix(".csv"))
    assert table["heldout_success"].tolist() == [0.8, 0.6, 0.7]
    text = out.with_suffix(".md").read_text()
    assert "| A | 3 (0,1,2) | 70.0% ± 10.0% [60%, 80%] | 10.0% | 7.0x |" in text
    assert "| 80% | 10% | 10% | 20% | 1.5-2.2 |" in text  # the run's load average, start-end
    assert "| 60% | 10% | 10% | 20% | - |" in text  # older runs' summaries have none
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        run_table.main([str(tmp_path / "empty"), "--out", str(tmp_path / "u")])
    assert "no summary.json" in capsys.readouterr().err
    assert not (tmp_path / "u.csv").exists()
