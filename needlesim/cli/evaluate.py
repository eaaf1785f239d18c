"""``needlesim evaluate``: the paper's benchmark (section IV) from the command line.

Example (the full benchmark: 68 test scenes x 10 starts per planner)::

    needlesim evaluate --planners rrt ddpg sac ppo straight --scenes test \\
        --starts-per-scene 10 --workers 2 --out results/full

Re-running the same command continues an interrupted run. ``--report-only`` rebuilds the
tables, statistics, plots and report from an existing ``plans.csv``. The solvability
oracle's verdict on every problem is written to ``oracle.csv``; the report gives success
against the problems it leaves open.

``--protocol open`` keeps the fixed-start protocol but draws, per scene, the first starts of
the paper's start region that the oracle does not prove unsolvable
(:mod:`needlesim.evaluation.open_protocol`; ``screening.csv`` says how many each scene has);
``--quick`` uses it, so its few problems can be solved::

    needlesim evaluate --protocol open --scenes test --out results/open

``--protocol entry`` runs the entry-search protocol instead
(:mod:`needlesim.evaluation.entry_protocol`): per scene, every planner searches the entry
region (``--entry-region``, ``--entry-cone``, ``--candidates``) and returns its best plan::

    needlesim evaluate --protocol entry --planners straight rrt sac --scenes test --out results/entry
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import platform
import shlex
import subprocess
import time
from pathlib import Path
from typing import Any
from dataclasses import asdict
from needlesim import __version__
from needlesim.cli.evaluate_noisy import add_noisy_arguments, run_noisy
from needlesim.commandline import bounded_float, bounded_int, choice_of
from needlesim.limits import MAX_CANDIDATES, MAX_STARTS_PER_SCENE, MAX_TIME_LIMIT_S, check_memory
from needlesim.planners.base import PLANNER_NAMES
import numpy

log = logging.getLogger(__name__)

DEFAULT_PLANNERS = ("rrt", "ddpg", "sac", "ppo", "straight")
DEFAULT_SEED = 2023
QUICK = {"scenes": "test:2", "starts_per_scene": 2, "rrt_time_limit": 2.0}
BYTES_PER_PLAN = 16_384
"""Generous memory estimate per planned problem (its task, row and problem objects), checked
against the available memory before the starts are drawn."""
PROTOCOLS = ("paper", "open", "entry", "noisy")


def protocol_of(args: argparse.Namespace) -> str:
    """The protocol a run uses: ``--protocol``, else ``open`` with ``--quick``, else ``paper``."""
    chosen = getattr(args, "protocol", None)
    return chosen or ("open" if getattr(args, "quick", False) else "paper")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` to the ``needlesim`` parser."""
    parser = subparsers.add_parser(
        "evaluate", help="run the planning benchmark and write tables, statistics, plots and a report",
        description="Run every planner on the same start points of every scene (paper section IV), "
        "validate and measure each plan, and write plans.csv, starts.csv, tables, statistics, box plots "
        "and report.md into --out. Resumable: re-run the same command to continue.")
    parser.add_argument("--planners", nargs="+", default=None, metavar="NAME",
                        type=choice_of(PLANNER_NAMES, "planner"),
                        help=f"planner names (default: {' '.join(DEFAULT_PLANNERS)}, skipping policies "
                             "without a model file)")
    parser.add_argument("--scenes", nargs="+", default=None, metavar="SCENES",
                        help="'test' (default: the cohort's 68 test scenes), 'train', 'test:N' (its first N), default (the shipped scene), "
                             "or scene files / folders of .npz scenes")
    parser.add_argument("--starts-per-scene", type=bounded_int(1, MAX_STARTS_PER_SCENE), default=None, metavar="N",
                        help=f"start points per scene, the same for every planner, 1-{MAX_STARTS_PER_SCENE:,} "
                             "(default 10, paper)")
    parser.add_argument("--rrt-time-limit", type=bounded_float(0.0, MAX_TIME_LIMIT_S, low_open=True), default=None,
                        metavar="S",
                        help="time limit per plan of the OMPL planners, s (default: OMPLConfig's)")
    parser.add_argument("--planner-option", action="append", default=[], metavar="NAME.KEY=VALUE",
                        help="extra planner config field, e.g. sac.model_path=models/sac.zip; repeatable")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED,
                        help=f"seed of the start points and of the planners that draw: OMPL, fastrrt, aorrt, rcs, "
                        f"<algo>-sampled, <algo>-search (default {DEFAULT_SEED})")
    parser.add_argument("--side", default="either", choices=("either", "left", "right", "tumor"),
                        help="start region side (default: either, as the paper)")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel workers (default: the CPUs available; 0 runs in this process)")
    parser.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT|local",
                        help="run on a Ray cluster instead of the local pool ('local' starts one here)")
    parser.add_argument("--population", default="success", choices=("success", "common", "valid", "all"),
                        help="plans that enter the metric tables and tests (default: successful ones; "
                             "common: only problems every planner solved)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test: 2 test scenes x 2 open starts (--protocol open), RRT limit 2 s "
                             "(explicit flags win)")
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--no-save-plans", action="store_true", help="do not write each plan as JSON")
    parser.add_argument("--report-only", action="store_true", help="only rebuild the outputs from plans.csv")
    parser.add_argument("--protocol", default=None, choices=PROTOCOLS,
                        help="paper: fixed starts (section IV, default); open: fixed starts the solvability oracle "
                             "does not prove unsolvable (default with --quick); entry: every planner searches the "
                             "entry region of each scene and returns its best plan; noisy: the open problems executed "
                             "--executions times per mode (open-loop, replan, closed-loop) under execution noise")
    parser.add_argument("--open-candidates", type=bounded_int(1, MAX_CANDIDATES), default=None, metavar="N",
                        help=f"--protocol open: candidate starts looked at per scene before it counts as short, "
                             f"1-{MAX_CANDIDATES:,} (default 2000)")
    parser.add_argument("--entry-region", default="paper", metavar="paper|tumor-side|x0,x1,y0,y1",
                        help="--protocol entry: the entry region (default: the paper's)")
    parser.add_argument("--entry-cone", type=float, default=0.0, metavar="DEG",
                        help="--protocol entry: cone of insertion directions around inferior, degrees (default 0)")
    parser.add_argument("--candidates", type=bounded_int(1, MAX_CANDIDATES), default=64, metavar="K",
                        help=f"--protocol entry: candidate entries per scene, 1-{MAX_CANDIDATES:,} (default 64)")
    add_noisy_arguments(parser)
    parser.set_defaults(func=run_evaluate)


