"""``needlesim plan``: plan one insertion with any planner, print its metrics, write it out.

Exit code: 0 when the plan reached the target and passed validation; 1 when the planner
returned no valid plan (its status and reason are printed, and written with ``--out``),
including a "no_plan" for a start inside an obstacle or an unreachable target; 2 for bad
input (a missing scene or model file, an option that does not apply to the planner).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from needlesim.atomic import check_output_file
from needlesim.commandline import bounded_float, bounded_int, choice_of
from needlesim.limits import MAX_CANDIDATES, MAX_TIME_LIMIT_S
from needlesim.planners.base import (
    OMPL_ALGORITHMS,
    PLANNER_NAMES,
    POLICY_PLANNERS,
    SEARCH_ALGORITHMS,
    SEARCH_POLICY_PLANNERS,
    no_plan,
    resolve_target,
)

_SEARCH_ALGORITHMS = OMPL_ALGORITHMS + SEARCH_ALGORITHMS + SEARCH_POLICY_PLANNERS
_PLANNER = choice_of(PLANNER_NAMES, "planner")  # a typo'd name gets the closest one suggested

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``needlesim plan`` to the ``needlesim`` parser."""
    parser = subparsers.add_parser(
        "plan",
        help="plan a needle insertion (RRT/EST/KPIECE on OMPL, fastrrt/aorrt, the resolution-complete rcs, "
        "a trained policy, "
        "or a straight needle)",
        description="Plan from a start point to the target sphere of a prepared scene, validate the "
        "plan from scratch, print its metrics and write it as a plan file (needlesim.plan/1, with voxel "
        "and RAS mm views) and, with "
        "--slicer, as a 3D Slicer markups curve.",
    )
    parser.add_argument("--scene", required=True, help="prepared scene file (.npz, Scene.save), or default (the shipped scene)")
    parser.add_argument("--planner", required=True, choices=PLANNER_NAMES, type=_PLANNER, help="which planner")
    parser.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="start point in scene-frame (RAS) mm; default: the scene's 'start' landmark "
                        "(the shipped default scene has one that reaches), else one drawn from the paper's "
                        "start region with --seed")
    parser.add_argument("--reachable-start", action="store_true",
                        help="without --start: draw up to 200 start points and take the first that "
                        "can reach the target (most of the paper's region cannot: see docs/planners.md)")
    parser.add_argument("--entry", choices=("auto",), default=None,
                        help="auto: search the entry region for the best entry (needlesim.entry.search) instead "
                        "of planning from one start; the JSON records the chosen entry, the objective and how many "
                        "candidates were tried, reachable (oracle) and solved")
    parser.add_argument("--entry-region", default="paper", metavar="paper|tumor-side|x0,x1,y0,y1",
                        help="--entry auto: where to search (default: the paper's two 35 x 100 mm rectangles)")
    parser.add_argument("--entry-cone", type=float, default=0.0, metavar="DEG",
                        help="--entry auto: half-angle of the cone of insertion directions around inferior, 0-90 "
                        "degrees (default 0: pointing inferior, as the paper)")
    parser.add_argument("--candidates", type=bounded_int(1, MAX_CANDIDATES), default=64, metavar="K",
                        help=f"--entry auto: number of candidate entries, 1-{MAX_CANDIDATES:,} (default 64)")
    parser.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="target centre in mm (default: the scene's 'target' landmark)")
    parser.add_argument("--out", type=Path, help="write the plan here as JSON")
    parser.add_argument("--slicer", nargs="?", const=True, default=None, metavar="PATH",
                        help="also write a 3D Slicer markups file (.mrk.json); default path: "
                        "--out with .mrk.json, else plan-<planner>.mrk.json")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the start draw and of the search planners (default 0)")
    parser.add_argument("--time-limit", type=bounded_float(0.0, MAX_TIME_LIMIT_S, low_open=True), default=None,
                        help=f"time limit per plan in s for {'/'.join(_SEARCH_ALGORITHMS)} (default: OMPLConfig's "
                        "20 s, SamplingConfig's 1 s)")
    _add_needle_options(parser)
    parser.add_argument("--model", type=Path, default=None,
                        help=f"model.zip for {'/'.join(POLICY_PLANNERS)} (default: the shipped needlesim/data/models/<algo>/model.zip)")
    parser.add_argument("--needle-radius", type=float, default=None, help="needle radius in mm for the collision check")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of text")
    parser.set_defaults(func=_plan)
    _register_entry_map(subparsers)


