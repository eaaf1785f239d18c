"""``needlesim evaluate --protocol noisy``: the open problems executed M times per mode under noise.

Example (what ``results/noisy`` holds; see its README)::

    needlesim evaluate --protocol noisy --executions 20 --problems-from results/full \\
        --policies sac ppo ddpg ppo-noisy=runs/ppo_vec_noisy_s0 --out results/noisy

The modes, the columns of ``noisy.csv`` and the report: :mod:`needlesim.evaluation.noisy_protocol`.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path
from typing import Any, Callable

from needlesim.commandline import bounded_float, bounded_int
from needlesim.limits import MAX_STARTS_PER_SCENE, MAX_SUBJECTS, MAX_TIME_LIMIT_S

__all__ = ["add_noisy_arguments", "noisy_command", "run_noisy"]


def add_noisy_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--protocol noisy`` flags of ``needlesim evaluate``."""
    group = parser.add_argument_group("--protocol noisy")
    group.add_argument("--executions", type=bounded_int(1, MAX_STARTS_PER_SCENE), default=20, metavar="M",
                       help=f"executions per open problem and mode, 1-{MAX_STARTS_PER_SCENE:,} (default 20)")
    group.add_argument("--noise", default="default", metavar="PRESET|JSON",
                       help="execution noise: a preset (default: 'default') or a JSON mapping of its parameters")
    group.add_argument("--tissue-model", default="uniform", metavar="uniform|labels|JSON",
                       help="tissue model of the needle (default uniform; labels needs scenes with tissue classes)")
    group.add_argument("--replan-every", type=bounded_int(1, 1000), default=1, metavar="K",
                       help="steps between replans, 1-1000 (default 1)")
    group.add_argument("--replan-time-limit", type=bounded_float(0.0, MAX_TIME_LIMIT_S, low_open=True), default=0.5, metavar="S",
                       help="time limit of each replan, s (default 0.5)")
    group.add_argument("--policies", nargs="*", default=["sac", "ppo", "ddpg"], metavar="NAME[=FOLDER]",
                       help="closed-loop policies: shipped names or NAME=run folder (default sac ppo ddpg)")
    group.add_argument("--problems-from", default="open", metavar="open|DIR",
                       help="open (default): the open protocol's problems of the cohort's test scenes "
                            "(--starts-per-scene per scene, default 2; screening cached in --out); or a fixed-start "
                            "results folder (starts.csv, oracle.csv, e.g. results/full) whose open problems are run")
    group.add_argument("--max-scenes", type=bounded_int(1, MAX_SUBJECTS), default=None, metavar="N",
                       help="only the first N scenes (size the run to the machine)")


def _mapping_or_name(text: str, flag: str) -> Any:
    if text.lstrip().startswith("{"):
        try:
            return json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"{flag}: not valid JSON ({error})") from None
    return text


def _policies(items: list[str]) -> tuple[tuple[str, str], ...]:
    pairs = []
    for item in items:
        name, _, source = item.partition("=")
        if not name:
            raise ValueError(f"--policies: {item!r} needs a name (NAME or NAME=FOLDER)")
        pairs.append((name, source or name))
    if len({name for name, _ in pairs}) != len(pairs):
        raise ValueError(f"--policies lists a name twice: {' '.join(items)}")
    return tuple(pairs)


def noisy_command(args: argparse.Namespace) -> str:
    """The command that reproduces a ``--protocol noisy`` run."""
    words = ["needlesim", "evaluate", "--protocol", "noisy", "--executions", str(args.executions),
             "--noise", args.noise, "--tissue-model", args.tissue_model, "--replan-every", str(args.replan_every),
             "--replan-time-limit", f"{args.replan_time_limit:g}", "--problems-from", args.problems_from,
             "--seed", str(args.seed), "--policies", *args.policies]
    if args.max_scenes is not None:
        words += ["--max-scenes", str(args.max_scenes)]
    if args.starts_per_scene is not None:
        words += ["--starts-per-scene", str(args.starts_per_scene)]
    if args.report_only:
        words.append("--report-only")
    return " ".join(shlex.quote(w) for w in words + ["--out", args.out])


def run_noisy(args: argparse.Namespace, out: Path, info: dict[str, Any],
              append_run: Callable[[Path, dict[str, Any]], None]) -> int:
    """Run (unless ``--report-only``) and report the noisy protocol into ``out``."""
    # lazy: keeps `needlesim --help` fast (loads FCL, pandas, torch)
    from needlesim.evaluation.noisy_protocol import (
        NoisyConfig, fixed_start_open_problems, read_noisy_rows, run_noisy_protocol, write_noisy_report)

    info = {**info, "command": noisy_command(args), "protocol": "noisy"}
    if not args.report_only:
        if args.max_scenes is not None and args.max_scenes < 1:
            raise ValueError(f"--max-scenes must be >= 1, got {args.max_scenes}")
        config = NoisyConfig(executions=args.executions, execution_noise=_mapping_or_name(args.noise, "--noise"),
                             tissue_model=_mapping_or_name(args.tissue_model, "--tissue-model"),
                             replan_every=args.replan_every, replan_time_limit=args.replan_time_limit,
                             policies=_policies(args.policies), seed=args.seed)
        if args.problems_from == "open":
            from needlesim.evaluation.open_protocol import open_problems  # lazy: the anatomy pipeline

            per_scene = args.starts_per_scene if args.starts_per_scene is not None else 2
            problems = open_problems("test", seed=args.seed, per_scene=per_scene, limit=args.max_scenes,
                                     cache=out / "open_screening", progress=not args.no_progress)
        else:
            problems = fixed_start_open_problems(args.problems_from, args.max_scenes)
        print(f"needlesim evaluate --protocol noisy: {len(problems)} open problem(s) x {config.executions} "
              f"execution(s) x (open-loop, replan, {len(config.policies)} closed-loop) -> {out}")
        run_noisy_protocol(problems, out, config, progress=not args.no_progress)
        append_run(out, {**info, "problems": len(problems), "executions": config.executions})
    frame = read_noisy_rows(out / "noisy.csv")
    runs = json.loads((out / "run.json").read_text(encoding="utf-8")).get("runs", []) if (out / "run.json").is_file() else []
    commands = [f"command: `{run['command']}` ({run.get('started_utc', '')}, {run.get('machine', '')})"
                for run in runs if run.get("protocol") == "noisy"] or [f"command: `{info['command']}`"]
    written = write_noisy_report(frame, out, provenance=commands)
    print(f"wrote {', '.join(str(p) for p in written.values())}")
    return 0
