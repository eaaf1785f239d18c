"""The one training core shared by ``training.sac``, ``training.ppo`` and ``training.ddpg``.

``train(RunOptions)`` builds the vectorised env, the SB3 model (or resumes one from a checkpoint,
replay buffer included), trains with the callbacks of :mod:`needlesim.training.callbacks`, saves the final
model, evaluates it on held-out scenes beside a random policy, and writes everything into one
run folder::

    <out>/config.yaml        config actually used (hyperparameters, env config, seed, scenes, command)
    <out>/model.zip          final model
    <out>/checkpoints/       step_<steps>/ sets: model.zip (+ vecnormalize.pkl, + the newest replay_buffer.pkl)
    <out>/tb/                TensorBoard logs (rollout/*, train/*, needle/*)
    <out>/progress_<n>.csv   the same scalars as CSV
    <out>/evaluation.json    held-out evaluation, trained vs random, per episode too
    <out>/evaluation.md      the evaluation table
    <out>/videos/*.mp4       a few held-out episodes (needlesim.render.record_plan)
    <out>/summary.json       seed, timesteps, wall time, steps/s, held-out numbers
"""

from __future__ import annotations

import json
import logging
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import stable_baselines3
import torch
import yaml
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.noise import (
    ActionNoise,
    NormalActionNoise,
    OrnsteinUhlenbeckActionNoise,
    VectorizedActionNoise,
)
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from needlesim.atomic import remove_stray_temporaries
from needlesim.training import envs
from needlesim.training.callbacks import (
    EpisodeStats,
    GracefulInterrupt,
    NeedleMetricsCallback,
    ProgressCallback,
    SafeCheckpointCallback,
    CheckpointSet,
    newest_complete,
    remove_unfinished_sets,
    save_checkpoint,
    save_model_atomic,
)
from needlesim.training.demonstrations import (
    DemoConfig,
    DemoReplayBuffer,
    apply_demonstrations,
    generate_demonstrations,
)
from needlesim.training.config import ALGORITHMS, OFF_POLICY, TrainConfig, config_from_mapping
from needlesim.training.heldout import (
    EVAL_SEED,
    format_table,
    heldout_evaluation,
    sample_eval_starts,
    write_json,
    write_text,
)
from needlesim.training.loading import check_spaces, load_model
from needlesim.networks import CUSTOM_POLICIES, activation_class

log = logging.getLogger(__name__)

EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class RunOptions:
    """Everything one training run needs besides the algorithm config."""

    config: TrainConfig
    out: Path
    seed: int = 0
    device: str = "auto"
    train_scenes: tuple[Path, ...] = ()
    eval_scenes: tuple[Path, ...] = ()
    eval_starts: int = 5
    checkpoint_freq: int = 10_000
    video_episodes: int = 3
    progress: bool = True
    resume: bool = False
    command: tuple[str, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class RunResult:
    """What a run produced."""

    out: Path
    status: str  # "completed" or "interrupted"
    num_timesteps: int
    summary: dict[str, Any]


def action_noise(config: TrainConfig, n_actions: int, n_envs: int) -> ActionNoise | None:
    """The config's exploration noise (OU or Gaussian), vectorised over ``n_envs``."""
    if config.noise_type is None:
        return None
    mean, sigma = np.zeros(n_actions), config.noise_std * np.ones(n_actions)
    if config.noise_type == "ornstein-uhlenbeck":
        kw = {k: float(v) for k, v in config.noise_kwargs.items()}
        unknown = set(kw) - {"theta", "dt"}
        if unknown:
            raise ValueError(f"noise_kwargs: unknown keys {sorted(unknown)} for Ornstein-Uhlenbeck (theta, dt)")
        base: ActionNoise = OrnsteinUhlenbeckActionNoise(mean, sigma, **kw)
    else:
        base = NormalActionNoise(mean, sigma)
    return VectorizedActionNoise(base, n_envs) if n_envs > 1 else base


def sb3_policy_kwargs(config: TrainConfig) -> dict[str, Any]:
    """``policy_kwargs`` with activation names replaced by torch classes."""
    kw = dict(config.policy_kwargs)
    if "activation_fn" in kw:
        kw["activation_fn"] = activation_class(kw["activation_fn"])
    return kw


def build_model(config: TrainConfig, env: VecEnv, seed: int, device: str = "auto") -> BaseAlgorithm:
    """A fresh SB3 model of ``config.algo`` with the config's hyperparameters on ``env``."""
    cls = ALGORITHMS[config.algo]
    policy: Any = CUSTOM_POLICIES.get(config.policy, config.policy)
    kwargs: dict[str, Any] = dict(config.hyperparams)
    if config.algo in OFF_POLICY:
        kwargs["action_noise"] = action_noise(config, int(np.prod(env.action_space.shape)), env.num_envs)
        if config.her:
            if policy == "MlpPolicy":
                policy = "MultiInputPolicy"
            kwargs["replay_buffer_class"] = HerReplayBuffer
            # The needle env's compute_reward needs each transition's info (events, step start).
            kwargs["replay_buffer_kwargs"] = {"copy_info_dict": True, **config.her_kwargs}
        fraction = DemoConfig.from_mapping(config.demonstrations).demo_fraction if config.demonstrations else 0.0
        if fraction > 0:  # demonstrations kept apart, a fixed share of every batch
            kwargs["replay_buffer_class"] = DemoReplayBuffer
            kwargs["replay_buffer_kwargs"] = {"demo_fraction": fraction}
    return cls(policy, env, policy_kwargs=sb3_policy_kwargs(config), seed=seed, device=device, verbose=0, **kwargs)


def make_logger(out: Path, start_step: int) -> Logger:
    """TensorBoard (``<out>/tb``) + CSV (``<out>/progress_<start_step>.csv``) logger."""
    tb = out / "tb"
    tb.mkdir(parents=True, exist_ok=True)
    return Logger(str(out), [TensorBoardOutputFormat(str(tb)), CSVOutputFormat(str(out / f"progress_{start_step}.csv"))])


def config_document(opts: RunOptions, env_config: dict[str, Any] | None) -> dict[str, Any]:
    """The content of ``<out>/config.yaml``."""
    return {
        "algo": opts.config.algo,
        "seed": opts.seed,
        "env_id": opts.config.env_id,
        "hyperparameters": opts.config.to_mapping(),
        "env_config": env_config,
        "train_scenes": [str(p) for p in opts.train_scenes],
        "eval_scenes": [str(p) for p in opts.eval_scenes],
        "eval_starts": opts.eval_starts,
        "eval_seed": EVAL_SEED,
        "checkpoint_freq": opts.checkpoint_freq,
        "device": opts.device,
        "command": list(opts.command),
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "torch": str(torch.__version__),
            "numpy": str(np.__version__),
        },
    }


