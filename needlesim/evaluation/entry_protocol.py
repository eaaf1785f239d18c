"""``needlesim evaluate --protocol entry``: every planner picks its own entry, per scene.

Per test scene each planner gets the scene, the target and the entry region and returns
its best plan (:func:`needlesim.entry.search.search_entries`). One row per (planner, scene)
lands in ``entry.csv`` (rewritten atomically after every row; a re-run skips the rows
already there, except errors). The report, ``entry_report.md`` with ``entry_success.csv``
and ``entry_tables.md``, gives:

- success per scene against the scenes the oracle does not prove unsolvable for that
  planner's needle (at least one candidate entry left open), with Wilson intervals;
- the time of the whole search (oracle lookup, planning of every open candidate, objective).
  The oracle's screening of a scene's candidates is memoised on the scene, so before the
  timed searches of a scene each planner's candidates are screened once, untimed, and that
  time is the row's ``oracle_screening_s``: otherwise the first planner of each scene in a
  process paid about 2 s of screening that the others then looked up;
- the paper's metrics (Tables I-V) on the chosen plans.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from needlesim.atomic import atomic_write_text
from needlesim.evaluation.specs import PAPER_METRICS
from needlesim.evaluation.statistics import success_rates
from needlesim.evaluation.tables import markdown_table, metric_markdown, quantile_table

ENTRY_COLUMNS = [
    "planner", "scene_id", "scene_open", "candidates_tried", "candidates_reachable", "candidates_solved", "success",
    "entry_x", "entry_y", "entry_z", "entry_angle_deg", "search_time_s", "oracle_time_s", "planning_time_s",
    "objective_time_s", "oracle_screening_s", "clearance_beyond_exempt_mm", "path_length_mm", "computation_time_s",
    "min_obstacle_distance_mm", "nearest_obstacle", "length_inside_tumor_mm", "total_rotation_deg",
    "final_distance_to_target_mm", "status", "error",
]


def entry_row(planner_name: str, scene_id: str, scene: Any, planner: Any, config: Any) -> dict[str, Any]:
    """Screen the candidates (untimed, ``oracle_screening_s``), then search one scene with one
    planner and measure the chosen plan (one ``entry.csv`` row). Never raises for a failing
    planner: the row then has status ``"error"``."""
    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim.entry.search import screen_candidates, search_entries
    from needlesim.evaluation.metrics import plan_metrics

    row: dict[str, Any] = {c: math.nan for c in ENTRY_COLUMNS}
    row.update(planner=planner_name, scene_id=scene_id, error="", status="", nearest_obstacle="none",
               success=False, scene_open=False)
    try:
        row["oracle_screening_s"] = screen_candidates(scene, planner, config=config)[-1]
        result = search_entries(scene, planner, config=config)
        row.update(scene_open=result.reachable > 0, candidates_tried=result.tried,
                   candidates_reachable=result.reachable, candidates_solved=result.solved,
                   search_time_s=result.search_time_s, oracle_time_s=result.oracle_time_s,
                   planning_time_s=result.planning_time_s, objective_time_s=result.objective_time_s)
        best = result.best
        if best is None:
            row["status"] = "no_entry"
            return row
        metrics = plan_metrics(scene, best.plan, valid=True)
        row.update({k: metrics[k] for k in ("path_length_mm", "min_obstacle_distance_mm", "nearest_obstacle",
                                             "length_inside_tumor_mm", "total_rotation_deg",
                                             "final_distance_to_target_mm")})
        row.update(success=bool(metrics["success"]), status=best.plan.status, entry_x=float(best.pose.position[0]),
                   entry_y=float(best.pose.position[1]), entry_z=float(best.pose.position[2]),
                   entry_angle_deg=best.angle_deg, clearance_beyond_exempt_mm=best.objective["clearance_beyond_mm"],
                   computation_time_s=result.search_time_s)
    except Exception as error:  # noqa: BLE001 - recorded in the row, retried on resume
        row.update(status="error", error=traceback.format_exception_only(type(error), error)[-1].strip())
    return row


def read_entry_rows(path: str | Path) -> pd.DataFrame:
    """Read an ``entry.csv`` (an empty frame with :data:`ENTRY_COLUMNS` if it does not exist)."""
    path = Path(path)
    if not path.exists():
        return pd.DataFrame(columns=ENTRY_COLUMNS)
    frame = pd.read_csv(path, dtype={"planner": str, "scene_id": str, "status": str, "error": str,
                                     "nearest_obstacle": str}, keep_default_na=False, na_values=["", "nan", "NaN"])
    if "oracle_screening_s" not in frame.columns:  # written before the screening was timed apart
        frame["oracle_screening_s"] = math.nan
    missing = [c for c in ENTRY_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"entry results file {path} lacks the column(s) {', '.join(missing)}")
    for column in ("status", "error", "nearest_obstacle"):
        frame[column] = frame[column].fillna("")
    return frame[ENTRY_COLUMNS]


def run_entry_protocol(specs: Sequence[Any], scene_paths: Sequence[str], out_dir: str | Path, config: Any, *,
                       progress: bool = True) -> pd.DataFrame:
    """Run every planner spec on every scene (serially, in this process); returns the rows."""
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim.evaluation.problems import scene_id_of
    from needlesim.scene import Scene

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "entry.csv"
    frame = read_entry_rows(path)
    done = {(str(a), str(b)) for a, b, s in frame[["planner", "scene_id", "status"]].itertuples(index=False)
            if s != "error"}
    frame = frame[frame["status"] != "error"]
    planners = {spec.name: spec.build() for spec in specs}
    todo = [(p, s) for s in scene_paths for p in planners if (p, scene_id_of(s)) not in done]
    bar = tqdm(total=len(todo), desc="entry search", unit="search", disable=not progress, dynamic_ncols=True)
    scene, loaded = None, None
    for name, scene_path in todo:
        if loaded != scene_path:
            scene, loaded = Scene.load(scene_path), scene_path
        row = entry_row(name, scene_id_of(scene_path), scene, planners[name], config)
        frame = pd.concat([frame, pd.DataFrame([row], columns=ENTRY_COLUMNS)], ignore_index=True)
        atomic_write_text(path, frame.to_csv(index=False, float_format="%.10g"))
        bar.update(1)
    bar.close()
    order = {name: i for i, name in enumerate(planners)}
    scenes = {scene_id_of(s): i for i, s in enumerate(scene_paths)}
    frame = frame.assign(_p=frame["planner"].map(order).fillna(len(order)),
                         _s=frame["scene_id"].map(scenes).fillna(len(scenes)))
    frame = frame.sort_values(["_p", "_s"]).drop(columns=["_p", "_s"]).reset_index(drop=True)
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.10g"))
    return frame


def entry_success(frame: pd.DataFrame) -> pd.DataFrame:
    """Per planner: scenes, open scenes, successes, success over open scenes (Wilson 95 %),
    the search time (median, mean, max, s) and the untimed screening's median (s)."""

    rows = []
    for name, sub in frame.groupby("planner", sort=False):
        opened = sub[sub["scene_open"].astype(bool)]
        rate = success_rates(opened).iloc[0] if len(opened) else None
        times = pd.to_numeric(sub["search_time_s"], errors="coerce")
        rows.append({"planner": name, "scenes": len(sub), "open_scenes": len(opened),
                     "successes": int(sub["success"].astype(bool).sum()),
                     "open_rate": float(rate["rate"]) if rate is not None else math.nan,
                     "ci_low": float(rate["ci_low"]) if rate is not None else math.nan,
                     "ci_high": float(rate["ci_high"]) if rate is not None else math.nan,
                     "search_median_s": float(times.median()), "search_mean_s": float(times.mean()),
                     "search_max_s": float(times.max()),
                     "screening_median_s": float(pd.to_numeric(sub["oracle_screening_s"], errors="coerce").median()),
                     "candidates_reachable_mean": float(pd.to_numeric(sub["candidates_reachable"]).mean()),
                     "candidates_solved_mean": float(pd.to_numeric(sub["candidates_solved"]).mean())})
    return pd.DataFrame(rows).set_index("planner")