def parse_option(text: str) -> tuple[str, str, Any]:
    """``"sac.model_path=models/sac.zip"`` -> ``("sac", "model_path", "models/sac.zip")``.

    Values are Python literals where they parse as one (numbers, True, None), else strings.
    """
    name, dot, rest = text.partition(".")
    key, equals, raw = rest.partition("=")
    if not (dot and equals and name and key):
        raise ValueError(f"--planner-option must look like NAME.KEY=VALUE, got {text!r}")
    try:
        value: Any = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    return name, key, value


def planner_specs(names: list[str], *, rrt_time_limit: float | None, seed: int, options: list[str]) -> list:
    """One :class:`PlannerSpec` per name with its options (OMPL planners get the time limit and
    seed, fastrrt/aorrt/rcs and the sampled and search policy planners the seed)."""
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy, pandas)
    from needlesim.evaluation.runner import PlannerSpec
    from needlesim.planners import OMPL_ALGORITHMS, PLANNER_NAMES
    from needlesim.planners.base import SAMPLED_POLICY_PLANNERS, SEARCH_ALGORITHMS, SEARCH_POLICY_PLANNERS

    if len(set(names)) != len(names):
        raise ValueError(f"--planners lists a name twice: {' '.join(names)}")
    unknown = [n for n in names if n not in PLANNER_NAMES]
    if unknown:
        raise ValueError(f"--planners: unknown {', '.join(unknown)}; choose from {', '.join(PLANNER_NAMES)}")
    extra: dict[str, dict[str, Any]] = {n: {} for n in names}
    for text in options:
        name, key, value = parse_option(text)
        if name not in extra:
            raise ValueError(f"--planner-option {text!r} names planner {name!r}, which is not in --planners")
        extra[name][key] = value
    specs = []
    for name in names:
        kwargs = dict(extra[name])
        if name in OMPL_ALGORITHMS:
            kwargs.setdefault("seed", seed)
            if rrt_time_limit is not None:
                kwargs.setdefault("time_limit", float(rrt_time_limit))
        elif name in SEARCH_ALGORITHMS:
            kwargs.setdefault("seed", seed)  # fastrrt/aorrt/rcs keep their own time limit (1 s)
        elif name in SAMPLED_POLICY_PLANNERS + SEARCH_POLICY_PLANNERS:
            # the policies' draws, and the search's fastrrt fallback, seeded as fastrrt is: the
            # fallback then repeats the very search of this run's fastrrt
            kwargs.setdefault("seed", seed)
        specs.append(PlannerSpec(name, tuple(sorted(kwargs.items()))))
    return specs


