"""Core subcommands: ``needlesim info`` and ``needlesim clearance``."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the core subcommands to the ``needlesim`` parser."""
    info = subparsers.add_parser("info", help="describe a prepared scene file")
    info.add_argument("--scene", required=True, help="prepared scene (.npz), or default (the shipped scene)")
    info.set_defaults(func=_info)

    query = subparsers.add_parser(
        "clearance",
        help="signed clearance (mm) of points to the critical structures",
        description="Print the signed clearance of each point (scene-frame mm) to the nearest "
        "obstacle: positive outside, negative inside.",
    )
    query.add_argument("--scene", required=True, help="prepared scene (.npz), or default (the shipped scene)")
    query.add_argument(
        "--point", nargs=3, type=float, action="append", required=True, metavar=("X", "Y", "Z"),
        help="a point in scene-frame mm; repeat for several",
    )
    query.add_argument(
        "--structures", nargs="+", default=None,
        help="structures to measure against (default: ventricle and vessel)",
    )
    query.add_argument("--json", action="store_true", help="print JSON instead of a table")
    query.set_defaults(func=_clearance)


def _info(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim.scene import Scene

    scene = Scene.load(args.scene)
    print(scene)
    print(f"voxel size (mm): {scene.voxel_size.round(3).tolist()}")
    print(f"bounds (mm): {scene.bounds.round(1).tolist()}")
    for name, point in scene.landmarks.items():
        print(f"landmark {name}: {point.round(2).tolist()}")
    for name, mask in scene.masks.items():
        print(f"mask {name}: {int(mask.sum())} voxels")
    return 0


def _clearance(args: argparse.Namespace) -> int:
    # lazy: keeps `needlesim --help` fast (loads FCL, trimesh, scipy)
    from needlesim import distance
    from needlesim.scene import Scene

    scene = Scene.load(args.scene)
    result = distance.clearance(scene, args.point, structures=args.structures)
    rows = [
        {"point": point, "clearance_mm": float(d), "structure": str(s), "nearest_point": n.tolist()}
        for point, d, s, n in zip(args.point, result.distance, result.structure, result.nearest_point)
    ]
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for row in rows:
            print(f"{row['point']}: {row['clearance_mm']:8.3f} mm to {row['structure']}")
    return 0