def write_entry_report(frame: pd.DataFrame, out_dir: str | Path, *, provenance: Sequence[str] = ()) -> dict[str, Path]:
    """Write ``entry_success.csv``, ``entry_tables.md`` and ``entry_report.md`` into ``out_dir``."""

    if frame is None or not len(frame):
        raise ValueError("no entry-search rows to report on: entry.csv is empty")
    out_dir = Path(out_dir)
    success = entry_success(frame)
    order = list(success.index)
    solved = frame[frame["success"].astype(bool)]
    written = {"entry_success_csv": atomic_write_text(out_dir / "entry_success.csv",
                                                      success.to_csv(float_format="%.6g"))}
    tables = [metric_markdown(quantile_table(solved, spec.key, order=order), spec) for spec in PAPER_METRICS]
    tables_text = "# Paper metrics on the chosen plans (entry protocol)\n\n" + "\n".join(tables)
    written["entry_tables_md"] = atomic_write_text(out_dir / "entry_tables.md", tables_text)
    errors = int((frame["status"] == "error").sum())
    lines = ["# needlesim entry-search protocol", ""]
    lines += [f"- {line}" for line in provenance]
    lines += [f"- {frame['scene_id'].nunique()} scene(s), planners {', '.join(order)}; each planner searches the "
              "entry region of every scene and returns its best plan (`needlesim.entry.search`); "
              f"{errors} error row(s)", "",
              "## Success per scene", "",
              "`open_scenes`: scenes where the solvability oracle leaves at least one candidate entry open for "
              "the planner's needle (the curved needle's model for the steered planners; the re-aimed rigid "
              "needle's for `straight`). `open_rate`: successes / open scenes, Wilson 95 % interval. Search "
              "times include the oracle's lookup, planning every open candidate and measuring the objective; "
              "the oracle's screening of each scene's candidates runs once per planner before the timed search "
              "(memoised on the scene; `screening_median_s`, the first planner's, is the real cost).", "",
              markdown_table(success, decimals={"open_rate": 3, "ci_low": 3, "ci_high": 3, "search_median_s": 3,
                                                "search_mean_s": 3, "search_max_s": 3, "screening_median_s": 3,
                                                "candidates_reachable_mean": 1, "candidates_solved_mean": 1},
                             index_label="planner"), "",
              "## The paper's metrics on the chosen plans", "",
              "Computation time here is the whole search.", "", *tables, ""]
    written["entry_report_md"] = atomic_write_text(out_dir / "entry_report.md", "\n".join(lines))
    return written


def describe_times(frame: pd.DataFrame) -> str:
    """One line: median search time per planner."""
    medians = frame.groupby("planner")["search_time_s"].median()
    return ", ".join(f"{name} {value:.3f} s" for name, value in medians.items())
