"""Speed of the planners: OMPL callbacks beside the raw kinematics step, and plan times.

Run:  .venv/bin/python benchmarks/bench_planners.py [--scene S.npz] [--starts 6] [--time-limit 10]

1. Callback cost, measured in this run on the chosen scene: the raw kinematics step
   (``needlesim.kinematics.step``) and the swept-step check (``collision.check_step``)
   as baselines, beside the RRT's propagator and validity callbacks; plus the rate OMPL
   actually achieves inside ``solve`` (propagations / solve time of the RRT plans below).
2. Plan times on a cohort-size scene (256^3 at 1 mm) from the same start points for every
   planner asked for: median, mean, 90th percentile, success and timeout rates, beside the
   paper's Table V figures. Policy planners run when ``models/<algo>/model.zip`` exists.
3. Sampling bounds: the RRT with its default box around start and target (``bounds_margin``
   20 mm) beside the RRT bounded by the whole volume, same starts, same seeds.
4. The batched numpy planners (``--sampling``; :mod:`needlesim.planners.sampling`) beside
   OMPL RRT in the same run, same starts: first-solution time of ``fastrrt`` (median,
   ratio to RRT), success within 1 s against the problems RRT solves, the anytime
   ``aorrt``'s best length after 1 s and after 10 s against its first solution (curve
   written as a PNG), and the variable-curvature needle's success and length beside the
   constant one. ``--sampling-only`` skips sections 1-3.

   Command of the committed result (benchmarks/results/planners.md):
   ``python benchmarks/bench_planners.py --sampling-only --starts 12 --time-limit 10
   --markdown benchmarks/results/planners.md --curve docs/images/anytime_aorrt.png``

Start points are drawn from the paper's start region; only those that pass the
reachability test (``planners.base.target_problem``: within 150 mm and outside the turning
torus of the insertion direction) are planned from, and the script says how many of the
draws were reachable. Everything printed is measured in this run; the machine is shared, so
compare figures of one run with each other, not across runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from needlesim.collision import check_step
from needlesim.entry.region import sample_start_points
from needlesim.kinematics import INSERTION_QUATERNION, Pose, step
from needlesim.planners import make_planner
from needlesim.planners.base import resolve_start, target_problem
from needlesim.planners.policy import default_model_path
from needlesim.planners.ompl import OMPLConfig, _NeedleProblem, import_ompl, sampling_bounds
from needlesim.scene import Scene
from needlesim.task import PAPER_TASK

PAPER_TABLE_V = {  # computation time (s): 25%, median, 75%, mean, min  (paper, Table V)
    "rrt": "median 4.471, mean 15.960 (25% 0.582, 75% 24.146)",
    "ddpg": "mean 0.037", "ppo": "mean 0.039", "sac": "mean 0.040",
}


def _per_call(functions: dict[str, Callable[[], Any]], calls: int, rounds: int = 14) -> dict[str, float]:
    """Seconds per call of each function: the best of ``rounds`` interleaved rounds of
    ``calls // rounds`` calls (the minimum is the least disturbed by other processes)."""
    best = {name: math.inf for name in functions}
    per_round = max(calls // rounds, 1)
    for function in functions.values():
        for _ in range(50):
            function()
    for _ in range(rounds):
        for name, function in functions.items():
            began = time.perf_counter()
            for _ in range(per_round):
                function()
            best[name] = min(best[name], (time.perf_counter() - began) / per_round)
    return best


def _reachable_starts(scene: Scene, draws: int, rng: np.random.Generator) -> tuple[list[np.ndarray], int]:
    target = scene.landmarks["target"]
    starts = sample_start_points(scene, draws, rng)
    keep = [s for s in starts if target_problem(scene, resolve_start(s), target, PAPER_TASK.target_radius,
                                                 PAPER_TASK.max_insertion, PAPER_TASK.kappa) is None]
    return keep, len(starts)


def _choose_scene(args: argparse.Namespace) -> tuple[Scene, str, list[np.ndarray], int]:
    rng_seed = args.seed
    if args.scene is not None:
        scene = Scene.load(args.scene)
        starts, drawn = _reachable_starts(scene, args.draws, np.random.default_rng(rng_seed))
        return scene, str(args.scene), starts[: args.starts], drawn
    from needlesim.anatomy.cohort import cohort_scene_paths

    paths = cohort_scene_paths("test", limit=args.max_scenes, progress=False)
    best: tuple[Scene, str, list[np.ndarray], int] | None = None
    for path in paths:
        scene = Scene.load(path)
        starts, drawn = _reachable_starts(scene, args.draws, np.random.default_rng(rng_seed))
        print(f"  {Path(path).name}: {len(starts)}/{drawn} drawn starts can reach the target")
        if best is None or len(starts) > len(best[2]):
            best = (scene, str(path), starts, drawn)
        if len(starts) >= args.starts:
            break
    assert best is not None
    return best[0], best[1], best[2][: args.starts], best[3]


def bench_callbacks(scene: Scene, start: np.ndarray, calls: int) -> dict[str, float]:
    """Seconds per call of the raw step, the swept check and the RRT callbacks."""
    modules = import_ompl()
    config = OMPLConfig(seed=0)
    target = np.asarray(scene.landmarks["target"])
    pose = Pose(start, INSERTION_QUATERNION)
    problem = _NeedleProblem(
        scene, config, pose, target, sampling_bounds(scene, start, target, config.bounds_margin),
        np.random.default_rng(0), modules,
    )
    try:
        state, result = problem.space.allocState(), problem.space.allocState()
        problem.write_pose(state, pose.position.tolist(), pose.quaternion.tolist(), 0.0)
        # Roll the bevel toward the target (in the insertion frame the bevel side of roll psi
        # points along (-sin psi, -cos psi, 0)), so the step stays reachable and the
        # propagator runs its collision check, as it does for most steps of a search.
        lateral = target - start
        roll = math.atan2(-lateral[0], -lateral[1])
        control = problem.controls.allocControl()
        control[0] = roll
        timings = _per_call({
            "kinematics.step (raw)": lambda: step(pose, roll),
            "collision.check_step (raw)": lambda: check_step(scene, pose, roll),
            "Pose(...) construction": lambda: Pose(start, INSERTION_QUATERNION),
            "RRT propagate callback": lambda: problem.propagate(state, control, 1.0, result),
            "RRT validity callback": lambda: problem.is_valid(result),
        }, calls)
        if problem.collision_checks < problem.propagations:
            print(f"  (note: {problem.propagations - problem.collision_checks} of {problem.propagations} "
                  "timed propagations were pruned before the collision check)")
        return timings
    finally:
        problem.release()


def _summary(plans: list[Any]) -> dict[str, Any]:
    times = [p.computation_time for p in plans]
    quantiles = np.quantile(times, [0.25, 0.5, 0.75, 0.9]) if times else [math.nan] * 4
    return {
        "n": len(plans),
        "success": sum(p.reached_target for p in plans),
        "timeouts": sum(p.status == "timeout" for p in plans),
        "median_s": float(quantiles[1]), "mean_s": statistics.fmean(times) if times else math.nan,
        "p25_s": float(quantiles[0]), "p75_s": float(quantiles[2]), "p90_s": float(quantiles[3]),
        "max_s": max(times) if times else math.nan,
        "statuses": {s: sum(p.status == s for p in plans) for s in sorted({p.status for p in plans})},
    }


def stand_in_model(algo: str, scene: Scene, folder: Path, steps: int = 200) -> Path:
    """Train ``algo`` for ``steps`` steps on ``scene`` (SB3 defaults: the paper's network
    sizes, SAC 256x256, DDPG 400x300, PPO 64x64) and save it with its run config: an
    *untrained* stand-in that times the rollout machinery when no trained model exists."""
    import yaml
    from stable_baselines3 import DDPG, PPO, SAC

    from needlesim.env import EnvConfig, NeedleSteeringEnv

    config = EnvConfig()
    env = NeedleSteeringEnv(scenes=[scene], config=config)
    if algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=steps, batch_size=steps, n_epochs=1, seed=0, device="cpu")
    else:
        cls = SAC if algo == "sac" else DDPG
        model = cls("MlpPolicy", env, learning_starts=steps // 2, buffer_size=10 * steps, seed=0, device="cpu")
    model.learn(steps)
    target = folder / algo
    target.mkdir(parents=True, exist_ok=True)
    model.save(target / "model.zip")
    document = {"algo": algo, "env_config": config.to_dict(), "hyperparameters": {"her": False},
                "note": f"untrained stand-in ({steps} steps) written by benchmarks/bench_planners.py"}
    (target / "config.yaml").write_text(yaml.safe_dump(document))
    return target / "model.zip"


def bench_plans(scene: Scene, starts: list[np.ndarray], names: list[str], time_limit: float,
                seed: int, stand_in: Path | None = None,
                models: dict[str, Path] | None = None) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """Plan from every start with every planner; returns per-planner summaries and plans.

    A policy without ``models/<algo>/model.zip`` is skipped, or, with ``stand_in`` (a
    folder), replaced by an untrained stand-in and reported as ``<algo>*``.
    """
    summaries: dict[str, Any] = {}
    all_plans: dict[str, list[Any]] = {}
    for name in names:
        options: dict[str, Any] = {}
        name_shown = name
        if name in (models or {}):
            options = {"model_path": models[name]}
        elif name in ("sac", "ppo", "ddpg") and not default_model_path(name).is_file():
            if stand_in is None:
                summaries[name] = {"skipped": f"{default_model_path(name)} missing (train: python -m training.{name})"}
                continue
            options = {"model_path": stand_in_model(name, scene, stand_in)}
            name_shown = name + "*"
        if name in ("rrt", "est", "kpiece", "fastrrt", "aorrt"):
            options = {"time_limit": time_limit, "seed": seed}
        elif name == "rrt-volume":
            options = {"time_limit": time_limit, "seed": seed, "bounds_margin": 1000.0}
        try:
            planner = make_planner("rrt" if name == "rrt-volume" else name, **options)
        except (ImportError, ValueError, FileNotFoundError) as error:
            summaries[name_shown] = {"skipped": str(error)}
            continue
        plans = []
        for start in starts:
            plans.append(planner.plan(scene, start))
            print(f"    {name_shown:<10} {plans[-1].status:<10} {plans[-1].computation_time:8.3f} s", flush=True)
        all_plans[name_shown] = plans
        summaries[name_shown] = _summary(plans)
    return summaries, all_plans


def _length_at(history: list[list[float]], seconds: float) -> float:
    """Best path length (mm) an anytime plan had found by ``seconds`` (nan before any)."""
    lengths = [row[2] for row in history if row[0] <= seconds]
    return lengths[-1] if lengths else math.nan


def _cost_at(history: list[list[float]], seconds: float) -> float:
    costs = [row[1] for row in history if row[0] <= seconds]
    return costs[-1] if costs else math.nan


def bench_sampling(scene: Scene, starts: list[np.ndarray], time_limit: float, seed: int,
                   anytime_limit: float, repeats: int) -> tuple[list[str], dict[str, Any], list[Any]]:
    """OMPL RRT beside fastrrt/aorrt (constant and variable needle) on the same starts.

    Returns the printed lines, the figures, and the aorrt plans (for the curve)."""
    from needlesim.planners.base import prepare_scene

    rows: list[dict[str, Any]] = []
    began = time.perf_counter()
    prepare_scene(scene, resolve_start(starts[0]))
    fcl_prep = time.perf_counter() - began
    began = time.perf_counter()
    from needlesim.env.clearance import GridClearance

    GridClearance(scene)
    grid_prep = time.perf_counter() - began
    anytime_plans = []
    for index, start in enumerate(starts):
        row: dict[str, Any] = {"problem": index}
        # No path is shorter than the straight distance to the sphere, in whole steps.
        gap = float(np.linalg.norm(np.asarray(scene.landmarks["target"]) - np.asarray(start))) - 5.0
        row["bound_len"] = 5.0 * math.ceil(gap / 5.0 - 1e-9)
        cpu = time.process_time()
        rrt = make_planner("rrt", time_limit=time_limit, seed=seed).plan(scene, start)
        row["rrt_cpu_s"] = time.process_time() - cpu
        row["rrt_ok"], row["rrt_s"] = rrt.reached_target, rrt.computation_time
        firsts, oks, cpus = [], [], []
        for repeat in range(repeats):
            cpu = time.process_time()
            fast = make_planner("fastrrt", time_limit=1.0, seed=seed + repeat).plan(scene, start)
            cpus.append(time.process_time() - cpu)
            firsts.append(fast.computation_time if fast.reached_target else math.inf)
            oks.append(fast.reached_target)
        row["fast_s"] = float(np.median(firsts))
        row["fast_cpu_s"] = float(np.median(cpus))
        row["fast_ok"] = all(oks)
        row["fast_ok_any"] = any(oks)
        variable = make_planner("fastrrt", time_limit=1.0, seed=seed, needle="variable").plan(scene, start)
        row["var_fast_ok"], row["var_fast_s"] = variable.reached_target, variable.computation_time
        row["var_fast_len"] = variable.insertion_depth if variable.reached_target else math.nan
        anytime = make_planner("aorrt", time_limit=anytime_limit, seed=seed).plan(scene, start)
        history = anytime.info.get("history", [])
        anytime_plans.append(anytime)
        row["ao_ok"] = anytime.reached_target
        row["ao_first_len"] = history[0][2] if history else math.nan
        row["ao_first_s"] = history[0][0] if history else math.nan
        row["ao_len_1s"] = _length_at(history, 1.0)
        row["ao_len_end"] = _length_at(history, anytime_limit)
        row["ao_cost_first"] = history[0][1] if history else math.nan
        row["ao_cost_1s"] = _cost_at(history, 1.0)
        row["ao_cost_end"] = _cost_at(history, anytime_limit)
        row["ao_clear_end"] = anytime.info.get("min_clearance_mm", math.nan)
        var_any = make_planner("aorrt", time_limit=1.0, seed=seed, needle="variable").plan(scene, start)
        var_history = var_any.info.get("history", [])
        row["var_ao_ok"] = var_any.reached_target
        row["var_ao_len_1s"] = _length_at(var_history, 1.0)
        rows.append(row)
        print(f"    problem {index:>2}: rrt {'ok' if row['rrt_ok'] else '--'} {row['rrt_s']:8.4f} s | fastrrt "
              f"{'ok' if row['fast_ok'] else '--'} {row['fast_s']:8.4f} s | variable {'ok' if row['var_fast_ok'] else '--'} | "
              f"aorrt first {row['ao_first_len']:.0f} mm, 1 s {row['ao_len_1s']:.0f} mm, {anytime_limit:g} s "
              f"{row['ao_len_end']:.0f} mm (cost {row['ao_cost_first']:.1f} -> {row['ao_cost_1s']:.1f} -> "
              f"{row['ao_cost_end']:.1f})", flush=True)

    n = len(rows)
    rrt_solved = [r for r in rows if r["rrt_ok"]]
    rrt_median = float(np.median([r["rrt_s"] for r in rows]))
    rrt_median_solved = float(np.median([r["rrt_s"] for r in rrt_solved])) if rrt_solved else math.nan
    fast_times = [r["fast_s"] for r in rows]
    fast_median = float(np.median(fast_times))
    fast_solved = [r for r in rows if r["fast_ok"]]
    both = [r for r in rows if r["rrt_ok"] and r["fast_ok"]]
    fast_on_rrt = sum(r["fast_ok"] for r in rrt_solved)
    ao_rows = [r for r in rows if r["ao_ok"]]
    within = [r for r in ao_rows if r["ao_len_1s"] <= 1.03 * r["ao_len_end"]]
    better = [r for r in ao_rows if r["ao_len_1s"] < r["ao_first_len"]]
    cost_better = [r for r in ao_rows if r["ao_cost_1s"] < r["ao_cost_first"]]
    at_bound = [r for r in ao_rows if r["ao_first_len"] <= r["bound_len"] + 1e-9]
    constant_solved = [r for r in rows if r["fast_ok_any"] or r["ao_ok"]]
    variable_misses = [r["problem"] for r in constant_solved if not (r["var_fast_ok"] or r["var_ao_ok"])]
    both_lengths = [r for r in rows if r["ao_ok"] and r["var_ao_ok"]]
    figures = {
        "problems": n, "fcl_preparation_s": fcl_prep, "grid_preparation_s": grid_prep,
        "rrt_solved": len(rrt_solved), "rrt_median_s": rrt_median, "rrt_median_solved_s": rrt_median_solved,
        "fastrrt_solved": len(fast_solved), "fastrrt_median_s": fast_median,
        "speedup_median": rrt_median / fast_median if fast_median > 0 else math.nan,
        "speedup_median_both_solved": (float(np.median([r["rrt_s"] for r in both]))
                                       / float(np.median([r["fast_s"] for r in both]))) if both else math.nan,
        "fastrrt_solved_of_rrt_solved": fast_on_rrt,
        "aorrt_len_1s_within_3pct_of_end": len(within), "aorrt_solved": len(ao_rows),
        "aorrt_len_1s_better_than_first": len(better), "aorrt_cost_1s_better_than_first": len(cost_better),
        "variable_misses": variable_misses,
        "rows": rows,
    }

    def ratio(a: float, b: float) -> str:
        return f"{a / b:.1f}x" if b and math.isfinite(a) and math.isfinite(b) else "n/a"

    lines = [
        f"problems: {n} reachable starts; scene preparation (not timed in plans, as for RRT): FCL BVH "
        f"{fcl_prep:.2f} s, clearance grids {grid_prep:.2f} s",
        f"speed: fastrrt median first-solution {fast_median * 1e3:.1f} ms (median of {repeats} seeds per "
        f"problem) vs OMPL rrt median {rrt_median * 1e3:.1f} ms (solved only: {rrt_median_solved * 1e3:.1f} ms) "
        f"-> {ratio(rrt_median, fast_median)} faster (target: <= 10 ms and >= 7x)",
        f"CPU time of the whole plan() call (problem set-up and the final validation included, both; less "
        f"sensitive to the machine's load than wall time): fastrrt median "
        f"{np.median([r['fast_cpu_s'] for r in rows]) * 1e3:.1f} ms vs rrt "
        f"{np.median([r['rrt_cpu_s'] for r in rows]) * 1e3:.1f} ms -> "
        f"{ratio(float(np.median([r['rrt_cpu_s'] for r in rows])), float(np.median([r['fast_cpu_s'] for r in rows])))}",
        f"success within 1 s: fastrrt solved {fast_on_rrt} of the {len(rrt_solved)} problems rrt solves "
        f"({100.0 * fast_on_rrt / max(len(rrt_solved), 1):.0f} %, target >= 95 %); all problems: fastrrt "
        f"{len(fast_solved)}/{n} (every seed), rrt {len(rrt_solved)}/{n} ({time_limit:g} s limit)",
        f"anytime (aorrt, {anytime_limit:g} s): solved {len(ao_rows)}/{n}; length after 1 s within 3 % of "
        f"after {anytime_limit:g} s on {len(within)}/{len(ao_rows)}; length after 1 s shorter than the first "
        f"solution on {len(better)}/{len(ao_rows)} (cost lower on {len(cost_better)}/{len(ao_rows)}); the first "
        f"solution is already as short as the straight-line bound (whole 5 mm steps to the sphere) on "
        f"{len(at_bound)}/{len(ao_rows)}",
        f"  median length first / 1 s / {anytime_limit:g} s: "
        f"{np.median([r['ao_first_len'] for r in ao_rows]) if ao_rows else math.nan:.1f} / "
        f"{np.median([r['ao_len_1s'] for r in ao_rows]) if ao_rows else math.nan:.1f} / "
        f"{np.median([r['ao_len_end'] for r in ao_rows]) if ao_rows else math.nan:.1f} mm; median cost "
        f"{np.median([r['ao_cost_first'] for r in ao_rows]) if ao_rows else math.nan:.2f} / "
        f"{np.median([r['ao_cost_1s'] for r in ao_rows]) if ao_rows else math.nan:.2f} / "
        f"{np.median([r['ao_cost_end'] for r in ao_rows]) if ao_rows else math.nan:.2f}",
        f"variable needle: fastrrt solved {sum(r['var_fast_ok'] for r in rows)}/{n}, aorrt (1 s) "
        f"{sum(r['var_ao_ok'] for r in rows)}/{n} beside constant fastrrt {len(fast_solved)}/{n}, aorrt "
        f"{len(ao_rows)}/{n}; constant-solved problems the variable needle missed: {variable_misses or 'none'}",
        f"  aorrt length after 1 s on the {len(both_lengths)} problems both solve: constant median "
        f"{np.median([r['ao_len_1s'] for r in both_lengths]) if both_lengths else math.nan:.1f} mm, variable "
        f"{np.median([r['var_ao_len_1s'] for r in both_lengths]) if both_lengths else math.nan:.1f} mm",
    ]
    return lines, figures, anytime_plans


def plot_anytime(plans: list[Any], limit: float, path: Path) -> None:
    """Best length / length at the limit against time (log), one line per problem + median."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from needlesim.atomic import atomic_write_bytes

    grid = np.logspace(-3, math.log10(limit), 200)
    curves = []
    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for plan in plans:
        history = plan.info.get("history", [])
        if not history:
            continue
        final_length, final_cost = history[-1][2], history[-1][1]
        length = np.array([_length_at(history, t) / final_length for t in grid])
        cost = np.array([_cost_at(history, t) / final_cost for t in grid])
        curves.append((length, cost))
        axes[0].step(grid, length, where="post", color="0.75", linewidth=0.8)
        axes[1].step(grid, cost, where="post", color="0.75", linewidth=0.8)
    if curves:
        for axis, values in zip(axes, zip(*curves)):
            with warnings.catch_warnings():  # before any solution every problem is nan
                warnings.simplefilter("ignore", RuntimeWarning)
                median = np.nanmedian(np.array(values), axis=0)
            axis.step(grid, median, where="post", color="C0", linewidth=2, label="median over problems")
    for axis, label in zip(axes, ("path length", "cost (length + clearance penalty)")):
        axis.set_xscale("log")
        axis.axvline(1.0, color="C3", linestyle=":", label="1 s")
        axis.set_xlabel("time since the search started (s)")
        axis.set_ylabel(f"best {label} / at {limit:g} s")
        axis.set_title(f"aorrt: best {label}")
        axis.legend(loc="upper right")
    figure.tight_layout()
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())


# ---------------------------------------------------------------------------- section 5
CPP_RCS_STAR = "C++ RCS* (UNC steerable-needle-planner, measured elsewhere): 0.6-0.7 ms median first solution, 44/50 open problems"


def open_problems(folder: Path) -> list[dict[str, Any]]:
    """The open fixed-start problems of an evaluation folder (``starts.csv`` rows whose
    ``oracle.csv`` verdict is not ``unreachable``), with the planners that solved each in
    its ``plans.csv`` (``solved_by``; ``straight`` re-aims the needle, a different problem)."""
    import pandas as pd

    starts = pd.read_csv(folder / "starts.csv")
    oracle = pd.read_csv(folder / "oracle.csv")
    plans = pd.read_csv(folder / "plans.csv")
    merged = starts.merge(oracle, on=["scene_id", "start_index"])
    merged = merged[merged["oracle_status"] != "unreachable"]
    solved = plans[plans["success"].astype(bool)].groupby(["scene_id", "start_index"])["planner"].apply(sorted)
    rows = []
    for r in merged.itertuples():
        rows.append({"scene_id": r.scene_id, "start_index": int(r.start_index), "scene_path": r.scene_path,
                     "start": np.array([r.x, r.y, r.z]),
                     "solved_by": list(solved.get((r.scene_id, r.start_index), []))})
    return rows


def _first(plan: Any) -> float:
    """Time (s) to a plan's first solution (inf when it found none)."""
    history = plan.info.get("history") or []
    if plan.reached_target and history:
        return float(history[0][0])
    return float(plan.computation_time) if plan.reached_target else math.inf


def bench_open_problems(problems: list[dict[str, Any]], rrt_limit: float, anytime_limit: float,
                        seed: int) -> list[dict[str, Any]]:
    """fastrrt, aorrt, rcs and OMPL rrt on each problem, one after the other (same run)."""
    from needlesim.env.clearance import GridClearance
    from needlesim.kinematics import INSERTION_QUATERNION
    from needlesim.planners.base import prepare_scene
    from needlesim.planners.kernels import load_kernels

    load_kernels()  # compiled or loaded from numba's cache once, before any clock
    planners = {
        # every problem here is open: the oracle (a few 0.1 s per problem) would only add its time
        "rrt": make_planner("rrt", time_limit=rrt_limit, seed=seed, oracle=False),
        "fastrrt": make_planner("fastrrt", seed=seed),
        "aorrt": make_planner("aorrt", time_limit=anytime_limit, seed=seed),
        "rcs": make_planner("rcs", time_limit=anytime_limit, seed=seed),
    }
    rows, scene, scene_path = [], None, None
    for index, problem in enumerate(problems):
        if problem["scene_path"] != scene_path:
            scene_path = problem["scene_path"]
            scene = Scene.load(scene_path)
        pose = Pose(problem["start"], INSERTION_QUATERNION)
        prepare_scene(scene, pose)
        GridClearance(scene)  # per-scene set-up, untimed for every planner
        row: dict[str, Any] = {k: problem[k] for k in ("scene_id", "start_index")}
        row["solved_by"] = " ".join(problem["solved_by"])
        for name, planner in planners.items():
            plan = planner.plan(scene, pose)
            history = plan.info.get("history") or []
            row[f"{name}_status"] = plan.status
            row[f"{name}_ok"] = bool(plan.reached_target)
            row[f"{name}_first_s"] = _first(plan)
            row[f"{name}_s"] = float(plan.computation_time)
            if name in ("aorrt", "rcs"):
                row[f"{name}_cost_first"] = history[0][1] if history else math.nan
                row[f"{name}_cost_1s"] = _cost_at(history, 1.0) if history else math.nan
                row[f"{name}_len_first"] = history[0][2] if history else math.nan
                row[f"{name}_len_1s"] = _length_at(history, 1.0) if history else math.nan
                row[f"{name}_history"] = history
            if name == "rcs":
                row["rcs_reason"] = plan.info.get("reason", "") if not plan.reached_target else ""
                row["rcs_levels"] = " ".join(f"{lv['resolution']}:{lv['outcome']}" for lv in plan.info.get("levels", []))
        rows.append(row)
        print(f"    {index + 1:>2}/{len(problems)} {row['scene_id']} #{row['start_index']}: "
              + " | ".join(f"{n} {row[f'{n}_status']} {row[f'{n}_first_s'] * 1e3:.2f} ms" for n in planners), flush=True)
    return rows


def summarise_open_problems(rows: list[dict[str, Any]], anytime_limit: float) -> list[str]:
    """The section's lines: speed ratios, rcs's answers, anytime shares."""
    def median(values: list[float]) -> float:
        return float(np.median(values)) if values else math.nan

    n = len(rows)
    first = {name: [r[f"{name}_first_s"] for r in rows] for name in ("rrt", "fastrrt", "aorrt", "rcs")}
    solved = {name: sum(r[f"{name}_ok"] for r in rows) for name in first}
    med = {name: median(values) for name, values in first.items()}
    both = [r for r in rows if r["rrt_ok"] and r["fastrrt_ok"]]
    per_problem = [r["rrt_first_s"] / r["fastrrt_first_s"] for r in both]
    quarter = sorted(both, key=lambda r: r["rrt_first_s"])[: max(1, len(both) // 4)]
    easy_3ms = [r for r in both if r["rrt_first_s"] <= 0.003]
    rcs_both = [r for r in rows if r["rrt_ok"] and r["rcs_ok"]]
    claims = [r for r in rows if r["rcs_status"] == "no_plan"]
    fast_timeouts = [r for r in rows if not r["fastrrt_ok"]]
    claim_names = [f"{r['scene_id']} #{r['start_index']}" for r in claims]
    conflicts = [r for r in claims if r["solved_by"].replace("straight", "").strip() or r["rrt_ok"] or r["fastrrt_ok"]
                 or r["aorrt_ok"]]
    lines = [
        f"problems: {n} open fixed-start problems (oracle not 'unreachable'), each planned by every planner "
        "one after the other; per-scene set-up (FCL BVHs, clearance grids, numba kernels from the cache) untimed",
        f"solved: rrt {solved['rrt']}/{n}, fastrrt {solved['fastrrt']}/{n}, aorrt {solved['aorrt']}/{n}, "
        f"rcs {solved['rcs']}/{n}; {CPP_RCS_STAR}",
        f"median time to first solution (unsolved counted as never): fastrrt {med['fastrrt'] * 1e3:.2f} ms, aorrt "
        f"{med['aorrt'] * 1e3:.2f} ms, rcs {med['rcs'] * 1e3:.2f} ms, rrt {med['rrt'] * 1e3:.1f} ms "
        f"(targets: fastrrt <= 1.5 ms, rcs <= 2 ms)",
        f"ratio rrt / fastrrt of the medians: {med['rrt'] / med['fastrrt']:.0f}x; median per-problem ratio on the "
        f"{len(both)} both solve: {median(per_problem):.0f}x (target >= 100x); rrt / rcs of the medians: "
        f"{med['rrt'] / med['rcs']:.0f}x",
        f"no fixed floor: on the quarter of problems rrt solves fastest ({len(quarter)}, rrt median "
        f"{median([r['rrt_first_s'] for r in quarter]) * 1e3:.2f} ms) fastrrt was not slower on "
        f"{sum(r['fastrrt_first_s'] <= r['rrt_first_s'] for r in quarter)}/{len(quarter)} (fastrrt median "
        f"{median([r['fastrrt_first_s'] for r in quarter]) * 1e3:.2f} ms); problems where rrt took <= 3 ms: "
        f"{len(easy_3ms)}, fastrrt not slower on {sum(r['fastrrt_first_s'] <= r['rrt_first_s'] for r in easy_3ms)}",
        f"rcs answers: {solved['rcs']} plans, {len(claims)} 'no plan at resolution r' "
        f"({', '.join(claim_names) or 'none'}), "
        f"{sum(r['rcs_status'] == 'timeout' for r in rows)} time-outs; on the {len(fast_timeouts)} problems fastrrt "
        f"timed out on: rcs {', '.join(r['rcs_status'] for r in fast_timeouts) or '-'}; claims on a problem "
        f"some planner solved (this run or the folder's plans.csv, straight excepted): {len(conflicts)}",
        f"anytime ({anytime_limit:g} s runs, best cost after 1 s below the first solution's): aorrt "
        f"{sum(r['aorrt_cost_1s'] < r['aorrt_cost_first'] - 1e-9 for r in rows if r['aorrt_ok'])}/{solved['aorrt']}, "
        f"rcs {sum(r['rcs_cost_1s'] < r['rcs_cost_first'] - 1e-9 for r in rows if r['rcs_ok'])}/{solved['rcs']}; "
        f"shorter path after 1 s: aorrt "
        f"{sum(r['aorrt_len_1s'] < r['aorrt_len_first'] for r in rows if r['aorrt_ok'])}, rcs "
        f"{sum(r['rcs_len_1s'] < r['rcs_len_first'] for r in rows if r['rcs_ok'])}",
        f"rcs beside rrt on the {len(rcs_both)} both solve: median per-problem ratio "
        f"{median([r['rrt_first_s'] / r['rcs_first_s'] for r in rcs_both]):.0f}x",
    ]
    return lines


def plot_anytime_planners(rows: list[dict[str, Any]], limit: float, path: Path) -> None:
    """Median over problems of best cost / first cost against time, aorrt and rcs."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from needlesim.atomic import atomic_write_bytes

    grid = np.logspace(-4, math.log10(limit), 300)
    figure, axis = plt.subplots(figsize=(6, 4))
    for name, colour in (("aorrt", "C0"), ("rcs", "C1")):
        curves = []
        for r in rows:
            history = r.get(f"{name}_history") or []
            if history:
                curves.append([_cost_at(history, t) / history[0][1] for t in grid])
        if not curves:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            values = np.array(curves)
            axis.step(grid, np.nanmedian(values, axis=0), where="post", color=colour, linewidth=2,
                      label=f"{name}: median of {len(curves)}")
            axis.step(grid, np.nanpercentile(values, 25, axis=0), where="post", color=colour, linewidth=0.8,
                      linestyle="--", label=f"{name}: 25th percentile")
    axis.set_xscale("log")
    axis.axvline(1.0, color="C3", linestyle=":")
    axis.set_xlabel("time since the search started (s)")
    axis.set_ylabel("best cost / first solution's cost")
    axis.set_title("anytime improvement on the open problems")
    axis.legend(loc="lower left", fontsize=8)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    atomic_write_bytes(path, buffer.getvalue())


def _report(lines: list[str], load_before: float, args: argparse.Namespace, argv: list[str] | None,
            plot: Callable[[Path], None]) -> str | None:
    """Append the machine's load to ``lines``, print them, draw the curve (``--curve``) and
    return the command line for the Markdown file (None without ``--markdown``)."""
    lines.append(f"machine load (1-min load average, 2 cores): {load_before:.1f} at the start, "
                 f"{os.getloadavg()[0]:.1f} at the end; absolute times follow the load, compare within a run")
    print()
    for line in lines:
        print("  " + line)
    if args.curve is not None:
        plot(args.curve)
        print(f"  wrote {args.curve}")
    if args.markdown is None:
        return None
    return "python benchmarks/bench_planners.py " + " ".join(sys.argv[1:] if argv is None else argv)


def _section_open_problems(args: argparse.Namespace, argv: list[str] | None) -> int:
    import pandas as pd

    from needlesim.plan import atomic_write_text

    problems = open_problems(args.open_problems)
    if args.limit_problems:
        problems = problems[: args.limit_problems]
    print(f"5. fastrrt, aorrt, rcs and OMPL rrt on the {len(problems)} open problems of {args.open_problems} "
          f"(rrt limit {args.time_limit:g} s, aorrt/rcs {args.anytime_limit:g} s, fastrrt 1 s)")
    load_before = os.getloadavg()[0]
    began = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = bench_open_problems(problems, args.time_limit, args.anytime_limit, args.seed)
    lines = summarise_open_problems(rows, args.anytime_limit)
    command = _report(lines, load_before, args, argv, lambda path: plot_anytime_planners(rows, args.anytime_limit, path))
    if command is not None:
        columns = ["scene_id", "start_index", "solved_by", "rrt_status", "rrt_first_s", "fastrrt_status",
                   "fastrrt_first_s", "aorrt_status", "aorrt_first_s", "aorrt_cost_first", "aorrt_cost_1s",
                   "rcs_status", "rcs_first_s", "rcs_cost_first", "rcs_cost_1s", "rcs_levels", "rcs_reason"]
        frame = pd.DataFrame([{c: r.get(c) for c in columns} for r in rows])
        csv_path = args.markdown.with_name(args.markdown.stem + "_open.csv")
        atomic_write_text(csv_path, frame.to_csv(index=False))
        table = ["| problem | rrt ms | fastrrt ms | aorrt ms | rcs ms | aorrt cost first -> 1 s | "
                 "rcs cost first -> 1 s | rcs levels |", "|---|---:|---:|---:|---:|---:|---:|---|"]
        for r in rows:
            def ms(name: str) -> str:
                value = r[f"{name}_first_s"]
                return f"{value * 1e3:.2f}" if math.isfinite(value) else r[f"{name}_status"]
            table.append(f"| {r['scene_id']} #{r['start_index']} | {ms('rrt')} | {ms('fastrrt')} | {ms('aorrt')} | "
                         f"{ms('rcs')} | {r['aorrt_cost_first']:.2f} -> {r['aorrt_cost_1s']:.2f} | "
                         f"{r['rcs_cost_first']:.2f} -> {r['rcs_cost_1s']:.2f} | {r['rcs_levels']} |")
        text = "\n".join([
            "# fastrrt, aorrt, rcs and OMPL RRT on the open problems (benchmarks/bench_planners.py, section 5)", "",
            f"Command: `{command}` (started {began}; per-problem figures in `{csv_path.name}`)", "",
            *[f"- {line}" for line in lines], "",
            "Times are each planner's time to its first solution (`computation_time` for rrt and fastrrt, "
            "`history[0]` for the anytime aorrt and rcs).", "",
            *table, "",
        ])
        atomic_write_text(args.markdown, text)
        print(f"  wrote {args.markdown} and {csv_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", type=Path, help="scene .npz (default: a cohort test scene)")
    parser.add_argument("--starts", type=int, default=6, help="start points to plan from (default 6)")
    parser.add_argument("--draws", type=int, default=40, help="start points drawn to find reachable ones")
    parser.add_argument("--max-scenes", type=int, default=5, help="cohort test scenes to look through")
    parser.add_argument("--time-limit", type=float, default=10.0, help="OMPL time limit per plan, s")
    parser.add_argument("--planners", default="straight,rrt,rrt-volume,est,kpiece,sac,ppo,ddpg",
                        help="comma-separated planners; rrt-volume = RRT bounded by the whole volume")
    parser.add_argument("--calls", type=int, default=7000, help="calls per callback timing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="also write the results as JSON")
    parser.add_argument("--model", action="append", default=[], metavar="ALGO=PATH",
                        help="use this model.zip (with its run's config.yaml) for ALGO instead of "
                        "models/<algo>/model.zip; repeatable")
    parser.add_argument("--sampling", action="store_true",
                        help="also run section 4: fastrrt/aorrt beside OMPL RRT (targets of issue 14)")
    parser.add_argument("--sampling-only", action="store_true", help="run section 4 only")
    parser.add_argument("--anytime-limit", type=float, default=10.0, help="aorrt time limit in section 4, s")
    parser.add_argument("--repeats", type=int, default=3, help="fastrrt seeds per problem in section 4")
    parser.add_argument("--markdown", type=Path, help="write section 4's lines and table here (Markdown)")
    parser.add_argument("--curve", type=Path, help="write section 4's anytime curve here (PNG)")
    parser.add_argument("--open-problems", type=Path, metavar="DIR",
                        help="run section 5 only: fastrrt, aorrt, rcs and OMPL rrt on the open problems of an "
                        "evaluation folder (e.g. results/full)")
    parser.add_argument("--limit-problems", type=int, default=0, help="section 5: first N problems only")
    parser.add_argument("--no-stand-in", action="store_true",
                        help="skip policies without models/<algo>/model.zip instead of timing an "
                        "untrained stand-in (reported as <algo>*)")
    args = parser.parse_args(argv)
    models = {}
    for item in args.model:
        algo, sep, path = item.partition("=")
        if not sep or algo not in ("sac", "ppo", "ddpg"):
            parser.error(f"--model must be sac=PATH, ppo=PATH or ddpg=PATH, got {item!r}")
        models[algo] = Path(path)

    if args.open_problems is not None:
        return _section_open_problems(args, argv)
    print("choosing the scene and reachable start points ...")
    scene, scene_name, starts, drawn = _choose_scene(args)
    if not starts:
        print(f"no reachable start among {drawn} draws on {scene_name}: nothing to plan", file=sys.stderr)
        return 1
    print(f"scene {scene_name}: {scene}; planning from {len(starts)} reachable starts")
    if args.sampling_only:
        return _section_sampling(args, scene, scene_name, starts, drawn, argv)

    print("\n1. callback cost (same run, same scene)")
    callbacks = bench_callbacks(scene, starts[0], args.calls)
    for label, seconds in callbacks.items():
        print(f"  {label:<28} {seconds * 1e6:9.1f} us/call  {1.0 / seconds:10.0f} calls/s")

    print(f"\n2. plan times, time limit {args.time_limit:g} s (computation_time of each plan)")
    names = [n.strip() for n in args.planners.split(",") if n.strip()]
    with tempfile.TemporaryDirectory(prefix="bench-planners-") as folder:
        stand_in = None if args.no_stand_in else Path(folder)
        summaries, plans = bench_plans(scene, starts, names, args.time_limit, args.seed, stand_in, models)
    rrt_plans = plans.get("rrt", [])
    if rrt_plans:
        rate = sum(p.info["propagations"] for p in rrt_plans) / sum(p.info["solve_time"] for p in rrt_plans)
        print(f"  propagations/s inside OMPL solve (RRT plans): {rate:,.0f}")
        summaries["rrt"]["propagations_per_s_in_solve"] = rate
    print(f"\n  {'planner':<11}{'n':>3}{'ok':>4}{'t/o':>5}{'median s':>10}{'mean s':>9}{'p90 s':>9}{'max s':>9}  paper")
    shown = [n for n in summaries]
    for name in shown:
        row = summaries[name]
        if "skipped" in row:
            print(f"  {name:<11} skipped: {row['skipped']}")
            continue
        print(f"  {name:<11}{row['n']:>3}{row['success']:>4}{row['timeouts']:>5}{row['median_s']:>10.3f}"
              f"{row['mean_s']:>9.3f}{row['p90_s']:>9.3f}{row['max_s']:>9.3f}  {PAPER_TABLE_V.get(name.rstrip('*'), '')}")
    if any(name.endswith("*") for name in shown):
        print("  * untrained stand-in (a few hundred SB3 steps, the paper's network sizes): it times the "
              "rollout, its success says nothing of a trained policy")
    if args.out is not None:
        from needlesim.plan import atomic_write_text

        document = {"scene": scene_name, "starts": [s.tolist() for s in starts], "drawn": drawn,
                    "callbacks_s_per_call": callbacks, "planners": summaries, "time_limit": args.time_limit}
        atomic_write_text(args.out, json.dumps(document, indent=1, default=float))
        print(f"\nwrote {args.out}")
    if args.sampling:
        return _section_sampling(args, scene, scene_name, starts, drawn, argv)
    return 0


def _section_sampling(args: argparse.Namespace, scene: Scene, scene_name: str, starts: list[np.ndarray],
                      drawn: int, argv: list[str] | None) -> int:
    from needlesim.plan import atomic_write_text

    print(f"\n4. batched sampling planners beside OMPL RRT (rrt limit {args.time_limit:g} s, fastrrt 1 s, "
          f"aorrt {args.anytime_limit:g} s)")
    load_before = os.getloadavg()[0]
    lines, figures, anytime = bench_sampling(scene, starts, args.time_limit, args.seed, args.anytime_limit,
                                             args.repeats)
    command = _report(lines, load_before, args, argv, lambda path: plot_anytime(anytime, args.anytime_limit, path))
    if command is not None:
        table = ["| problem | rrt | rrt s | fastrrt | fastrrt s | variable | bound mm | aorrt first mm | 1 s mm | "
                 "end mm | cost first | cost 1 s | cost end | variable aorrt 1 s mm |",
                 "|---:|---|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in figures["rows"]:
            table.append(
                f"| {r['problem']} | {'ok' if r['rrt_ok'] else 'fail'} | {r['rrt_s']:.4f} | "
                f"{'ok' if r['fast_ok'] else 'fail'} | {r['fast_s']:.4f} | {'ok' if r['var_fast_ok'] else 'fail'} | "
                f"{r['bound_len']:.0f} | {r['ao_first_len']:.0f} | {r['ao_len_1s']:.0f} | {r['ao_len_end']:.0f} | {r['ao_cost_first']:.2f} | "
                f"{r['ao_cost_1s']:.2f} | {r['ao_cost_end']:.2f} | {r['var_ao_len_1s']:.0f} |")
        text = "\n".join([
            "# Batched sampling planners beside OMPL RRT (benchmarks/bench_planners.py, section 4)", "",
            f"Command: `{command}`", "",
            f"Scene {Path(scene_name).name}, {len(starts)} reachable starts of {drawn} drawn (seed {args.seed}); "
            f"measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on a shared 2-core machine "
            "(compare figures of this run with each other only).", "",
            *[f"- {line}" for line in lines], "",
            *table, "",
        ])
        atomic_write_text(args.markdown, text)
        print(f"  wrote {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
