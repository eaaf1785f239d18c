"""One problem executed open-loop, with replanning and closed-loop under the same noise (issue 25).

Picks, from a ``needlesim evaluate --protocol noisy`` folder, an execution where the open-loop
replay of the fastrrt plan failed and the policy succeeded with the same noise seed, re-runs
the three (deterministic: same seed, same actions), and draws the true paths over the
obstacles in two projections (coronal x-z and sagittal y-z; maximum projections of the
ventricle and vessel voxels of the slab around the paths), with the exact plan dashed.

    .venv/bin/python scripts/noisy_figure.py results/noisy --policy ppo --out results/noisy/open_vs_closed.png
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder")
    parser.add_argument("--policy", default="ppo")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    import torch

    from needlesim.env import EnvConfig
    from needlesim.evaluation.executions import (
        PolicyActor, Replanner, execute_open_loop, execute_policy, execute_replan, execution_env)
    from needlesim.evaluation.noisy_protocol import NoisyConfig
    from needlesim.labels import VENTRICLE, VESSEL
    from needlesim.models import load_model, policy_dir, policy_env_spec
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    torch.set_num_threads(1)
    folder = Path(args.folder)
    rows = pd.read_csv(folder / "noisy.csv")
    key = ["scene_id", "start_index", "execution"]
    open_loop = rows[(rows["mode"] == "open-loop") & ~rows["success"].astype(bool)][key + ["noise_seed"]]
    closed = rows[(rows["planner"] == args.policy) & rows["success"].astype(bool)][key]
    both = open_loop.merge(closed, on=key)
    if not len(both):
        raise SystemExit(f"no execution where open-loop failed and {args.policy} succeeded in {folder}")
    pick = both.iloc[0]
    screening = pd.read_csv(folder / "open_screening" / "starts.csv")
    start_row = screening[(screening["scene_id"] == pick.scene_id) & (screening["start_index"] == pick.start_index)].iloc[0]
    scene = Scene.load(start_row.scene_path)
    start = np.array([start_row.x, start_row.y, start_row.z])
    seed = int(pick.noise_seed)
    protocol = NoisyConfig()
    plan = make_planner("fastrrt", seed=protocol.seed, time_limit=protocol.plan_time_limit).plan(scene, start)
    config = EnvConfig(action_mode="increment", execution_noise="default")
    env = execution_env(scene, config)
    counter = iter(range(10**9))

    def search(pose, left):
        return make_planner("fastrrt", seed=protocol.seed + next(counter), max_insertion=left,
                            time_limit=protocol.replan_time_limit, validate=False).plan(scene, pose)

    runs = {"open-loop replay": execute_open_loop(env, start, plan, seed)}
    runs["fastrrt replanning"] = execute_replan(env, start, plan, seed, Replanner(
        scene, plan.target, protocol.keep_fraction * plan.target_radius, search, config.kappa, config.step_length))
    model_dir = policy_dir(args.policy)
    spec = policy_env_spec(model_dir)
    actor = PolicyActor(load_model(model_dir / "model.zip", algo=spec["algo"], device="cpu"))
    runs[f"{args.policy} closed-loop"] = execute_policy(
        execution_env(scene, dataclasses.replace(spec["config"], execution_noise="default")), start, actor, seed,
        args.policy)
    colours = {"open-loop replay": "tab:red", "fastrrt replanning": "tab:blue", f"{args.policy} closed-loop": "tab:green"}
    nominal = plan.dense_points(8)
    points = np.concatenate([nominal] + [r.path for r in runs.values()])
    low, high = points.min(axis=0) - 15.0, points.max(axis=0) + 15.0
    labels = scene.labels
    obstacle = np.isin(labels, (VENTRICLE, VESSEL))
    ijk = np.argwhere(obstacle)
    world = scene.voxel_to_world(ijk)
    inside = np.all((world >= low) & (world <= high), axis=1)
    world, kinds = world[inside], labels[tuple(ijk[inside].T)]
    figure, axes = plt.subplots(1, 2, figsize=(10, 5.4))
    target = plan.target
    for axis, (a, b, name) in zip(axes, ((0, 2, "coronal (x-z)"), (1, 2, "sagittal (y-z)"))):
        for kind, colour in ((VENTRICLE, "#9ecae1"), (VESSEL, "#fcbba1")):
            chosen = world[kinds == kind]
            axis.scatter(chosen[:, a], chosen[:, b], s=2, c=colour, marker="s", linewidths=0)
        axis.add_patch(plt.Circle((target[a], target[b]), plan.target_radius, fill=False, color="black"))
        axis.plot(nominal[:, a], nominal[:, b], "k--", lw=1, label="fastrrt plan (exact model)")
        for label, run in runs.items():
            verdict = "reached" if run.success else run.termination
            axis.plot(run.path[:, a], run.path[:, b], color=colours[label], lw=1.8,
                      label=f"{label}: {verdict}, {run.target_error_mm:.1f} mm")
        axis.set_title(name)
        axis.set_aspect("equal")
        axis.set_xlim(low[a], high[a])
        axis.set_ylim(low[b], high[b])
        axis.set_xlabel("mm")
    axes[0].legend(loc="lower left", fontsize=7)
    figure.suptitle(f"{pick.scene_id}, start {pick.start_index}: the same default noise (seed {seed}); "
                    "ventricles blue, vessels red, target circle", fontsize=9)
    figure.tight_layout()
    out = Path(args.out)
    figure.savefig(out.with_suffix(".tmp.png"), dpi=130)
    out.with_suffix(".tmp.png").replace(out)
    print(f"wrote {out}: " + ", ".join(f"{k} {'ok' if r.success else r.termination}" for k, r in runs.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
