"""Table of finished training runs (held-out success, speed) as CSV + Markdown.

    python -m needlesim.training.run_table /tmp/ppo2_runs/ppo_s0 /tmp/ppo2_runs/ppo_s1 --labels PPO PPO \\
        --out benchmarks/results/ppo_seeds

Reads each run folder's ``summary.json`` (written by the training core) and writes
``<out>.csv`` (one row per run) and ``<out>.md`` (the runs, then one row per label: mean,
sample standard deviation and range over the runs that share it, e.g. the seeds of one
configuration).
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

METRICS = ("heldout_success", "random_success", "heldout_collision", "random_collision",
           "steps_per_s", "train_wall_min")


def run_row(run: Path, label: str) -> dict[str, Any]:
    """One table row from ``<run>/summary.json`` (ValueError naming the folder if it is no finished run)."""
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"run folder {run}: no summary.json (not a finished training run)")
    s = json.loads(path.read_text())
    if "heldout" not in s:
        raise ValueError(f"run folder {run}: summary.json has no held-out evaluation (run without --no-eval)")
    trained, rand = s["heldout"]["trained"], s["heldout"]["random"]
    return {
        "label": label, "run": str(run), "algo": s["algo"], "seed": s["seed"], "observation": s["observation"],
        "timesteps": s["timesteps"], "train_wall_min": round(s["train_wall_time_s"] / 60, 2),
        "steps_per_s": s["steps_per_s"], "episodes": s["heldout"]["episodes"],
        "heldout_success": trained["success_rate"], "random_success": rand["success_rate"],
        "heldout_collision": trained["collision_rate"], "random_collision": rand["collision_rate"],
        "load_average": "-".join(f"{v:.1f}" for v in s["load_average"]) if "load_average" in s else "",
    }


def group_rows(table: pd.DataFrame) -> list[dict[str, Any]]:
    """Per label: ``n`` runs and, per metric, ``mean``, ``std`` (sample; 0 for one run), ``min``, ``max``."""
    out = []
    for label, rows in table.groupby("label", sort=False):
        entry: dict[str, Any] = {"label": label, "n": len(rows), "seeds": ",".join(str(s) for s in rows["seed"])}
        for metric in METRICS:
            values = [float(v) for v in rows[metric]]
            entry[metric] = {"mean": statistics.fmean(values),
                             "std": statistics.stdev(values) if len(values) > 1 else 0.0,
                             "min": min(values), "max": max(values)}
        out.append(entry)
    return out


def markdown(table: pd.DataFrame) -> str:
    """The Markdown form: per-run rows, then mean +- std [min, max] per label."""
    lines = ["| label | seed | observation | steps | train wall (min) | steps/s | held-out success | random | collision | random collision | load (start-end) |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table.to_dict("records"):
        lines.append(f"| {r['label']} | {r['seed']} | {r['observation']} | {r['timesteps']:,} | {r['train_wall_min']:.1f} | "
                     f"{r['steps_per_s']:,.0f} | {r['heldout_success']:.0%} | {r['random_success']:.0%} | "
                     f"{r['heldout_collision']:.0%} | {r['random_collision']:.0%} | {r['load_average'] or '-'} |")
    lines += ["", "| label | runs (seeds) | held-out success, mean ± std [min, max] | random | ratio of means | "
                  "collision | steps/s | train wall (min) |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    for g in group_rows(table):
        s, r, c = g["heldout_success"], g["random_success"], g["heldout_collision"]
        ratio = f"{s['mean'] / r['mean']:.1f}x" if r["mean"] > 0 else "-"
        lines.append(f"| {g['label']} | {g['n']} ({g['seeds']}) | {s['mean']:.1%} ± {s['std']:.1%} "
                     f"[{s['min']:.0%}, {s['max']:.0%}] | {r['mean']:.1%} | {ratio} | {c['mean']:.1%} ± {c['std']:.1%} | "
                     f"{g['steps_per_s']['mean']:,.0f} | {g['train_wall_min']['mean']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="finished training run folders")
    parser.add_argument("--labels", nargs="+", default=None, help="one label per run (default: folder names)")
    parser.add_argument("--out", type=Path, required=True, help="output path without suffix: writes OUT.csv and OUT.md")
    parser.add_argument("--header", default="", help="Markdown put above the tables (e.g. the commands that made the runs)")
    args = parser.parse_args(argv)
    labels = args.labels or [run.name for run in args.runs]
    if len(labels) != len(args.runs):
        parser.error(f"--labels: {len(labels)} labels for {len(args.runs)} runs")
    try:
        table = pd.DataFrame([run_row(run, label) for run, label in zip(args.runs, labels)])
    except ValueError as exc:
        parser.error(str(exc))
    from needlesim.atomic import atomic_output

    csv_path, md_path = args.out.with_suffix(".csv"), args.out.with_suffix(".md")
    text = (args.header.rstrip() + "\n\n" if args.header else "") + markdown(table)
    with atomic_output(csv_path) as tmp:
        table.to_csv(tmp, index=False)
    with atomic_output(md_path) as tmp:
        Path(tmp).write_text(text)
    print(text)
    print(f"wrote {csv_path} and {md_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
