"""Policy planning speed: the fast batched rollout (PolicyPlanner.plan_problems / plan_many)
beside the environment rollout (PolicyPlanner.plan: env.step + model.predict), same run.

Problems are the fixed-start protocol's: the cohort's test scenes x ``--starts-per-scene``
starts drawn as ``needlesim evaluate`` draws them (``needlesim.evaluation.problems.draw_starts``
with the protocol seed), 680 for the default cohort. Scene set-up (grids, FCL trees, model
load) is untimed, as for every planner; the timed batched call includes the rollout AND the
exact re-validation of every plan.

    .venv/bin/python benchmarks/bench_policy.py                       # models/sac, 68 x 10 problems
    .venv/bin/python benchmarks/bench_policy.py --algo ppo --scene-limit 10 --baseline-problems 10
    .venv/bin/python benchmarks/bench_policy.py --samples 32   # + the sampled planner (<algo>-sampled)

Targets (issue 18): median planning time per trajectory <= 2 ms; all 680 problems in one
batched call <= 1 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def fixed_start_problems(split: str, starts_per_scene: int, seed: int, limit: int | None = None) -> list[tuple]:
    """The fixed-start protocol's problems on a cohort split, as ``plan_problems`` takes them:
    one ``(scene, [start (3,) mm, ...], None)`` per scene, the starts drawn as ``needlesim
    evaluate`` draws them (``draw_starts``, the same seed)."""
    from tqdm.auto import tqdm

    from needlesim.anatomy.cohort import cohort_scene_paths
    from needlesim.evaluation.problems import draw_starts
    from needlesim.scene import Scene

    paths = [str(p) for p in cohort_scene_paths(split, limit=limit)]
    scenes = {p: Scene.load(p) for p in tqdm(paths, desc=f"loading {split} scenes", unit="scene")}
    starts = draw_starts(paths, starts_per_scene, seed, load=lambda p: scenes[p])
    return [(scenes[path], [np.array(r[["x", "y", "z"]], dtype=float) for _, r in group.iterrows()], None)
            for path, group in starts.groupby("scene_path", sort=False)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="sac", choices=("sac", "ppo", "ddpg"))
    parser.add_argument("--model", type=Path, default=None, help="model.zip (default models/<algo>/model.zip)")
    parser.add_argument("--scene-limit", type=int, default=None, help="use the first N test scenes")
    parser.add_argument("--starts-per-scene", type=int, default=10)
    parser.add_argument("--seed", type=int, default=None, help="start seed (default: needlesim evaluate's)")
    parser.add_argument("--baseline-problems", type=int, default=20, help="problems planned one by one with plan()")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats of the batched call")
    parser.add_argument("--samples", type=int, default=0,
                        help="also time the sampled planner with this many rollouts per problem (0: skip)")
    args = parser.parse_args(argv)
    if args.starts_per_scene < 1 or args.baseline_problems < 0 or args.repeats < 1 or args.samples < 0:
        parser.error("--starts-per-scene and --repeats must be >= 1, --baseline-problems and --samples >= 0")

    import torch
    from tqdm.auto import tqdm

    from needlesim.cli.evaluate import DEFAULT_SEED
    from needlesim.planners import make_planner

    torch.set_num_threads(1)
    seed = DEFAULT_SEED if args.seed is None else args.seed
    problems = fixed_start_problems("test", args.starts_per_scene, seed, limit=args.scene_limit)
    total = sum(len(s) for _, s, _ in problems)
    options = {"model_path": args.model} if args.model else {}
    planner = make_planner(args.algo, **options)
    print(f"{args.algo}: {planner.model_path}, observation {planner.env_config.observation!r}; "
          f"{len(problems)} scenes x {args.starts_per_scene} starts = {total} problems (seed {seed})")
    t0 = time.perf_counter()
    for scene, scene_starts, _ in tqdm(problems, desc="set-up (grids, FCL, model)", unit="scene"):
        planner.plan_many(scene, scene_starts[:1])
    planner.plan_problems(problems)  # builds the all-scenes grid bank (copies the grids once)
    print(f"set-up (untimed): {time.perf_counter() - t0:.1f} s")

    walls, rollouts, plans = [], [], []
    for _ in range(args.repeats):
        began = time.perf_counter()
        plans = [p for group in planner.plan_problems(problems) for p in group]
        walls.append(time.perf_counter() - began)
        rolled = [p for p in plans if "batch_rollout_s" in p.info]
        rollouts.append(rolled[0].info["batch_rollout_s"] if rolled else 0.0)
    reached = sum(p.reached_target for p in plans)
    rolled_n = sum("batch_rollout_s" in p.info for p in plans)
    best = int(np.argmin(walls))
    print(f"\nbatched, all {total} problems in ONE call: {walls[best]:.3f} s (best of {args.repeats}; "
          f"median {np.median(walls):.3f} s) = {1000 * walls[best] / total:.2f} ms per trajectory; "
          f"rollout {rollouts[best]:.3f} s, validation + bookkeeping {walls[best] - rollouts[best]:.3f} s; "
          f"{rolled_n} rolled out ({total - rolled_n} no_plan at once); reached {reached}/{total}")
    print(f"  target <= 1 s for all problems: {'met' if walls[best] <= 1.0 else 'NOT met'} on this run")

    per_scene = []
    for scene, scene_starts, _ in problems:
        began = time.perf_counter()
        scene_plans = planner.plan_many(scene, scene_starts)
        if any("batch_rollout_s" in p.info for p in scene_plans):  # scenes with something to roll out
            per_scene.append((time.perf_counter() - began) / len(scene_starts))
    median = float(np.median(per_scene)) if per_scene else float("nan")
    rolled = [(p, i) for i, p in enumerate(plans) if "batch_rollout_s" in p.info]
    share = rollouts[best] / max(len(rolled), 1)
    print(f"per rolled-out trajectory in the batched call: rollout {1000 * share:.2f} ms, "
          f"validation + bookkeeping {1000 * (walls[best] - rollouts[best]) / max(len(rolled), 1):.2f} ms")
    print(f"batched per scene (plan_many of one scene's {args.starts_per_scene} starts, scenes with a start "
          f"to roll out): median {1000 * median:.2f} ms per trajectory (validation included); "
          f"target <= 2 ms: {'met' if median <= 0.002 else 'NOT met'} on this run")

    if args.samples > 1:
        sampled = make_planner(f"{args.algo}-sampled", samples=args.samples, **options)
        sampled.plan_problems(problems)  # its own untimed set-up (grids, bank, model)
        began = time.perf_counter()
        sampled_plans = [p for group in sampled.plan_problems(problems) for p in group]
        wall = time.perf_counter() - began
        rolled_sampled = [p for p in sampled_plans if "batch_rollout_s" in p.info]
        times = [p.computation_time for p in rolled_sampled]
        print(f"\n{args.algo}-sampled ({args.samples} rollouts per problem), all {total} problems in ONE call: "
              f"{wall:.3f} s (deterministic: {walls[best]:.3f} s in this run, {wall / walls[best]:.1f}x); "
              f"median computation_time per rolled-out problem {1000 * float(np.median(times)) if times else float('nan'):.2f} ms; "
              f"reached {sum(p.reached_target for p in sampled_plans)}/{total} (deterministic {reached})")

    if args.baseline_problems:
        flat = [(scene, start) for scene, scene_starts, _ in problems for start in scene_starts]
        chosen = rolled[: args.baseline_problems]
        walls_single, rollout_single, agree = [], [], 0
        for fast, index in chosen:
            scene, start = flat[index]
            began = time.perf_counter()
            single = planner.plan(scene, start)
            walls_single.append(time.perf_counter() - began)
            rollout_single.append(single.computation_time)
            agree += single.status == fast.status
        if chosen:
            print(f"baseline PolicyPlanner.plan (env.step + model.predict per step, one start per call) on "
                  f"{len(chosen)} of the rolled-out problems: median rollout {1000 * float(np.median(rollout_single)):.2f} ms, "
                  f"with validation {1000 * float(np.median(walls_single)):.2f} ms per trajectory; batched rollout "
                  f"is {float(np.median(rollout_single)) / share:.1f}x faster per trajectory; same status on "
                  f"{agree}/{len(chosen)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
