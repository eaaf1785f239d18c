"""SB3 training speed (steps/s) of SAC, PPO and DDPG on the needle env, beside the env's raw step rate.

Usage::

    python benchmarks/bench_training.py                    # first cohort train scene, 'goal' observations
    python benchmarks/bench_training.py --scenes a.npz --observation paper --steps 2000 --json out.json

Every algorithm uses its paper config (needlesim/training/configs/<algo>.yaml) with the given --n-envs; the
measured window starts after SB3's warm-up (learning_starts) so it times steady-state training.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from needlesim.training.config import ALGORITHMS, load_config  # noqa: E402
from needlesim.training.core import build_model  # noqa: E402
from needlesim.training.envs import make_vec_env, resolve_scene_paths  # noqa: E402


def raw_env_rate(config, scenes, steps: int, seed: int) -> float:
    """Random-action steps/s of the (vectorised, Monitor-wrapped) env alone."""
    env = make_vec_env(config, scenes, seed)
    env.reset()
    n_envs = env.num_envs
    actions = np.stack([env.action_space.sample() for _ in range(n_envs)])
    t0 = time.perf_counter()
    for _ in range(steps // n_envs):
        env.step(actions)
    rate = (steps // n_envs) * n_envs / (time.perf_counter() - t0)
    env.close()
    return rate


def sb3_rate(algo: str, observation: str, n_envs: int, scenes, steps: int, seed: int) -> float:
    """Steps/s of ``model.learn`` after the warm-up."""
    overrides = [f"observation={observation}", f"n_envs={n_envs}", f"n_timesteps={steps}"]
    config = load_config(algo, overrides=overrides)
    env = make_vec_env(config, scenes, seed)
    model = build_model(config, env, seed, "cpu")
    warm = int(config.hyperparams.get("learning_starts", 100)) + 200 if algo != "ppo" else 2048 * n_envs
    model.learn(warm)
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=None, help="scene files (default: first cohort train scene)")
    p.add_argument("--observation", default="goal", help="env observation mode")
    p.add_argument("--n-envs", type=int, default=4, help="envs per DummyVecEnv")
    p.add_argument("--steps", type=int, default=1500, help="measured steps per off-policy algorithm")
    p.add_argument("--ppo-steps", type=int, default=16384, help="measured steps for PPO")
    p.add_argument("--algos", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.ppo_steps <= 0 or args.n_envs <= 0:
        p.error("--steps, --ppo-steps and --n-envs must be positive")
    torch.set_num_threads(args.threads)
    scenes = resolve_scene_paths(args.scenes, "train", None if args.scenes else 1,
                                 "--scenes" if args.scenes else "cohort train split")
    config = load_config("sac", overrides=[f"observation={args.observation}", f"n_envs={args.n_envs}"])
    results = {"observation": args.observation, "n_envs": args.n_envs, "threads": args.threads,
               "cpus": os.cpu_count(), "scenes": [str(s) for s in scenes]}
    results["env_random_steps_per_s"] = raw_env_rate(config, scenes, 4000, 0)
    print(f"env alone (random actions, {args.n_envs} envs): {results['env_random_steps_per_s']:.0f} steps/s")
    for algo in args.algos:
        steps = args.ppo_steps if algo == "ppo" else args.steps
        rate = sb3_rate(algo, args.observation, args.n_envs, scenes, steps, 0)
        results[f"{algo}_steps_per_s"] = rate
        print(f"{algo.upper():5s} learn(): {rate:.0f} steps/s")
    if args.json:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(results, indent=2) + "\n")
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
