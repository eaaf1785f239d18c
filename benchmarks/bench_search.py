"""Policy-guided search (``<algo>-search``) beside fastrrt on the open problems of a committed run.

Problems: the fixed-start problems of a committed results folder (``starts.csv``) that its
oracle (``oracle.csv``) leaves open (not proven unreachable) -- 50 in ``results/full``. Each
planner plans every problem one call at a time, as ``needlesim evaluate`` does (scene set-up
untimed; the first plan of each scene is a warm-up that is not counted), then the learned
planners once more in ONE batched call over all of them (``plan_problems``). Reported per
planner: problems solved (exact validator), median ``computation_time`` and median
``info["first_solution_time"]`` where there is one, mean minimum obstacle clearance of the
solved plans beyond the first 3 mm of insertion (``needlesim.evaluation.metrics``), all
beside fastrrt measured in the same run (ratios).

    .venv/bin/python benchmarks/bench_search.py                          # sac-search vs fastrrt, results/full
    .venv/bin/python benchmarks/bench_search.py --planners sac-search ppo-search ddpg-search fastrrt
    .venv/bin/python benchmarks/bench_search.py --limit 10 --option sac-search.samples=8
    .venv/bin/python benchmarks/bench_search.py --planners sac-search sac-sampled sac fastrrt --all-starts
    .venv/bin/python benchmarks/bench_search.py --planners sac sac-sampled sac-search --check-numpy

``--all-starts`` also plans every fixed-start problem of the run (680 in ``results/full``; the
oracle screens most out) in one ``plan_problems`` call per learned planner and prints its wall
time (set-up and screening included) and its timed part (the sum of ``computation_time``).

Targets (issue 23): solved >= the best sampling planner's and >= 96 %; median time to first
solution <= fastrrt's and <= 2 ms; clearance beyond 3 mm >= fastrrt's; the 680 problems in one
batched call in <= 1 s.
"""

from __future__ import annotations

import argparse
import ast
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def open_problems(results: Path, limit: int | None) -> list[tuple[str, int, np.ndarray]]:
    """(scene path, start index, start (3,) mm) of the run's problems its oracle leaves open."""
    import pandas as pd

    starts = pd.read_csv(results / "starts.csv")
    oracle = pd.read_csv(results / "oracle.csv")
    frame = starts.merge(oracle, on=["scene_id", "start_index"])
    frame = frame[frame["oracle_status"] != "unreachable"]
    rows = [(str(r.scene_path), int(r.start_index), np.array([r.x, r.y, r.z], dtype=float)) for r in frame.itertuples()]
    return rows[:limit] if limit else rows


def all_problems(results: Path) -> list[tuple[str, int, np.ndarray]]:
    """(scene path, start index, start (3,) mm) of every fixed-start problem of the run (680 in results/full)."""
    import pandas as pd

    starts = pd.read_csv(results / "starts.csv")
    return [(str(r.scene_path), int(r.start_index), np.array([r.x, r.y, r.z], dtype=float)) for r in starts.itertuples()]


def batched_all(planner, scenes: dict, problems: list[tuple[str, int, np.ndarray]]) -> tuple[float, float, int, int]:
    """One ``plan_problems`` call over every problem: (wall s of the whole call, its timed s
    -- the sum of the plans' ``computation_time``, screening and set-up excluded --, solved,
    screened out as ``no_plan``)."""
    grouped = [(scenes[path], [start], None) for path, _, start in problems]
    began = time.perf_counter()
    plans = [p[0] for p in planner.plan_problems(grouped)]
    wall = time.perf_counter() - began
    return (wall, float(sum(p.computation_time for p in plans)), sum(p.reached_target for p in plans),
            sum(p.status == "no_plan" for p in plans))


