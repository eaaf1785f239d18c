"""End-of-run held-out evaluation: trained policy vs a random policy on the same test starts.

Each episode is pinned with ``reset(options={"scene": i, "start": xyz})`` on start points drawn
by ``needlesim.entry.region.sample_start_points`` with a fixed evaluation seed, so every algorithm, every
run and the random baseline are scored on exactly the same trajectories' starts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from needlesim import jsonio
from needlesim.atomic import atomic_write_text

Policy = Callable[[Any], np.ndarray]
EVAL_SEED = 20240  # start points of the held-out evaluation; independent of the training seed


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one evaluation episode."""

    scene: int
    start: tuple[float, float, float]
    success: bool
    termination: str | None
    steps: int
    reward: float
    path_length_mm: float
    min_clearance_mm: float
    planning_time_s: float


def sample_eval_starts(env: gym.Env, per_scene: int, seed: int = EVAL_SEED) -> list[tuple[int, np.ndarray]]:
    """``per_scene`` start points in each of ``env``'s scenes, as ``(scene index, xyz)``.

    Points come from the env's own start region (its ``EnvConfig`` start settings, paper
    III-B4, and its ``start_filter``); the same seed gives the same starts.
    """
    if per_scene <= 0:
        raise ValueError(f"--eval-starts must be a positive integer, got {per_scene}")
    base = env.unwrapped
    rng = np.random.default_rng(seed)
    starts = []
    for i in range(base.n_scenes):
        for xyz in np.asarray(base.sample_starts(i, rng, per_scene), dtype=float).reshape(-1, 3):
            starts.append((i, xyz))
    return starts


def run_episode(env: gym.Env, policy: Policy, scene: int, start: np.ndarray) -> tuple[EpisodeResult, Any]:
    """Roll ``policy`` from a pinned start; return the result and the env's trajectory Plan."""
    t0 = time.perf_counter()
    obs, info = env.reset(options={"scene": int(scene), "start": np.asarray(start, dtype=float)})
    done, steps, total = False, 0, 0.0
    min_clear = math.inf
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        total += float(reward)
        c = info.get("clearance")
        if c is not None and np.isfinite(c):
            min_clear = min(min_clear, float(c))
        done = terminated or truncated
    elapsed = time.perf_counter() - t0
    plan = env.unwrapped.trajectory_plan()
    result = EpisodeResult(
        scene=int(scene),
        start=tuple(float(v) for v in start),
        success=bool(info.get("is_success", False)),
        termination=info.get("termination") or ("truncated" if truncated else None),
        steps=steps,
        reward=total,
        path_length_mm=float(info.get("insertion_depth", float("nan"))),
        min_clearance_mm=min_clear,
        planning_time_s=elapsed,
    )
    return result, plan


def evaluate(env: gym.Env, policy: Policy, starts: Sequence[tuple[int, np.ndarray]]) -> tuple[list[EpisodeResult], list[Any]]:
    """Run one episode per start; return results and plans in the same order."""
    results, plans = [], []
    for scene, start in starts:
        r, p = run_episode(env, policy, scene, start)
        results.append(r)
        plans.append(p)
    return results, plans


def summarize(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Success/collision rates, mean path length, mean minimum clearance, planning time."""
    if not results:
        raise ValueError("summarize: no episode results")

    def mean(values: Sequence[float]) -> float:
        vals = [v for v in values if np.isfinite(v)]
        return float(np.mean(vals)) if vals else float("nan")

    succ = [r for r in results if r.success]
    return {
        "episodes": len(results),
        "success_rate": float(np.mean([r.success for r in results])),
        "collision_rate": float(np.mean([r.termination == "obstacle" for r in results])),
        "out_of_bounds_rate": float(np.mean([r.termination == "out_of_bounds" for r in results])),
        "mean_path_length_mm": mean([r.path_length_mm for r in results]),
        "mean_path_length_success_mm": mean([r.path_length_mm for r in succ]),
        "mean_min_clearance_mm": mean([r.min_clearance_mm for r in results]),
        "mean_min_clearance_success_mm": mean([r.min_clearance_mm for r in succ]),
        "mean_planning_time_s": mean([r.planning_time_s for r in results]),
        "median_planning_time_s": float(np.median([r.planning_time_s for r in results])),
        "mean_reward": mean([r.reward for r in results]),
    }


def model_policy(model: Any) -> Policy:
    """Deterministic action of an SB3 model for a single (unbatched) observation."""
    return lambda obs: model.predict(obs, deterministic=True)[0]


def random_policy(action_space: gym.Space, seed: int) -> Policy:
    """Uniformly random actions from ``action_space`` (seeded)."""
    space = action_space
    space.seed(seed)
    return lambda obs: space.sample()


ROWS = (
    ("episodes", "episodes", "{:.0f}"),
    ("success_rate", "success rate", "{:.1%}"),
    ("collision_rate", "collision rate", "{:.1%}"),
    ("out_of_bounds_rate", "out-of-bounds rate", "{:.1%}"),
    ("mean_path_length_mm", "mean path length (mm)", "{:.1f}"),
    ("mean_path_length_success_mm", "mean path length, successes (mm)", "{:.1f}"),
    ("mean_min_clearance_mm", "mean minimum clearance (mm)", "{:.2f}"),
    ("mean_min_clearance_success_mm", "mean minimum clearance, successes (mm)", "{:.2f}"),
    ("mean_planning_time_s", "planning time per trajectory (s)", "{:.4f}"),
    ("mean_reward", "mean episode reward", "{:.0f}"),
)


def format_table(summaries: dict[str, dict[str, float]]) -> str:
    """Markdown table, one column per policy (e.g. ``{"trained": ..., "random": ...}``)."""
    names = list(summaries)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for key, label, fmt in ROWS:
        cells = []
        for n in names:
            v = summaries[n].get(key, float("nan"))
            cells.append("n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_json(path: Path, data: Any) -> None:
    """Write JSON to ``path`` atomically, NaN/inf as null (:func:`needlesim.jsonio.write_json`)."""
    jsonio.write_json(path, data, indent=2)


def write_text(path: Path, text: str) -> None:
    """Write text to ``path`` atomically."""
    atomic_write_text(path, text)


def heldout_evaluation(model: Any, env: gym.Env, starts: Sequence[tuple[int, np.ndarray]],
                       seed: int = EVAL_SEED) -> tuple[dict[str, Any], list[Any]]:
    """Evaluate ``model`` and a random policy on ``starts``; return the report and the trained plans."""
    trained, plans = evaluate(env, model_policy(model), starts)
    rand, _ = evaluate(env, random_policy(env.action_space, seed), starts)
    report = {
        "trained": summarize(trained),
        "random": summarize(rand),
        "episodes": {"trained": [asdict(r) for r in trained], "random": [asdict(r) for r in rand]},
    }
    return report, plans