def read_run_config(out: Path, flag: str = "--resume") -> dict[str, Any]:
    """Read ``<out>/config.yaml`` written by a previous run (``flag`` names the argument in errors)."""
    path = Path(out) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{flag}: {str(out)!r} is not a run or model folder (no config.yaml)")
    return yaml.safe_load(path.read_text())


def options_from_run(out: Path, n_timesteps: int | None = None, device: str | None = None,
                     progress: bool = True) -> RunOptions:
    """RunOptions to resume the run in ``out`` (optionally with a new total ``n_timesteps``)."""
    doc = read_run_config(out)
    mapping = dict(doc["hyperparameters"])
    if n_timesteps is not None:
        mapping["n_timesteps"] = n_timesteps
    config = config_from_mapping(doc["algo"], doc["env_id"], mapping)
    return RunOptions(
        config=config, out=Path(out), seed=int(doc["seed"]), device=device or doc.get("device", "auto"),
        train_scenes=tuple(Path(p) for p in doc["train_scenes"]),
        eval_scenes=tuple(Path(p) for p in doc["eval_scenes"]), eval_starts=int(doc["eval_starts"]),
        checkpoint_freq=int(doc["checkpoint_freq"]), progress=progress, resume=True,
        command=tuple(sys.argv),
    )


def resume_checkpoint(opts: RunOptions) -> CheckpointSet | None:
    """The newest checkpoint set of ``opts.out`` that holds everything the run needs (model,
    its replay buffer for off-policy algorithms, VecNormalize statistics when normalising);
    None when the run was stopped before its first complete checkpoint."""
    folder = opts.out / "checkpoints"
    remove_unfinished_sets(folder)
    return newest_complete(folder, opts.config.algo in OFF_POLICY, bool(opts.config.normalize))


def _normalized(env: VecEnv, opts: RunOptions, cfg: TrainConfig) -> VecNormalize:
    """Wrap ``env`` in VecNormalize (rewards only); on resume, restore the saved running statistics."""
    chosen = resume_checkpoint(opts) if opts.resume else None
    if chosen is not None:
        return VecNormalize.load(str(chosen.vecnormalize), env)
    gamma = float(cfg.hyperparams.get("gamma", 0.99))
    return VecNormalize(env, gamma=gamma, **dict(cfg.normalize))


