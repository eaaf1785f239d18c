"""What a sweep writes: ``trials.csv``, ``reports.csv``, ``summary.md`` and the success-vs-budget PNG.

``trials.csv`` holds one row per trial (its configuration label and hyperparameters, seed,
status, final validation success, wall time, node and run folder) and is the one record of a
sweep: it is rewritten whole and atomically from the trials Ray Tune knows (a resumed sweep
knows every trial of the earlier runs), so a row is never duplicated or half-written. The
summary, the per-report table and the figure are made from it and from each run folder's
``validation.csv`` (:mod:`needlesim.training.trial`). Nothing here imports Ray.

Trial status: ``completed`` (trained to the budget and evaluated), ``stopped`` (stopped early by
the scheduler), ``error``, ``unfinished`` (not yet run, or interrupted: the next run resumes it).
Means and 95 % confidence intervals (Student's t over the seeds) use the completed trials only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from needlesim.atomic import atomic_output, atomic_write_text
from needlesim.training.search_space import point_label
from needlesim.training.trial import VALIDATION_FILE, read_validation

TRIALS_FILE, REPORTS_FILE, SUMMARY_FILE, FIGURE_FILE = "trials.csv", "reports.csv", "summary.md", "success_vs_budget.png"
STATUSES = ("completed", "stopped", "error", "unfinished")
CONFIDENCE = 0.95


@dataclass(frozen=True)
class TrialRecord:
    """One trial as ``trials.csv`` holds it (numbers are ``None`` before the first report)."""

    trial_id: str
    point: Mapping[str, Any]
    seed: int
    status: str
    timesteps: int | None
    val_success: float | None
    val_collision: float | None
    wall_time_s: float | None
    node: str
    run_folder: str


@dataclass(frozen=True)
class SweepInfo:
    """The sweep's settings the summary states."""

    algo: str
    names: tuple[str, ...]
    timesteps: int
    seeds: int
    search: str
    scheduler: str
    val_scenes: int
    eval_starts: int
    command: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)


def point_key(point: Mapping[str, Any]) -> str:
    """A canonical text of a point (equal points, equal keys)."""
    return json.dumps(dict(point), sort_keys=True, default=str)


def config_labels(records: Sequence[TrialRecord], points: Sequence[Mapping[str, Any]] = ()) -> dict[str, str]:
    """``point_key -> "c<k>"``: the index in ``points`` (the grid or random draw, when known),
    else by order of first trial id (Optuna's suggestions in the order they were made)."""
    labels = {point_key(p): f"c{i}" for i, p in enumerate(points)}
    k = len(labels)
    for record in sorted(records, key=lambda r: r.trial_id):
        key = point_key(record.point)
        if key not in labels:
            labels[key] = f"c{k}"
            k += 1
    return labels


def trials_frame(records: Sequence[TrialRecord], names: Sequence[str],
                 points: Sequence[Mapping[str, Any]] = ()) -> pd.DataFrame:
    """The ``trials.csv`` table: one row per trial, ordered by configuration then seed."""
    labels = config_labels(records, points)
    rows = []
    for r in records:
        row: dict[str, Any] = {"trial_id": r.trial_id, "config": labels[point_key(r.point)]}
        row.update({name: _cell(r.point.get(name)) for name in names})
        row.update(seed=r.seed, status=r.status, timesteps=r.timesteps, val_success=r.val_success,
                   val_collision=r.val_collision, wall_time_s=r.wall_time_s, node=r.node, run_folder=r.run_folder)
        rows.append(row)
    columns = ["trial_id", "config", *names, "seed", "status", "timesteps", "val_success", "val_collision",
               "wall_time_s", "node", "run_folder"]
    frame = pd.DataFrame(rows, columns=columns).astype({"timesteps": "Int64"})
    if frame.empty:
        return frame
    order = frame["config"].str[1:].astype(int)
    return frame.assign(_order=order).sort_values(["_order", "seed", "trial_id"]).drop(columns="_order").reset_index(drop=True)


