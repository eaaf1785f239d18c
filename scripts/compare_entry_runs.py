"""Compare two entry-protocol runs (e.g. a 0- and a 20-degree cone) on the scenes both hold.

Per planner: the scenes both runs searched, how many each leaves open (the oracle keeps at
least one candidate) and solves, the scenes only one of them opens, and the mean minimum
obstacle distance, clearance beyond the first 3 mm and path length of the plans on the scenes
both solved (a like-for-like comparison of the chosen plans). Prints a Markdown table::

    .venv/bin/python scripts/compare_entry_runs.py results/entry results/entry-cone20
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

METRICS = (("min_obstacle_distance_mm", "min. obstacle distance"), ("clearance_beyond_exempt_mm", "clearance beyond 3 mm"),
           ("path_length_mm", "path length"))


def comparison_rows(first, second) -> list[dict]:  # noqa: ANN001 - pandas frames (imported lazily)
    """One dict per planner present in both entry tables (see the module docstring)."""
    rows = []
    for planner in [p for p in second["planner"].unique() if p in set(first["planner"])]:
        a = first[first["planner"] == planner].set_index("scene_id")
        b = second[second["planner"] == planner].set_index("scene_id")
        scenes = a.index.intersection(b.index)
        a, b = a.loc[scenes], b.loc[scenes]
        both = scenes[a["success"].astype(bool).to_numpy() & b["success"].astype(bool).to_numpy()]
        row = {"planner": planner, "scenes": len(scenes), "open_a": int(a["scene_open"].sum()),
               "open_b": int(b["scene_open"].sum()), "solved_a": int(a["success"].sum()),
               "solved_b": int(b["success"].sum()),
               "opened": int((~a["scene_open"].astype(bool) & b["scene_open"].astype(bool)).sum()),
               "closed": int((a["scene_open"].astype(bool) & ~b["scene_open"].astype(bool)).sum()),
               "both_solved": len(both)}
        for key, _ in METRICS:
            row[f"{key}_a"] = float(a.loc[both, key].mean()) if len(both) else float("nan")
            row[f"{key}_b"] = float(b.loc[both, key].mean()) if len(both) else float("nan")
        rows.append(row)
    return rows


def markdown(rows: list[dict], label_a: str, label_b: str) -> str:
    """The comparison as a Markdown table (``label_a`` / ``label_b`` name the runs)."""
    head = ["planner", "scenes", f"open {label_a} / {label_b}", "opened / closed", f"solved {label_a} / {label_b}",
            "both solved", *[f"{name} (mm) {label_a} / {label_b}" for _, name in METRICS]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["planner"], str(r["scenes"]), f"{r['open_a']} / {r['open_b']}", f"{r['opened']} / {r['closed']}",
                 f"{r['solved_a']} / {r['solved_b']}", str(r["both_solved"]),
                 *[f"{r[key + '_a']:.2f} / {r[key + '_b']:.2f}" for key, _ in METRICS]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Compare two entry-protocol runs on their common scenes.")
    parser.add_argument("first", type=Path, help="results folder of the first run (its entry.csv)")
    parser.add_argument("second", type=Path, help="results folder of the second run")
    parser.add_argument("--labels", nargs=2, default=("A", "B"), metavar=("A", "B"))
    args = parser.parse_args(argv)

    from needlesim.evaluation.entry_protocol import read_entry_rows

    first, second = (read_entry_rows(folder / "entry.csv") for folder in (args.first, args.second))
    print(markdown(comparison_rows(first, second), *args.labels))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
