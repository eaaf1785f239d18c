"""SB3 callbacks: needle-steering episode metrics, a progress bar, safe checkpoints, Ctrl-C handling."""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from tqdm import tqdm

from needlesim.atomic import atomic_output

CHECKPOINT_PREFIX = "model"
_CKPT_RE = re.compile(rf"^{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")


class EpisodeStats:
    """Rolling outcome statistics of the last ``window`` finished episodes."""

    def __init__(self, window: int = 100) -> None:
        self.window = window
        self.episodes: deque[dict[str, float]] = deque(maxlen=window)
        self.total_episodes = 0

    def add(self, record: dict[str, float]) -> None:
        """Record one finished episode (keys: success, collision, out_of_bounds, clearance, ...)."""
        self.episodes.append(record)
        self.total_episodes += 1

    def mean(self, key: str) -> float:
        """Mean of ``key`` over the window (NaN when no episode has it)."""
        values = [e[key] for e in self.episodes if key in e and np.isfinite(e[key])]
        return float(np.mean(values)) if values else float("nan")


class NeedleMetricsCallback(BaseCallback):
    """Logs episode reward, length, success, collision and clearance rates to TensorBoard (``needle/*``).

    Reads the env's info keys ``is_success``, ``termination`` and ``clearance``; Monitor's
    ``info["episode"]`` gives reward and length. Environments lacking a key simply do not log it.
    """

    def __init__(self, stats: EpisodeStats, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.stats = stats
        self._min_clear: np.ndarray | None = None
        self._sum_clear: np.ndarray | None = None
        self._n_clear: np.ndarray | None = None

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._min_clear = np.full(n, np.inf)
        self._sum_clear = np.zeros(n)
        self._n_clear = np.zeros(n)

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals.get("infos", [])
        dones = self.locals.get("dones", np.zeros(len(infos), dtype=bool))
        for i, info in enumerate(infos):
            c = info.get("clearance")
            if c is not None and np.isfinite(c):
                self._min_clear[i] = min(self._min_clear[i], float(c))
                self._sum_clear[i] += float(c)
                self._n_clear[i] += 1
            if dones[i]:
                self.stats.add(self._episode_record(i, info))
                self._min_clear[i], self._sum_clear[i], self._n_clear[i] = np.inf, 0.0, 0
                self._log()
        return True

    def _episode_record(self, i: int, info: dict[str, Any]) -> dict[str, float]:
        rec: dict[str, float] = {}
        if "episode" in info:
            rec["reward"] = float(info["episode"]["r"])
            rec["length"] = float(info["episode"]["l"])
        if "is_success" in info:
            rec["success"] = float(bool(info["is_success"]))
        if "termination" in info:
            term = info["termination"]
            rec["collision"] = float(term == "obstacle")
            rec["out_of_bounds"] = float(term == "out_of_bounds")
        if self._n_clear[i] > 0:
            rec["min_clearance"] = float(self._min_clear[i])
            rec["mean_clearance"] = float(self._sum_clear[i] / self._n_clear[i])
        return rec

    def _log(self) -> None:
        names = {
            "reward": "ep_reward",
            "length": "ep_length",
            "success": "success_rate",
            "collision": "collision_rate",
            "out_of_bounds": "out_of_bounds_rate",
            "mean_clearance": "mean_clearance_mm",
            "min_clearance": "min_clearance_mm",
        }
        for key, name in names.items():
            value = self.stats.mean(key)
            if np.isfinite(value):
                self.logger.record(f"needle/{name}", value)
        self.logger.record("needle/episodes", self.stats.total_episodes)


class ProgressCallback(BaseCallback):
    """tqdm progress bar (steps, rate, ETA) with a live success/collision-rate line."""

    def __init__(self, stats: EpisodeStats, total_timesteps: int, disable: bool = False) -> None:
        super().__init__(0)
        self.stats = stats
        self.total_timesteps = total_timesteps
        self.disable = disable
        self.bar: tqdm | None = None
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.model.num_timesteps
        self.bar = tqdm(total=self.total_timesteps, initial=self._last, unit="step",
                        dynamic_ncols=True, disable=self.disable, mininterval=0.5, smoothing=0.05)

    def _on_step(self) -> bool:
        assert self.bar is not None
        if self.model.num_timesteps > self.bar.total:  # PPO ends on a whole rollout
            self.bar.total = self.model.num_timesteps
        self.bar.update(self.model.num_timesteps - self._last)
        self._last = self.model.num_timesteps
        if self.n_calls % 50 == 0:
            self.bar.set_postfix_str(self.status_line(), refresh=False)
        return True

    def status_line(self) -> str:
        """'success 42% collision 10% (last 100 ep, 1234 total)'."""
        s, c = self.stats.mean("success"), self.stats.mean("collision")
        n = len(self.stats.episodes)
        if n == 0:
            return "no episode finished yet"
        parts = []
        if np.isfinite(s):
            parts.append(f"success {s:.0%}")
        if np.isfinite(c):
            parts.append(f"collision {c:.0%}")
        r = self.stats.mean("reward")
        if np.isfinite(r):
            parts.append(f"reward {r:.0f}")
        return " ".join(parts) + f" (last {n} ep, {self.stats.total_episodes} total)"

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(self.status_line(), refresh=False)
            self.bar.close()


SET_PREFIX = "step_"
_SET_RE = re.compile(rf"^{SET_PREFIX}(\d+)$")
MODEL_FILE, BUFFER_FILE, VECNORMALIZE_FILE = "model.zip", "replay_buffer.pkl", "vecnormalize.pkl"


@dataclass(frozen=True)
class CheckpointSet:
    """One checkpoint: the model and, where the run has them, its replay buffer and VecNormalize
    statistics (``None`` when absent from the set)."""

    steps: int
    model: Path
    replay_buffer: Path | None
    vecnormalize: Path | None

    def complete_for(self, needs_buffer: bool, needs_vecnormalize: bool) -> bool:
        """Whether this set holds everything a resume of such a run needs."""
        return (self.model.is_file() and (not needs_buffer or self.replay_buffer is not None)
                and (not needs_vecnormalize or self.vecnormalize is not None))


def set_folder(directory: Path, steps: int) -> Path:
    """``<directory>/step_<steps>``: the folder of one checkpoint set."""
    return Path(directory) / f"{SET_PREFIX}{steps}"


def checkpoint_path(directory: Path, steps: int) -> Path:
    """``<directory>/step_<steps>/model.zip``."""
    return set_folder(directory, steps) / MODEL_FILE


def replay_buffer_path(directory: Path, steps: int) -> Path:
    """``<directory>/step_<steps>/replay_buffer.pkl``."""
    return set_folder(directory, steps) / BUFFER_FILE


def vecnormalize_path(directory: Path, steps: int) -> Path:
    """``<directory>/step_<steps>/vecnormalize.pkl``."""
    return set_folder(directory, steps) / VECNORMALIZE_FILE


def _existing(path: Path) -> Path | None:
    return path if path.is_file() else None


def checkpoint_sets(directory: Path) -> list[CheckpointSet]:
    """Every checkpoint set in ``directory``, oldest first.

    Sets are folders ``step_<steps>`` (renamed into place whole, so a set folder is never
    half-written). Checkpoints of older versions (flat ``model_<steps>_steps.zip`` files with
    ``model_replay_buffer_<steps>_steps.pkl`` and ``model_vecnormalize_<steps>_steps.pkl``
    beside them) are listed too.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found: dict[int, CheckpointSet] = {}
    for entry in directory.iterdir():
        if (match := _CKPT_RE.match(entry.name)) and entry.is_file():
            steps = int(match.group(1))
            found.setdefault(steps, CheckpointSet(
                steps, entry,
                _existing(directory / f"{CHECKPOINT_PREFIX}_replay_buffer_{steps}_steps.pkl"),
                _existing(directory / f"{CHECKPOINT_PREFIX}_vecnormalize_{steps}_steps.pkl")))
    for entry in directory.iterdir():
        if (match := _SET_RE.match(entry.name)) and (entry / MODEL_FILE).is_file():
            steps = int(match.group(1))
            found[steps] = CheckpointSet(steps, entry / MODEL_FILE, _existing(entry / BUFFER_FILE),
                                         _existing(entry / VECNORMALIZE_FILE))
    return [found[steps] for steps in sorted(found)]


def list_checkpoints(directory: Path) -> list[tuple[int, Path]]:
    """Checkpoints in ``directory`` as ``(steps, model path)``, oldest first."""
    return [(c.steps, c.model) for c in checkpoint_sets(directory)]


def newest_complete(directory: Path, needs_buffer: bool, needs_vecnormalize: bool) -> CheckpointSet | None:
    """The newest set holding everything a resume needs (older complete sets count when a
    newer one lacks a part, e.g. after a crash of an older version mid-checkpoint)."""
    for candidate in reversed(checkpoint_sets(directory)):
        if candidate.complete_for(needs_buffer, needs_vecnormalize):
            return candidate
    return None


def save_model_atomic(model: BaseAlgorithm, path: Path) -> Path:
    """``model.save`` to a temporary file in the same folder, then rename over ``path``."""
    path = Path(path)
    with atomic_output(path) as tmp:
        model.save(tmp)
    return path


def remove_unfinished_sets(directory: Path) -> list[Path]:
    """Delete the temporary set folders (``.step_*``) a killed run left behind.

    A retired set (``.step_<n>.<hex>.old``, moved aside while its replacement was renamed in)
    whose ``step_<n>`` is missing is put back instead.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed = []
    for entry in sorted(directory.iterdir()):
        if entry.name.startswith(f".{SET_PREFIX}") and entry.name.endswith(".old") and entry.is_dir():
            original = directory / entry.name[1:].split(".")[0]
            if not original.exists():
                entry.rename(original)
                continue
        if entry.name.startswith(f".{SET_PREFIX}") and entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def save_checkpoint(model: BaseAlgorithm, directory: Path, keep_replay_buffers: int = 1) -> Path:
    """Save model + replay buffer (if any) + VecNormalize statistics (if any) as one set.

    The three files go into a temporary folder ``.step_<steps>.<hex>`` that is renamed to
    ``step_<steps>`` when all are written, so a set is either complete or absent (a kill at
    any moment leaves the previous sets intact). Replay buffers of SB3 are pickled whole
    (hundreds of MB for a 1e6 buffer), so those of older sets are deleted once the new set
    is in place; the small model files are all kept. Returns the model's path.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    steps = model.num_timesteps
    final = set_folder(directory, steps)
    staging = directory / f".{final.name}.{secrets.token_hex(4)}"
    staging.mkdir()
    try:
        model.save(staging / MODEL_FILE)
        if getattr(model, "replay_buffer", None) is not None:
            model.save_replay_buffer(staging / BUFFER_FILE)  # type: ignore[attr-defined]
        vec_normalize = model.get_vec_normalize_env()
        if vec_normalize is not None:
            vec_normalize.save(str(staging / VECNORMALIZE_FILE))
        _fsync_folder(staging)
        if final.exists():  # the final save at the step count of the last periodic one
            retired = directory / f".{final.name}.{secrets.token_hex(4)}.old"
            final.rename(retired)
            staging.rename(final)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            staging.rename(final)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    sets = [c for c in checkpoint_sets(directory) if c.replay_buffer is not None]
    for old in sets[:-keep_replay_buffers] if keep_replay_buffers > 0 else sets:
        old.replay_buffer.unlink(missing_ok=True)  # type: ignore[union-attr]
    return final / MODEL_FILE


def _fsync_folder(folder: Path) -> None:
    """Flush a set's files to disk before the rename publishes it."""
    for entry in folder.iterdir():
        with open(entry, "rb") as handle:
            os.fsync(handle.fileno())


class SafeCheckpointCallback(CheckpointCallback):
    """SB3 ``CheckpointCallback`` writing checkpoint sets and keeping only the newest replay buffer.

    Off-policy algorithms call ``on_step`` after ``env.step`` but before storing that step's
    transition in the replay buffer, so a checkpoint taken there would miss it and a resumed
    run would lack one transition per resume. For models with a replay buffer the save is
    therefore deferred to the end of the rollout (after the transition is stored; every
    step for SAC/DDPG's ``train_freq`` of one step).
    """

    def _init_callback(self) -> None:
        super()._init_callback()
        self._due = False

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            if getattr(self.model, "replay_buffer", None) is not None:
                self._due = True
            else:
                save_checkpoint(self.model, Path(self.save_path))
        return True

    def _on_rollout_end(self) -> None:
        if self._due:
            self._due = False
            save_checkpoint(self.model, Path(self.save_path))


class GracefulInterrupt(BaseCallback):
    """Turns the first Ctrl-C (SIGINT) into a clean stop at the next step; a second one aborts."""

    def __init__(self) -> None:
        super().__init__(0)
        self.interrupted = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.interrupted:
            raise KeyboardInterrupt
        self.interrupted = True
        tqdm.write("\nCtrl-C: finishing this step, saving a checkpoint (press again to abort) ...")

    def _on_training_start(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def _on_training_end(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _on_step(self) -> bool:
        return not self.interrupted


class PeriodicEvaluation(BaseCallback):
    """Calls ``evaluate(model)`` every ``every`` environment steps (at the end of the rollout that
    crosses the step) and hands ``(num_timesteps, metrics)`` to ``report``, up to (not at)
    ``total`` steps.

    The sweep (``needlesim.training.trial``) uses it to report held-out success on validation
    scenes while a trial trains, so that a scheduler (ASHA) can stop bad trials early. No
    evaluation is made at the end of training: the run's own final evaluation follows.
    """

    def __init__(self, every: int, total: int, evaluate: Callable[[BaseAlgorithm], dict[str, float]],
                 report: Callable[[int, dict[str, float]], None]) -> None:
        super().__init__(0)
        if every <= 0:
            raise ValueError(f"PeriodicEvaluation: every must be a positive number of steps, got {every}")
        self.every = int(every)
        self.total = int(total)
        self.evaluate = evaluate
        self.report = report
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        steps = self.model.num_timesteps
        if self._next <= steps < self.total:
            self._next = (steps // self.every + 1) * self.every
            self.report(steps, self.evaluate(self.model))