def _register_entry_map(subparsers: argparse._SubParsersAction) -> None:
    """Add ``needlesim entry-map``."""
    parser = subparsers.add_parser(
        "entry-map", help="draw which entries of the start region can reach the target and which succeed",
        description="Judge a grid of entries over the start region (seen from above) with the solvability "
        "oracle, run a planner's entry search, and draw both over the brain surface: open / unreachable "
        "entries, solved candidates coloured by clearance beyond 3 mm, failed ones, the best entry (star), "
        "the tumor outline and the target.")
    parser.add_argument("--scene", required=True, help="prepared scene file (.npz), or default (the shipped scene)")
    parser.add_argument("--planner", choices=PLANNER_NAMES, type=_PLANNER, default=None,
                        help="planner whose entry search is drawn (default: the oracle only)")
    parser.add_argument("--entry-region", default="paper", metavar="paper|tumor-side|x0,x1,y0,y1",
                        help="region to map (default: the paper's)")
    parser.add_argument("--entry-cone", type=float, default=0.0, metavar="DEG",
                        help="cone of insertion directions around inferior for the planner's search, degrees")
    parser.add_argument("--candidates", type=bounded_int(1, MAX_CANDIDATES), default=64, metavar="K",
                        help=f"candidates of the search, 1-{MAX_CANDIDATES:,} (default 64)")
    parser.add_argument("--grid", type=bounded_float(0.5, 100.0), default=3.0, metavar="MM",
                        help="oracle grid spacing, 0.5-100 mm (default 3)")
    parser.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="target centre in mm (default: the scene's 'target' landmark)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the OMPL planners (default 0)")
    parser.add_argument("--time-limit", type=bounded_float(0.0, MAX_TIME_LIMIT_S, low_open=True), default=None,
                        help=f"batch time limit in s for {'/'.join(OMPL_ALGORITHMS)} (default: OMPLConfig's 20 s)")
    parser.add_argument("--model", type=Path, default=None, help="model.zip of a policy planner")
    parser.add_argument("--needle-radius", type=float, default=None, help="needle radius in mm")
    _add_needle_options(parser)
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.set_defaults(func=_entry_map)


def _entry_map(args: argparse.Namespace) -> int:

    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.entry.quality_map import draw_entry_map, entry_map
    from needlesim.entry.search import EntrySearchConfig, parse_region
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    if args.out.suffix.lower() != ".png":
        raise ValueError(f"--out {args.out} must be a .png file")
    config = EntrySearchConfig(region=parse_region(args.entry_region), cone_deg=float(args.entry_cone),
                               candidates=int(args.candidates))
    scene = Scene.load(args.scene)
    planner = None
    if args.planner is not None:
        planner = make_planner(args.planner, **_planner_options(args))
    elif any(v is not None for v in (args.time_limit, args.model, args.needle_radius)):
        raise ValueError("--time-limit, --model and --needle-radius need --planner")
    target = None if args.target is None else np.asarray(args.target, dtype=np.float64)
    data = entry_map(scene, planner, target, config=config, grid_mm=args.grid, progress=not args.no_progress)
    title = f"Entry-quality map: {Path(args.scene).name}" + (f", {args.planner}" if planner is not None else "")
    draw_entry_map(scene, data, args.out, title=title)
    opened = int(data.grid_open.sum())
    print(f"oracle: {opened} of {len(data.grid_points)} grid entries open")
    if data.search is not None:
        search = data.search
        best = search.best
        print(f"{search.planner}: {search.tried} candidates, {search.reachable} reachable, {search.solved} solved "
              f"in {search.search_time_s:.2f} s; best entry "
              f"{None if best is None else np.round(best.pose.position, 1).tolist()}")
    print(f"wrote {args.out}")
    return 0