def compare_with_numpy(name: str, options: dict, scenes: dict, problems: list, plans: list) -> str:
    """Plan ``problems`` again with the compiled rollout disabled (the numpy ``NeedleBatch`` path,
    or the environment for a one-start ``plan``); the same statuses and the largest pose difference."""
    import needlesim.planners.rollout_kernels as kernels
    from needlesim.planners import make_planner

    loader = kernels.load_rollout_kernel
    kernels.load_rollout_kernel = lambda: None  # every rollout_path() then says numpy / environment
    try:
        planner = make_planner(name, **options)
        slow = [planner.plan(scenes[path], start) for path, _, start in problems]
    finally:
        kernels.load_rollout_kernel = loader
    same = sum(a.status == b.status for a, b in zip(plans, slow))
    gap = max(float(np.abs(a.poses - b.poses).max()) if a.poses.shape == b.poses.shape else float("inf")
              for a, b in zip(plans, slow))
    return (f"{name}: compiled against {slow[0].info.get('rollout_path')}: the same status on {same}/{len(plans)}, "
            f"largest pose difference {gap:.2g} mm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, default=Path("results/full"))
    parser.add_argument("--planners", nargs="+", default=["sac-search", "fastrrt"])
    parser.add_argument("--limit", type=int, default=None, help="the first N open problems")
    parser.add_argument("--seed", type=int, default=2023)
    parser.add_argument("--option", action="append", default=[], help="NAME.KEY=VALUE planner option")
    parser.add_argument("--check-numpy", action="store_true",
                        help="re-plan the open problems with the compiled rollout disabled and compare the plans")
    parser.add_argument("--all-starts", action="store_true",
                        help="also plan every fixed-start problem of the run (starts.csv) in one batched call per learned planner")
    args = parser.parse_args(argv)

    from needlesim.evaluation.metrics import MetricsConfig, beyond_entry_clearance, structure_clearances
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    problems = open_problems(args.results, args.limit)
    everything = all_problems(args.results) if args.all_starts else []
    scenes = {path: Scene.load(path) for path in sorted({p[0] for p in problems + everything})}
    options: dict[str, dict] = {name: {"seed": args.seed} for name in args.planners}
    for text in args.option:
        name, _, rest = text.partition(".")
        key, _, raw = rest.partition("=")
        try:
            options[name][key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            options[name][key] = raw
    metrics = MetricsConfig()
    print(f"{len(problems)} open problems of {args.results} on {len({p[0] for p in problems})} scenes")
    table = {}
    for name in args.planners:
        planner = make_planner(name, **options[name])
        warm = set()
        solved, times, firsts, clear = 0, [], [], []
        single_plans = []
        for path, _, start in problems:
            scene = scenes[path]
            if path not in warm:  # per-scene set-up (grids, FCL trees, model), untimed
                planner.plan(scene, start)
                warm.add(path)
            plan = planner.plan(scene, start)
            single_plans.append(plan)
            times.append(plan.computation_time)
            if plan.reached_target:
                solved += 1
                first = plan.info.get("first_solution_time")
                firsts.append(plan.computation_time if first is None else first)
                points = plan.dense_points(metrics.points_per_step)
                clear.append(beyond_entry_clearance(scene, plan, points, metrics, structure_clearances(scene, points)))
        batch_s = None
        if hasattr(planner, "plan_problems"):
            grouped = [(scenes[path], [start], None) for path, _, start in problems]
            began = time.perf_counter()
            plans = planner.plan_problems(grouped)
            batch_s = time.perf_counter() - began
            batch_solved = sum(p[0].reached_target for p in plans)
        if args.check_numpy and hasattr(planner, "plan_problems"):
            print(compare_with_numpy(name, options[name], scenes, problems, single_plans), flush=True)
        if everything and hasattr(planner, "plan_problems"):
            wall, timed, all_solved, screened = batched_all(planner, scenes, everything)
            print(f"{name}: all {len(everything)} fixed-start problems in one batched call: {wall:.3f} s wall "
                  f"(set-up and oracle screening included), {timed:.3f} s timed, {all_solved} solved, "
                  f"{screened} screened out", flush=True)
        table[name] = (solved, statistics.median(times), statistics.median(firsts) if firsts else float("nan"),
                       float(np.nanmean(clear)) if clear else float("nan"),
                       None if batch_s is None else (batch_s, batch_solved))
        print(f"{name}: {solved}/{len(problems)} solved, median time {table[name][1] * 1e3:.2f} ms, first solution "
              f"{table[name][2] * 1e3:.2f} ms, clearance beyond 3 mm {table[name][3]:.2f} mm"
              + ("" if batch_s is None else f", one batched call {batch_s:.3f} s ({batch_solved} solved)"), flush=True)
    base = table.get("fastrrt")
    if base:
        print("\n| planner | solved | median time (ms) | x fastrrt | first solution (ms) | x fastrrt | clearance > 3 mm (mm) | batched call (s) |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for name, (solved, median, first, clearance, batch) in table.items():
            print(f"| {name} | {solved} / {len(problems)} | {median * 1e3:.2f} | {median / base[1]:.2f} | {first * 1e3:.2f} | "
                  f"{first / base[2]:.2f} | {clearance:.2f} | {'-' if batch is None else f'{batch[0]:.3f}'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