def _resume_model(opts: RunOptions, env: VecEnv) -> BaseAlgorithm:
    chosen = resume_checkpoint(opts)
    if chosen is None:  # stopped before the first checkpoint: nothing was kept, start over
        log.warning("--resume: no complete checkpoint in %s yet; starting over from the run's saved config",
                    opts.out / "checkpoints")
        return build_model(opts.config, env, opts.seed, opts.device)
    steps, path = chosen.steps, chosen.model
    model = load_model(path, env, opts.config.algo, opts.device, for_training=True)
    if opts.config.algo in OFF_POLICY:
        model.load_replay_buffer(chosen.replay_buffer)
        model.action_noise = action_noise(opts.config, int(np.prod(env.action_space.shape)), env.num_envs)
    model.set_random_seed(opts.seed + steps)
    log.info("resuming %s/%s at %d steps%s", path.parent.name, path.name, steps,
             " with its replay buffer" if opts.config.algo in OFF_POLICY else "")
    return model


def run_completed(out: Path) -> bool:
    """Whether the run in ``out`` finished (its summary says so and its final model exists)."""
    path = out / "summary.json"
    try:
        status = json.loads(path.read_text()).get("status") if path.is_file() else None
    except (OSError, ValueError):
        status = None
    return status == "completed" and (out / "model.zip").is_file()