def _cell(value: Any) -> Any:
    """A hyperparameter value as one CSV cell (lists and mappings as JSON)."""
    return json.dumps(value) if isinstance(value, (list, dict, tuple)) else value


def write_csv(path: Path, frame: pd.DataFrame) -> Path:
    """``frame`` as CSV at ``path``, atomically."""
    return atomic_write_text(path, frame.to_csv(index=False))


def read_trials(path: Path) -> pd.DataFrame:
    """``trials.csv`` as written by :func:`trials_frame`."""
    return pd.read_csv(path)


def reports_frame(trials: pd.DataFrame) -> pd.DataFrame:
    """Every validation report of every trial (from the run folders' ``validation.csv``)."""
    rows = []
    for _, t in trials.iterrows():
        for report in read_validation(Path(str(t["run_folder"])) / VALIDATION_FILE):
            rows.append({"trial_id": t["trial_id"], "config": t["config"], "seed": int(t["seed"]), **report})
    return pd.DataFrame(rows, columns=["trial_id", "config", "seed", "timesteps", "val_success", "val_collision",
                                       "wall_time_s", "final"])


def mean_ci(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """Mean and the two-sided Student-t confidence interval of the mean, ``(mean, low, high)``;
    the bounds are NaN for fewer than two values."""
    from scipy import stats  # lazy: scipy.stats is slow to import and only summaries need it

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size < 2:
        return mean, math.nan, math.nan
    sem = float(x.std(ddof=1) / math.sqrt(x.size))
    if sem == 0.0:
        return mean, mean, mean
    low, high = stats.t.interval(confidence, x.size - 1, loc=mean, scale=sem)
    return mean, float(low), float(high)


def config_table(trials: pd.DataFrame, names: Sequence[str]) -> pd.DataFrame:
    """Per configuration: its hyperparameters, trials, completed seeds, mean success, CI, std, range, wall time."""
    rows = []
    for label, group in trials.groupby("config", sort=False):
        done = group[group["status"] == "completed"]
        values = done["val_success"].astype(float).tolist()
        mean, low, high = mean_ci(values)
        rows.append({
            "config": label, **{n: group[n].iloc[0] for n in names}, "trials": len(group), "completed": len(done),
            "seeds": ",".join(str(int(s)) for s in done["seed"]), "mean_success": mean, "ci_low": low, "ci_high": high,
            "std": float(np.std(values, ddof=1)) if len(values) > 1 else math.nan,
            "min": min(values) if values else math.nan, "max": max(values) if values else math.nan,
            "mean_wall_time_s": float(done["wall_time_s"].mean()) if len(done) else math.nan,
        })
    return pd.DataFrame(rows)


def best_config(table: pd.DataFrame, seeds: int) -> pd.Series | None:
    """The configuration of highest mean success among those with all ``seeds`` completed (else
    among those with any completed seed); None when no trial has completed."""
    ranked = table[table["completed"] > 0]
    full = ranked[ranked["completed"] >= seeds]
    ranked = full if len(full) else ranked
    if ranked.empty:
        return None
    return ranked.sort_values(["mean_success", "ci_low"], ascending=False).iloc[0]


def _pct(value: float) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f} %"


def _ci(row: pd.Series) -> str:
    if not np.isfinite(row["ci_low"]):
        return "n/a (one seed)" if row["completed"] == 1 else "n/a"
    return f"{_pct(row['ci_low'])} - {_pct(row['ci_high'])}"


