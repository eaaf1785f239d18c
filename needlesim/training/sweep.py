"""``python -m training.sweep``: seed and hyperparameter sweeps of the training core on Ray Tune.

::

    python -m training.sweep --algo ppo --config needlesim/training/configs/ppo_vector.yaml \\
        --space space.yaml --search grid --seeds 3 --timesteps 150000 --out runs/sweeps/ppo

Each trial is one run of :func:`needlesim.training.core.train` (one process, ``--cpus-per-trial``
CPUs; two trials at once fit two cores) on the training scenes less the last ``--val-scenes``,
which are the sweep's validation scenes: every trial reports its success there while it
trains (``--reports`` times), so ``--scheduler asha`` can stop bad trials. ``--out`` gets
``trials.csv``, ``reports.csv``, ``summary.md`` (the best configuration, mean and 95 % CI over
its seeds), ``success_vs_budget.png``, ``sweep.json`` (what the sweep is), ``runs/<trial id>/``
(each trial's usual run folder) and ``tune/`` (Ray Tune's experiment).

Ray: a local Ray on this machine by default, or ``--ray-address auto|HOST:PORT`` to join a
running cluster (docs/training.md, "Sweeps"). Running the same command again resumes the
sweep (``Tuner.restore``); Ctrl-C stops the trials and leaves a sweep that resumes so.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import socket
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from needlesim.atomic import check_output_dir
from needlesim.commandline import apply_common_options, common_options, run_cli
from needlesim.jsonio import jsonable, write_json
from needlesim.training.config import ALGORITHMS, ConfigError, load_config
from needlesim.training.envs import is_needle_env, resolve_scene_paths
from needlesim.training.search_space import SearchSpace, check_on_config, load_space
from needlesim.training.trial import TrialSetup

log = logging.getLogger(__name__)

PROG = "python -m training.sweep"
SEARCHES = ("grid", "random", "optuna")
SCHEDULERS = ("none", "asha")
SWEEP_FILE = "sweep.json"
EXIT_USAGE, EXIT_INTERRUPTED = 2, 130


class SweepError(ValueError):
    """A bad argument or a sweep folder that does not fit the command (one line, names the argument)."""


@dataclass(frozen=True)
class SweepPlan:
    """A checked sweep: what it is (``identity``, stored in ``sweep.json``) and how to run it."""

    out: Path
    space: SearchSpace
    points: tuple[dict[str, Any], ...]  # grid / random: the configurations; optuna: empty
    setup: TrialSetup
    search: str
    samples: int
    seeds: int
    search_seed: int
    scheduler: str
    reduction_factor: float
    ray_address: str | None
    report_only: bool
    num_cpus: int | None
    cpus_per_trial: float
    max_concurrent: int | None
    object_store_mb: int
    verbose: int
    identity: dict[str, Any] = field(default_factory=dict)


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``python -m training.sweep``."""
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Seed and hyperparameter sweeps of the training core on Ray Tune: every trial is one "
                    "training run scored by its success on validation scenes (train-split scenes held out "
                    "from training). Re-running the same command resumes the sweep; Ctrl-C stops it "
                    "resumably. See docs/training.md, 'Sweeps'.",
        parents=[common_options()],
    )
    p.add_argument("--algo", required=True, choices=sorted(ALGORITHMS), help="algorithm to train")
    p.add_argument("--space", required=True, type=Path,
                   help="search space YAML: RL Zoo hyperparameter names -> a list of values, "
                        "{uniform|loguniform|int: [low, high]} or {choice: [...]}")
    p.add_argument("--search", default="random", choices=SEARCHES, help="search algorithm (default %(default)s)")
    p.add_argument("--samples", type=int, default=None,
                   help="configurations to try (default: 8; grid: every point of the grid, or its first N)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per configuration (0 .. K-1; default %(default)s)")
    p.add_argument("--timesteps", type=int, default=None,
                   help="training steps of every trial (default: n_timesteps of the config)")
    p.add_argument("--scheduler", default="none", choices=SCHEDULERS,
                   help="none: every trial trains its budget; asha: stop bad trials at a report (default %(default)s)")
    p.add_argument("--reduction-factor", type=float, default=2.0,
                   help="ASHA: keep the best 1/F of a rung's trials (default %(default)s)")
    p.add_argument("--reports", type=int, default=4,
                   help="validation reports per trial, evenly spaced, the last one at the budget (default %(default)s)")
    p.add_argument("--out", type=Path, default=None, help="sweep folder (default: runs/sweeps/<algo>)")
    p.add_argument("--config", type=Path, default=None,
                   help="base config YAML (RL Zoo format; default: the algorithm's shipped config)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="fixed override of the base config for every trial (repeatable; as training.<algo> --set)")
    p.add_argument("--scenes", nargs="+", default=None, metavar="PATH",
                   help="training scene files/folders (default: the cohort's train split); the last "
                        "--val-scenes of them are the validation scenes")
    p.add_argument("--train-limit", type=int, default=None, help="use only the first N scenes (training + validation)")
    p.add_argument("--val-scenes", type=int, default=4,
                   help="scenes held out from training for the validation metric (default %(default)s)")
    p.add_argument("--eval-starts", type=int, default=10, help="start points per validation scene (default %(default)s)")
    p.add_argument("--search-seed", type=int, default=0, help="seed of the random / Optuna draws (default %(default)s)")
    p.add_argument("--checkpoint-freq", type=int, default=10_000, help="checkpoint every N steps (default %(default)s)")
    p.add_argument("--report-only", action="store_true",
                   help="only rewrite summary.md, reports.csv and the figure from --out's trials.csv (no Ray; "
                        "e.g. while the sweep runs elsewhere)")
    ray_group = p.add_argument_group("Ray")
    ray_group.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                           help="join a running Ray cluster (default: start a local Ray here)")
    ray_group.add_argument("--connect-timeout", type=float, default=10.0,
                           help="seconds to wait for --ray-address HOST:PORT to answer (default %(default)s)")
    ray_group.add_argument("--cpus-per-trial", type=float, default=1.0,
                           help="CPUs each trial reserves (and its torch threads; default %(default)s)")
    ray_group.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    ray_group.add_argument("--max-concurrent", type=int, default=None,
                           help="trials running at once (default: as many as the CPUs allow)")
    ray_group.add_argument("--object-store-mb", type=int, default=256,
                           help="object store of the local Ray, MB (default %(default)s)")
    return p


