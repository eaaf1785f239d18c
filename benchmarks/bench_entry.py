"""Entry search and the solvability oracle, measured beside today's numbers.

Three sections (each printed with its baseline measured or read in the same run):

1. **Oracle accuracy** over the whole fixed-start protocol (68 test scenes x 10 starts,
   seed 2023): the oracle's verdict on every problem (cell 1 and cell 2 voxels, timed)
   beside today's closed-form reachable test, cross-checked against every plan of the
   fixed-start runs given with ``--fixed`` (``plans.csv`` folders; e.g. RRT with the oracle
   switched off, and the straight needle). A problem the oracle calls ``unreachable`` must
   not be solved by any steered planner. The straight needle re-aims (another needle), so
   it is checked against the oracle of its own model.
2. **Entry-search success** from the ``--entry`` folders written by
   ``needlesim evaluate --protocol entry`` (success over the scenes the oracle leaves open),
   beside the fixed-start success of the same planners (``--fixed`` folders).
3. **Policy entry-search speed**: a policy's plans of 64 candidate entries per scene through
   ``plan_candidates`` (the batched ``plan_many`` when the planner has one, else the
   looping fallback), beside 64 x one ``plan`` call, on ``--policy-scenes`` test scenes.

Command (the one that made results/entry/bench_entry.md)::

    python benchmarks/bench_entry.py --fixed /tmp/entry_bench/fixed results/full \\
        --entry results/entry --policy sac --policy-scenes 3 --markdown results/entry/bench_entry.md
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pandas as pd

from needlesim.anatomy.cohort import cohort_scene_paths
from needlesim.evaluation.problems import load_or_draw_starts, problems_from_starts
from needlesim.scene import Scene

STEERED = ("rrt", "est", "kpiece", "sac", "ppo", "ddpg")


def _flag(values: pd.Series) -> pd.Series:
    return values.map(lambda v: str(v).strip().lower() in ("true", "1", "1.0"))


def oracle_section(fixed: list[Path], cells: list[int]) -> pd.DataFrame:
    """Oracle verdicts of every problem (one column per cell size) and the cross-check."""
    from needlesim.entry.search import direction_quaternion
    from needlesim.kinematics import Pose
    from needlesim.reachability import solvability

    paths = [str(p) for p in cohort_scene_paths("test")]
    starts = load_or_draw_starts(Path("/tmp/bench_entry_starts.csv"), paths, 10, 2023)
    problems = problems_from_starts(starts)
    rows = []
    scene, loaded = None, None
    for problem in problems:
        if loaded != problem.scene_path:
            scene, loaded = Scene.load(problem.scene_path), problem.scene_path
        target = scene.landmarks["target"]
        start = np.asarray(problem.start)
        row = {"scene_id": problem.scene_id, "start_index": problem.start_index}
        for cell in cells:
            began = time.perf_counter()
            verdict = solvability(scene, start, target, cell_voxels=cell)
            row[f"status_c{cell}"] = verdict.status
            row[f"test_c{cell}"] = verdict.test
            row[f"time_c{cell}"] = time.perf_counter() - began
        # The fixed-start straight needle re-aims at the target centre from any start: judge
        # that pose with a straight needle (kappa 0); the grid test covers the ellipsoid.
        aimed = Pose(start, direction_quaternion(target - start))
        row["straight_status"] = solvability(scene, aimed, target, kappa=0.0, cell_voxels=2).status
        rows.append(row)
    verdicts = pd.DataFrame(rows)
    plans = []
    for folder in fixed:
        frame = pd.read_csv(folder / "plans.csv", dtype={"scene_id": str, "planner": str})
        frame["source"] = str(folder)
        plans.append(frame[["source", "planner", "scene_id", "start_index", "success", "reachable", "status",
                            "computation_time_s"]])
    plans_frame = pd.concat(plans, ignore_index=True)
    merged = plans_frame.merge(verdicts, on=["scene_id", "start_index"], how="left")
    merged["success"] = _flag(merged["success"])
    merged["reachable"] = _flag(merged["reachable"])

    per_problem = merged.groupby(["scene_id", "start_index"])["reachable"].any()
    reachable_keys = set(per_problem[per_problem].index)
    print("## 1. Oracle accuracy (fixed-start protocol: 68 test scenes x 10 starts, seed 2023)\n")
    print(f"problems: {len(verdicts)}; today's closed-form test (turning torus + 150 mm; the `reachable` column) "
          f"leaves {len(reachable_keys)} open and rules out {len(verdicts) - len(reachable_keys)}\n")
    print("| oracle cell | unreachable | by test | unknown | connected | of today's reachable: proved unsolvable "
          "| mean time per problem (s) | mean on the reachable (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for cell in cells:
        status, test = verdicts[f"status_c{cell}"], verdicts[f"test_c{cell}"]
        keys = list(zip(verdicts["scene_id"], verdicts["start_index"]))
        on_reachable = verdicts[[k in reachable_keys for k in keys]]
        proved = int((on_reachable[f"status_c{cell}"] == "unreachable").sum())
        by_test = ", ".join(f"{t} {n}" for t, n in test[status == "unreachable"].value_counts().items())
        print(f"| {cell} voxel(s) | {int((status == 'unreachable').sum())} | {by_test} | "
              f"{int((status == 'unknown').sum())} | {int((status == 'connected').sum())} | {proved} of "
              f"{len(on_reachable)} | {verdicts[f'time_c{cell}'].mean():.4f} | "
              f"{on_reachable[f'time_c{cell}'].mean():.4f} |")
    rrt = merged[merged["planner"] == "rrt"]
    print(f"\nbaseline in the same rows: RRT's mean computation time per problem "
          f"{pd.to_numeric(rrt['computation_time_s']).mean():.4f} s over {len(rrt)} plan rows\n")
    print("Cross-check: plans that succeeded on a problem the oracle proves unsolvable (must be 0 for "
          "steered planners):\n")
    print("| source | planner | plans | successes | successes on oracle-unreachable (" +
          " / ".join(f"cell {c}" for c in cells) + ") | successes on today's unreachable |")
    print("|---|---|---|---|---|---|")
    for (source, name), sub in merged.groupby(["source", "planner"], sort=False):
        if name == "straight":
            bad = [int((sub["success"] & (sub["straight_status"] == "unreachable")).sum())]
            label = "(own model: re-aimed rigid needle, kappa 0) "
        else:
            bad = [int((sub["success"] & (sub[f"status_c{c}"] == "unreachable")).sum()) for c in cells]
            label = ""
        print(f"| {source} | {name} | {len(sub)} | {int(sub['success'].sum())} | {label}{' / '.join(map(str, bad))} "
              f"| {int((sub['success'] & ~sub['reachable']).sum())} |")
    steered = merged[merged["planner"].isin(STEERED)]
    violations = int(sum((steered["success"] & (steered[f"status_c{c}"] == "unreachable")).sum() for c in cells))
    print(f"\nsteered-planner successes on oracle-unreachable problems: {violations} "
          f"({'sound on every plan checked' if violations == 0 else 'ORACLE UNSOUND: investigate'})\n")
    return verdicts


def entry_section(entry: list[Path], fixed: list[Path]) -> None:
    """Entry-protocol success per planner beside its fixed-start success."""
    from needlesim.evaluation.entry_protocol import entry_success, read_entry_rows

    frames = [read_entry_rows(folder / "entry.csv") for folder in entry if (folder / "entry.csv").exists()]
    if not frames:
        print("## 2. Entry search: no entry.csv given\n")
        return
    frame = pd.concat(frames, ignore_index=True)
    table = entry_success(frame)
    fixed_rates: dict[str, str] = {}
    for folder in fixed:
        path = folder / "success.csv"
        if path.exists():
            success = pd.read_csv(path)
            for r in success.itertuples(index=False):
                fixed_rates.setdefault(str(r.planner), f"{r.rate:.3f} of all 680, {r.reachable_rate:.3f} of the "
                                                       f"{r.reachable_n} reachable ({folder})")
    print("## 2. Entry-search success per scene (test split), beside the fixed-start success\n")
    print("| planner | scenes | open scenes | successes | success on open scenes (Wilson 95 %) | search median / "
          "mean / max (s) | fixed-start success today |")
    print("|---|---|---|---|---|---|---|")
    for name, r in table.iterrows():
        print(f"| {name} | {r.scenes} | {r.open_scenes} | {r.successes} | {r.open_rate:.3f} [{r.ci_low:.3f}, "
              f"{r.ci_high:.3f}] | {r.search_median_s:.2f} / {r.search_mean_s:.2f} / {r.search_max_s:.2f} | "
              f"{fixed_rates.get(name, '-')} |")
    best = table["open_rate"].idxmax()
    print(f"\nbest planner with entry search: {best}, {table.loc[best, 'open_rate']:.3f} of open scenes "
          f"(target >= 0.95: {'met' if table.loc[best, 'open_rate'] >= 0.95 else 'NOT met'})\n")


def policy_section(name: str, scenes: int, candidates: int) -> None:
    """Time a policy's plans of ``candidates`` entries per scene: batch vs one at a time."""
    from needlesim.entry.region import StartRegion
    from needlesim.entry.search import candidate_poses
    from needlesim.planners import make_planner
    from needlesim.planners.base import plan_candidates

    planner = make_planner(name, oracle=False)
    batched = callable(getattr(planner, "plan_many", None))
    print(f"## 3. Policy entry-search speed ({name}, {candidates} candidates per scene, "
          f"{'plan_many' if batched else 'looping fallback: the planner has no plan_many'})\n")
    print("| scene | plan_candidates (ms per scene) | 64 x plan, baseline (ms) | solved | target <= 50 ms |")
    print("|---|---|---|---|---|")
    for path in [str(p) for p in cohort_scene_paths("test")][:scenes]:
        scene = Scene.load(path)
        target = scene.landmarks["target"]
        poses = candidate_poses(scene, StartRegion.from_scene(scene), target, 0.0, candidates)
        planner.plan(scene, poses[0], target)  # warm-up: environment, grids, torch (untimed, as in evaluation)
        began = time.perf_counter()
        plans = plan_candidates(planner, scene, poses, target)
        batch_ms = 1e3 * (time.perf_counter() - began)
        began = time.perf_counter()
        for pose in poses:
            planner.plan(scene, pose, target)
        loop_ms = 1e3 * (time.perf_counter() - began)
        solved = sum(p.reached_target for p in plans)
        print(f"| {Path(path).stem} | {batch_ms:.1f} | {loop_ms:.1f} | {solved} of {len(poses)} | "
              f"{'met' if batch_ms <= 50 else 'not met'} |")
    print("\n(plan_candidates here plans all candidates, the oracle's pruning switched off for the policy: "
          "PolicyConfig(oracle=True) prunes first in a real search)\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fixed", nargs="*", type=Path, default=[], help="fixed-start results folders (plans.csv)")
    parser.add_argument("--entry", nargs="*", type=Path, default=[], help="entry-protocol results folders (entry.csv)")
    parser.add_argument("--cells", nargs="+", type=int, default=[1, 2], help="oracle cell sizes to measure")
    parser.add_argument("--policy", default="sac", help="policy planner timed in section 3 ('' to skip)")
    parser.add_argument("--policy-scenes", type=int, default=3, help="scenes for section 3")
    parser.add_argument("--candidates", type=int, default=64, help="candidates per scene in section 3")
    parser.add_argument("--skip-oracle", action="store_true", help="skip section 1")
    parser.add_argument("--markdown", type=Path, default=None, help="also write the output to this file")
    args = parser.parse_args(argv)
    buffer = io.StringIO()

    class Tee(io.TextIOBase):
        def write(self, text: str) -> int:
            sys.__stdout__.write(text)
            buffer.write(text)
            return len(text)

    with redirect_stdout(Tee()):
        print("# bench_entry: entry search and the solvability oracle\n")
        print(f"command: `python benchmarks/bench_entry.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n")
        if not args.skip_oracle:
            oracle_section(args.fixed, args.cells)
        entry_section(args.entry, args.fixed)
        if args.policy:
            policy_section(args.policy, args.policy_scenes, args.candidates)
    if args.markdown is not None:
        from needlesim.atomic import atomic_write_text

        atomic_write_text(args.markdown, buffer.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
