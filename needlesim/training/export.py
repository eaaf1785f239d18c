"""``python -m needlesim.training.export RUN_DIR DEST``: copy a finished run's model and its records to ``DEST``.

Used to ship trained policies in ``models/<algo>/``: ``model.zip``, ``config.yaml`` (hyperparameters,
env config, observation mode, seed, scenes), ``summary.json`` (seed, timesteps, wall time, held-out
numbers), ``evaluation.json``/``evaluation.md`` and a ``README.md`` made from them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from needlesim.atomic import atomic_output
from needlesim.training.heldout import format_table, write_text

FILES = ("model.zip", "config.yaml", "summary.json", "evaluation.json", "evaluation.md")


def load_lines(algo: str) -> list[str]:
    """The README's "load it" paragraph: one line giving the model and a matching env
    (tests/test_policies.py runs that line for every shipped model)."""
    return [
        "Load it with an environment it fits, in one line (trusted files only: SB3 zips carry pickled code):",
        "",
        "```python",
        f"import needlesim; model, env = needlesim.load_policy({algo!r})  # env: gym.make with config.yaml's env config",
        "```",
        "",
        "then `action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)`. `load_policy` also takes a",
        "run folder of `python -m training.<algo>`, and `scenes=` (default: the scene shipped in the package).",
        "",
    ]


def readme(run: Path, command: str | None = None) -> str:
    """README.md text of an exported model, from the run's config, summary and evaluation."""
    doc = yaml.safe_load((run / "config.yaml").read_text())
    summary = json.loads((run / "summary.json").read_text())
    algo = doc["algo"]
    cmd = command or " ".join(doc.get("command") or [f"python -m training.{algo}"])
    h = summary.get("heldout") or {}
    lines = [
        f"# {algo.upper()} needle-steering policy",
        "",
        f"Trained by `{cmd}` (seed {summary['seed']}, {summary['timesteps']} steps, "
        f"{summary['n_envs']} envs, observation `{summary['observation']}`"
        f"{', HER' if summary.get('her') else ''}) on {summary['train_scenes']} scenes of the cohort's train split, "
        f"in {summary['train_wall_time_s'] / 60:.1f} min of training ({summary['steps_per_s']} steps/s) on a 2-core CPU machine "
        f"shared with other jobs.",
        "",
        *load_lines(algo),
        f"Evaluate it again: `python -m needlesim.training.evaluate needlesim/data/models/{algo}`.",
        "",
        "`config.yaml` holds the hyperparameters, the env config (observation mode) and the scenes;",
        "`summary.json` the training log summary; `evaluation.json` every held-out episode.",
        "",
    ]
    if h:
        ev = json.loads((run / "evaluation.json").read_text())
        lines += [
            f"Held-out evaluation ({h['episodes']} episodes: {len(ev['eval_scenes'])} test scenes x "
            f"{ev['eval_starts_per_scene']} start points), trained vs random policy:",
            "",
            format_table({"trained": h["trained"], "random": h["random"]}),
            "",
        ]
    return "\n".join(lines)


def export(run: Path, dest: Path, command: str | None = None) -> Path:
    """Copy ``FILES`` of ``run`` into ``dest`` (each via a temporary name) and write README.md."""
    run, dest = Path(run), Path(dest)
    missing = [f for f in FILES if not (run / f).is_file()]
    if missing:
        raise FileNotFoundError(f"RUN_DIR {run}: missing {missing} (is the run finished and evaluated?)")
    dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        with atomic_output(dest / name) as tmp:
            shutil.copyfile(run / name, tmp)
    write_text(dest / "README.md", readme(run, command))
    return dest


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m needlesim.training.export", description=__doc__)
    p.add_argument("run", type=Path, help="finished run folder")
    p.add_argument("dest", type=Path, help="destination folder, e.g. needlesim/data/models/sac")
    p.add_argument("--command", default=None, help="command line to show in README.md (default: the run's)")
    args = p.parse_args(argv)
    try:
        out = export(args.run, args.dest, args.command)
    except FileNotFoundError as exc:
        p.error(str(exc))
    print(f"exported {args.run} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