def scene_paths(items: list[str]) -> list[str]:
    """Resolve ``--scenes``: cohort splits (``test``, ``train``, ``test:N``) or files/folders."""
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.env.scene_sources import resolve_sources

    paths: list[str] = []
    for item in items:
        split, _, limit = item.partition(":")
        if split in ("test", "train") and not Path(item).exists():
            # lazy: keeps `needlesim --help` fast
            from needlesim.anatomy.cohort import cohort_scene_paths

            if limit and not limit.isdigit():
                raise ValueError(f"--scenes {item!r}: the count after ':' must be a positive integer")
            paths += [str(p) for p in cohort_scene_paths(split, limit=int(limit) if limit else None)]
        else:
            paths += [str(p) for p in resolve_sources(item)]
    if not paths:
        raise ValueError("--scenes selects no scene")
    return paths


def command_line(args: argparse.Namespace) -> str:
    """The ``needlesim evaluate`` command that reproduces ``args`` (flags at non-default values)."""
    words = ["needlesim", "evaluate"]
    for flag in ("planners", "scenes"):
        if getattr(args, flag):
            words += [f"--{flag}", *getattr(args, flag)]
    for flag in ("starts_per_scene", "rrt_time_limit", "workers", "ray_address"):
        if getattr(args, flag) is not None:
            words += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    for option in args.planner_option:
        words += ["--planner-option", option]
    words += ["--seed", str(args.seed)]
    if args.side != "either":
        words += ["--side", args.side]
    if args.population != "success":
        words += ["--population", args.population]
    protocol = protocol_of(args)
    if protocol == "entry":
        words += ["--protocol", protocol, "--entry-region", str(args.entry_region),
                  "--entry-cone", f"{args.entry_cone:g}", "--candidates", str(args.candidates)]
    elif protocol == "open" and getattr(args, "protocol", None):
        words += ["--protocol", protocol]
    if getattr(args, "open_candidates", None) is not None:
        words += ["--open-candidates", str(args.open_candidates)]
    for flag in ("quick", "no_save_plans", "no_progress", "report_only"):
        if getattr(args, flag):
            words.append(f"--{flag.replace('_', '-')}")
    words += ["--out", args.out]
    return " ".join(shlex.quote(w) for w in words)


def provenance(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Command, seed, machine and versions of this run."""
    # lazy: keeps `needlesim --help` fast
    import pandas


    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=5, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {"command": command, "seed": args.seed, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": _cpu_model(),
            "platform": platform.platform(), "cpus": _cpus(), "python": platform.python_version(),
            "needlesim": __version__, "git_commit": commit, "numpy": numpy.__version__, "pandas": pandas.__version__}


def _cpu_model() -> str:
    """The CPU model name (from /proc/cpuinfo on Linux), else the platform's machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.lower().startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({platform.machine()})"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cpus() -> int:
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy, pandas)
    from needlesim.evaluation.runner import default_workers

    return default_workers()


def _append_run(out: Path, record: dict[str, Any]) -> None:
    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import atomic_write_text

    path = out / "run.json"
    runs = json.loads(path.read_text(encoding="utf-8")).get("runs", []) if path.exists() else []
    runs.append(record)
    atomic_write_text(path, json.dumps({"runs": runs}, indent=1))


def _buildable(specs: list, *, explicit: bool) -> list:
    """Build each planner once before any work. A planner that cannot be built (e.g. a policy
    whose model file does not exist) is an error when named in ``--planners`` and is skipped,
    with a notice, when it came from the default list."""
    kept = []
    for spec in specs:
        try:
            spec.build()
        except Exception as error:  # noqa: BLE001 - reported as a usage error or a notice
            if explicit:
                raise ValueError(f"planner {spec.name!r} cannot be built: {error}") from error
            log.warning("needlesim evaluate: skipping %s: %s", spec.name, error)
            continue
        kept.append(spec)
    if not kept:
        raise ValueError("no planner can be built; name the planners with --planners")
    return kept


