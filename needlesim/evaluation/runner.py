"""Run every planner on every problem: serially, on a local process pool, or on Ray.

Each task plans one problem, re-checks the plan with ``needlesim.validation.validate_plan``
and measures it (:mod:`needlesim.evaluation.metrics`). Rows land in ``plans.csv`` (one per
planner x scene x start), rewritten through a temporary file and a rename every few rows,
so a killed run keeps every flushed plan and never leaves a half-written file. Re-running
skips the (planner, scene, start) keys already there, except rows whose task raised an
error, which are retried. At the end the file is rewritten in canonical order (planner,
scene, start), so an interrupted-then-resumed run and an uninterrupted one give the same
rows in the same order, and the Ray path gives the same rows as the pool.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import logging
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from needlesim.evaluation.metrics import MetricsConfig, plan_metrics
from needlesim.evaluation.problems import Problem
from needlesim.atomic import atomic_write_text
from needlesim.plan import Plan
from needlesim.scene import Scene
from needlesim.validation import recorded_verdict, validate_plan
from needlesim.evaluation.problems import scene_digest
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from needlesim.lifetime import die_with_parent

log = logging.getLogger(__name__)

KEY_COLUMNS = ["planner", "scene_id", "start_index"]
ROW_COLUMNS = [
    *KEY_COLUMNS, "start_x", "start_y", "start_z", "status", "claimed_reached", "valid", "validation_failure",
    "validation_reason", "success", "reachable", "n_steps", "path_length_mm", "computation_time_s",
    "min_obstacle_distance_mm", "nearest_obstacle", "min_ventricle_distance_mm", "min_vessel_distance_mm",
    "min_obstacle_distance_beyond_entry_mm", "total_rotation_deg", "total_roll_deg", "length_inside_tumor_mm", "final_distance_to_target_mm", "bevel_flips",
    "shortest_feasible_length_mm", "wall_time_s", "error", "task_hash",
]
#: Columns a results file may lack (written by older versions); filled with "".
OPTIONAL_ROW_COLUMNS = ("task_hash", "min_obstacle_distance_beyond_entry_mm")
#: Columns that measure time and so differ between two runs of the same deterministic planner.
TIMING_COLUMNS = ("computation_time_s", "wall_time_s")
ERROR_STATUS = "error"


@dataclass(frozen=True)
class PlannerSpec:
    """How to build one planner in a worker.

    Attributes:
        name: planner name (the ``planner`` column), e.g. ``"rrt"``, ``"sac"``, ``"straight"``.
        options: keyword arguments for the factory, as sorted ``(key, value)`` pairs.
        factory: ``"module:function"`` called as ``factory(name, **options)``; default
            ``needlesim.planners:make_planner``.
    """

    name: str
    options: tuple[tuple[str, Any], ...] = ()
    factory: str = "needlesim.planners:make_planner"

    def build(self) -> Any:
        """Import the factory and build the planner."""
        module_name, _, function = self.factory.partition(":")
        if not function:
            raise ValueError(f"planner factory must be 'module:function', got {self.factory!r}")
        return getattr(importlib.import_module(module_name), function)(self.name, **dict(self.options))


@dataclass(frozen=True)
class Task:
    """One planner on one problem."""

    planner: PlannerSpec
    problem: Problem
    metrics: MetricsConfig = MetricsConfig()

    @property
    def key(self) -> tuple[str, str, int]:
        """(planner, scene_id, start_index)."""
        return (self.planner.name, self.problem.scene_id, self.problem.start_index)

    def digest(self) -> str:
        """Content hash of what this task computes: the scene file's bytes, the planner spec
        (with the bytes of any file an option names, e.g. a model), the start and the metrics
        config. Resuming reuses a row only when its hash matches."""

        path = Path(self.problem.scene_path)
        parts = [scene_digest(path) if path.is_file() else "missing", repr(self.planner.name), repr(self.planner.factory),
                 repr([float(c) for c in self.problem.start]), repr(self.metrics)]
        for key, value in self.planner.options:
            parts.append(f"{key}={value!r}")
            if isinstance(value, (str, Path)) and str(value) and Path(value).is_file():
                parts.append(scene_digest(value))
        return hashlib.sha256("\n".join(parts).encode("utf-8")).hexdigest()[:16]


@dataclass(frozen=True)
class TaskResult:
    """A finished task: its ``plans.csv`` row and the plan (``Plan.to_dict``) or ``None``."""

    row: dict[str, Any]
    plan: dict[str, Any] | None = None


@functools.lru_cache(maxsize=2)
def _scene(path: str) -> Any:
    """Per-process memo of loaded scenes (tasks are ordered by scene, so hits are the rule)."""
    return Scene.load(path)


@functools.lru_cache(maxsize=16)
def _planner(spec: PlannerSpec) -> Any:
    """Per-process memo of built planners (loading a trained policy costs about a second)."""
    return spec.build()


def _base_row(task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {c: math.nan for c in ROW_COLUMNS}
    p = task.problem
    row.update(planner=task.planner.name, scene_id=p.scene_id, start_index=p.start_index,
               start_x=p.start[0], start_y=p.start[1], start_z=p.start[2], error="", validation_reason="",
               validation_failure="", task_hash="",
               nearest_obstacle="none")
    return row


def run_task(task: Task) -> TaskResult:
    """Plan, validate and measure one problem. Never raises for a failing planner: the row
    then has status ``"error"`` and the traceback's last line in ``error``.

    A plan is validated once: the verdict its planner recorded is used when there is one
    (:func:`needlesim.validation.recorded_verdict`), else the plan is validated here."""
    started = time.perf_counter()
    row = _base_row(task)
    try:
        scene = _scene(task.problem.scene_path)
        plan: Plan = _planner(task.planner).plan(scene, np.asarray(task.problem.start, dtype=np.float64))
        verdict = recorded_verdict(plan) or validate_plan(scene, plan)
        row.update(plan_metrics(scene, plan, valid=bool(verdict.valid), config=task.metrics))
        row.update(status=plan.status, claimed_reached=bool(plan.reached_target), valid=bool(verdict.valid),
                   validation_failure=str(verdict.failure or ""), validation_reason=str(verdict.reason or ""))
        plan_dict: dict[str, Any] | None = plan.to_dict()
    except Exception as error:  # noqa: BLE001 - recorded in the row and retried on resume
        last = traceback.format_exception_only(type(error), error)[-1].strip()
        row.update(status=ERROR_STATUS, valid=False, success=False, claimed_reached=False, error=last)
        plan_dict = None
    row["wall_time_s"] = time.perf_counter() - started
    return TaskResult(row=row, plan=plan_dict)


# ---------------------------------------------------------------------- the results file
class ResultStore:
    """``plans.csv`` in an output folder: read, append atomically, and sort."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> pd.DataFrame:
        """The rows written so far (an empty frame with :data:`ROW_COLUMNS` if none)."""
        if not self.path.exists():
            return pd.DataFrame(columns=ROW_COLUMNS)
        frame = pd.read_csv(self.path, dtype={"scene_id": str, "planner": str, "error": str,
                                              "validation_reason": str, "nearest_obstacle": str,
                                              "validation_failure": str, "task_hash": str},
                            keep_default_na=False, na_values=["", "nan", "NaN"])
        for column in OPTIONAL_ROW_COLUMNS:
            if column not in frame.columns:
                frame[column] = ""
        missing = [c for c in ROW_COLUMNS if c not in frame.columns]
        if missing:
            raise ValueError(f"results file {self.path} lacks the column(s) {', '.join(missing)}; "
                             "it was not written by this version of needlesim evaluate")
        for column in ("error", "validation_reason", "validation_failure", "nearest_obstacle", "task_hash"):
            frame[column] = frame[column].fillna("")
        return frame[ROW_COLUMNS]

    def finished_keys(self) -> set[tuple[str, str, int, str]]:
        """(planner, scene_id, start_index, task_hash) of rows that count as done (every
        status but ``"error"``)."""
        frame = self.load()
        frame = frame[frame["status"] != ERROR_STATUS]
        return {(str(a), str(b), int(c), str(d))
                for a, b, c, d in frame[[*KEY_COLUMNS, "task_hash"]].itertuples(index=False)}

    def write(self, frame: pd.DataFrame) -> None:
        """Replace the file with ``frame`` atomically."""
        atomic_write_text(self.path, frame[ROW_COLUMNS].to_csv(index=False, float_format="%.17g"))

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Add ``rows``, replacing any earlier row of the same key (a retried error)."""
        if not rows:
            return
        new = pd.DataFrame(list(rows), columns=ROW_COLUMNS)
        old = self.load()
        if len(old):
            keys = set(map(tuple, new[KEY_COLUMNS].astype(str).itertuples(index=False)))
            keep = [tuple(k) not in keys for k in old[KEY_COLUMNS].astype(str).itertuples(index=False)]
            new = pd.concat([old[keep], new], ignore_index=True)
        self.write(new)

    def sort(self, planner_order: Sequence[str], scene_order: Sequence[str]) -> pd.DataFrame:
        """Rewrite the file in canonical (planner, scene, start) order and return it."""
        frame = self.load()
        planners = {name: i for i, name in enumerate(planner_order)}
        scenes = {name: i for i, name in enumerate(scene_order)}
        rank_p = frame["planner"].map(planners).fillna(len(planners))
        rank_s = frame["scene_id"].map(scenes).fillna(len(scenes))
        frame = frame.assign(_p=rank_p, _s=rank_s).sort_values(
            ["_p", "planner", "_s", "scene_id", "start_index"]).drop(columns=["_p", "_s"]).reset_index(drop=True)
        self.write(frame)
        return frame


# ---------------------------------------------------------------------- backends
def _serial(tasks: Sequence[Task]) -> Iterator[TaskResult]:
    for task in tasks:
        yield run_task(task)


def _single_threaded_worker(parent: int | None = None) -> None:
    """Pool initializer: one BLAS/OpenMP thread per worker (workers are the parallelism; a
    policy's torch would otherwise start a thread per core in every worker); and the worker
    dies with the evaluation (a SIGKILLed ``needlesim evaluate`` leaves no worker behind)."""

    die_with_parent(parent=parent)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(name, "1")


def _pool(tasks: Sequence[Task], workers: int) -> Iterator[TaskResult]:

    # spawn: workers start clean (no inherited FCL objects or torch threads from the parent)
    executor = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_single_threaded_worker, initargs=(os.getpid(),))
    try:
        futures = [executor.submit(run_task, task) for task in tasks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _ray(tasks: Sequence[Task], address: str, workers: int) -> Iterator[TaskResult]:
    try:
        # lazy: ray is optional (only the ray backend uses it)
        import ray
    except ImportError:
        raise ImportError("--ray-address needs Ray: pip install 'needlesim[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address == "local":
            ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(task) for task in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started_here:
            ray.shutdown()


@dataclass(frozen=True)
class RunConfig:
    """How tasks are executed.

    Attributes:
        workers: processes (0 = run in this process; 1+ = a local process pool of that
            size, or the Ray CPUs to start with ``ray_address="local"``).
        ray_address: ``None`` for the local pool; ``"auto"`` or ``"HOST:PORT"`` to join a Ray
            cluster; ``"local"`` to start a single-machine Ray instance.
        flush_every: rows buffered before ``plans.csv`` is rewritten.
        flush_seconds: and at most this long between rewrites, s.
        save_plans: also write each plan as JSON under ``plans/<planner>/``.
        progress: show a progress bar (tqdm) with an ETA.
    """

    workers: int = 0
    ray_address: str | None = None
    flush_every: int = 25
    flush_seconds: float = 10.0
    save_plans: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if int(self.workers) < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers!r}")
        if self.flush_every < 1 or self.flush_seconds <= 0:
            raise ValueError("flush_every must be >= 1 and flush_seconds > 0")

    @property
    def backend(self) -> str:
        """``"ray"``, ``"pool"`` or ``"serial"``."""
        if self.ray_address:
            return "ray"
        return "pool" if self.workers >= 1 else "serial"


@dataclass(frozen=True)
class RunSummary:
    """What a run did: counts and throughput (plans per second, overall and per worker)."""

    backend: str
    workers: int
    total: int
    skipped: int
    ran: int
    errors: int
    elapsed_s: float
    plans_per_s: float
    plans_per_s_per_worker: float
    planner_wall_s: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        """A one-paragraph human summary."""
        per = ", ".join(f"{k} {v:.3f} s" for k, v in self.planner_wall_s.items())
        return (f"{self.ran} plans in {self.elapsed_s:.1f} s on {self.backend} with {self.workers} worker(s): "
                f"{self.plans_per_s:.3f} plans/s, {self.plans_per_s_per_worker:.3f} plans/s per worker "
                f"({self.skipped} already done, {self.errors} errors); mean wall time per plan: {per or '-'}")


def _results(tasks: Sequence[Task], config: RunConfig) -> Iterator[TaskResult]:
    if config.backend == "ray":
        return _ray(tasks, str(config.ray_address), int(config.workers))
    if config.backend == "pool":
        return _pool(tasks, int(config.workers))
    return _serial(tasks)


def plan_path(out_dir: Path, row: dict[str, Any]) -> Path:
    """Where the JSON of a row's plan is written."""
    return out_dir / "plans" / str(row["planner"]) / f"{row['scene_id']}__{int(row['start_index']):03d}.json"


def run_tasks(tasks: Sequence[Task], out_dir: str | Path, config: RunConfig = RunConfig(),
              on_result: Callable[[TaskResult], None] | None = None) -> RunSummary:
    """Run the tasks not yet in ``out_dir/plans.csv``; append rows as they finish.

    Returns the throughput summary.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out_dir / "plans.csv")
    done = store.finished_keys()
    digests = {task.key: task.digest() for task in tasks}
    todo = [t for t in tasks if (*t.key, digests[t.key]) not in done]
    workers = max(int(config.workers), 1)
    buffer: list[dict[str, Any]] = []
    last_flush = time.monotonic()
    errors = 0
    wall: dict[str, list[float]] = {}
    started = time.perf_counter()

    def flush() -> None:
        nonlocal last_flush
        store.append(buffer)
        buffer.clear()
        last_flush = time.monotonic()

    log.debug("evaluate: %d tasks, %d already in %s, %d to run on %s with %d worker(s)", len(tasks),
              len(tasks) - len(todo), store.path, len(todo), config.backend, workers)
    bar = _progress(len(todo), config.progress)
    try:
        for result in _results(todo, config) if todo else iter(()):
            row = result.row
            row["task_hash"] = digests[(str(row["planner"]), str(row["scene_id"]), int(row["start_index"]))]
            if config.save_plans and result.plan is not None:
                atomic_write_text(plan_path(out_dir, row), json.dumps(result.plan))
            buffer.append(row)
            errors += row["status"] == ERROR_STATUS
            wall.setdefault(str(row["planner"]), []).append(float(row["wall_time_s"]))
            log.debug("evaluate: %s on %s start %s: %s in %.2f s%s", row["planner"], row["scene_id"],
                      row["start_index"], row["status"], row["wall_time_s"], f" ({row['error']})" if row.get("error") else "")
            if on_result is not None:
                on_result(result)
            bar.update(1)
            if len(buffer) >= config.flush_every or time.monotonic() - last_flush >= config.flush_seconds:
                flush()
    finally:
        flush()
        bar.close()
    elapsed = time.perf_counter() - started
    ran = sum(len(v) for v in wall.values())
    rate = ran / elapsed if elapsed > 0 and ran else 0.0
    summary = RunSummary(backend=config.backend, workers=workers, total=len(tasks), skipped=len(tasks) - len(todo),
                         ran=ran, errors=errors, elapsed_s=elapsed, plans_per_s=rate,
                         plans_per_s_per_worker=rate / workers,
                         planner_wall_s={k: float(np.mean(v)) for k, v in sorted(wall.items())})
    planners = list(dict.fromkeys(t.planner.name for t in tasks))
    scenes = list(dict.fromkeys(t.problem.scene_id for t in tasks))
    store.sort(planners, scenes)
    return summary


def _progress(total: int, enabled: bool) -> Any:
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="evaluate", unit="plan", disable=not enabled, dynamic_ncols=True,
                smoothing=0.1)


def make_tasks(planners: Iterable[PlannerSpec], problems: Iterable[Problem],
               metrics: MetricsConfig = MetricsConfig()) -> list[Task]:
    """Every planner on every problem, ordered by scene so workers reuse loaded scenes."""
    planners = list(planners)
    return [Task(spec, problem, metrics) for problem in problems for spec in planners]


def comparable_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` without the timing columns, for comparing two runs of the same problems."""
    return frame.drop(columns=[c for c in TIMING_COLUMNS if c in frame.columns]).reset_index(drop=True)


def default_workers() -> int:
    """Default pool size: the CPUs this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)
