"""``needlesim evaluate --protocol noisy``: every open problem executed M times per mode under noise.

For each problem (a scene and a fixed start the solvability oracle leaves open) the
planner (fastrrt) plans once on the exact model; then, for execution ``i = 0..M-1`` with
its own noise seed, shared by every mode:

- ``open-loop``: the plan is replayed (:func:`~needlesim.evaluation.executions.execute_open_loop`);
- ``replan``: the plan is executed and the planner replans from the tracked tip every
  ``replan_every`` steps (Patil et al. T-RO 2014);
- ``closed-loop``: each policy acts on the tracked state (one row per policy).

``noisy.csv`` holds one row per execution (``planner, mode, scene_id, start_index,
execution, noise_seed, success, termination, target_error_mm, min_clearance_mm,
compute_per_step_s, ...``); :func:`write_noisy_report` writes the success probability per
method with its Wilson 95 % interval, per-problem success probabilities, and the
distributions of target error and clearance (tables and box plots).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from needlesim.atomic import atomic_write_text
from needlesim.env import EnvConfig
from needlesim.evaluation.executions import (
    PolicyActor, Replanner, execute_open_loop, execute_policy, execute_replan, execution_env)
from needlesim.evaluation.problems import Problem
from needlesim.evaluation.statistics import success_rates
from needlesim.evaluation.tables import markdown_table, quantile_table
from needlesim.noise import resolve_noise
from needlesim.tissue import resolve_tissue_model

__all__ = ["NOISY_COLUMNS", "NoisyConfig", "fixed_start_open_problems", "run_noisy_protocol",
           "noise_seed", "write_noisy_report", "read_noisy_rows"]

NOISY_COLUMNS = (
    "planner", "mode", "scene_id", "start_index", "execution", "noise_seed", "success", "termination",
    "target_error_mm", "min_clearance_mm", "compute_per_step_s", "online_compute_s", "initial_compute_s",
    "n_steps", "replans", "replans_failed",
)
"""The columns of ``noisy.csv``, in order."""


@dataclass(frozen=True)
class NoisyConfig:
    """Settings of the noisy protocol.

    Attributes:
        executions: executions per problem and mode (M).
        execution_noise: the noise (preset name or mapping, :func:`needlesim.noise.resolve_noise`).
        tissue_model: ``"uniform"`` or ``"labels"`` (scenes must hold tissue classes).
        planner: the sampling planner planning and replanning (``"fastrrt"``).
        plan_time_limit: time limit of the first plan, s.
        replan_time_limit: time limit of each replan, s.
        replan_every: steps between replans.
        keep_fraction: a replan keeps the current plan's rest while, replayed from the tracked
            pose, it ends within this fraction of the target radius of the centre
            (:class:`~needlesim.evaluation.executions.Replanner`); 0 searches on every replan.
        policies: ``(name, model)`` pairs: a shipped name (``"sac"``) or a run folder.
        seed: seed of the plans and of every execution's noise.
    """

    executions: int = 20
    execution_noise: Any = "default"
    tissue_model: Any = "uniform"
    planner: str = "fastrrt"
    plan_time_limit: float = 1.0
    replan_time_limit: float = 0.5
    replan_every: int = 1
    keep_fraction: float = 0.5
    policies: tuple[tuple[str, str], ...] = (("sac", "sac"), ("ppo", "ppo"), ("ddpg", "ddpg"))
    seed: int = 2023

    def __post_init__(self) -> None:
        if isinstance(self.executions, bool) or not isinstance(self.executions, int) or self.executions < 1:
            raise ValueError(f"--executions must be an int >= 1, got {self.executions!r}")
        if isinstance(self.replan_every, bool) or not isinstance(self.replan_every, int) or self.replan_every < 1:
            raise ValueError(f"--replan-every must be an int >= 1, got {self.replan_every!r}")
        if not isinstance(self.keep_fraction, (int, float)) or not 0.0 <= self.keep_fraction <= 1.0:
            raise ValueError(f"NoisyConfig.keep_fraction must lie in [0, 1], got {self.keep_fraction!r}")
        for name in ("plan_time_limit", "replan_time_limit"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"NoisyConfig.{name} must be a finite number > 0 s, got {value!r}")
        if not resolve_noise(self.execution_noise).active:
            raise ValueError("the noisy protocol needs execution noise (execution_noise 'none' has none)")
        resolve_tissue_model(self.tissue_model, EnvConfig().kappa)

    def env_config(self, base: EnvConfig = EnvConfig()) -> EnvConfig:
        """``base`` with this protocol's noise and tissue model."""
        return dataclasses.replace(base, execution_noise=self.execution_noise, tissue_model=self.tissue_model)


