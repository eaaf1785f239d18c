"""Choose the sampled policy planner's temperature on the TRAIN split (never the test scenes).

The ``<algo>-sampled`` planners roll every problem out ``--samples`` times with the policy's
action distribution widened by ``temperature`` (PolicyConfig). This script draws the
fixed-start protocol's start points on the cohort's train scenes (``--starts-per-scene`` per
scene, the protocol's draw and seed), lets the planner's solvability oracle screen them, and
reports for each temperature how many of the open problems are solved and the mean
clearance beyond the first 3 mm of the solved ones, beside the deterministic planner
(``samples=1``) in the same run:

    .venv/bin/python benchmarks/tune_policy_sampling.py --algo sac --temperatures 1 2 4 8
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="sac", choices=("sac", "ppo", "ddpg"))
    parser.add_argument("--model", type=Path, default=None, help="model.zip (default: the shipped one)")
    parser.add_argument("--config", type=Path, default=None, help="the run's config.yaml (default: beside the model)")
    parser.add_argument("--starts-per-scene", type=int, default=50)
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--temperatures", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0])
    parser.add_argument("--seed", type=int, default=None, help="start seed (default: needlesim evaluate's)")
    args = parser.parse_args(argv)
    if args.starts_per_scene < 1 or args.samples < 2 or any(not t > 0 for t in args.temperatures):
        parser.error("--starts-per-scene >= 1, --samples >= 2 and every temperature > 0 are required")

    import torch
    from bench_policy import fixed_start_problems

    from needlesim.cli.evaluate import DEFAULT_SEED
    from needlesim.evaluation.metrics import MetricsConfig, beyond_entry_clearance
    from needlesim.planners import make_planner

    torch.set_num_threads(1)
    seed = DEFAULT_SEED if args.seed is None else args.seed
    problems = fixed_start_problems("train", args.starts_per_scene, seed)
    options = {k: v for k, v in (("model_path", args.model), ("config_path", args.config)) if v is not None}
    metrics = MetricsConfig()

    def measure(name: str, **fields) -> tuple[int, int, float, float]:
        planner = make_planner(name, **options, **fields)
        planner.plan_problems(problems)  # untimed set-up: grids, FCL trees, oracle verdicts
        began = time.perf_counter()
        plans = [(scene, p) for (scene, _, _), group in zip(problems, planner.plan_problems(problems)) for p in group]
        wall = time.perf_counter() - began
        rolled = [(scene, p) for scene, p in plans if p.status != "no_plan"]
        solved = [(scene, p) for scene, p in rolled if p.reached_target]
        clearance = [beyond_entry_clearance(scene, p, p.dense_points(metrics.points_per_step), metrics) for scene, p in solved]
        return len(solved), len(rolled), float(np.nanmean(clearance)) if clearance else float("nan"), wall

    print(f"{args.algo} on the train split: {len(problems)} scenes x {args.starts_per_scene} starts (seed {seed}); "
          f"model {options.get('model_path', 'shipped')}")
    print("\n| planner | samples | temperature | solved / open | rate | mean clearance beyond 3 mm (solved) | batched call |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    solved, rolled, clearance, wall = measure(args.algo)
    print(f"| {args.algo} | 1 | - | {solved} / {rolled} | {solved / max(rolled, 1):.3f} | {clearance:.2f} mm | {wall:.2f} s |", flush=True)
    for temperature in args.temperatures:
        solved, rolled, clearance, wall = measure(f"{args.algo}-sampled", samples=args.samples, temperature=temperature)
        print(f"| {args.algo}-sampled | {args.samples} | {temperature:g} | {solved} / {rolled} | "
              f"{solved / max(rolled, 1):.3f} | {clearance:.2f} mm | {wall:.2f} s |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