def train(opts: RunOptions, extra_callbacks: Sequence[BaseCallback] = ()) -> RunResult:
    """Train (or resume) one run and evaluate it; see the module docstring for the folder layout.

    ``extra_callbacks`` run after the trainer's own (e.g. the sweep's periodic validation report)."""
    cfg = opts.config
    out = Path(opts.out)
    needle = envs.is_needle_env(cfg.env_id)
    env = envs.make_vec_env(cfg, opts.train_scenes if needle else None, opts.seed)
    log.debug("train: %s on %s (%d scene files), %d envs, observation %s, seed %d, device %s, %d steps to %s",
              cfg.algo, cfg.env_id, len(opts.train_scenes), env.num_envs, cfg.observation, opts.seed, opts.device,
              cfg.n_timesteps, out)
    if needle:
        envs.preload_scenes(env, opts.progress, "loading training scenes")
    env_cfg = envs.env_config(cfg).to_dict() if needle else None
    if cfg.normalize:
        env = _normalized(env, opts, cfg)
    if opts.resume:
        remove_stray_temporaries(out)
        model = _resume_model(opts, env)
    else:
        model = build_model(cfg, env, opts.seed, opts.device)
        # The run folder appears only once the config has built a model (a bad device or
        # hyperparameter leaves nothing behind to block --out or --resume).
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "config.yaml", yaml.safe_dump(config_document(opts, env_cfg), sort_keys=False))
    start = model.num_timesteps
    remaining = cfg.n_timesteps - start
    finishing = opts.resume and remaining <= 0 and not run_completed(out)
    if remaining <= 0 and not finishing:
        raise ValueError(f"--timesteps: the run already has {start} steps >= {cfg.n_timesteps}; pass a larger --timesteps")
    model.set_logger(make_logger(out, start))
    demo_record = None
    if needle and cfg.demonstrations and not opts.resume:  # on resume the replay buffer holds them already
        demo_record = _learn_from_demonstrations(model, env, opts, out)
    stats = EpisodeStats(window=100)
    interrupt = GracefulInterrupt()
    callbacks = CallbackList([
        NeedleMetricsCallback(stats),
        ProgressCallback(stats, cfg.n_timesteps, disable=not opts.progress),
        SafeCheckpointCallback(max(opts.checkpoint_freq // env.num_envs, 1), str(out / "checkpoints")),
        interrupt,
        *extra_callbacks,
    ])
    load_at_start = os.getloadavg()[0]
    t0 = time.perf_counter()
    if finishing:  # killed after its last checkpoint: only the final model, evaluation and summary remain
        log.info("--resume: training reached %d steps; finishing the run", start)
    else:
        model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=not opts.resume,
                    log_interval=1 if cfg.algo == "ppo" else 10, progress_bar=False)
    wall = time.perf_counter() - t0
    done_steps = model.num_timesteps - start
    log.debug("train: %d steps in %.1f s (%.0f steps/s), %d episodes, success %s over the last 100",
              done_steps, wall, done_steps / wall if wall > 0 else 0.0, stats.total_episodes, stats.mean("success"))
    if not finishing:
        save_checkpoint(model, out / "checkpoints")
    summary: dict[str, Any] = {
        "algo": cfg.algo, "seed": opts.seed, "observation": cfg.observation, "her": cfg.her,
        "n_envs": cfg.n_envs, "timesteps": model.num_timesteps, "target_timesteps": cfg.n_timesteps,
        "train_wall_time_s": round(wall, 2), "steps_per_s": round(done_steps / wall, 1) if wall > 0 else None,
        "train_episodes": stats.total_episodes,
        "train_success_rate_last100": stats.mean("success"),
        "train_collision_rate_last100": stats.mean("collision"),
        "train_scenes": len(opts.train_scenes),
        # 1-minute load average at the start and end of training: wall times compare only at a similar load
        "load_average": [round(load_at_start, 2), round(os.getloadavg()[0], 2)],
    }
    if demo_record is not None:
        summary["demonstrations"] = demo_record
        summary["train_wall_time_s"] = round(wall + demo_record["total_seconds"], 2)
    if interrupt.interrupted:
        summary["status"] = "interrupted"
        write_json(out / "summary.json", summary)
        log.warning("interrupted at %d steps; checkpoint saved in %s\ncontinue with: python -m training.%s --resume %s",
                    model.num_timesteps, out / "checkpoints", cfg.algo, out)
        env.close()
        return RunResult(out, "interrupted", model.num_timesteps, summary)
    save_model_atomic(model, out / "model.zip")
    env.close()
    summary["status"] = "completed"
    if needle and opts.eval_scenes:
        summary["heldout"] = _evaluate_and_record(model, opts, out)
    write_json(out / "summary.json", summary)
    return RunResult(out, "completed", model.num_timesteps, summary)


def _learn_from_demonstrations(model: BaseAlgorithm, env: VecEnv, opts: RunOptions, out: Path) -> dict[str, Any]:
    """Make the planner demonstrations on the training scenes (``<out>/demonstrations.npz``) and
    apply them to the fresh ``model`` (:mod:`needlesim.training.demonstrations`); their time is part
    of the run's training time."""
    t0 = time.perf_counter()
    demo_config = DemoConfig.from_mapping(opts.config.demonstrations)
    single = envs.make_env(opts.config, opts.train_scenes)
    demos = generate_demonstrations(single, demo_config, progress=opts.progress, starts=envs.start_pool(env))
    single.close()
    demos.save(out / "demonstrations.npz")
    record = apply_demonstrations(model, env, demos, demo_config, seed=opts.seed)
    record["total_seconds"] = round(time.perf_counter() - t0, 2)
    log.info("demonstrations: %d transitions from %d plans, applied in %.1f s", record["transitions"],
             record["replayed"], record["total_seconds"])
    return record


def _evaluate_and_record(model: BaseAlgorithm, opts: RunOptions, out: Path) -> dict[str, Any]:
    """Held-out evaluation (JSON + printed table) and the MP4 of a few episodes."""
    env = envs.make_env(opts.config, opts.eval_scenes)
    check_spaces(model, env, "trained model")
    envs.preload_scenes(env, opts.progress, "loading held-out scenes")
    starts = sample_eval_starts(env, opts.eval_starts)
    t0 = time.perf_counter()
    report, plans = heldout_evaluation(model, env, starts)
    report["eval_wall_time_s"] = round(time.perf_counter() - t0, 2)
    report["eval_scenes"] = [str(p) for p in opts.eval_scenes]
    report["eval_starts_per_scene"] = opts.eval_starts
    write_json(out / "evaluation.json", report)
    table = format_table({"trained": report["trained"], "random": report["random"]})
    header = (f"Held-out evaluation: {opts.config.algo.upper()}, {len(opts.eval_scenes)} test scenes x "
              f"{opts.eval_starts} starts ({len(starts)} episodes)\n\n")
    write_text(out / "evaluation.md", header + table + "\n")
    print("\n" + header + table)
    videos = _record_videos(env, starts, plans, opts.video_episodes, out / "videos")
    env.close()
    if videos:
        log.info("videos: %s", ", ".join(str(v) for v in videos))
    return {"trained": report["trained"], "random": report["random"], "episodes": len(starts)}


def _record_videos(env: Any, starts: list[tuple[int, np.ndarray]], plans: list[Any], n: int,
                   folder: Path) -> list[Path]:
    """One MP4 per held-out episode (the first ``n``) by ``needlesim.render.record_plan``."""
    if n <= 0:
        return []
    try:  # lazy: MuJoCo is heavy and needed only when videos are asked for
        from needlesim.render import record_plan
    except ImportError as exc:
        log.warning("no video: needlesim.render.record_plan is not available (%s)", exc)
        return []
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, ((scene_index, _), plan) in enumerate(list(zip(starts, plans))[:n]):
        path = folder / f"heldout_{k:02d}_scene{scene_index}_{plan.status}.mp4"
        try:
            paths.append(record_plan(env.unwrapped.get_scene(scene_index), plan, path, orbit_frames=12))
        except Exception as exc:  # rendering needs an OpenGL context; the training results stand without it
            log.warning("no video: rendering failed (%s: %s)", type(exc).__name__, exc)
            break
    return paths
