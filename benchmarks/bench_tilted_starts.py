"""Do the shipped policies plan from tilted entries? Start-frame observations beside the old
insertion-frame ones, same problems, same run.

Problems: per test scene, the entry search's candidate poses with a ``--cone`` degree cone
(``needlesim.entry.search.candidate_poses``, 64 candidates: ``ceil(64 / 2)`` positions, each
along inferior and tilted toward the target), kept when the oracle leaves them open for the
policy's needle. Every policy plans each one deterministically (``PolicyPlanner.plan``, the
environment rollout) twice:

- ``start frame``: the shipped observation of a tilted start (position and orientation in the
  episode's start frame, :class:`needlesim.env.observations.StartFrame`);
- ``insertion frame`` (baseline): the same episode observed as before the start frame
  existed (orientation relative to the insertion frame, world position), what a policy would
  see if it were simply started tilted.

- ``orientation only``: the start frame for the orientation, the world position.

Untilted candidates are the same in every mode (bit for bit) and are counted as a reference.

    .venv/bin/python benchmarks/bench_tilted_starts.py --scene-limit 8 --cone 20

Measured (23 Dec 2026, 2 shared cores under heavy load; stopped after the first 6 test scenes,
84 tilted open candidates per policy; validated successes start frame / orientation only /
insertion frame): sac 59 / 54 / 59, ppo 47 / 45 / 49, ddpg 59 / 58 / 59. The start frame is
not measurably better than starting the policy tilted with the unchanged observation (165 vs
167 of 252): the tip-frame goal features (``goal_tip``) already tell the policies where the
target is; both open the tilted entries to the policies.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@contextmanager
def world_positions() -> Iterator[None]:
    """Observe a tilted start's orientation in its start frame but its position in the world."""
    from needlesim.env import observations

    original = observations.StartFrame.virtual_position
    observations.StartFrame.virtual_position = lambda self, position: np.asarray(position, dtype=np.float64)  # type: ignore[method-assign]
    try:
        yield
    finally:
        observations.StartFrame.virtual_position = original  # type: ignore[method-assign]


@contextmanager
def insertion_frame_observations() -> Iterator[None]:
    """Observe every episode as if it started in the insertion frame (the baseline)."""
    from needlesim.env import observations

    original = observations.StartFrame.of
    observations.StartFrame.of = classmethod(lambda cls, position, quaternion: None)  # type: ignore[method-assign]
    try:
        yield
    finally:
        observations.StartFrame.of = original  # type: ignore[method-assign]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene-limit", type=int, default=12, help="first N test scenes (default 12)")
    parser.add_argument("--cone", type=float, default=20.0, help="cone half-angle, degrees (default 20)")
    parser.add_argument("--policies", nargs="+", default=["sac", "ppo", "ddpg"])
    args = parser.parse_args(argv)

    from needlesim.anatomy.cohort import cohort_scene_paths
    from needlesim.entry.search import candidate_poses, oracle_verdicts, planner_model, resolve_region
    from needlesim.kinematics import INSERTION_QUATERNION
    from needlesim.planners import make_planner
    from needlesim.scene import Scene

    planners = {name: make_planner(name) for name in args.policies}
    counts = {name: {"tilted": 0, "frame": 0, "orient": 0, "baseline": 0, "untilted": 0, "untilted_ok": 0}
              for name in planners}
    for path in cohort_scene_paths("test", limit=args.scene_limit, progress=False):
        scene = Scene.load(path)
        target = np.asarray(scene.landmarks["target"], dtype=np.float64)
        poses = candidate_poses(scene, resolve_region(scene, "paper"), target, args.cone, 64)
        for name, planner in planners.items():
            verdicts = oracle_verdicts(scene, poses, target, planner_model(planner), 2)
            for pose, verdict in zip(poses, verdicts):
                if verdict.unreachable:
                    continue
                tilted = tuple(pose.quaternion.tolist()) != tuple(INSERTION_QUATERNION)
                ok = bool(planner.plan(scene, pose).reached_target)
                if not tilted:
                    counts[name]["untilted"] += 1
                    counts[name]["untilted_ok"] += ok
                    continue
                with insertion_frame_observations():
                    baseline = bool(planner.plan(scene, pose).reached_target)
                with world_positions():
                    counts[name]["orient"] += bool(planner.plan(scene, pose).reached_target)
                counts[name]["tilted"] += 1
                counts[name]["frame"] += ok
                counts[name]["baseline"] += baseline
        print(f"{Path(path).stem}: " + ", ".join(f"{n} {c['frame']}/{c['orient']}/{c['baseline']} of {c['tilted']}"
                                                 for n, c in counts.items()), flush=True)
    print(f"\nopen candidates with a {args.cone:g} deg cone on {args.scene_limit} test scenes (validated successes):")
    print("policy  tilted  start-frame  orientation-only  insertion-frame (baseline)  untilted reference")
    for name, c in counts.items():
        print(f"{name:6s}  {c['tilted']:6d}  {c['frame']:5d} ({c['frame'] / max(c['tilted'], 1):.0%})"
              f"  {c['orient']:5d} ({c['orient'] / max(c['tilted'], 1):.0%})"
              f"  {c['baseline']:5d} ({c['baseline'] / max(c['tilted'], 1):.0%})"
              f"  {c['untilted_ok']}/{c['untilted']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
