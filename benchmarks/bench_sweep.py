"""Overhead of ``python -m training.sweep`` over a plain ``python -m training.<algo>`` of the same budget.

Usage::

    python benchmarks/bench_sweep.py                         # PPO, ppo_vector.yaml, 24,576 steps, start_pool 8
    python benchmarks/bench_sweep.py --timesteps 200000 --repeats 2 --out benchmarks/results/sweep_overhead

Both commands train the same configuration, seed 0, on the same scenes (the first
``--train-limit`` scenes of the cohort's train split less the last ``--val-scenes``) and evaluate on the same validation scenes and starts; the sweep
is one trial (a one-point space holding the config's own learning rate, ``--samples 1 --seeds 1``)
on a local Ray started by the command. Each is timed as a whole process (imports, Ray start,
scene loading, training, evaluation), alternately ``--repeats`` times, and the overhead is
``sweep / plain - 1`` of the medians. The sweep's extra work is Ray's start and shutdown, Tune,
the worker process, and its ``--reports - 1`` validation evaluations while it trains (the plain
run evaluates once, at the end, as the trial's last report does).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from needlesim.atomic import atomic_write_text  # noqa: E402
from needlesim.training.config import load_config  # noqa: E402
from needlesim.training.envs import resolve_scene_paths  # noqa: E402

PYTHON = sys.executable


def timed(command: list[str], log: Path) -> float:
    """Wall time (s) of ``command`` as a subprocess (output to ``log``); fails loudly on an error."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.perf_counter()
    with open(log, "w") as handle:
        code = subprocess.run(command, cwd=ROOT, env=env, stdout=handle, stderr=subprocess.STDOUT).returncode
    wall = time.perf_counter() - t0
    if code != 0:
        tail = "\n".join(log.read_text().strip().splitlines()[-5:])
        raise SystemExit(f"{' '.join(command[:4])} ... exited with {code}:\n{tail}")
    return wall


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="ppo", choices=("sac", "ppo", "ddpg"))
    p.add_argument("--config", type=Path, default=ROOT / "needlesim/training/configs/ppo_vector.yaml")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="KEY=VALUE",
                   help="config overrides for both runs (default: start_pool=8, as results/sweeps/ppo_vector_grid)")
    p.add_argument("--timesteps", type=int, default=24_576)
    p.add_argument("--train-limit", type=int, default=12,
                   help="first N scenes of the cohort's train split (training + validation; as the committed sweep)")
    p.add_argument("--val-scenes", type=int, default=4)
    p.add_argument("--eval-starts", type=int, default=10)
    p.add_argument("--reports", type=int, default=3)
    p.add_argument("--repeats", type=int, default=1, help="alternating plain/sweep pairs (medians are compared)")
    p.add_argument("--out", type=Path, default=None, help="write <out>.json and <out>.md")
    args = p.parse_args(argv)
    overrides = ["start_pool=8"] if args.overrides is None else args.overrides
    config = load_config(args.algo, args.config, overrides)
    scenes = resolve_scene_paths(None, "train", args.train_limit, "cohort train split")
    train, val = scenes[: -args.val_scenes], scenes[-args.val_scenes:]
    lr = config.hyperparams["learning_rate"]
    sets = [a for o in overrides for a in ("--set", o)]
    plain_wall, sweep_wall, trial_wall = [], [], []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        tmp_dir = Path(tmp)
        space = tmp_dir / "space.yaml"
        space.write_text(f"learning_rate: [{lr}]\n")
        for k in range(args.repeats):
            plain = [PYTHON, "-m", f"training.{args.algo}", "--config", str(args.config), *sets,
                     "--scenes", *map(str, train), "--eval-scenes", *map(str, val), "--eval-starts", str(args.eval_starts),
                     "--timesteps", str(args.timesteps), "--seed", "0", "--video-episodes", "0", "--no-progress",
                     "--out", str(tmp_dir / f"plain{k}")]
            sweep = [PYTHON, "-m", "training.sweep", "--algo", args.algo, "--config", str(args.config), *sets,
                     "--space", str(space), "--search", "grid", "--samples", "1", "--seeds", "1",
                     "--timesteps", str(args.timesteps), "--scenes", *map(str, scenes), "--val-scenes", str(args.val_scenes),
                     "--eval-starts", str(args.eval_starts), "--reports", str(args.reports), "-q",
                     "--out", str(tmp_dir / f"sweep{k}")]
            plain_wall.append(timed(plain, tmp_dir / f"plain{k}.log"))
            print(f"plain python -m training.{args.algo} ({args.timesteps} steps): {plain_wall[-1]:.1f} s", flush=True)
            sweep_wall.append(timed(sweep, tmp_dir / f"sweep{k}.log"))
            trial = pd.read_csv(tmp_dir / f"sweep{k}" / "trials.csv").iloc[0]
            trial_wall.append(float(trial["wall_time_s"]))
            print(f"python -m training.sweep, 1 trial:  {sweep_wall[-1]:.1f} s (the trial itself {trial_wall[-1]:.1f} s)",
                  flush=True)
    plain_s, sweep_s = statistics.median(plain_wall), statistics.median(sweep_wall)
    overhead = sweep_s / plain_s - 1
    result = {"algo": args.algo, "config": str(Path(args.config).relative_to(ROOT)) if Path(args.config).is_relative_to(ROOT)
              else str(args.config), "overrides": overrides, "timesteps": args.timesteps,
              "train_scenes": len(train), "val_scenes": len(val), "eval_starts": args.eval_starts, "reports": args.reports,
              "plain_wall_s": plain_wall, "sweep_wall_s": sweep_wall, "trial_wall_s": trial_wall,
              "overhead": overhead, "target": 0.10, "load_average": os.getloadavg()}
    print(f"\nbaseline (plain run): {plain_s:.1f} s   sweep: {sweep_s:.1f} s   overhead {100 * overhead:+.1f} % "
          f"(target < 10 %)")
    if args.out is not None:
        atomic_write_text(args.out.with_suffix(".json"), json.dumps(result, indent=2) + "\n")
        lines = ["# Sweep overhead (benchmarks/bench_sweep.py)", "",
                 f"`{args.algo}` with `{result['config']}` ({', '.join(overrides) or 'no overrides'}), "
                 f"{args.timesteps:,} steps, seed 0, {len(train)} training + {len(val)} validation scenes x "
                 f"{args.eval_starts} starts; load average during the run {result['load_average'][0]:.1f}.", "",
                 "| run | plain `python -m training." + args.algo + "` (s) | `python -m training.sweep`, 1 trial (s) | "
                 "the trial inside the sweep (s) |", "|---:|---:|---:|---:|"]
        for k in range(args.repeats):
            lines.append(f"| {k} | {plain_wall[k]:.1f} | {sweep_wall[k]:.1f} | {trial_wall[k]:.1f} |")
        lines += ["", f"Overhead of the sweep (medians): **{100 * overhead:+.1f} %** (target < 10 %).", ""]
        atomic_write_text(args.out.with_suffix(".md"), "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
