"""Write the small prepared scene shipped as ``needlesim/data/scenes/default/default.npz``.

``gym.make("needlesim/NeedleSteering-v0")`` without ``scenes=`` runs on this one scene, so a
fresh install has a working environment in about a second, without generating the cohort.
It is the cohort's first training subject, prepared by the real pipeline
(``needlesim prepare --cohort --split train --limit 1``), cropped to the box of its brain
mask plus a margin: the same anatomy, landmarks and affine orientation (1 mm RAS), about a
fifth of the 256^3 voxels, so the clearance grids of the first reset build 5x faster.

It also records a ``"start"`` landmark, the default start of ``needlesim plan`` and
``needlesim compare`` on this scene: the first start of the paper's region (drawn with
--start-seed) that the solvability oracle leaves open, that lies at least --min-offset mm
off the vertical line through the target (so a straight needle misses and the planners have to
steer: their paths differ), and from which RRT (OMPL, seed 0) and the shipped SAC both reach
the target.

    python scripts/make_default_scene.py            # writes the package's default scene
    python scripts/make_default_scene.py --out S.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from needlesim.entry.region import START_LANDMARK
from needlesim.scene import Scene

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "needlesim" / "data" / "scenes" / "default" / "default.npz"


def crop_to_brain(scene: Scene, margin: int) -> Scene:
    """``scene`` cut to the voxel box of its ``brain`` mask (and every label) plus ``margin`` voxels."""
    keep = scene.masks["brain"] | (scene.labels > 0)
    index = np.argwhere(keep)
    low = np.maximum(index.min(axis=0) - margin, 0)
    high = np.minimum(index.max(axis=0) + margin + 1, scene.shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(low, high))
    affine = scene.affine.copy()
    affine[:3, 3] = scene.affine[:3, :3] @ low + scene.affine[:3, 3]
    metadata = dict(scene.metadata)
    metadata["default_scene"] = {
        "made_by": "scripts/make_default_scene.py",
        "cropped_from_shape": list(scene.shape),
        "crop_voxel_low": low.tolist(),
        "crop_voxel_high": high.tolist(),
    }
    return Scene.from_labels(
        np.ascontiguousarray(scene.labels[box]), affine, landmarks=scene.landmarks,
        masks={name: np.ascontiguousarray(mask[box]) for name, mask in scene.masks.items()},
        metadata=metadata,
    )


def reaching_start(scene: Scene, seed: int, draws: int, min_offset: float) -> np.ndarray:
    """(3,) mm: the start described in the module docstring.

    Raises:
        RuntimeError: if none of the ``draws`` starts qualifies.
    """
    from needlesim.entry.region import sample_start_points
    from needlesim.planners import make_planner
    from needlesim.reachability import cached_solvability

    target = np.asarray(scene.landmarks["target"], dtype=np.float64)
    planners = [make_planner("rrt", seed=0), make_planner("sac")]
    for point in sample_start_points(scene, draws, np.random.default_rng(seed)):
        if np.hypot(*(point[:2] - target[:2])) < min_offset:
            continue
        if cached_solvability(scene, point, target).status != "connected":
            continue
        if all(planner.plan(scene, point, target).reached_target for planner in planners):
            return point
    raise RuntimeError(f"no start of {draws} drawn with seed {seed} qualifies")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", type=Path, default=None,
                        help="prepared scene to crop (default: the cohort's first train subject, prepared if needed)")
    parser.add_argument("--margin", type=int, default=3, help="voxels kept around the brain box (default %(default)s)")
    parser.add_argument("--start-seed", type=int, default=0, help="seed of the start draws (default %(default)s)")
    parser.add_argument("--min-offset", type=float, default=10.0,
                        help="least horizontal distance, mm, of the start from the target (default %(default)s)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz (default: the package's default scene)")
    args = parser.parse_args()
    source = args.source
    if source is None:
        from needlesim.anatomy.cohort import cohort_scene_paths

        source = Path(cohort_scene_paths("train", limit=1)[0])
    scene = crop_to_brain(Scene.load(source), args.margin)
    metadata = dict(scene.metadata)
    metadata["default_scene"]["source"] = source.name
    scene.metadata = metadata
    start = reaching_start(scene, args.start_seed, 200, args.min_offset)
    scene.landmarks = {**scene.landmarks, START_LANDMARK: start}
    metadata["default_scene"]["start"] = {"seed": args.start_seed, "min_offset_mm": args.min_offset,
                                          "reached_by": ["rrt", "sac"]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    scene.save(args.out)
    print(f"{args.out}: {scene}, {args.out.stat().st_size / 1e6:.2f} MB, from {source}")


if __name__ == "__main__":
    main()