def _planner_options(args: argparse.Namespace) -> dict[str, Any]:
    options: dict[str, Any] = {}
    if args.planner in _SEARCH_ALGORITHMS:
        options["seed"] = args.seed
        if args.time_limit is not None:
            options["time_limit"] = args.time_limit
    elif args.time_limit is not None:
        raise ValueError(f"--time-limit applies to {', '.join(_SEARCH_ALGORITHMS)} only, not {args.planner}")
    if args.needle is not None:
        if args.planner not in SEARCH_ALGORITHMS:
            raise ValueError(f"--needle applies to {', '.join(SEARCH_ALGORITHMS)} only, not {args.planner}")
        options["needle"] = args.needle
    if args.entry_exemption is not None:
        # lazy: keeps `needlesim --help` fast
        from needlesim.needle import check_exemption

        check_exemption(args.entry_exemption)
        if args.planner in POLICY_PLANNERS:
            raise ValueError("--entry-exemption: a policy uses the collision rule of its environment config")
        options["entry_exemption"] = args.entry_exemption
    if args.planner in POLICY_PLANNERS:
        if args.model is not None:
            options["model_path"] = args.model
    elif args.model is not None:
        raise ValueError(f"--model applies to {', '.join(POLICY_PLANNERS)} only, not {args.planner}")
    if args.needle_radius is not None:
        if args.planner in POLICY_PLANNERS:
            raise ValueError("--needle-radius: a policy uses the needle radius of its environment config")
        options["needle_radius"] = args.needle_radius
    return options


def _add_needle_options(parser: argparse.ArgumentParser) -> None:
    """``--needle`` and ``--entry-exemption``, shared by ``plan`` and ``entry-map``."""
    parser.add_argument("--needle", choices=("constant", "variable"), default=None,
                        help=f"needle model for {'/'.join(SEARCH_ALGORITHMS)}: constant (the paper's fixed "
                        "curvature) or variable (duty-cycled curvature u * kappa per step, u in [0, 1])")
    parser.add_argument("--entry-exemption", type=float, default=None, metavar="MM",
                        help="ignore obstacle contact within MM of the entry point (a burr hole; default 0 = "
                        "the paper's rule); not for policies")


def _slicer_path(args: argparse.Namespace) -> Path | None:
    if args.slicer is None:
        return None
    if args.slicer is not True:
        return Path(args.slicer)
    if args.out is not None:
        name = args.out.name[: -len(".json")] if args.out.name.endswith(".json") else args.out.name
        return args.out.with_name(name + ".mrk.json")
    return Path(f"plan-{args.planner}.mrk.json")


def _plan(args: argparse.Namespace) -> int:

    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.evaluation.metrics import plan_metrics
    from needlesim.planners import make_planner
    from needlesim.planners.export import plan_views, save_slicer_markups
    from needlesim.scene import Scene


    slicer = _slicer_path(args)
    if slicer is not None:
        check_output_file(slicer, "--slicer", (".mrk.json",))
    if args.out is not None:
        check_output_file(args.out, "--out")
    entry_config = _entry_config(args)
    scene = Scene.load(args.scene)
    planner = make_planner(args.planner, **_planner_options(args))
    target = None if args.target is None else np.asarray(args.target, dtype=np.float64)
    target_obstacle = scene.target_obstacle(resolve_target(scene, target),
                                            "--target" if target is not None else f"the target of {args.scene}")
    if target_obstacle is not None:
        log.warning("needlesim plan: warning: the target centre lies inside the %s (the plan is flagged "
                    "with target_obstacle)", target_obstacle)
    search = None
    if entry_config is not None:
        plan, search = _search(scene, planner, target, entry_config)
    elif args.start is not None:
        if args.reachable_start:
            raise ValueError("--reachable-start draws the start: do not pass --start too")
        start = np.asarray(args.start, dtype=np.float64)
    else:
        start = _draw_start(scene, target, args.seed, 200 if args.reachable_start else 1)
    if search is None:
        if args.needle_radius is not None:
            # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
            from needlesim.validation import check_entry_clearance

            position = np.asarray(start, dtype=np.float64).reshape(-1)[:3]
            check_entry_clearance(scene, position, args.needle_radius, args.entry_exemption or 0.0)
        plan = planner.plan(scene, start, target)
    validation = plan.info.get("validation", {})
    metrics = plan_metrics(scene, plan, valid=bool(validation.get("valid", False))) if plan.n_steps else None
    result = {
        "planner": plan.planner, "status": plan.status, "reached_target": plan.reached_target,
        "valid": bool(validation.get("valid", False)), "reason": validation.get("reason", plan.info.get("reason")),
        "computation_time_s": round(plan.computation_time, 6), "n_steps": plan.n_steps,
        "start_mm": np.round(plan.positions[0], 3).tolist(), "target_mm": np.round(plan.target, 3).tolist(),
        "metrics": metrics, "target_obstacle": target_obstacle,
    }
    if search is not None:
        result["entry_search"] = search.to_dict(with_candidates=False)
    if args.out is not None:
        views = plan_views(plan, scene, scene_path=args.scene, metrics=metrics)
        if search is not None:
            views["entry_search"] = search.to_dict()
        plan.save_json(args.out, views=views)
        result["out"] = str(args.out)
    if slicer is not None:
        save_slicer_markups(slicer, plan)
        result["slicer"] = str(slicer)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        _print_text(result)
    return 0 if plan.reached_target else 1


