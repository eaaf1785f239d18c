"""Command line shared by ``python -m training.sac`` / ``training.ppo`` / ``training.ddpg``."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from needlesim.atomic import check_output_dir
from needlesim.training.config import ALGORITHMS, OFF_POLICY, ConfigError, default_config_path, load_config
from needlesim.training.core import EXIT_INTERRUPTED, RunOptions, options_from_run, train
from needlesim.commandline import apply_common_options, bounded_int, common_options, run_cli, run_command
from needlesim.limits import MAX_STARTS_PER_SCENE
from needlesim.training.envs import env_config, is_needle_env, resolve_scene_paths

log = logging.getLogger(__name__)

MAX_THREADS = 256
"""Upper bound of ``--threads`` (torch refuses 0 and a negative count with a RuntimeError)."""
MAX_ENVS = 256
"""Upper bound of ``--n-envs`` (each environment holds its scenes' grids)."""
MAX_VIDEO_EPISODES = 100
"""Upper bound of ``--video-episodes``."""

SECURITY_NOTE = ("Only load models you trust: SB3 .zip files carry pickled Python objects that run "
                 "code when loaded.")


def build_parser(algo: str) -> argparse.ArgumentParser:
    """The argparse parser of ``python -m training.<algo>``."""
    name = algo.upper()
    p = argparse.ArgumentParser(
        prog=f"python -m training.{algo}",
        description=(
            f"Train {name} (stable-baselines3) on the needle-steering environment with the config "
            f"{default_config_path(algo).relative_to(Path(__file__).resolve().parent.parent)} "
            "(--config paper: the FNPG-NH paper's hyperparameters), "
            "then evaluate it on held-out test scenes beside a random policy. "
            "Ctrl-C saves a checkpoint; --resume continues it."
        ),
        epilog=SECURITY_NOTE + " See docs/training.md.",
        parents=[common_options()],
    )
    p.add_argument("--timesteps", type=int, default=None,
                   help="total environment steps to train (default: n_timesteps of the config)")
    p.add_argument("--split", default="train", choices=("train", "test"),
                   help="cohort split to train on (needlesim.anatomy.cohort; default %(default)s); ignored with --scenes")
    p.add_argument("--train-limit", type=int, default=None, help="use only the first N training scenes")
    p.add_argument("--scenes", nargs="+", default=None, metavar="PATH",
                   help="training scene files (.npz) or folders of them, instead of the cohort")
    p.add_argument("--eval-scenes", nargs="+", default=None, metavar="PATH",
                   help="held-out scene files/folders for the final evaluation (default: the cohort's test split)")
    p.add_argument("--eval-limit", type=int, default=10, help="number of held-out test scenes to evaluate on (default %(default)s)")
    p.add_argument("--eval-starts", type=bounded_int(1, MAX_STARTS_PER_SCENE), default=10,
                   help=f"start points per held-out scene, 1-{MAX_STARTS_PER_SCENE:,} (default %(default)s)")
    p.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation")
    p.add_argument("--observation", default=None,
                   help="observation mode of the env: paper (7-D pose), goal (+ target in tip frame, distance), "
                        "clearance (+ clearance probes), full (default: the config's, 'goal')")
    p.add_argument("--seed", type=int, default=0, help="random seed of torch, numpy, the envs and the action noise (default %(default)s)")
    p.add_argument("--n-envs", type=bounded_int(1, MAX_ENVS), default=None,
                   help=f"parallel environments in one DummyVecEnv, 1-{MAX_ENVS} (default: the config's)")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default: runs/<algo>/<date-time>-seed<seed>)")
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda, auto (default %(default)s)")
    p.add_argument("--threads", type=bounded_int(1, MAX_THREADS), default=1,
                   help=f"torch CPU threads, 1-{MAX_THREADS} (1 is fastest for these small networks; default %(default)s)")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its newest checkpoint (with its replay buffer); "
                        "its saved config is used, --timesteps may raise the total")
    p.add_argument("--config", type=Path, default=None,
                   help="another RL-Zoo-style YAML config file, or a shipped one by name: paper (<algo>.yaml: the paper's "
                        "hyperparameters, no demonstrations), demos, vector (<algo>_<name>.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set learning_starts=1000 --set policy_kwargs.net_arch=[64,64] "
                        "--set env_kwargs.start_side=tumor (repeatable)")
    if algo in OFF_POLICY:
        p.add_argument("--her", action="store_true",
                       help="Hindsight Experience Replay (SB3 HerReplayBuffer) on the goal-conditioned env")
    p.add_argument("--checkpoint-freq", type=int, default=10_000, help="save a checkpoint every N steps (default %(default)s)")
    p.add_argument("--video-episodes", type=bounded_int(0, MAX_VIDEO_EPISODES), default=3,
                   help=f"held-out episodes rendered to <out>/videos/*.mp4, 0-{MAX_VIDEO_EPISODES} (0: no video; "
                        "default %(default)s)")
    return p