def fixed_start_open_problems(results_dir: str | Path, limit_scenes: int | None = None) -> list[Problem]:
    """The problems of a fixed-start run (``starts.csv``) its ``oracle.csv`` leaves open
    (every verdict but ``unreachable``), in file order; ``limit_scenes``: only the first N scenes."""
    folder = Path(results_dir)
    for name in ("starts.csv", "oracle.csv"):
        if not (folder / name).is_file():
            raise ValueError(f"--problems-from {folder}: {name} is missing (run needlesim evaluate there first)")
    starts = pd.read_csv(folder / "starts.csv")
    verdicts = pd.read_csv(folder / "oracle.csv")
    merged = starts.merge(verdicts, on=["scene_id", "start_index"], how="left")
    merged = merged[merged["oracle_status"].fillna("unknown") != "unreachable"]
    if limit_scenes is not None:
        keep = list(dict.fromkeys(merged["scene_id"]))[: int(limit_scenes)]
        merged = merged[merged["scene_id"].isin(keep)]
    return [Problem(str(r.scene_id), str(r.scene_path), int(r.start_index), (float(r.x), float(r.y), float(r.z)))
            for r in merged.itertuples(index=False)]


def noise_seed(seed: int, problem: Problem, execution: int) -> int:
    """The noise seed of execution ``execution`` of ``problem`` (the same for every mode)."""
    key = zlib.crc32(problem.scene_id.encode("utf-8"))
    return int(np.random.SeedSequence([int(seed), key, problem.start_index, int(execution)]).generate_state(1)[0])


def _load_policies(config: NoisyConfig) -> list[tuple[str, Any, EnvConfig]]:
    """(name, its deterministic actor, its env config with the protocol's noise) per policy."""
    # lazy: torch / stable-baselines3 load only when policies run
    import torch

    from needlesim.models import load_model, policy_dir, policy_env_spec

    torch.set_num_threads(1)  # one observation per call: threads only add overhead
    loaded = []
    for name, source in config.policies:
        folder = policy_dir(source)
        spec = policy_env_spec(folder)
        model = load_model(folder / "model.zip", algo=spec["algo"], device="cpu")
        loaded.append((name, PolicyActor(model), config.env_config(spec["config"])))
    return loaded


def _no_plan_rows(planner: str, problem: Problem, config: NoisyConfig) -> list[dict[str, Any]]:
    rows = []
    for mode in ("open-loop", "replan"):
        for i in range(config.executions):
            rows.append({"planner": planner, "mode": mode, "success": False, "termination": "no_plan",
                         "target_error_mm": math.nan, "min_clearance_mm": math.nan, "compute_per_step_s": math.nan,
                         "online_compute_s": 0.0, "initial_compute_s": math.nan, "n_steps": 0, "replans": 0,
                         "replans_failed": 0, "execution": i, "noise_seed": noise_seed(config.seed, problem, i)})
    return rows


def problem_rows(problem: Problem, scene: Any, config: NoisyConfig,
                 policies: Sequence[tuple[str, Any, EnvConfig]], skip: frozenset[str] = frozenset()) -> list[dict[str, Any]]:
    """Every execution of one problem (all modes), as ``noisy.csv`` rows; planners and
    policies named in ``skip`` (already done) are left out."""
    # lazy: the planner registry loads OMPL
    from needlesim.planners import make_planner

    start = np.asarray(problem.start, dtype=np.float64)
    tissue = {"tissue_model": config.tissue_model}
    rows: list[dict[str, Any]] = []
    plan = None if config.planner in skip else make_planner(
        config.planner, seed=config.seed, time_limit=config.plan_time_limit, **tissue).plan(scene, start)
    if plan is None:
        pass
    elif not plan.reached_target:
        rows += _no_plan_rows(config.planner, problem, config)
    else:
        env_config = dataclasses.replace(config.env_config(), action_mode="increment")
        env = execution_env(scene, env_config)
        counter = iter(range(10**9))

        def search(pose: Any, left: float) -> Any:
            planner = make_planner(config.planner, seed=config.seed + next(counter), max_insertion=left,
                                   time_limit=config.replan_time_limit, validate=False, **tissue)
            return planner.plan(scene, pose)

        replan = Replanner(scene, np.asarray(scene.landmarks["target"], dtype=np.float64),
                           config.keep_fraction * env_config.target_radius, search, env_config.kappa,
                           env_config.step_length, env_config.needle_radius, env_config.tissue)

        for i in range(config.executions):
            seed = noise_seed(config.seed, problem, i)
            for execution in (execute_open_loop(env, start, plan, seed),
                              execute_replan(env, start, plan, seed, replan, config.replan_every)):
                rows.append({**execution.row(), "execution": i, "noise_seed": seed})
    for name, model, env_config in policies:
        if name in skip:
            continue
        env = execution_env(scene, env_config)
        for i in range(config.executions):
            seed = noise_seed(config.seed, problem, i)
            rows.append({**execute_policy(env, start, model, seed, name).row(), "execution": i, "noise_seed": seed})
    for row in rows:
        row.update({"scene_id": problem.scene_id, "start_index": problem.start_index})
    return rows


