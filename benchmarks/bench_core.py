"""Core speed: scene build, clearance queries and swept-step collision checks on a 256^3
volume with a vessel tree, each beside a brute-force baseline measured in the same run.

    .venv/bin/python benchmarks/bench_core.py [--scene PATH]

Baselines: scipy's exact Euclidean distance transform of the obstacle mask (what a
voxel-grid simulator computes instead of meshes), brute-force nearest-vertex search over
all mesh vertices (numpy), and point-sampled label lookups along each step (the check a
naive simulator makes, which tunnels through thin vessels).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import ndimage

from needlesim import distance
from needlesim.collision import check_step
from needlesim.kinematics import INSERTION_QUATERNION, Pose, arc_points
from needlesim.scene import Scene
from needlesim.synthetic import sphere_labels, vessel_tree_labels


def timed(function, repeat: int = 1) -> float:
    """Seconds per call of ``function`` (best of ``repeat`` single runs)."""
    best = np.inf
    for _ in range(repeat):
        started = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - started)
    return best


def build_labels() -> np.ndarray:
    labels = vessel_tree_labels((256, 256, 256), seed=0, generations=7)
    for side in (-1, 1):
        labels[sphere_labels(labels.shape, (128 + side * 18, 130, 140), 14) > 0] = 1
    labels[sphere_labels(labels.shape, (150, 120, 110), 10) > 0] = 3
    return labels


def row(name: str, ours: float, baseline: float, unit: str, baseline_name: str) -> None:
    print(f"{name:<34} {ours:>12.1f} {unit:<10} baseline ({baseline_name}) {baseline:>12.1f} {unit:<10} ratio {ours / baseline:8.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scene", help="prepared scene to measure instead of the synthetic volume")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    if args.scene:
        scene = Scene.load(args.scene)
        labels = scene.labels
        build = timed(lambda: Scene.from_labels(labels, scene.affine))
    else:
        labels = build_labels()
        build = timed(lambda: Scene.from_labels(labels))
        scene = Scene.from_labels(labels)
    print(scene)
    obstacles = np.isin(labels, (1, 2))
    edt = timed(lambda: ndimage.distance_transform_edt(~obstacles))
    print(f"{'scene build (s)':<34} {build:>12.2f} s          baseline (scipy EDT of obstacles) {edt:>8.2f} s   ratio {build / edt:.2f}x")

    bounds = scene.bounds
    points = rng.uniform(bounds[0] + 20, bounds[1] - 20, size=(2000, 3))
    distance.clearance(scene, points[:1])  # build the BVHs outside the timing
    distance.clearance(scene, points[:1], method="grid")
    exact = 2000 / timed(lambda: distance.clearance(scene, points))
    single = 200 / timed(lambda: [distance.clearance(scene, p) for p in points[:200]])
    grid = 2000 / timed(lambda: distance.clearance(scene, points, method="grid"), repeat=3)
    vertices = np.concatenate([scene.meshes[name].vertices for name in scene.obstacles])

    def brute() -> None:
        for point in points[:50]:
            np.min(np.linalg.norm(vertices - point, axis=1))

    brute_rate = 50 / timed(brute)
    row("clearance exact, batch (pts/s)", exact, brute_rate, "pts/s", "numpy nearest vertex")
    row("clearance exact, single (pts/s)", single, brute_rate, "pts/s", "numpy nearest vertex")
    row("clearance grid, batch (pts/s)", grid, brute_rate, "pts/s", "numpy nearest vertex")

    starts = rng.uniform(bounds[0] + 30, bounds[1] - 30, size=(2000, 3))
    rolls = rng.uniform(-np.pi, np.pi, 2000)
    poses = [Pose(p, INSERTION_QUATERNION) for p in starts]

    def ours() -> None:
        for pose, roll in zip(poses, rolls):
            check_step(scene, pose, float(roll))

    def sampled() -> None:
        for pose, roll in zip(poses, rolls):
            scene.label_at(arc_points(pose, float(roll), n=10))

    row("step collision checks (checks/s)", 2000 / timed(ours), 2000 / timed(sampled), "checks/s", "11-point label sampling")


if __name__ == "__main__":
    main()