def _check_flags(args: argparse.Namespace) -> None:
    for flag, value in (("--timesteps", args.timesteps), ("--n-envs", args.n_envs),
                        ("--train-limit", args.train_limit), ("--eval-limit", args.eval_limit),
                        ("--eval-starts", args.eval_starts), ("--threads", args.threads),
                        ("--checkpoint-freq", args.checkpoint_freq)):
        if value is not None and value <= 0:
            raise ConfigError(f"{flag} must be a positive integer, got {value}")
    if args.video_episodes < 0:
        raise ConfigError(f"--video-episodes must be >= 0, got {args.video_episodes}")
    check_device(args.device)
    if args.out is not None:
        check_output_dir(args.out, "--out")


def check_device(device: str) -> None:
    """Refuse a torch device name torch does not know (e.g. ``tpu``) before any work."""
    if device == "auto":
        return
    try:
        torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise ConfigError(f"--device {device!r} is not a torch device ({exc})") from None


def options_from_args(algo: str, args: argparse.Namespace, argv: Sequence[str]) -> RunOptions:
    """Turn parsed flags into RunOptions (resolves the config and the scene files)."""
    _check_flags(args)
    if args.resume is not None:
        return options_from_run(args.resume, args.timesteps, args.device, progress=not args.no_progress)
    overrides = list(args.overrides)
    if args.timesteps is not None:
        overrides.append(f"n_timesteps={args.timesteps}")
    if args.n_envs is not None:
        overrides.append(f"n_envs={args.n_envs}")
    if args.observation is not None:
        overrides.append(f"observation={args.observation}")
    if getattr(args, "her", False):
        overrides.append("her=true")
    config = load_config(algo, args.config, overrides)
    train_scenes: list[Path] = []
    eval_scenes: list[Path] = []
    if is_needle_env(config.env_id):
        env_config(config)  # fail now, not after loading scenes, on a bad --observation
        train_scenes = resolve_scene_paths(args.scenes, args.split, args.train_limit,
                                           "--scenes" if args.scenes else f"--split {args.split}")
        if not args.no_eval:
            eval_scenes = resolve_scene_paths(args.eval_scenes, "test", args.eval_limit,
                                              "--eval-scenes" if args.eval_scenes else "--eval-scenes (cohort test split)")
    out = args.out or Path("runs") / algo / f"{time.strftime('%Y%m%d-%H%M%S')}-seed{args.seed}"
    if (out / "config.yaml").exists():
        raise ConfigError(f"--out: {out} already holds a run; use --resume {out} to continue it, or another --out")
    return RunOptions(
        config=config, out=out, seed=args.seed, device=args.device,
        train_scenes=tuple(train_scenes), eval_scenes=tuple(eval_scenes), eval_starts=args.eval_starts,
        checkpoint_freq=args.checkpoint_freq, video_episodes=args.video_episodes,
        progress=not args.no_progress, command=("python", "-m", f"training.{algo}", *argv),
    )


def main(algo: str, argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m training.<algo>``; returns the process exit code."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {sorted(ALGORITHMS)}")
    argv = list(sys.argv[1:] if argv is None else argv)
    return run_cli(lambda: run_command(f"python -m training.{algo}", lambda: _main(algo, argv)))


def _main(algo: str, argv: list[str]) -> int:
    parser = build_parser(algo)
    args = apply_common_options(parser.parse_args(argv))
    try:
        opts = options_from_args(algo, args, argv)
    except (ConfigError, FileNotFoundError, RuntimeError, ValueError) as exc:
        parser.error(str(exc))
    torch.set_num_threads(args.threads)  # after the checks: torch raises a RuntimeError for a bad count
    log.info("%s: %d steps, %d envs, observation %r%s, seed %d, %d training scenes -> %s", algo.upper(),
             opts.config.n_timesteps, opts.config.n_envs, opts.config.observation,
             ", HER" if opts.config.her else "", opts.seed, len(opts.train_scenes), opts.out)
    result = train(opts)
    print(f"run folder: {result.out}")
    return EXIT_INTERRUPTED if result.status == "interrupted" else 0
