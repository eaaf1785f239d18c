"""The Ray Tune side of ``python -m training.sweep``: connect to Ray, build or restore the Tuner, run it.

Imported only once the command line has been checked (Ray and Ray Tune take seconds to import),
by :func:`needlesim.training.sweep.run_sweep`.

- Grid and random search: the configurations are drawn here (:class:`~needlesim.training.search_space.SearchSpace`),
  and Tune runs the grid ``configuration x seed`` (every seed of a configuration trains the same
  point). Optuna: Tune's ``OptunaSearch`` suggests each point, wrapped in ``Repeater`` so that every
  suggestion runs with ``--seeds`` seeds and Optuna learns from their mean.
- The experiment lives in ``<out>/tune`` (Tune's experiment state, one folder per trial); a run of
  the same command finds it and calls ``Tuner.restore`` (unfinished and errored trials resume,
  each from its run folder's newest checkpoint).
- :class:`TrialsFile` (a Tune callback on the driver) rewrites ``trials.csv`` whenever a trial
  reports, finishes or fails, from every trial Tune knows, and once more at the end from the
  experiment state Tune saved (what a resume starts from).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import ray
from ray import tune
from ray.tune.experiment import Trial

from needlesim.training.search_space import tune_space
from needlesim.training.sweep_results import TRIALS_FILE, TrialRecord, trials_frame, write_csv
from needlesim.training.trial import METRIC, STEPS, TrialSetup, run_trial, trial_seed

log = logging.getLogger(__name__)

TUNE_DIR = "tune"


class RayConnectError(RuntimeError):
    """Ray could not be started or reached (the message is one line naming the argument)."""


def connect(address: str | None, num_cpus: int | None, object_store_mb: int, attempts: int = 3) -> bool:
    """Start a local Ray (``address`` None) or join a running cluster (``"auto"``, ``"HOST:PORT"``).

    Returns whether this call initialised Ray (and so must shut it down). A Ray already
    initialised in this process (a test's cluster) is used as it is. A local start is tried
    ``attempts`` times: on an overloaded machine Ray's raylet can miss its fixed 30 s start-up
    window ("The current node timed out during startup").
    """
    if ray.is_initialized():
        return False
    where = "--ray-address " + address if address else "the local Ray"
    tries = attempts if address is None else 1
    for attempt in range(1, tries + 1):
        try:
            if address is None:
                # "local": a new Ray of our own, never a cluster some other "ray start" left running here.
                # worker_niceness 0: the trials run at the command's own priority (Ray's default adds
                # 15, which on a shared machine leaves the trials a few per cent of a core).
                # memory_monitor_refresh_ms 0: Ray's memory monitor kills workers when the *machine*
                # is nearly full, which on a shared machine means other people's processes; and
                # worker_oom_score_adjustment 0: Ray marks its workers as the kernel OOM killer's
                # first victims (+1000); the trials are then as likely to go as any other process.
                ray.init(address="local", num_cpus=num_cpus, object_store_memory=object_store_mb * 2**20,
                         include_dashboard=False, log_to_driver=False, configure_logging=False,
                         _system_config={"worker_niceness": 0, "memory_monitor_refresh_ms": 0,
                                         "worker_oom_score_adjustment": 0})
            else:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            return True
        except Exception as exc:  # ray.init raises bare Exceptions for start-up time-outs
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            if ray.is_initialized():
                ray.shutdown()
            if attempt == tries:
                raise RayConnectError(f"{where}: cannot connect to Ray: {first}") from None
            log.warning("%s did not start (%s); trying again (%d of %d)", where, first, attempt + 1, tries)
    raise AssertionError("unreachable")


def trial_record(trial: Trial, runs_dir: Path) -> TrialRecord:
    """The ``trials.csv`` record of one Tune trial (its last report, its status)."""
    result: Mapping[str, Any] = trial.last_result or {}
    if trial.status == Trial.ERROR:
        status = "error"
    elif result.get("final"):
        status = "completed"
    elif trial.status == Trial.TERMINATED:
        status = "stopped"
    else:
        status = "unfinished"

    def number(key: str) -> Any:
        return result.get(key) if key in result else None

    return TrialRecord(
        trial_id=str(trial.trial_id), point=dict(trial.config.get("hp", {})), seed=trial_seed(trial.config),
        status=status, timesteps=number(STEPS), val_success=number(METRIC), val_collision=number("val_collision"),
        wall_time_s=number("wall_time_s"), node=str(result.get("node", "")),
        run_folder=str(runs_dir / str(trial.trial_id)),
    )


class TrialsFile(tune.Callback):
    """Rewrites ``<out>/trials.csv`` (atomically) from every trial whenever one reports, ends or fails."""

    def __init__(self, out: Path, names: Sequence[str], points: Sequence[Mapping[str, Any]]) -> None:
        self.out = Path(out)
        self.names = tuple(names)
        self.points = list(points)
        self._lock = threading.Lock()

    def write(self, trials: Sequence[Trial]) -> None:
        """Rewrite the file from ``trials`` (every trial of the experiment)."""
        records = [trial_record(t, self.out / "runs") for t in trials]
        with self._lock:
            write_csv(self.out / TRIALS_FILE, trials_frame(records, self.names, self.points))

    def on_trial_result(self, iteration: int, trials: list[Trial], trial: Trial, result: dict, **info: Any) -> None:
        self.write(trials)

    def on_trial_complete(self, iteration: int, trials: list[Trial], trial: Trial, **info: Any) -> None:
        self.write(trials)

    def on_trial_error(self, iteration: int, trials: list[Trial], trial: Trial, **info: Any) -> None:
        self.write(trials)

    def __getstate__(self) -> dict[str, Any]:  # Tune saves its callbacks with the experiment
        state = dict(self.__dict__)
        state.pop("_lock")
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


def param_space(search: str, space: Any, points: Sequence[Mapping[str, Any]], seeds: int) -> dict[str, Any]:
    """Tune's ``param_space``: the drawn points x seeds (grid, random), or Optuna's domains."""
    if search == "optuna":
        return {"hp": tune_space(space)}
    return {"hp": tune.grid_search([dict(p) for p in points]), "seed": tune.grid_search(list(range(seeds)))}


def search_algorithm(search: str, seeds: int, search_seed: int) -> Any:
    """Optuna (TPE, seeded) repeated over the seeds; None (Tune's grid expansion) otherwise."""
    if search != "optuna":
        return None
    from ray.tune.search import Repeater
    from ray.tune.search.optuna import OptunaSearch

    return Repeater(OptunaSearch(seed=search_seed), repeat=seeds, set_index=True)


def scheduler(name: str, timesteps: int, report_every: int, reduction_factor: float) -> Any:
    """ASHA on the reported steps (stops a trial at a report when it is in the lower part of its
    rung), or None (every trial trains its whole budget)."""
    if name != "asha":
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(time_attr=STEPS, max_t=timesteps, grace_period=report_every,
                         reduction_factor=reduction_factor)


def trainable(setup: TrialSetup, cpus_per_trial: float) -> Any:
    """:func:`needlesim.training.trial.run_trial` with the sweep's setup and ``cpus_per_trial`` CPUs."""
    return tune.with_resources(tune.with_parameters(run_trial, setup=setup), {"cpu": cpus_per_trial})


def _dirname(trial: Trial) -> str:
    return str(trial.trial_id)


def run_tuner(out: Path, setup: TrialSetup, *, search: str, space: Any, points: Sequence[Mapping[str, Any]],
              seeds: int, samples: int, search_seed: int, scheduler_name: str, reduction_factor: float,
              cpus_per_trial: float, max_concurrent: int | None, verbose: int) -> None:
    """Run (or resume) the sweep's Tune experiment in ``<out>/tune``; ``trials.csv`` is up to date
    when it returns. Ctrl-C makes Tune stop the trials and save its state; the function then
    returns normally (``trials.csv`` lists the unfinished trials)."""
    path = Path(out).resolve() / TUNE_DIR
    function = trainable(setup, cpus_per_trial)
    if tune.Tuner.can_restore(str(path)):
        log.info("resuming the sweep in %s", path)
        # The restored experiment brings back its saved callbacks (the TrialsFile among them).
        tuner = tune.Tuner.restore(str(path), trainable=function, resume_unfinished=True, resume_errored=True)
    else:
        n_trials = samples * seeds if search == "optuna" else 1
        tuner = tune.Tuner(
            function,
            param_space=param_space(search, space, points, seeds),
            tune_config=tune.TuneConfig(
                metric=METRIC, mode="max", num_samples=n_trials,
                search_alg=search_algorithm(search, seeds, search_seed),
                scheduler=scheduler(scheduler_name, setup.base["n_timesteps"], setup.report_every, reduction_factor),
                max_concurrent_trials=max_concurrent, trial_dirname_creator=_dirname,
                # One worker process runs trial after trial: its scenes (grids, collision objects,
                # solvability verdicts) stay loaded, so only the first trial of a worker pays for them.
                reuse_actors=True,
            ),
            run_config=tune.RunConfig(
                name=TUNE_DIR, storage_path=str(Path(out).resolve()), callbacks=[TrialsFile(Path(out), space.names, points)],
                verbose=verbose,
                # a failed trial (e.g. its worker killed) runs again, resuming its run folder
                failure_config=tune.FailureConfig(max_failures=2),
            ),
        )
    t0 = time.perf_counter()
    tuner.fit()
    log.info("Tune ran for %.1f s", time.perf_counter() - t0)
    # The statuses as Tune saved them: after Ctrl-C the interrupted trials are saved as running or
    # pending (Tune resumes them), while the live trial objects have been stopped by then.
    TrialsFile(Path(out), space.names, points).write(tune.ExperimentAnalysis(str(path)).trials)


def shutdown(started_here: bool) -> None:
    """Shut Ray down if :func:`connect` started it."""
    if started_here and ray.is_initialized():
        ray.shutdown()


