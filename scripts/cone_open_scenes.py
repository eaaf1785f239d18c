"""Which test scenes does an entry cone open? The oracle alone, no planning.

For every scene of a cohort split, the entry search's candidate poses (``candidate_poses``,
the paper's region, ``--candidates``, ``--cone`` degrees) are judged by the solvability oracle
for the curved needle (RRT's model, the same as the policies'), in candidate order, stopping at
the first open one: the scene is open for the steered planners exactly when one exists (what
``entry.csv``'s ``scene_open`` records, without planning). Writes a CSV (``scene_id, open,
first_open_candidate, seconds``), one row per scene as it goes::

    .venv/bin/python scripts/cone_open_scenes.py --cone 20 --out results/entry-cone20/open_scenes.csv
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Which scenes an entry cone opens (oracle only).")
    parser.add_argument("--cone", type=float, default=20.0, help="cone half-angle, degrees (default 20)")
    parser.add_argument("--candidates", type=int, default=64, help="candidates per scene (default 64)")
    parser.add_argument("--split", default="test", choices=("test", "train"))
    parser.add_argument("--reverse", action="store_true", help="scenes in reverse cohort order")
    parser.add_argument("--out", type=Path, required=True, help="CSV to write (rewritten after every scene)")
    args = parser.parse_args(argv)

    import numpy as np

    from needlesim.anatomy.cohort import cohort_scene_paths
    from needlesim.atomic import atomic_write_text
    from needlesim.entry.search import candidate_poses, oracle_verdicts, planner_model, resolve_region
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    model = planner_model(make_planner("rrt"))
    paths = cohort_scene_paths(args.split, progress=False)
    rows = ["scene_id,open,first_open_candidate,seconds"]
    for path in reversed(paths) if args.reverse else paths:
        began = time.perf_counter()
        scene = Scene.load(path)
        target = np.asarray(scene.landmarks["target"], dtype=np.float64)
        poses = candidate_poses(scene, resolve_region(scene, "paper"), target, args.cone, args.candidates)
        first = next((i for i, pose in enumerate(poses)
                      if oracle_verdicts(scene, [pose], target, model, 2)[0].open), None)
        rows.append(f"{Path(path).stem},{first is not None},{'' if first is None else first},"
                    f"{time.perf_counter() - began:.1f}")
        atomic_write_text(args.out, "\n".join(rows) + "\n")
        print(rows[-1], flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