def _provenance_lines(out: Path) -> tuple[str, ...]:
    """One line per recorded run of ``out/run.json``: command, start, machine, commit, throughput."""
    path = out / "run.json"
    runs = json.loads(path.read_text(encoding="utf-8")).get("runs", []) if path.exists() else []
    lines = []
    for number, run in enumerate(runs, start=1):
        summary = run.get("summary", {})
        lines.append(f"run {number} ({run.get('started_utc')}, git {run.get('git_commit') or '?'}, "
                     f"{run.get('machine')}, {run.get('cpus')} CPUs, Python {run.get('python')}): "
                     f"`{run.get('command')}`; {summary.get('ran', 0)} {summary.get('unit', 'plans')} in "
                     f"{summary.get('elapsed_s', 0.0):.0f} s, {summary.get('plans_per_s', 0.0):.3f} "
                     f"{summary.get('unit', 'plans')}/s on {summary.get('backend')} with "
                     f"{summary.get('workers')} worker(s)")
    return tuple(lines)


def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of ``needlesim evaluate``; returns the exit code."""
    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import check_output_dir, exclusive_folder

    out = check_output_dir(args.out, "--out")
    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    if args.open_candidates is not None and protocol_of(args) != "open":
        raise ValueError("--open-candidates applies only to --protocol open")
    results_file = {"entry": "entry.csv", "noisy": "noisy.csv"}.get(protocol_of(args), "plans.csv")
    if args.report_only and not (out / results_file).is_file():
        raise ValueError(f"--report-only: {out} holds no {results_file} to report on")
    with exclusive_folder(out, "--out"):  # a second evaluation into the same folder is refused
        return _evaluate_into(args, out)


def _evaluate_into(args: argparse.Namespace, out: Path) -> int:
    """:func:`run_evaluate` once it holds the output folder."""
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy, pandas)
    from needlesim.evaluation.oracle import load_or_compute_verdicts, read_verdicts
    from needlesim.evaluation.problems import load_or_draw_starts, problems_from_starts
    from needlesim.evaluation.open_protocol import read_screening, shortfall_lines, unplanned_lines
    from needlesim.evaluation.report import ReportConfig, write_outputs
    from needlesim.evaluation.runner import ResultStore, RunConfig, default_workers, make_tasks, run_tasks

    protocol = protocol_of(args)
    if protocol == "noisy":  # issue 25: needlesim.cli.evaluate_noisy
        return run_noisy(args, out, provenance(args, command_line(args)), _append_run)
    entry_protocol = protocol == "entry"
    info = provenance(args, command_line(args))
    names = list(args.planners or DEFAULT_PLANNERS)
    if entry_protocol:
        return _run_entry(args, out, info, names)
    if not args.report_only:
        quick = QUICK if args.quick else {}
        scenes = args.scenes or [quick.get("scenes", "test")]
        starts_n = args.starts_per_scene if args.starts_per_scene is not None else quick.get("starts_per_scene", 10)
        limit = args.rrt_time_limit if args.rrt_time_limit is not None else quick.get("rrt_time_limit")
        if starts_n < 1:
            raise ValueError(f"--starts-per-scene must be >= 1, got {starts_n}")
        workers = default_workers() if args.workers is None else args.workers
        specs = planner_specs(names, rrt_time_limit=limit, seed=args.seed, options=args.planner_option)
        specs = _buildable(specs, explicit=args.planners is not None)
        paths = scene_paths(scenes)
        check_memory(BYTES_PER_PLAN * len(specs) * len(paths) * starts_n,
                     f"{len(specs)} planner(s) x {len(paths)} scene(s) x {starts_n:,} start(s)")
        extra: dict[str, Any] = {}
        if protocol == "open":
            screening = _open_screening(args, out, paths, starts_n)
            starts = screening.starts
            extra = {"protocol": "open", "open_screening": _screening_record(screening)}
        else:
            if (out / "screening.csv").exists():
                raise ValueError(f"{out} holds a --protocol open run (screening.csv); use another --out folder")
            starts = load_or_draw_starts(out / "starts.csv", paths, starts_n, args.seed, side=args.side)
        tasks = make_tasks(specs, problems_from_starts(starts))
        log.info("needlesim evaluate: %d planner(s) x %d scene(s) x up to %d start(s) = %d plans -> %s",
                 len(specs), len(paths), starts_n, len(tasks), out)
        try:
            summary = run_tasks(tasks, out, RunConfig(workers=workers, ray_address=args.ray_address,
                                                      save_plans=not args.no_save_plans,
                                                      progress=not args.no_progress))
        except ImportError as error:
            log.error("needlesim evaluate: error: %s", error)
            return 2
        print(summary.describe(), flush=True)
        _append_run(out, {**info, "planners": [asdict(s) for s in specs], "scenes": len(paths),
                          "starts_per_scene": starts_n, **extra, "summary": asdict(summary)})
        load_or_compute_verdicts(out / "oracle.csv", problems_from_starts(starts), progress=not args.no_progress)
    plans = ResultStore(out / "plans.csv").load()
    oracle = read_verdicts(out / "oracle.csv") if (out / "oracle.csv").exists() else None
    notes: tuple[str, ...] = ()
    if (out / "screening.csv").exists():
        screened = read_screening(out / "screening.csv")
        notes = (*shortfall_lines(screened), *unplanned_lines(screened, plans["scene_id"].unique()))
    written = write_outputs(plans, out, ReportConfig(population=args.population, provenance=_provenance_lines(out),
                                                     oracle=oracle, problem_notes=notes))
    errors = int((plans["status"] == "error").sum())
    print(f"wrote {len(written)} files; report: {written['report_md']}"
          + (f"; {errors} plan(s) ended in an error (re-run to retry)" if errors else ""))
    return 0


def _open_screening(args: argparse.Namespace, out: Path, paths: list[str], per_scene: int) -> Any:
    """``--protocol open``: the screened starts (:func:`~needlesim.evaluation.open_protocol.load_or_screen`);
    warns about every scene short of open starts and refuses a run with none at all."""
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy, pandas)
    from needlesim.evaluation.open_protocol import DEFAULT_MAX_CANDIDATES, load_or_screen

    candidates = DEFAULT_MAX_CANDIDATES if args.open_candidates is None else args.open_candidates
    if candidates < per_scene:
        raise ValueError(f"--open-candidates must be >= the starts per scene ({per_scene}), got {candidates}")
    screening = load_or_screen(out, paths, per_scene, args.seed, side=args.side, max_candidates=candidates,
                               progress=not args.no_progress)
    for row in screening.short.itertuples():
        log.warning("needlesim evaluate --protocol open: scene %s has %d of %d open starts%s", row.scene_id,
                    int(row.kept), per_scene, f" ({row.note})" if row.note else "")
    if not len(screening.starts):
        raise ValueError(f"--protocol open: none of the {len(paths)} scene(s) has a start in its start region (side "
                         f"{args.side}) that the solvability oracle leaves open, among {candidates} candidates each; "
                         f"see {out / 'screening.csv'}")
    return screening


def _screening_record(screening: Any) -> dict[str, Any]:
    """What ``run.json`` records of the open protocol's screening."""
    short = screening.short
    return {"problems": int(len(screening.starts)), "scenes": int(len(screening.screening)),
            "candidates": int(screening.screening["candidates"].sum()),
            "short_scenes": [{"scene_id": r.scene_id, "kept": int(r.kept), "shortfall": int(r.shortfall),
                              "note": r.note} for r in short.itertuples()]}


