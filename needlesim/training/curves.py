"""Learning curves of training runs as one PNG (docs/training.md).

    python -m needlesim.training.curves runs/ppo_vec_s0 runs/sac_sensing_s0 --out docs/images/curves.png
    python -m needlesim.training.curves runs/ppo_s0 runs/ppo_s1 runs/ppo_s2 --labels PPO PPO PPO --out curves.png

Reads every ``progress_*.csv`` of each run folder (written by the training core) and plots
the training success and collision rates (last 100 episodes) against environment steps,
one line per run, labelled by the folder name (or ``--labels``). Runs that share a label
(e.g. the seeds of one configuration) are drawn as one line, their mean, with a band from
their minimum to their maximum, on the steps common to all of them.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

STEP = "time/total_timesteps"
COLUMNS = (("needle/success_rate", "success rate (last 100 episodes)"),
           ("needle/collision_rate", "collision rate (last 100 episodes)"))


def read_progress(run: Path) -> pd.DataFrame:
    """The run's progress CSVs, concatenated and sorted by step."""
    files = sorted(Path(run).glob("progress_*.csv"))
    if not files:
        raise FileNotFoundError(f"run folder {run}: no progress_*.csv (is it a training run folder?)")
    frames = [pd.read_csv(f) for f in files if f.stat().st_size > 0]
    if not frames:
        raise ValueError(f"run folder {run}: every progress_*.csv is empty")
    frame = pd.concat(frames, ignore_index=True)
    if STEP not in frame.columns:
        raise ValueError(f"run folder {run}: progress files lack {STEP}")
    return frame.sort_values(STEP)


def group_curve(frames: Sequence[pd.DataFrame], column: str, points: int = 200) -> pd.DataFrame | None:
    """Mean, min and max of ``column`` over runs, linearly interpolated on ``points`` steps
    spanning the range all runs cover. Columns ``step``, ``mean``, ``low``, ``high``; None
    when a run lacks the column."""
    series = []
    for frame in frames:
        if column not in frame.columns:
            return None
        rows = frame[[STEP, column]].dropna()
        if rows.empty:
            return None
        series.append((rows[STEP].to_numpy(float), rows[column].to_numpy(float)))
    start = max(s[0] for s, _ in series)
    stop = min(s[-1] for s, _ in series)
    steps = np.linspace(start, stop, points) if stop > start else np.array([start])
    values = np.stack([np.interp(steps, s, v) for s, v in series])
    return pd.DataFrame({"step": steps, "mean": values.mean(axis=0), "low": values.min(axis=0),
                         "high": values.max(axis=0)})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="training run folders")
    parser.add_argument("--labels", nargs="+", default=None,
                        help="one label per run (default: folder names); runs with the same label are "
                             "drawn as their mean with a min-max band")
    parser.add_argument("--out", type=Path, required=True, help="PNG file to write")
    parser.add_argument("--title", default="training curves")
    args = parser.parse_args(argv)
    labels = args.labels or [run.name for run in args.runs]
    if len(labels) != len(args.runs):
        parser.error(f"--labels: {len(labels)} labels for {len(args.runs)} runs")
    if args.out.suffix.lower() != ".png":
        parser.error(f"--out must be a .png file, got {args.out}")
    try:
        data = [read_progress(run) for run in args.runs]
    except (FileNotFoundError, ValueError) as exc:
        parser.error(str(exc))
    groups: dict[str, list[pd.DataFrame]] = {}
    for frame, label in zip(data, labels):
        groups.setdefault(label, []).append(frame)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from needlesim.atomic import atomic_output

    fig, axes = plt.subplots(1, len(COLUMNS), figsize=(11, 4))
    for label, frames in groups.items():
        name = label if len(frames) == 1 else f"{label} (mean of {len(frames)}, min-max band)"
        for axis, (column, _) in zip(axes, COLUMNS):
            curve = group_curve(frames, column)
            if curve is None:
                continue
            (line,) = axis.plot(curve["step"], curve["mean"], label=name)
            if len(frames) > 1:
                axis.fill_between(curve["step"], curve["low"], curve["high"], color=line.get_color(), alpha=0.2)
    for axis, (_, name) in zip(axes, COLUMNS):
        axis.set_xlabel("environment steps")
        axis.set_ylabel(name)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(args.title)
    fig.tight_layout()
    with atomic_output(args.out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
