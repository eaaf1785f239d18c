"""Which obstacle information does a policy need to imitate the planner? (issue 23)

    python benchmarks/demo_ablation.py RUN/demonstrations.npz --out benchmarks/results/demo_ablation

Takes the demonstrations of a training run (``<run>/demonstrations.npz``: fastrrt's solutions on
the TRAIN split, replayed through the env), replays them once per observation variant below
(:func:`needlesim.training.demonstrations.reobserve`: the same actions, the variant's
observations), clones a fresh SAC actor on each (the paper's 256x256 networks, the same steps,
batch and seed for every variant) and evaluates the deterministic actor on the held-out starts
of ``python -m training.sac`` (the first 10 test scenes x 10 starts, seed 20240, drawn once and
shared by every variant). Writes ``<out>.csv`` and ``<out>.md``.

Behaviour cloning only (no RL fine-tuning), so that each row costs about a minute and every row
sees exactly the same demonstrations: it measures what the observation lets the actor *imitate*.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from needlesim.atomic import atomic_write_text
from needlesim.env import EnvConfig, NeedleSteeringEnv
from needlesim.training import envs
from needlesim.training.config import load_config
from needlesim.training.core import build_model
from needlesim.training.demonstrations import Demonstrations, behaviour_clone, reobserve
from needlesim.training.heldout import evaluate, model_policy, sample_eval_starts, summarize

GOAL = ("position", "orientation", "goal_tip", "goal_distance")
VARIANTS: dict[str, dict] = {
    "paper pose (7)": {"observation": "paper"},
    "goal (11)": {"observation": "goal"},
    "goal + tip clearance (12)": {"observation": [*GOAL, "clearance"]},
    "goal + 8 rolls x 1 step (19)": {"observation": [*GOAL, "probes"], "probe_distances": [5.0]},
    "goal + 8 rolls x 3 steps (35)": {"observation": [*GOAL, "probes"], "probe_distances": [5.0, 10.0, 15.0]},
    "goal + 16 rolls x 3 steps (59)": {"observation": [*GOAL, "probes"], "probe_angles": 16,
                                       "probe_distances": [5.0, 10.0, 15.0]},
    "clearance: goal + tip + 8 x (5, 10, 20) mm (36)": {"observation": "clearance"},
    "sensing (40)": {"observation": "sensing"},
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("demonstrations", type=Path, help="a training run's demonstrations.npz")
    p.add_argument("--out", type=Path, required=True, help="output prefix (.csv and .md are added)")
    p.add_argument("--bc-steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--learning-rate", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variants", nargs="+", default=None, help="a subset of the variant names")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    demos = Demonstrations.load(args.demonstrations)
    base = load_config("sac")
    train_paths = envs.resolve_scene_paths(None, "train", None, "--split train")
    test_paths = envs.resolve_scene_paths(None, "test", 10, "test split")
    base_env = envs.env_config(base).to_dict()
    starts = None
    rows = []
    for name in args.variants or list(VARIANTS):
        t0 = time.perf_counter()
        config = EnvConfig.from_dict({**base_env, **VARIANTS[name]})
        observed = reobserve(demos, NeedleSteeringEnv([str(q) for q in train_paths], config))
        one = NeedleSteeringEnv([str(train_paths[0])], config)  # the variant's spaces for the networks
        model = build_model(base, DummyVecEnv([lambda: one]), args.seed, "cpu")
        losses = behaviour_clone(model, observed, args.bc_steps, args.batch_size, args.learning_rate, args.seed)
        test_env = NeedleSteeringEnv([str(q) for q in test_paths], config)
        if starts is None:
            starts = sample_eval_starts(test_env, 10)
        results, _ = evaluate(test_env, model_policy(model), starts)
        s = summarize(results)
        rows.append({"observation": name, "size": int(observed.observations.shape[1]),
                     "demonstrations": len(observed.scenes), "transitions": len(observed),
                     "bc_loss_last": round(float(np.mean(losses[-100:])), 4),
                     "heldout_success": s["success_rate"], "heldout_collision": s["collision_rate"],
                     "mean_min_clearance_mm": round(s["mean_min_clearance_mm"], 2),
                     "seconds": round(time.perf_counter() - t0, 1)})
        print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out.with_suffix(".csv"), table.to_csv(index=False))
    md = table.assign(heldout_success=[f"{v:.0%}" for v in table.heldout_success],
                      heldout_collision=[f"{v:.0%}" for v in table.heldout_collision]).to_markdown(index=False)
    atomic_write_text(args.out.with_suffix(".md"),
        f"Behaviour cloning of SAC's actor on {demos.info.get('planner')} demonstrations "
        f"({len(demos.scenes)} solved train-split problems), {args.bc_steps} steps of batch {args.batch_size}, "
        f"seed {args.seed}; held-out: 10 test scenes x 10 starts (100 episodes).\n\n"
        f"Command: python benchmarks/demo_ablation.py {' '.join(sys.argv[1:])}\n\n{md}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