def _entry_config(args: argparse.Namespace) -> Any:
    """The :class:`~needlesim.entry.search.EntrySearchConfig` of ``--entry auto`` (None without it).

    Raises:
        ValueError: for --entry options without --entry auto, a start option beside it, a
            bad region, a cone outside 0-90 degrees or K < 1.
    """
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.entry.search import EntrySearchConfig, parse_region

    if args.entry is None:
        given = [flag for flag, value, default in (("--entry-region", args.entry_region, "paper"),
                                                   ("--entry-cone", args.entry_cone, 0.0),
                                                   ("--candidates", args.candidates, 64)) if value != default]
        if given:
            raise ValueError(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} only with --entry auto")
        return None
    if args.start is not None or args.reachable_start:
        raise ValueError("--entry auto searches for the start: do not pass --start or --reachable-start")
    return EntrySearchConfig(region=parse_region(args.entry_region), cone_deg=float(args.entry_cone),
                             candidates=int(args.candidates))


def _search(scene: Any, planner: Any, target: Any, config: Any) -> tuple[Any, Any]:
    """Run the entry search; returns (the chosen plan -- the best open candidate's failed plan,
    or a no-plan at the first candidate, when none succeeded -- and the search result)."""

    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.entry.search import search_entries

    search = search_entries(scene, planner, target, config)
    chosen = search.best or next((c for c in search.candidates if c.plan is not None), None)
    if chosen is not None:
        plan = chosen.plan
    else:
        first = search.candidates[0]
        plan = no_plan(search.planner, first.pose, search.target, 5.0,
                       f"the solvability oracle proves every one of the {search.tried} candidate entries unsolvable",
                       step_length=5.0, kappa=0.01, info={"oracle": first.solvability.to_dict()})
    summary = search.to_dict(with_candidates=False)
    plan = dataclasses.replace(plan, info={**plan.info, "entry_search": summary})
    return plan, search


def _draw_start(scene: Any, target: Any, seed: int, draws: int) -> Any:
    """The start without --start: with ``draws`` > 1 (--reachable-start) the first draw the
    solvability oracle does not prove unsolvable; else the scene's "start" landmark (the
    shipped default scene has one that reaches) or the first point drawn with ``seed``."""

    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.entry.region import START_LANDMARK, open_start, sample_start_points

    if draws > 1:
        try:
            return open_start(scene, target, seed=seed, draws=draws)
        except ValueError as error:
            raise ValueError(f"--reachable-start: {error}") from None
    if START_LANDMARK in scene.landmarks and target is None:
        return np.asarray(scene.landmarks[START_LANDMARK], dtype=np.float64)
    return sample_start_points(scene, 1, np.random.default_rng(seed))[0]


def _print_text(result: dict[str, Any]) -> None:
    print(f"planner      {result['planner']}")
    print(f"status       {result['status']} (reached target: {result['reached_target']}, valid: {result['valid']})")
    print(f"validation   {result['reason']}")
    print(f"time         {result['computation_time_s']:.4f} s")
    print(f"steps        {result['n_steps']}")
    print(f"start (mm)   {result['start_mm']}")
    print(f"target (mm)  {result['target_mm']}"
          + (f" (inside the {result['target_obstacle']}!)" if result.get("target_obstacle") else ""))
    for key, value in (result["metrics"] or {}).items():
        text = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"  {key:<32} {text}")
    search = result.get("entry_search")
    if search is not None:
        chosen = search["chosen"]
        print(f"entry search {search['candidates_tried']} candidates tried, {search['candidates_reachable']} "
              f"reachable (oracle), {search['candidates_solved']} solved in {search['search_time_s']:.3f} s")
        print(f"objective    {search['objective']['description']}")
        print(f"surface      {search['surface']}")
        if chosen is not None:
            print(f"chosen entry {chosen['entry_mm']} mm, {chosen['angle_deg']:.1f} deg from inferior, objective "
                  f"{chosen['objective']}")
    for key in ("out", "slicer"):
        if key in result:
            print(f"wrote        {result[key]}")
