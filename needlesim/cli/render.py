"""CLI: ``needlesim render`` (episode MP4/GIF, a frame PNG), ``needlesim compare`` (the paper's
Fig. 4: several planners from one start), ``needlesim view`` (an interactive offline HTML viewer)
and ``needlesim slices`` (axial/coronal/sagittal PNG)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any, Callable
from dataclasses import replace
from needlesim.commandline import choice_of
from needlesim.planners.base import PLANNER_NAMES
from needlesim.task import PAPER_TASK
import numpy as np

from needlesim.commandline import bounded_float, bounded_int
from needlesim.cli.plans import load_plans
from needlesim.limits import MAX_FPS, MAX_HOLD_SECONDS, MAX_ORBIT_FRAMES, MAX_VIDEO_FRAMES, MAX_VIDEO_SIDE

log = logging.getLogger(__name__)

__all__ = ["register"]

_PLANNER = choice_of(PLANNER_NAMES, "planner")  # a typo'd name gets the closest one suggested
_VIEW_NAMES = ("auto", "lateral", "anterior", "superior", "orbit")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``render`` and ``slices`` to the ``needlesim`` parser."""
    render = subparsers.add_parser(
        "render",
        help="render a plan as an MP4/GIF video or PNG frame, or compare planners (Fig. 4)",
        description=(
            "Render a needle plan offscreen with MuJoCo. Give --plan (a plan JSON), --planner "
            "(plan first, then render; several names compare them from one start) or --compare "
            "(several plan JSONs side by side). The output's suffix picks the format: .mp4/.gif "
            "a video growing the needle step by step (step, depth, tip clearance and status on "
            "each frame), the outcome held --hold seconds, then an optional orbit; .png the final "
            "frame or, for several plans, the comparison figure. Headless Linux needs MUJOCO_GL=egl, "
            "which is chosen by default when no display is present."
        ),
    )
    render.add_argument("--scene", required=True, help="prepared scene file (.npz), or default (the shipped scene)")
    source = render.add_mutually_exclusive_group(required=True)
    source.add_argument("--plan", help="plan JSON (Plan.save_json) to render")
    source.add_argument("--planner", nargs="+", metavar="NAME", help="plan with these planners, then render")
    source.add_argument("--compare", nargs="+", metavar="PLAN", help="plan JSONs to compare in one PNG")
    render.add_argument("--out", required=True, help="output: .mp4 or .gif (video) or .png")
    render.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="--planner start point, scene mm (default: the scene's 'start' landmark, else the "
                             "first of 64 draws from the paper's start region that can reach the target)")
    render.add_argument("--seed", type=int, default=0, help="seed for drawing the start point (default 0)")
    render.add_argument("--model", help="trained policy file for sac/ppo/ddpg (sets model_path)")
    render.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                        help="planner config field, e.g. time_limit=5, or NAME.KEY=VALUE for one planner "
                             "(rrt.time_limit=5, sac.model_path=sac.zip); repeatable, values parsed as JSON")
    render.add_argument("--save-plan", metavar="JSON", help="also write the --planner plan here (one planner)")
    _add_view_options(render)
    render.add_argument("--fps", type=bounded_float(0.0, MAX_FPS, low_open=True), default=10.0,
                        help=f"video frames per second, at most {MAX_FPS:g} (default 10)")
    render.add_argument("--orbit-frames", type=bounded_int(0, MAX_ORBIT_FRAMES), default=0,
                        help=f"orbit frames after the growth and hold, 0-{MAX_ORBIT_FRAMES} (default 0: no orbit; "
                             "36 turns in 10-degree steps)")
    render.add_argument("--hold", type=bounded_float(0.0, MAX_HOLD_SECONDS), default=1.0,
                        help=f"seconds the final frame is held, 0-{MAX_HOLD_SECONDS:g} (default 1); a video has at most "
                             f"{MAX_VIDEO_FRAMES:,} frames in all")
    render.set_defaults(func=_guarded(_render))

    compare = subparsers.add_parser(
        "compare",
        help="the paper's Fig. 4: plan with several planners from one start, one panel each plus all together (PNG)",
        description=(
            "Plan with each --planners name from the same start (--start, else drawn from the scene's "
            "start region with --seed), then draw one panel per planner from one camera, titled with "
            "status, length, minimum clearance and planning time, and a last panel with every path "
            "colour-coded. sac/ppo/ddpg use the shipped models/<name>/model.zip unless "
            "--planner-option NAME.model_path=FILE says otherwise."
        ),
    )
    compare.add_argument("--scene", required=True, help="prepared scene file (.npz), or default (the shipped scene)")
    compare.add_argument("--planners", nargs="+", required=True, metavar="NAME", type=_PLANNER,
                         help="planner names, e.g. ddpg ppo rrt sac")
    compare.add_argument("--out", required=True, help="output PNG")
    compare.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "Z"),
                         help="start point, scene mm (default: the scene's 'start' landmark, else the first of "
                              "64 draws from the scene's start region that can reach the target)")
    compare.add_argument("--seed", type=int, default=0, help="seed for drawing the start point (default 0)")
    compare.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                         help="planner config field, KEY=VALUE for all or NAME.KEY=VALUE for one (rrt.time_limit=5)")
    compare.add_argument("--save-plans", metavar="DIR", help="also write each plan as DIR/<planner>.json")
    compare.add_argument("--title", help="figure title (default: the scene and start)")
    _add_view_options(compare)
    compare.set_defaults(func=_guarded(_compare), model=None)

    view = subparsers.add_parser(
        "view",
        help="an interactive 3-D viewer of a scene and plans: one self-contained offline HTML file",
        description=(
            "Write one HTML file (plotly.js embedded, no network needed to open it) with the scene's "
            "meshes decimated to --max-triangles, each plan's path with hover readouts of clearance, "
            "its entry point, the target sphere, and a legend entry per structure to toggle it."
        ),
    )
    view.add_argument("--scene", required=True, help="prepared scene file (.npz), or default (the shipped scene)")
    view.add_argument("--plan", nargs="*", default=[], metavar="PLAN", help="plan JSON(s) to show")
    view.add_argument("--out", required=True, help="output .html")
    view.add_argument("--max-triangles", type=int, default=150_000,
                      help="decimate the meshes to about this many triangles in all (default 150000, "
                           "about 10 MB of HTML; 0 keeps all)")
    view.add_argument("--no-brain", action="store_true", help="leave out the brain surface")
    view.add_argument("--no-clip", action="store_true", help="keep obstacle parts outside the brain mask")
    view.add_argument("--title", help="page and figure title (default: the scene file name and the plans' planners)")
    view.add_argument("--screenshot", metavar="PNG",
                      help="also open the page in headless Chromium and save a screenshot (needs chromium)")
    view.set_defaults(func=_guarded(_view))

    slices = subparsers.add_parser(
        "slices",
        help="axial, coronal and sagittal slices through the target with labels and plans (PNG)",
    )
    slices.add_argument("--scene", required=True, help="prepared scene file (.npz), or default (the shipped scene)")
    slices.add_argument("--plan", nargs="+", default=[], metavar="PLAN", help="plan JSON(s) to overlay")
    slices.add_argument("--out", required=True, help="output PNG")
    slices.add_argument("--t1", help="intensity volume (.nii/.nii.gz/.mgz) as background, e.g. the subject's T1; "
                        "resampled onto the scene grid through its affine")
    slices.add_argument("--center", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="point the slices pass through, scene mm (default: the target)")
    slices.add_argument("--slab", type=bounded_float(0.0, 1000.0, low_open=True), default=4.0,
                        help="slab (mm, at most 1000) within which a path is drawn solid")
    slices.set_defaults(func=_guarded(_slices))


