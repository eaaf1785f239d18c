"""``needlesim export``: a prepared scene (and a plan) as files 3D Slicer opens (see needlesim.render.slicer)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``needlesim export`` to the ``needlesim`` parser."""
    parser = subparsers.add_parser(
        "export", help="write a scene (and a plan) for 3D Slicer: label map, color table, meshes, markups",
        description="Write the scene's label map (.nii.gz) with a Slicer color table naming ventricle, "
        "vessel and tumor, one STL surface per structure in LPS (with Slicer's SPACE=LPS header), and "
        "with --plan the path and target as Slicer markups (.mrk.json). See docs/planners.md.",
    )
    parser.add_argument("--scene", required=True, type=Path, help="prepared scene (.npz), or default (the shipped scene)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (created)")
    parser.add_argument("--plan", type=Path, default=None, help="plan JSON written by `needlesim plan --out`")
    parser.add_argument("--name", default=None, help="file name stem (default: the scene file's stem)")
    parser.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.cli.plans import load_plans
    from needlesim.scene import Scene
    from needlesim.render.slicer import export_scene

    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} exists and is not a folder")
    scene = Scene.load(args.scene)
    plan = load_plans(scene, [str(args.plan)], "--plan")[0] if args.plan is not None else None
    written = export_scene(scene, args.out, plan, name=args.name or args.scene.name.removesuffix(".npz"))
    for kind, path in written.items():
        print(f"{kind:<12} {path}")
    log.info("open them in 3D Slicer: load the *_label.nii.gz as a label map with the *_labels color table")
    return 0
