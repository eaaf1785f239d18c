"""Cost of one replanning step of the ``replan`` mode (issue 25) beside baselines from the same run.

The problems are the open protocol's (the cohort's first ``--scenes`` test scenes,
``--starts-per-scene`` open starts each, as ``needlesim evaluate --protocol noisy`` takes
them); each is planned once with fastrrt and executed ``--executions`` times under the
default noise, replanning from the tracked tip after every step
(:class:`needlesim.evaluation.executions.Replanner`: keep the rest of the plan while it still
ends within half the target radius, else a fastrrt search without re-validation). Timed per
replanning step: the whole controller call. Baselines measured in the same run, interleaved
with the executions: fastrrt's search from the start (``plan.computation_time``, the scene
already prepared), one step of the closed-loop PPO policy
(:class:`~needlesim.evaluation.executions.PolicyActor`), and numpy's ``rotation_matrix`` of one
quaternion, which docs/measurements.md measured at 33 us on this machine when quiet: the
ratio of the measured call to 33 us is the load factor by which the quiet-machine cost of a
replanning step (small numpy calls, like the baseline) is estimated.

    .venv/bin/python benchmarks/bench_replanning.py                 # 3 scenes x 2 starts x 5 executions
    .venv/bin/python benchmarks/bench_replanning.py --scenes 5 --executions 10

Target (issue 25): a replanning step costs at most 10 ms on a quiet machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

QUIET_ROTATION_S = 33e-6  # docs/measurements.md: numpy rotation_matrix of one quaternion, this machine, quiet


def _rotation_baseline(calls: int = 200) -> float:
    """Mean seconds of one ``rotation_matrix`` call on one quaternion (the load baseline)."""
    from needlesim.kinematics import rotation_matrix

    q = np.array([0.1, 0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    began = time.perf_counter()
    for _ in range(calls):
        rotation_matrix(q)
    return (time.perf_counter() - began) / calls


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--starts-per-scene", type=int, default=2)
    parser.add_argument("--executions", type=int, default=5)
    parser.add_argument("--seed", type=int, default=2023)
    args = parser.parse_args(argv)

    import torch

    from needlesim.env import EnvConfig
    from needlesim.evaluation.executions import PolicyActor, Replanner, execute_policy, execute_replan, execution_env
    from needlesim.evaluation.noisy_protocol import noise_seed
    from needlesim.evaluation.open_protocol import open_problems
    from needlesim.models import load_model, policy_dir, policy_env_spec
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    torch.set_num_threads(1)
    problems = open_problems("test", seed=args.seed, per_scene=args.starts_per_scene, limit=args.scenes)
    folder = policy_dir("ppo")
    spec = policy_env_spec(folder)
    actor = PolicyActor(load_model(folder / "model.zip", algo=spec["algo"], device="cpu"))
    policy_config = dataclasses.replace(spec["config"], execution_noise="default")
    config = EnvConfig(action_mode="increment", execution_noise="default")
    steps_kept, steps_searched, full_plans, actor_steps, rotations = [], [], [], [], []
    scene, scene_path = None, None
    for problem in problems:
        if problem.scene_path != scene_path:
            scene, scene_path = Scene.load(problem.scene_path), problem.scene_path
        start = np.asarray(problem.start)
        plan = make_planner("fastrrt", seed=args.seed).plan(scene, start)
        full_plans.append(plan.computation_time)
        if not plan.reached_target:
            continue
        env = execution_env(scene, config)
        counter = iter(range(10**9))

        def search(pose, left):
            return make_planner("fastrrt", seed=args.seed + next(counter), max_insertion=left, time_limit=0.5,
                                validate=False).plan(scene, pose)

        replanner = Replanner(scene, plan.target, 0.5 * plan.target_radius, search, config.kappa, config.step_length)

        def timed(pose, left, rolls):
            searches = replanner.searches
            began = time.perf_counter()
            result = replanner(pose, left, rolls)
            (steps_searched if replanner.searches > searches else steps_kept).append(time.perf_counter() - began)
            return result

        policy_env = execution_env(scene, policy_config)
        for i in range(args.executions):
            seed = noise_seed(args.seed, problem, i)
            rotations.append(_rotation_baseline())
            execute_replan(env, start, plan, seed, timed)
            run = execute_policy(policy_env, start, actor, seed, "ppo")
            actor_steps.append(run.compute_per_step_s)
    every = np.array(steps_kept + steps_searched)
    actor_step = float(np.median(actor_steps))
    load = float(np.median(rotations)) / QUIET_ROTATION_S
    print(f"problems: {len(problems)}, replanning steps: {every.size} ({len(steps_searched)} searched, "
          f"{len(steps_kept)} kept the plan)")
    print(f"replanning step: mean {1e3 * every.mean():.2f} ms, median {1e3 * np.median(every):.2f} ms, "
          f"p90 {1e3 * np.quantile(every, 0.9):.2f} ms; searched steps mean {1e3 * np.mean(steps_searched):.2f} ms, "
          f"kept steps mean {1e3 * np.mean(steps_kept):.2f} ms")
    print(f"baseline fastrrt search from the start: median {1e3 * np.median(full_plans):.1f} ms "
          f"-> a replanning step costs {every.mean() / np.median(full_plans):.3f} of it")
    print(f"baseline PPO closed-loop step: median {1e3 * actor_step:.3f} ms -> replanning / policy "
          f"{every.mean() / actor_step:.1f}x")
    print(f"load factor (rotation_matrix {1e6 * np.median(rotations):.1f} us / quiet {1e6 * QUIET_ROTATION_S:.0f} us): "
          f"{load:.1f}; replanning step on a quiet machine ~ {1e3 * every.mean() / load:.2f} ms mean, "
          f"{1e3 * np.median(every) / load:.2f} ms median (target <= 10 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