def read_noisy_rows(path: str | Path) -> pd.DataFrame:
    """``noisy.csv`` as a frame (an empty one with the columns when the file is missing)."""
    path = Path(path)
    if not path.is_file():
        return pd.DataFrame(columns=list(NOISY_COLUMNS))
    frame = pd.read_csv(path)
    missing = [c for c in NOISY_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"{path}: not a noisy.csv (missing columns {missing})")
    frame["success"] = frame["success"].astype(bool)
    return frame


def run_noisy_protocol(problems: Sequence[Problem], out_dir: str | Path, config: NoisyConfig, *,
                       load: Callable[[str], Any] | None = None, progress: bool = False) -> pd.DataFrame:
    """Execute every problem (skipping those already in ``out_dir/noisy.csv``: resumable),
    rewriting ``noisy.csv`` atomically after each problem; returns all rows."""
    if load is None:
        from needlesim.scene import Scene  # lazy: FCL and trimesh

        load = Scene.load
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "noisy.csv"
    frame = read_noisy_rows(path)
    done: dict[tuple[str, int], set[str]] = {}
    for scene_id, start_index, planner in zip(frame["scene_id"].astype(str), frame["start_index"].astype(int),
                                              frame["planner"].astype(str)):
        done.setdefault((scene_id, start_index), set()).add(planner)
    names = {config.planner, *(name for name, _ in config.policies)}
    todo = [p for p in problems if not names <= done.get((p.scene_id, p.start_index), set())]
    policies = _load_policies(config) if todo else []
    scenes: dict[str, Any] = {}
    for count, problem in enumerate(todo, 1):
        if problem.scene_path not in scenes:
            scenes.clear()  # one scene in memory at a time (problems come grouped by scene)
            scenes[problem.scene_path] = load(problem.scene_path)
        skip = frozenset(done.get((problem.scene_id, problem.start_index), set()))
        rows = problem_rows(problem, scenes[problem.scene_path], config, policies, skip)
        frame = pd.concat([frame, pd.DataFrame(rows)[list(NOISY_COLUMNS)]], ignore_index=True)
        atomic_write_text(path, frame.to_csv(index=False, float_format="%.6g"))
        if progress:
            print(f"noisy: {count}/{len(todo)} problems ({problem.scene_id} start {problem.start_index})", flush=True)
    return frame


