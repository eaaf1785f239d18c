"""Write tests/data/noise_free_reference.json: trajectories and a plan on fixed seeds, made
with the code from before execution noise and the tissue model existed (issue 25), so that
tests/test_noise.py can check that the defaults reproduce them bit for bit.

    PYTHONPATH=<checkout before issue 25> python scripts/make_noise_free_reference.py OUT.json
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np


def reference() -> dict:
    """The recorded values (plain floats; JSON keeps float64 exactly)."""
    import gymnasium as gym

    import needlesim  # noqa: F401 - registers the env
    from needlesim.env.config import EnvConfig
    from needlesim.env.vector import VectorNeedleEnv
    from needlesim.planners import make_planner
    from needlesim.synthetic import toy_scene

    env = gym.make("needlesim/NeedleSteering-v0", observation="goal").unwrapped
    observation, _ = env.reset(seed=0)
    observations, rewards = [observation.tolist()], []
    for t in range(30):
        observation, reward, terminated, _, _ = env.step(np.array([0.4 * math.sin(0.7 * t)]))
        observations.append(observation.tolist())
        rewards.append(reward)
        if terminated:
            break
    single = {"poses": env.trajectory_plan().poses.tolist(), "observations": observations, "rewards": rewards}
    vector = VectorNeedleEnv(None, EnvConfig(observation="goal", action_mode="increment"), num_envs=4)
    observation, _ = vector.reset(seed=3)
    batches = [observation.tolist()]
    for t in range(12):
        observation, reward, _, _, _ = vector.step(np.full((4, 1), 0.3 * math.cos(t)))
        batches.append(observation.tolist())
    scene = toy_scene()
    plan = make_planner("fastrrt", seed=5).plan(scene, np.array([40.0, 36.0, 58.0]))
    return {"single_env": single, "vector_env": batches, "fastrrt": {"poses": plan.poses.tolist(),
                                                                      "rolls": plan.rolls.tolist()}}


if __name__ == "__main__":
    with open(sys.argv[1], "w", encoding="utf-8") as handle:
        json.dump(reference(), handle)