def _positive(name: str, value: float | None, allow_none: bool = True) -> None:
    if value is None and allow_none:
        return
    if value is None or isinstance(value, bool) or value <= 0:
        raise SweepError(f"{name} must be a positive number, got {value}")


def check_ray_address(address: str, timeout: float) -> None:
    """Fail in at most ``timeout`` seconds, in one line, when nothing answers at ``HOST:PORT``
    (``ray.init`` would retry for a minute). ``auto`` is left to Ray, which fails at once when no
    cluster runs on this machine."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SweepError(f"--ray-address {address!r}: expected auto or HOST:PORT (e.g. 10.0.0.5:6379)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, socket.timeout) else (exc.strerror or str(exc))
        raise SweepError(f"--ray-address {address}: no Ray cluster reachable there ({reason} within "
                         f"{timeout:g} s); start one with 'ray start --head' or leave --ray-address out "
                         f"for a local Ray") from None


def _split_scenes(args: argparse.Namespace) -> tuple[list[Path], list[Path]]:
    """(training scenes, validation scenes): the last ``--val-scenes`` of the training pool."""
    flag = "--scenes" if args.scenes else "--split train (the cohort's train split)"
    try:
        scenes = resolve_scene_paths(args.scenes, "train", args.train_limit, flag)
    except (FileNotFoundError, RuntimeError, ValueError) as exc:
        raise SweepError(str(exc)) from None
    if len(scenes) <= args.val_scenes:
        raise SweepError(f"--val-scenes {args.val_scenes}: needs more scenes than that, {flag} gives {len(scenes)} "
                         f"(at least one must remain for training)")
    return scenes[: -args.val_scenes], scenes[-args.val_scenes:]


def _points(space: SearchSpace, search: str, samples: int | None, seed: int) -> tuple[int, list[dict[str, Any]]]:
    """(number of configurations, the drawn configurations; empty for Optuna, which suggests them)."""
    if search == "grid":
        grid = space.grid()
        n = len(grid) if samples is None else samples
        if n > len(grid):
            raise SweepError(f"--samples {n}: the grid of {space.source} has only {len(grid)} points")
        return n, grid[:n]
    n = 8 if samples is None else samples
    return n, (space.random(n, seed) if search == "random" else [])


def plan_from_args(args: argparse.Namespace, argv: Sequence[str]) -> SweepPlan:
    """Check every argument (space, config, scenes, Ray address) and build the plan; no Ray yet."""
    _positive("--samples", args.samples)
    for name in ("--seeds", "--reports", "--val-scenes", "--eval-starts", "--checkpoint-freq",
                 "--cpus-per-trial", "--connect-timeout", "--object-store-mb", "--reduction-factor"):
        _positive(name, getattr(args, name[2:].replace("-", "_")), allow_none=False)
    for name in ("--timesteps", "--train-limit", "--num-cpus", "--max-concurrent"):
        _positive(name, getattr(args, name[2:].replace("-", "_")))
    if args.reduction_factor <= 1:
        raise SweepError(f"--reduction-factor must be > 1, got {args.reduction_factor}")
    if args.ray_address is not None:
        check_ray_address(args.ray_address, args.connect_timeout)
    out = Path(args.out) if args.out is not None else Path("runs") / "sweeps" / args.algo
    try:
        check_output_dir(out, "--out")
        overrides = list(args.overrides) + ([f"n_timesteps={args.timesteps}"] if args.timesteps else [])
        base = load_config(args.algo, args.config, overrides)
        if not is_needle_env(base.env_id):
            raise SweepError(f"--config: a sweep trains on the needle env, not {base.env_id!r}")
        space = load_space(args.space, args.algo)
        mapping = base.to_mapping()
        check_on_config(space, args.algo, base.env_id, mapping)
        samples, points = _points(space, args.search, args.samples, args.search_seed)
    except (ConfigError, ValueError) as exc:
        raise SweepError(str(exc)) from None
    train_scenes, val_scenes = _split_scenes(args)
    timesteps = int(mapping["n_timesteps"])
    report_every = max(-(-timesteps // args.reports), 1)
    setup = TrialSetup(
        algo=args.algo, env_id=base.env_id, base=mapping,
        train_scenes=tuple(str(p.resolve()) for p in train_scenes), val_scenes=tuple(str(p.resolve()) for p in val_scenes),
        runs_dir=str((out / "runs").resolve()), eval_starts=args.eval_starts, report_every=report_every,
        checkpoint_freq=args.checkpoint_freq, threads=max(int(args.cpus_per_trial), 1),
        command=(*PROG.split(), *argv),
    )
    identity = jsonable({
        "algo": args.algo, "space": [[d.name, d.kind, list(d.values)] for d in space.dimensions],
        "base_config": mapping, "search": args.search, "samples": samples, "seeds": args.seeds,
        "search_seed": args.search_seed, "scheduler": args.scheduler, "reduction_factor": args.reduction_factor,
        "reports": args.reports, "train_scenes": list(setup.train_scenes), "val_scenes": list(setup.val_scenes),
        "eval_starts": args.eval_starts,
    })
    return SweepPlan(
        out=out, space=space, points=tuple(points), setup=setup, search=args.search, samples=samples,
        seeds=args.seeds, search_seed=args.search_seed, scheduler=args.scheduler,
        reduction_factor=args.reduction_factor, ray_address=args.ray_address, report_only=args.report_only,
        num_cpus=args.num_cpus,
        cpus_per_trial=args.cpus_per_trial, max_concurrent=args.max_concurrent,
        object_store_mb=args.object_store_mb, verbose=0 if args.quiet else 1, identity=identity,
    )


def claim_folder(plan: SweepPlan) -> bool:
    """Write ``sweep.json`` into a new sweep folder, or check that an existing one holds this
    very sweep; returns whether it is a resume. Raises SweepError naming what differs."""
    path = plan.out / SWEEP_FILE
    if path.is_file():
        stored = json.loads(path.read_text())
        stored.pop("command", None)
        wanted = json.loads(json.dumps(plan.identity))
        if stored != wanted:
            differ = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
            raise SweepError(f"--out {plan.out} holds another sweep (it differs in: {', '.join(differ)}); "
                             f"re-run its own command to resume it, or choose another --out")
        return True
    if plan.out.is_dir() and any(plan.out.iterdir()):
        raise SweepError(f"--out {plan.out} is not empty and holds no sweep ({SWEEP_FILE}); choose another --out")
    write_json(path, {**plan.identity, "command": shlex.join(plan.setup.command)}, indent=2)
    return False


def run_sweep(plan: SweepPlan) -> int:
    """Run (or resume) a checked sweep and write its outputs; returns the exit code (130 when
    interrupted with unfinished trials)."""
    from needlesim.training import sweep_results

    if plan.report_only:
        if not (plan.out / SWEEP_FILE).is_file() or not (plan.out / sweep_results.TRIALS_FILE).is_file():
            raise SweepError(f"--report-only: {plan.out} holds no sweep with a {sweep_results.TRIALS_FILE} yet")
        claim_folder(plan)  # the same sweep, or a one-line error naming what differs
        return write_report(plan)
    try:  # lazy: Ray Tune takes seconds to import and is needed only once the arguments are checked
        from needlesim.training import sweep_tune
    except ImportError as exc:
        raise SweepError(f"the sweep needs the 'ray' extra ({exc}): pip install 'needlesim[ray]'") from None
    resumed = claim_folder(plan)
    log.info("%s sweep of %s: %d configurations x %d seeds, %d steps each, %d training + %d validation scenes -> %s",
             "resuming the" if resumed else "starting a", plan.setup.algo.upper(), plan.samples, plan.seeds,
             plan.setup.base["n_timesteps"], len(plan.setup.train_scenes), len(plan.setup.val_scenes), plan.out)
    try:
        started_here = sweep_tune.connect(plan.ray_address, plan.num_cpus, plan.object_store_mb)
    except sweep_tune.RayConnectError as exc:
        raise SweepError(str(exc)) from None
    try:
        sweep_tune.run_tuner(plan.out, plan.setup, search=plan.search, space=plan.space, points=plan.points,
                             seeds=plan.seeds, samples=plan.samples, search_seed=plan.search_seed,
                             scheduler_name=plan.scheduler, reduction_factor=plan.reduction_factor,
                             cpus_per_trial=plan.cpus_per_trial, max_concurrent=plan.max_concurrent,
                             verbose=plan.verbose)
    finally:
        sweep_tune.shutdown(started_here)
    return write_report(plan)


def write_report(plan: SweepPlan) -> int:
    """Write the summary, the reports table and the figure from ``trials.csv``; print where they
    are; returns 130 when trials are unfinished (the command resumes them), else 0."""
    from needlesim.training import sweep_results

    trials = sweep_results.read_trials(plan.out / sweep_results.TRIALS_FILE)
    command = shlex.join(a for a in plan.setup.command if a != "--report-only")
    info = sweep_results.SweepInfo(
        algo=plan.setup.algo, names=plan.space.names, timesteps=int(plan.setup.base["n_timesteps"]),
        seeds=plan.seeds, search=plan.search, scheduler=plan.scheduler, val_scenes=len(plan.setup.val_scenes),
        eval_starts=plan.setup.eval_starts, command=command)
    sweep_results.write_outputs(plan.out, trials, info)
    unfinished = int((trials["status"] == "unfinished").sum())
    print(f"sweep folder: {plan.out} ({len(trials)} trials; summary: {plan.out / sweep_results.SUMMARY_FILE})")
    if unfinished:
        print(f"{unfinished} trials unfinished; run the same command again to resume:\n  {command}")
        return EXIT_INTERRUPTED
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m training.sweep``; returns the process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return run_cli(lambda: _main(argv))


def _main(argv: list[str]) -> int:
    args = apply_common_options(build_parser().parse_args(argv))
    try:
        plan = plan_from_args(args, argv)
        return run_sweep(plan)
    except SweepError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE

if __name__ == "__main__":
    raise SystemExit(main())