def _methods(frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.copy()
    frame["method"] = frame["planner"].astype(str) + " " + frame["mode"].astype(str)
    return frame


def method_summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Per method (planner + mode): executions, success probability with Wilson 95 % CI,
    median target error and clearance, median and mean compute per step (ms)."""
    frame = _methods(frame)
    table = success_rates(frame, group="method").set_index("method")
    grouped = frame.groupby("method")
    table["problems"] = grouped.apply(lambda g: g[["scene_id", "start_index"]].drop_duplicates().shape[0])
    table["target_error_median_mm"] = grouped["target_error_mm"].median()
    table["clearance_median_mm"] = grouped["min_clearance_mm"].median()
    table["compute_per_step_median_ms"] = 1e3 * grouped["compute_per_step_s"].median()
    table["compute_per_step_mean_ms"] = 1e3 * grouped["compute_per_step_s"].mean()
    return table.sort_values("rate", ascending=False)


def problem_probabilities(frame: pd.DataFrame) -> pd.DataFrame:
    """Per method: the distribution over problems of the per-problem success probability
    (mean, quartiles, fraction of problems at >= 0.9 and at 0)."""
    frame = _methods(frame)
    per = frame.groupby(["method", "scene_id", "start_index"])["success"].mean().reset_index()
    rows = []
    for method, sub in per.groupby("method"):
        p = sub["success"].to_numpy(dtype=float)
        rows.append({"method": method, "problems": len(p), "mean": p.mean(), "q25": np.quantile(p, 0.25),
                     "median": np.median(p), "q75": np.quantile(p, 0.75), "share_ge_0.9": float(np.mean(p >= 0.9)),
                     "share_0": float(np.mean(p == 0.0))})
    return pd.DataFrame(rows).set_index("method")


def paired_against(frame: pd.DataFrame, reference: str = "fastrrt replan") -> pd.DataFrame:
    """Each method against ``reference`` on the same executions (problem and noise seed):
    executions where only the method succeeded, only the reference did, and the exact
    two-sided McNemar p-value of the difference (binomial test on the discordant pairs)."""
    # lazy: scipy's statistics load only for the report
    from scipy.stats import binomtest

    frame = _methods(frame)
    key = ["scene_id", "start_index", "execution"]
    base = frame[frame["method"] == reference][key + ["success"]].rename(columns={"success": "reference"})
    rows = []
    for method, sub in frame[frame["method"] != reference].groupby("method"):
        both = sub[key + ["success"]].merge(base, on=key)
        only = int((both["success"] & ~both["reference"]).sum())
        only_reference = int((~both["success"] & both["reference"]).sum())
        p = binomtest(only, only + only_reference).pvalue if only + only_reference else 1.0
        rows.append({"method": method, "pairs": len(both), "only_method": only, "only_reference": only_reference,
                     "mcnemar_p": float(p)})
    return pd.DataFrame(rows, columns=["method", "pairs", "only_method", "only_reference", "mcnemar_p"]).set_index("method")


def write_noisy_report(frame: pd.DataFrame, out_dir: str | Path, *, provenance: Sequence[str] = ()) -> dict[str, Path]:
    """Write ``noisy_summary.csv``, ``noisy_report.md`` and ``noisy_boxplots.png`` into ``out_dir``."""
    if frame is None or not len(frame):
        raise ValueError("no executions to report on: noisy.csv is empty")
    # lazy: matplotlib loads only when the figure is drawn
    from needlesim.evaluation.plots import box_plots
    from needlesim.evaluation.specs import MetricSpec

    out = Path(out_dir)
    summary = method_summary(frame)
    order = list(summary.index)
    probabilities = problem_probabilities(frame)
    written = {"noisy_summary_csv": atomic_write_text(out / "noisy_summary.csv", summary.to_csv(float_format="%.6g"))}
    methods = _methods(frame)
    metrics = (MetricSpec("target_error_mm", "Target error: closest approach (mm)", False),
               MetricSpec("min_clearance_mm", "Minimum clearance of the true path (mm)", True))
    written["noisy_boxplots_png"] = box_plots(methods, metrics, out / "noisy_boxplots.png", group="method", order=order,
                                              title="Executions under noise")
    distributions = [f"### {spec.label}\n\n" + markdown_table(quantile_table(methods, spec.key, group="method",
                                                                             order=order), decimals=2, index_label="method")
                     for spec in metrics]
    n_problems = frame[["scene_id", "start_index"]].drop_duplicates().shape[0]
    lines = ["# needlesim noisy-execution protocol", ""]
    lines += [f"- {line}" for line in provenance]
    lines += [f"- {n_problems} problem(s), {int(frame['execution'].max()) + 1} execution(s) per problem and method; "
              "every method of an execution shares its noise seed", "",
              "## Success probability per method", "",
              "`rate`: successes / executions, Wilson 95 % interval (`ci_low`, `ci_high`). `compute_per_step`: "
              "compute while the needle is in the tissue (replans, policy calls) per executed step; open-loop "
              "replay computes its plan before insertion (0 online).", "",
              markdown_table(summary, decimals={"rate": 3, "ci_low": 3, "ci_high": 3, "target_error_median_mm": 2,
                                                "clearance_median_mm": 2, "compute_per_step_median_ms": 3,
                                                "compute_per_step_mean_ms": 3}, index_label="method"), "",
              "## Paired with replanning fastrrt (the same executions)", "",
              "`only_method` / `only_reference`: executions (same problem, same noise) that only the method / only "
              "`fastrrt replan` got to the target; `mcnemar_p`: exact two-sided McNemar test of the difference.", "",
              markdown_table(paired_against(frame), decimals={"mcnemar_p": 4}, index_label="method"), "",
              "## Per-problem success probability", "",
              markdown_table(probabilities, decimals=3, index_label="method"), "",
              "## Distributions of target error and clearance", "",
              "Target error: the closest approach of the true path to the target centre. Clearance: the exact "
              "minimum distance of the true path to the ventricles and vessels (negative: inside one).", "",
              *distributions, "", "![distributions](noisy_boxplots.png)", ""]
    written["noisy_report_md"] = atomic_write_text(out / "noisy_report.md", "\n".join(lines))
    return written