def _add_view_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera", choices=_VIEW_NAMES, default="auto",
                        help="view (default auto: the side where the path is least hidden, framed on start, "
                             "path and target; the named views show the whole scene)")
    parser.add_argument("--width", type=bounded_int(16, MAX_VIDEO_SIDE), default=640,
                        help=f"frame width in pixels, 16-{MAX_VIDEO_SIDE} (default 640)")
    parser.add_argument("--height", type=bounded_int(16, MAX_VIDEO_SIDE), default=480,
                        help=f"frame height in pixels, 16-{MAX_VIDEO_SIDE} (default 480)")
    parser.add_argument("--max-triangles", type=int, default=100_000,
                        help="decimate the meshes to about this many triangles (default 100000; 0 keeps all)")
    parser.add_argument("--zoom", type=bounded_float(0.0, 100.0, low_open=True), default=1.0,
                        help="move the camera closer (> 1) or away (< 1), at most 100")
    parser.add_argument("--no-brain", action="store_true", help="leave out the translucent brain surface")
    parser.add_argument("--no-clip", action="store_true",
                        help="keep obstacle parts outside the brain mask (default: clipped at the brain)")
    parser.add_argument("--no-overlay", action="store_true",
                        help="no legend, scale bar, orientation letters or text on the frames")