def _run_entry(args: argparse.Namespace, out: Path, info: dict[str, Any], names: list[str]) -> int:
    """``--protocol entry``: run (unless --report-only) and report the entry-search protocol."""
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy, pandas)
    from needlesim.entry.search import EntrySearchConfig, parse_region
    from needlesim.evaluation.entry_protocol import read_entry_rows, run_entry_protocol, write_entry_report

    config = EntrySearchConfig(region=parse_region(args.entry_region), cone_deg=float(args.entry_cone),
                               candidates=int(args.candidates))
    if not args.report_only:
        quick = QUICK if args.quick else {}
        if args.starts_per_scene is not None:
            raise ValueError("--starts-per-scene does not apply to --protocol entry (use --candidates)")
        limit = args.rrt_time_limit if args.rrt_time_limit is not None else quick.get("rrt_time_limit")
        specs = planner_specs(names, rrt_time_limit=limit, seed=args.seed, options=args.planner_option)
        specs = _buildable(specs, explicit=args.planners is not None)
        paths = scene_paths(args.scenes or [quick.get("scenes", "test")])
        print(f"needlesim evaluate --protocol entry: {len(specs)} planner(s) x {len(paths)} scene(s), "
              f"{config.candidates} candidates each -> {out}", flush=True)
        started = time.perf_counter()
        run_entry_protocol(specs, paths, out, config, progress=not args.no_progress)
        elapsed, searches = time.perf_counter() - started, len(paths) * len(specs)
        _append_run(out, {**info, "protocol": "entry", "scenes": len(paths), "candidates": config.candidates,
                          "summary": {"ran": searches, "unit": "searches", "elapsed_s": elapsed,
                                      "plans_per_s": searches / elapsed if elapsed > 0 else 0.0,
                                      "backend": "serial", "workers": 1}})
    frame = read_entry_rows(out / "entry.csv")
    written = write_entry_report(frame, out, provenance=_provenance_lines(out))
    print(f"wrote {len(written)} files; report: {written['entry_report_md']}")
    return 0