def summary_markdown(trials: pd.DataFrame, info: SweepInfo) -> str:
    """The text of ``summary.md``: the best configuration with its mean and CI over the seeds,
    then every configuration, then the trial counts."""
    table = config_table(trials, info.names)
    counts = {s: int((trials["status"] == s).sum()) for s in STATUSES}
    lines = [f"# Sweep: {info.algo.upper()}, {len(table)} configurations x {info.seeds} seeds, "
             f"{info.timesteps:,} steps per trial", ""]
    if info.command:
        lines += ["```bash", info.command, "```", ""]
    lines += [f"Search `{info.search}`, scheduler `{info.scheduler}`. Metric: success rate of the deterministic "
              f"policy on {info.val_scenes} validation scenes x {info.eval_starts} starts (train-split scenes held "
              f"out from training; the test split is never used), at the end of each trial. Mean and "
              f"{CONFIDENCE:.0%} confidence interval (Student's t) over the completed seeds.", ""]
    lines += [f"- {note}" for note in info.notes]
    if info.notes:
        lines.append("")
    best = best_config(table, info.seeds)
    lines += ["## Best configuration", ""]
    if best is None:
        lines += ["No trial has completed yet.", ""]
    else:
        point = {n: best[n] for n in info.names}
        lines += [f"**{best['config']}** ({point_label(point, info.names)}): mean validation success "
                  f"**{_pct(best['mean_success'])}**, {CONFIDENCE:.0%} CI {_ci(best)}, over "
                  f"{int(best['completed'])} seeds ({best['seeds']}).", ""]
    lines += ["## Every configuration", "",
              "| config | " + " | ".join(info.names) + " | seeds done | mean success | 95 % CI | std | min - max | mean wall (s) |",
              "|---|" + "---|" * len(info.names) + "---:|---:|---:|---:|---:|---:|"]
    for _, row in table.iterrows():
        std = "n/a" if not np.isfinite(row["std"]) else f"{100 * row['std']:.1f}"
        wall = "n/a" if not np.isfinite(row["mean_wall_time_s"]) else f"{row['mean_wall_time_s']:.0f}"
        lines.append(f"| {row['config']} | " + " | ".join(str(row[n]) for n in info.names)
                     + f" | {int(row['completed'])}/{int(row['trials'])} | {_pct(row['mean_success'])} | {_ci(row)} | "
                       f"{std} | {_pct(row['min'])} - {_pct(row['max'])} | {wall} |")
    lines += ["", "## Trials", "",
              f"{len(trials)} trials: " + ", ".join(f"{counts[s]} {s}" for s in STATUSES)
              + f". One row each in `{TRIALS_FILE}`; every validation report in `{REPORTS_FILE}`; "
                f"the curves in `{FIGURE_FILE}`.", ""]
    return "\n".join(lines)


def plot_success_vs_budget(reports: pd.DataFrame, path: Path, title: str) -> Path:
    """Validation success against training steps: every trial thin, each configuration's mean
    over its seeds thick (at the steps all its trials reported). Written atomically."""
    import matplotlib  # lazy: plotting only when a sweep writes its figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    colours = plt.get_cmap("tab10")
    for k, (label, group) in enumerate(reports.groupby("config", sort=False)):
        colour = colours(k % 10)
        for _, trial in group.groupby("trial_id"):
            trial = trial.sort_values("timesteps")
            ax.plot(trial["timesteps"], 100 * trial["val_success"], color=colour, alpha=0.3, linewidth=0.8)
        mean = group.groupby("timesteps")["val_success"].agg(["mean", "count"])
        mean = mean[mean["count"] == group["trial_id"].nunique()]
        ax.plot(mean.index, 100 * mean["mean"], color=colour, linewidth=2, marker="o", markersize=3, label=label)
    ax.set_xlabel("training steps (budget)")
    ax.set_ylabel("validation success (%)")
    ax.set_title(title)
    top = 100 * float(reports["val_success"].max()) if len(reports) else 100.0
    ax.set_ylim(-2, min(102.0, top + 10.0))
    ax.grid(alpha=0.3)
    if len(reports):
        ax.legend(fontsize=8, ncol=2, title="config (mean over seeds)", title_fontsize=8)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def write_outputs(out: Path, trials: pd.DataFrame, info: SweepInfo) -> None:
    """Write ``reports.csv``, ``summary.md`` and the figure into ``out`` from the ``trials.csv`` table."""
    reports = reports_frame(trials)
    write_csv(out / REPORTS_FILE, reports)
    atomic_write_text(out / SUMMARY_FILE, summary_markdown(trials, info))
    plot_success_vs_budget(reports, out / FIGURE_FILE,
                           f"{info.algo.upper()} sweep: validation success vs budget ({info.seeds} seeds a config)")
