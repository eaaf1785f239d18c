"""The solvability oracle's verdict on every benchmark problem (``oracle.csv``).

One row per (scene, start): the verdict of :func:`needlesim.reachability.solvability` for
the paper's needle (insertion frame, curvature 0.01 /mm, 150 mm, 5 mm target, needle radius
0), the same for every planner: it is a property of the problem. The report restricts the
success rates to the problems the oracle leaves open (``open_*`` columns). A re-run reads
the saved verdicts back and computes only the missing ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from needlesim.atomic import atomic_write_text
from needlesim.evaluation.problems import Problem
from needlesim.scene import Scene
from needlesim.reachability import solvability

ORACLE_COLUMNS = ["scene_id", "start_index", "oracle_status", "oracle_test", "oracle_reason"]


def _load_scene(path: str):  # noqa: ANN202 - Scene, imported lazily

    return Scene.load(path)


def problem_verdicts(problems: Sequence[Problem], *, load: Callable[[str], object] = _load_scene,
                     progress: bool = False, **options: float) -> pd.DataFrame:
    """The oracle's verdict on each problem (rows :data:`ORACLE_COLUMNS`); ``options`` are
    :func:`~needlesim.reachability.solvability` keywords (default: the paper's needle)."""
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm


    rows = []
    scene, scene_path = None, None
    for problem in tqdm(problems, desc="oracle", unit="problem", disable=not progress):
        if problem.scene_path != scene_path:
            scene, scene_path = load(problem.scene_path), problem.scene_path
        verdict = solvability(scene, np.asarray(problem.start, dtype=np.float64), scene.landmarks["target"], **options)
        rows.append([problem.scene_id, problem.start_index, verdict.status, verdict.test, verdict.reason])
    return pd.DataFrame(rows, columns=ORACLE_COLUMNS)


def read_columns(path: str | Path, columns: Sequence[str], kind: str, text: Sequence[str]) -> pd.DataFrame:
    """``columns`` of the CSV file ``path`` (``text`` columns read as strings, empty fields kept
    as ""); raises ``ValueError`` naming the ``kind`` of file and the missing columns."""
    frame = pd.read_csv(path, dtype={name: str for name in text}, keep_default_na=False)
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(f"{kind} file {path} lacks the column(s) {', '.join(missing)}")
    return frame[list(columns)]


def read_verdicts(path: str | Path) -> pd.DataFrame:
    """Read an ``oracle.csv``; raises ``ValueError`` naming the file if columns are missing."""
    return read_columns(path, ORACLE_COLUMNS, "oracle", ("scene_id", "oracle_status", "oracle_test", "oracle_reason"))


def load_or_compute_verdicts(path: str | Path, problems: Sequence[Problem], *, progress: bool = False,
                             load: Callable[[str], object] = _load_scene) -> pd.DataFrame:
    """The verdicts of ``problems``: read from ``path`` where saved, computed (and saved) otherwise."""
    path = Path(path)
    saved = read_verdicts(path) if path.exists() else pd.DataFrame(columns=ORACLE_COLUMNS)
    have = {(str(a), int(b)) for a, b in saved[["scene_id", "start_index"]].itertuples(index=False)}
    todo = [p for p in problems if (p.scene_id, p.start_index) not in have]
    if todo:
        computed = problem_verdicts(todo, load=load, progress=progress)
        saved = pd.concat([saved, computed], ignore_index=True) if len(saved) else computed
        atomic_write_text(path, saved[ORACLE_COLUMNS].to_csv(index=False))
    wanted = {(p.scene_id, p.start_index) for p in problems}
    keep = [(str(a), int(b)) in wanted for a, b in saved[["scene_id", "start_index"]].itertuples(index=False)]
    return saved[keep].reset_index(drop=True)


def open_mask(plans: pd.DataFrame, verdicts: pd.DataFrame) -> pd.Series:
    """(rows,) bool: plan rows whose problem the oracle leaves open (not ``unreachable``);
    rows of a problem without a verdict count as open."""
    status = dict(zip(zip(verdicts["scene_id"].astype(str), verdicts["start_index"].astype(int)),
                      verdicts["oracle_status"].astype(str)))
    keys = zip(plans["scene_id"].astype(str), plans["start_index"].astype(int))
    return pd.Series([status.get(k, "unknown") != "unreachable" for k in keys], index=plans.index)
