"""One trial of a sweep: a training run of the one training core, reporting validation success to Ray Tune.

:func:`run_trial` is the Ray Tune function trainable of ``python -m training.sweep``. A trial
trains with :func:`needlesim.training.core.train` into its usual run folder
(``<sweep>/runs/<trial id>/``, see the core's docstring), and reports the held-out success on
the sweep's *validation* scenes (train-split scenes left out of training; never the test split)
every ``report_every`` steps while it trains, then once more from the run's final evaluation
on the same scenes and starts. A scheduler (ASHA) can stop a bad trial at one of those
reports. The reports are also kept in the run folder (``validation.csv``), so the sweep's
curves do not depend on Tune's files.

A trial started again (the sweep resumed after Ctrl-C or a crash) resumes its run folder from
its newest checkpoint (``core.train`` with ``resume``); a run that had finished only reports
its final numbers again.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from needlesim.atomic import atomic_write_text
from needlesim.training import envs
from needlesim.training.callbacks import PeriodicEvaluation
from needlesim.training.config import TrainConfig
from needlesim.training.core import RunOptions, run_completed, train
from needlesim.training.heldout import evaluate, model_policy, sample_eval_starts, summarize
from needlesim.training.search_space import trial_config

METRIC = "val_success"
"""The metric every trial reports and the sweep maximises: success rate on the validation scenes."""
STEPS = "timesteps"
"""The budget attribute of the reports (ASHA's ``time_attr``)."""
TRIAL_INDEX = "__trial_index__"  # set by Ray Tune's Repeater (ray.tune.search.repeater.TRIAL_INDEX)
VALIDATION_FILE = "validation.csv"
VALIDATION_COLUMNS = ("timesteps", "val_success", "val_collision", "wall_time_s", "final")


@dataclass(frozen=True)
class TrialSetup:
    """What every trial of one sweep shares (the searched hyperparameters come in each trial's config).

    ``base`` is the flat RL-Zoo config mapping (``TrainConfig.to_mapping()``) with the sweep's
    ``--timesteps``; scene paths are strings (they travel to other nodes)."""

    algo: str
    env_id: str
    base: Mapping[str, Any]
    train_scenes: tuple[str, ...]
    val_scenes: tuple[str, ...]
    runs_dir: str
    eval_starts: int = 10
    report_every: int = 50_000
    checkpoint_freq: int = 10_000
    threads: int = 1
    device: str = "cpu"
    command: tuple[str, ...] = field(default_factory=tuple)


def trial_seed(config: Mapping[str, Any]) -> int:
    """The training seed of a trial config: ``seed`` (grid, random) or the Repeater's index (Optuna)."""
    return int(config.get("seed", config.get(TRIAL_INDEX, 0)))


def run_options(setup: TrialSetup, config: TrainConfig, seed: int, out: Path, resume: bool) -> RunOptions:
    """The core's options for one trial: validation scenes as the held-out scenes, no videos."""
    return RunOptions(
        config=config, out=out, seed=seed, device=setup.device,
        train_scenes=tuple(Path(p) for p in setup.train_scenes),
        eval_scenes=tuple(Path(p) for p in setup.val_scenes), eval_starts=setup.eval_starts,
        checkpoint_freq=setup.checkpoint_freq, video_episodes=0, progress=False, resume=resume,
        command=setup.command,
    )


class ValidationLog:
    """The reports of one trial, in memory and in ``<run>/validation.csv`` (rewritten atomically)."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows: list[dict[str, Any]] = read_validation(path) if resume else []

    def add(self, row: dict[str, Any]) -> None:
        """Append one report (rows past its step, from an interrupted earlier attempt, are dropped)."""
        self.rows = [r for r in self.rows if int(r["timesteps"]) < int(row["timesteps"])] + [row]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=VALIDATION_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, buffer.getvalue())


def read_validation(path: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``validation.csv`` (empty when there is none)."""
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return [{"timesteps": int(r["timesteps"]), "val_success": float(r["val_success"]),
                 "val_collision": float(r["val_collision"]), "wall_time_s": float(r["wall_time_s"]),
                 "final": r["final"] in ("True", "1", "true")} for r in csv.DictReader(handle)]


def validation_evaluator(config: TrainConfig, setup: TrialSetup) -> Callable[[Any], dict[str, float]]:
    """``evaluate(model) -> {"val_success", "val_collision"}`` on the validation scenes and the
    starts the run's final evaluation uses (the same seed); the env is built at the first call."""
    state: dict[str, Any] = {}

    def run(model: Any) -> dict[str, float]:
        if not state:
            env = envs.make_env(config, [Path(p) for p in setup.val_scenes])
            envs.preload_scenes(env, False)
            state.update(env=env, starts=sample_eval_starts(env, setup.eval_starts))
        summary = summarize(evaluate(state["env"], model_policy(model), state["starts"])[0])
        return {METRIC: summary["success_rate"], "val_collision": summary["collision_rate"]}

    return run


def run_trial(config: dict[str, Any], setup: TrialSetup) -> None:
    """The Ray Tune trainable: train one point ``config["hp"]`` of the space with seed
    :func:`trial_seed`, reporting ``{timesteps, val_success, ...}`` as it trains."""
    import ray  # lazy: only a sweep's trial runs under Ray
    from ray import tune

    import torch

    t0 = time.perf_counter()
    torch.set_num_threads(setup.threads)
    trial_id = tune.get_context().get_trial_id()
    node = ray.get_runtime_context().get_node_id()[:12]
    out = Path(setup.runs_dir) / str(trial_id)
    cfg = trial_config(setup.algo, setup.env_id, setup.base, config["hp"])
    resume = (out / "config.yaml").is_file()
    log = ValidationLog(out / VALIDATION_FILE, resume)

    # A resumed trial counts the wall time of its earlier attempts up to their last report.
    offset = log.rows[-1]["wall_time_s"] if log.rows else 0.0

    def report(steps: int, metrics: Mapping[str, float], final: bool = False) -> None:
        row = {STEPS: int(steps), **{k: float(v) for k, v in metrics.items()},
               "wall_time_s": round(offset + time.perf_counter() - t0, 2), "final": final}
        log.add(row)
        tune.report({**row, "node": node})

    if run_completed(out):
        if log.rows and log.rows[-1]["final"]:  # finished and reported: report the same numbers again
            tune.report({**log.rows[-1], "node": node})
        else:
            _report_final(out, report)
        return
    opts = run_options(setup, cfg, trial_seed(config), out, resume)
    callback = PeriodicEvaluation(setup.report_every, cfg.n_timesteps, validation_evaluator(cfg, setup), report)
    result = train(opts, extra_callbacks=[callback])
    if result.status == "completed":
        _report_final(out, report)


def _report_final(out: Path, report: Callable[..., None]) -> None:
    """Report the run's final evaluation (``summary.json``: the validation scenes)."""
    summary = json.loads((out / "summary.json").read_text())
    trained = summary["heldout"]["trained"]
    report(summary["timesteps"], {METRIC: trained["success_rate"], "val_collision": trained["collision_rate"]},
           final=True)
