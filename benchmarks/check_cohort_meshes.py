"""Check every cohort scene's stored meshes against its labels (issue 28), and time the check.

For each cached cohort scene: the stored meshes must all be kept by
:func:`needlesim.scene_checks.check_scene_arrays` (none rebuilt), and garbage versions of each
mesh (random in-range faces, permuted vertex rows, inward winding) must all be refused (named
for rebuilding). The check's time is compared with the baseline check (the scene_checks module
of ``--baseline``, a git revision, default the commit before issue 28) on the same arrays in the
same run, since the machine is shared (each timed ``--repeats`` times, the fastest kept).

    python benchmarks/check_cohort_meshes.py --json benchmarks/results/cohort_meshes.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

GARBAGE = ("random faces", "permuted vertex rows", "inward winding")


def baseline_module(revision: str):  # noqa: ANN201
    """``needlesim/scene_checks.py`` as of ``revision``, imported under another name."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{revision}:needlesim/scene_checks.py"],
                            capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "baseline_scene_checks.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("baseline_scene_checks", path)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def garbage(content: dict, name: str, kind: str, rng: np.random.Generator) -> dict:
    vertices, faces = content[f"mesh_{name}_vertices"], content[f"mesh_{name}_faces"]
    if kind == "random faces":
        return {**content, f"mesh_{name}_faces": rng.integers(0, len(vertices), faces.shape).astype(faces.dtype)}
    if kind == "permuted vertex rows":
        return {**content, f"mesh_{name}_vertices": vertices[rng.permutation(len(vertices))]}
    return {**content, f"mesh_{name}_faces": faces[:, ::-1].copy()}


def timed(function, *args, repeats: int = 1) -> tuple[float, object]:  # noqa: ANN001
    """(the fastest of ``repeats`` runs in s, the result): the minimum is the least disturbed by
    the other work on a shared machine."""
    best, result = float("inf"), None
    for _ in range(repeats):
        started = time.perf_counter()
        result = function(*args)
        best = min(best, time.perf_counter() - started)
    return best, result


def main(argv: list[str] | None = None) -> int:
    from needlesim.anatomy.cohort import cached_scene_paths, load_recipe
    from needlesim.scene import Scene
    from needlesim.scene_checks import check_scene_arrays, read_scene_arrays

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="f801a7f", help="git revision of the baseline check")
    parser.add_argument("--limit", type=int, default=None, help="only the first N cached scenes")
    parser.add_argument("--repeats", type=int, default=3, help="time each check this many times, keep the fastest")
    parser.add_argument("--json", type=Path, default=None, help="write the per-scene results here")
    args = parser.parse_args(argv)
    logging.disable(logging.WARNING)
    base = baseline_module(args.baseline)
    paths = cached_scene_paths(load_recipe())[: args.limit]
    rng = np.random.default_rng(0)
    rows = []
    for path in paths:
        content = read_scene_arrays(path)
        new_s, checked = timed(check_scene_arrays, content, str(path), repeats=args.repeats)
        old_s, _ = timed(base.check_scene_arrays, content, str(path), repeats=args.repeats)
        load_s, _ = timed(Scene.load, path, repeats=args.repeats)
        refused = {}
        for name in checked.meshes:
            for kind in GARBAGE:
                result = check_scene_arrays(garbage(content, name, kind, rng), str(path))
                refused[f"{name}: {kind}"] = name in result.rebuild
        rows.append({"scene": path.name, "kept": sorted(checked.meshes), "rebuilt": list(checked.rebuild),
                     "garbage_refused": refused, "check_s": new_s, "baseline_check_s": old_s, "load_s": load_s})
        print(f"{path.name}: kept {', '.join(sorted(checked.meshes))}; rebuilt {list(checked.rebuild) or 'none'}; "
              f"garbage refused {sum(refused.values())}/{len(refused)}; check {new_s:.3f} s "
              f"(baseline {old_s:.3f} s), load {load_s:.3f} s", flush=True)
    ratio = statistics.median(r["check_s"] / r["baseline_check_s"] for r in rows)
    summary = {
        "scenes": len(rows),
        "scenes_with_a_rebuilt_mesh": sum(bool(r["rebuilt"]) for r in rows),
        "garbage_meshes": sum(len(r["garbage_refused"]) for r in rows),
        "garbage_refused": sum(sum(r["garbage_refused"].values()) for r in rows),
        "median_check_s": statistics.median(r["check_s"] for r in rows),
        "median_baseline_check_s": statistics.median(r["baseline_check_s"] for r in rows),
        "median_check_ratio": ratio,
        "median_load_s": statistics.median(r["load_s"] for r in rows),
        "median_added_share_of_load": statistics.median((r["check_s"] - r["baseline_check_s"]) / r["load_s"]
                                                        for r in rows),
        "repeats": args.repeats,
        "baseline": args.baseline,
    }
    print(json.dumps(summary, indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "scenes": rows}, indent=1))
    ok = summary["scenes_with_a_rebuilt_mesh"] == 0 and summary["garbage_refused"] == summary["garbage_meshes"]
    return 0 if ok and rows else 1


if __name__ == "__main__":
    sys.exit(main())
