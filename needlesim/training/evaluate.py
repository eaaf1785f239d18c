"""``python -m needlesim.training.evaluate MODEL_DIR``: held-out evaluation of a saved model (e.g. ``needlesim/data/models/sac``).

Reads ``MODEL_DIR/config.yaml`` (written by every run) for the algorithm and the env config, loads
``MODEL_DIR/model.zip`` with its spaces checked against that env, and prints the trained-vs-random
table on the cohort's test split (or ``--eval-scenes``). Only load models you trust: SB3 zips carry
pickled code.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from needlesim.commandline import apply_common_options, common_options, run_cli, run_command
from needlesim.training import envs
from needlesim.training.core import read_run_config
from needlesim.training.heldout import format_table, heldout_evaluation, sample_eval_starts, write_json
from needlesim.training.loading import load_model_dir


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    return run_cli(lambda: run_command("python -m needlesim.training.evaluate", lambda: _main(argv)))


def _main(argv: Sequence[str] | None) -> int:
    p = argparse.ArgumentParser(prog="python -m needlesim.training.evaluate", description=__doc__,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                parents=[common_options()])
    p.add_argument("model_dir", type=Path, help="folder with model.zip and config.yaml (a run or needlesim/data/models/<algo>)")
    p.add_argument("--eval-scenes", nargs="+", default=None, metavar="PATH", help="held-out scene files/folders")
    p.add_argument("--eval-limit", type=int, default=10, help="number of cohort test scenes")
    p.add_argument("--eval-starts", type=int, default=10, help="start points per scene")
    p.add_argument("--json", type=Path, default=None, help="also write the report to this JSON file")
    args = apply_common_options(p.parse_args(argv))
    try:
        if args.eval_limit <= 0 or args.eval_starts <= 0:
            raise ValueError("--eval-limit and --eval-starts must be positive integers")
        doc = read_run_config(args.model_dir, "MODEL_DIR")
        scenes = envs.resolve_scene_paths(args.eval_scenes, "test", args.eval_limit,
                                          "--eval-scenes" if args.eval_scenes else "--eval-scenes (cohort test split)")
        model, env = load_model_dir(args.model_dir, scenes)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        p.error(str(exc))
    envs.preload_scenes(env, not args.no_progress, "loading held-out scenes")
    starts = sample_eval_starts(env, args.eval_starts)
    report, _ = heldout_evaluation(model, env, starts)
    print(f"{doc['algo'].upper()} from {args.model_dir}: {len(scenes)} scenes x {args.eval_starts} starts\n")
    print(format_table({"trained": report["trained"], "random": report["random"]}))
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