def _view_and_style(args: argparse.Namespace) -> tuple[Any, Any]:
    """The ``CameraView`` and ``RenderStyle`` the view options ask for."""

    # lazy: keeps `needlesim --help` fast
    from needlesim.render.camera import resolve_view
    from needlesim.render.style import RenderStyle

    if not float(args.zoom) > 0:
        raise ValueError(f"--zoom must be > 0, got {args.zoom!r}")
    style = RenderStyle(show_brain=not args.no_brain, clip_to_brain=not args.no_clip, overlay=not args.no_overlay)
    if args.camera == "auto":
        return "auto", style
    return replace(resolve_view(args.camera), zoom=float(args.zoom)), style


def _guarded(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Report a missing OpenGL backend as one clear line instead of a traceback."""

    def run(args: argparse.Namespace) -> int:
        # lazy: keeps `needlesim --help` fast
        from needlesim.render.browser import BrowserError
        from needlesim.render.gl import RenderBackendError

        try:
            return handler(args)
        except (RenderBackendError, BrowserError) as error:
            log.error("needlesim %s: error: %s", args.command, error)
            return 1

    run.__doc__ = handler.__doc__
    return run


def _load_scene(path: str) -> Any:
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.scene import Scene

    return Scene.load(path)


def _planner_options(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Config fields for planner ``name``: unqualified options, then ``NAME.KEY`` ones."""
    options: dict[str, Any] = {}
    if args.model and name.lower() in ("sac", "ppo", "ddpg"):
        options["model_path"] = args.model
    for item in args.planner_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--planner-option must be KEY=VALUE or NAME.KEY=VALUE, got {item!r}")
        owner, dot, field = key.rpartition(".")
        if dot and owner.lower() != name.lower():
            continue
        try:
            options[field] = json.loads(value)
        except json.JSONDecodeError:
            options[field] = value
    return options


def _reachable_start(scene: Any, seed: int, candidates: int = 64) -> Any:
    """The scene's "start" landmark, else the first of ``candidates`` starts from the start region
    (paper III-B4) that the solvability oracle does not prove unsolvable; the first draw if none."""

    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.entry.region import sample_start_points, scene_start

    try:
        return scene_start(scene, seed=seed, draws=candidates)
    except ValueError:
        return sample_start_points(scene, 1, np.random.default_rng(seed))[0]


def _plan_with(scene: Any, args: argparse.Namespace) -> list[Any]:

    # lazy: keeps `needlesim --help` fast
    from needlesim.planners import make_planner

    if args.start is not None:
        start = np.asarray(args.start, dtype=np.float64)
    else:
        start = _reachable_start(scene, args.seed)
    plans = []
    for name in args.planner:
        plan = make_planner(name, **_planner_options(args, name)).plan(scene, start)
        print(f"{name}: {plan.status}, {plan.n_steps} steps, {plan.computation_time:.2f} s "
              f"from start {np.round(start, 1).tolist()} mm")
        plans.append(plan)
    return plans


def _check_planner_names(names: list[str]) -> None:
    # lazy: keeps `needlesim --help` fast
    from needlesim.planners import PLANNER_NAMES

    unknown = [name for name in names if name.lower() not in PLANNER_NAMES]
    if unknown:
        raise ValueError(f"--planners: unknown planner(s) {', '.join(unknown)}; known: {', '.join(PLANNER_NAMES)}")


def _compare(args: argparse.Namespace) -> int:

    # lazy: keeps `needlesim --help` fast
    from needlesim.render.compare import compare_plans

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out {out} must end with .png")
    _check_planner_names(args.planners)
    scene = _load_scene(args.scene)
    args.planner = args.planners
    plans = _plan_with(scene, args)
    if args.save_plans:
        folder = Path(args.save_plans)
        folder.mkdir(parents=True, exist_ok=True)
        for plan in plans:
            plan.save_json(folder / f"{plan.planner}.json")
        print(f"wrote {len(plans)} plans to {folder}")
    view, style = _view_and_style(args)
    start = np.round(plans[0].positions[0], 1).tolist()
    title = args.title or f"{Path(args.scene).stem}: {len(plans)} planners from start {start} mm"
    started = time.perf_counter()
    compare_plans(scene, plans, out, view, args.width, args.height, max_triangles=args.max_triangles or None,
                  style=style, zoom=float(args.zoom), title=title)
    print(f"wrote {out}: {len(plans)} panels and the combined view in {time.perf_counter() - started:.1f} s")
    return 0


def _view(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast
    from needlesim.render.viewer import ViewerConfig, write_viewer

    scene = _load_scene(args.scene)
    plans = load_plans(scene, args.plan, "--plan")
    config = ViewerConfig(max_triangles=args.max_triangles or None, show_brain=not args.no_brain,
                          clip_to_brain=not args.no_clip)
    planners = ", ".join(dict.fromkeys(plan.planner for plan in plans))
    title = args.title or (f"{Path(args.scene).stem}: {planners}" if planners else Path(args.scene).stem)
    out = write_viewer(scene, plans, args.out, config, title=title, plan_names=[str(p) for p in args.plan])
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    if args.screenshot:
        # lazy: keeps `needlesim --help` fast
        from needlesim.render.browser import screenshot

        screenshot(out, args.screenshot)  # Chromium's default window; the page fills it
        print(f"wrote {args.screenshot} (headless Chromium)")
    return 0


def _render(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import check_output_file

    out = check_output_file(args.out, "--out", (".mp4", ".gif", ".png"))
    suffix = out.suffix.lower()
    if args.save_plan:
        check_output_file(args.save_plan, "--save-plan")
    max_triangles = args.max_triangles or None
    scene = _load_scene(args.scene)
    if args.plan:
        plans = load_plans(scene, [args.plan], "--plan")
    elif args.compare:
        plans = load_plans(scene, args.compare, "--compare")
    else:
        plans = _plan_with(scene, args)
        if args.save_plan:
            if len(plans) != 1:
                raise ValueError("--save-plan takes one --planner; run them one at a time to save each")
            plans[0].save_json(args.save_plan)
            print(f"wrote {args.save_plan}")
    view, style = _view_and_style(args)
    started = time.perf_counter()
    if len(plans) > 1:
        if suffix != ".png":
            raise ValueError(f"comparing {len(plans)} plans writes a PNG; --out {out} must end with .png")
        # lazy: keeps `needlesim --help` fast
        from needlesim.render.compare import compare_plans

        compare_plans(scene, plans, out, view, args.width, args.height, max_triangles=max_triangles, style=style,
                      zoom=float(args.zoom))
        print(f"wrote {out}: {len(plans)} plans in {time.perf_counter() - started:.1f} s")
        return 0
    plan = plans[0]
    if suffix == ".png":
        _write_frame(scene, plan, out, args, view, style, max_triangles)
        print(f"wrote {out} in {time.perf_counter() - started:.1f} s")
        return 0
    # lazy: keeps `needlesim --help` fast
    from needlesim.render.video import record_plan

    record_plan(scene, plan, out, args.fps, args.orbit_frames, args.width, args.height,
                camera=view, max_triangles=max_triangles, style=style, hold_seconds=args.hold, zoom=float(args.zoom))
    frames = plan.n_steps + 1 + int(round(args.hold * args.fps)) + max(args.orbit_frames, 0)
    elapsed = time.perf_counter() - started
    print(f"wrote {out}: {frames} frames {args.width}x{args.height} at {args.fps:g} fps in {elapsed:.1f} s")
    return 0


def _write_frame(
    scene: Any, plan: Any, out: Path, args: argparse.Namespace, view: Any, style: Any, max_triangles: int | None
) -> None:
    # lazy: keeps `needlesim --help` fast
    import imageio.v3 as iio

    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import atomic_output
    from needlesim.render.renderer import Renderer
    from needlesim.render.video import step_clearances, step_overlay

    with Renderer(scene, args.width, args.height, view, max_triangles, style=style, target=plan.target,
                  frame_points=plan.positions, focus_paths=[plan.dense_points(4)], zoom=float(args.zoom)) as renderer:
        clearances = step_clearances(scene, plan)
        overlay = step_overlay(renderer, plan, plan.n_steps, clearances, True)
        frame = renderer.render(plan.dense_points(renderer.style.points_per_step), tip=plan.pose(plan.n_steps),
                                overlay=overlay, segments=clearances.segment(plan.n_steps))
    with atomic_output(out) as tmp:
        iio.imwrite(tmp, frame, extension=".png")


def _slices(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import check_output_file
    from needlesim.render.slices import slice_views

    check_output_file(args.out, "--out", (".png",))
    scene = _load_scene(args.scene)
    plans = load_plans(scene, args.plan, "--plan")
    image = None
    if args.t1:
        # lazy: keeps `needlesim --help` fast
        from needlesim.render.volumes import load_volume_on_scene

        image = load_volume_on_scene(args.t1, scene)
    slice_views(scene, plans, args.out, center=args.center, image=image, slab_mm=args.slab)
    print(f"wrote {args.out}")
    return 0
