"""Deterministic policies on the fixed-start protocol's open problems (issue 23's deterministic-SAC target).

    .venv/bin/python benchmarks/open_problems.py --split test sac=needlesim/data/models/sac/model.zip \\
        sac=/work/runs/X/model.zip ddpg=needlesim/data/models/ddpg/model.zip

Draws the protocol's problems as ``needlesim evaluate`` does (the split's scenes x
``--starts-per-scene`` starts, seed 2023: on the test split exactly ``results/full``'s 680), lets
each planner's solvability oracle screen them (the screened-out ones are ``no_plan``; the rest are
the open problems, 50 on ``results/full``) and counts the problems each deterministic policy solves
with a valid plan. Several models share one set-up (grids, FCL trees, oracle verdicts). Use
``--split train`` to compare candidates (model selection never looks at the test split).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", metavar="ALGO=MODEL_ZIP", help="e.g. sac=runs/x/model.zip")
    parser.add_argument("--split", default="test", choices=("train", "test"))
    parser.add_argument("--starts-per-scene", type=int, default=10)
    parser.add_argument("--seed", type=int, default=None, help="start seed (default: needlesim evaluate's)")
    args = parser.parse_args(argv)
    pairs = []
    for text in args.models:
        algo, _, path = text.partition("=")
        if algo not in ("sac", "ppo", "ddpg") or not Path(path).is_file():
            parser.error(f"{text!r}: expected ALGO=MODEL_ZIP with ALGO sac, ppo or ddpg and an existing file")
        pairs.append((algo, Path(path)))

    import torch
    from bench_policy import fixed_start_problems

    from needlesim.cli.evaluate import DEFAULT_SEED
    from needlesim.planners import make_planner

    torch.set_num_threads(1)
    seed = DEFAULT_SEED if args.seed is None else args.seed
    problems = fixed_start_problems(args.split, args.starts_per_scene, seed)
    print(f"{args.split} split: {len(problems)} scenes x {args.starts_per_scene} starts (seed {seed})\n")
    print("| model | solved / open | rate | batched call |")
    print("|---|---:|---:|---:|")
    for algo, path in pairs:
        planner = make_planner(algo, model_path=path)
        began = time.perf_counter()
        plans = [p for group in planner.plan_problems(problems) for p in group]
        wall = time.perf_counter() - began
        rolled = [p for p in plans if p.status != "no_plan"]
        solved = sum(p.reached_target for p in rolled)
        print(f"| {algo} {path} | {solved} / {len(rolled)} | {solved / max(len(rolled), 1):.1%} | {wall:.1f} s |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
