"""The open protocol: per scene, start points the solvability oracle does not prove unsolvable.

The paper's fixed-start protocol draws 10 starts per scene from its start region; with the
tip pointing inferior most of them cannot reach the target at all (``results/full``: the
oracle proves 630 of 680 unsolvable). The open protocol draws candidates from the same
region, with a generator seeded by the run seed and the scene's id
(:func:`needlesim.evaluation.problems.scene_rng`), in chunks of :data:`CHUNK`, and keeps the
first ``per_scene`` that the oracle (:func:`needlesim.reachability.solvability`, the paper's
needle, whole 5 mm steps) leaves open, looking at most at ``max_candidates``. A scene with
fewer is kept with what it has and reported (``screening.csv``, ``run.json`` and the
report), never dropped silently.

Outputs (beside the usual ones of :mod:`needlesim.evaluation.runner`): ``starts.csv`` (the
kept starts, ``start_index`` 0, 1, ... in draw order), ``oracle.csv`` (their verdicts, all
open) and ``screening.csv`` (one row per scene, :data:`SCREENING_COLUMNS`). A re-run in the
same folder reads them back; a scene whose file changed is screened again.

From Python, :func:`open_problems` returns the problems of a cohort split::

    from needlesim.evaluation.open_protocol import open_problems
    problems = open_problems("test", seed=2023, per_scene=10)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from needlesim.atomic import atomic_write_text
from needlesim.entry.region import StartRegion
from needlesim.evaluation.oracle import ORACLE_COLUMNS, read_columns, read_verdicts
from needlesim.evaluation.problems import (
    STARTS_COLUMNS, Problem, problems_from_starts, read_starts, scene_digest, scene_id_of, scene_rng, write_starts,
)
from needlesim.kinematics import INSERTION_QUATERNION, Pose, tip_direction
from needlesim.reachability import reachable_mask, solvability
from needlesim.scene import Scene
from needlesim.task import PAPER_TASK

__all__ = ["CHUNK", "DEFAULT_MAX_CANDIDATES", "SCREENING_COLUMNS", "OpenScreening", "load_or_screen",
           "open_problems", "screen_open_starts", "shortfall_lines", "unplanned_lines"]

SCREENING_COLUMNS = ["scene_id", "candidates", "passed_closed_form", "judged", "open_found", "kept", "shortfall",
                     "per_scene", "max_candidates", "seed", "side", "scene_hash", "note"]
CHUNK = 50
"""Candidates drawn from the start region at a time (the draw order is fixed by the seed)."""
DEFAULT_MAX_CANDIDATES = 2000
"""Candidates looked at per scene before a scene counts as short (the paper's region holds
about 1 open start in 5-30 on the v4 cohort)."""

_INFERIOR = tip_direction(Pose(np.zeros(3), INSERTION_QUATERNION))


@dataclass(frozen=True)
class OpenScreening:
    """The open protocol's problems.

    Attributes:
        starts: the kept starts (:data:`~needlesim.evaluation.problems.STARTS_COLUMNS`).
        verdicts: the oracle's verdict on each kept start (:data:`~needlesim.evaluation.oracle.ORACLE_COLUMNS`).
        screening: one row per scene (:data:`SCREENING_COLUMNS`): candidates looked at,
            open starts found, kept, and the shortfall below ``per_scene``.
    """

    starts: pd.DataFrame
    verdicts: pd.DataFrame
    screening: pd.DataFrame

    @property
    def problems(self) -> list[Problem]:
        """One :class:`~needlesim.evaluation.problems.Problem` per kept start."""
        return problems_from_starts(self.starts)

    @property
    def short(self) -> pd.DataFrame:
        """The screening rows of scenes with fewer than ``per_scene`` open starts."""
        return self.screening[self.screening["shortfall"] > 0]


def _load_scene(path: str) -> Scene:
    return Scene.load(path)


def _screen_scene(scene: Scene, path: str, per_scene: int, seed: int, side: str,
                  max_candidates: int) -> tuple[list[list], list[list], list]:
    """Starts rows, verdict rows and the screening row of one scene."""
    scene_id = scene_id_of(path)
    digest = scene_digest(path) if Path(path).is_file() else ""
    task = PAPER_TASK
    starts: list[list] = []
    verdicts: list[list] = []
    counts = {"candidates": 0, "passed": 0, "judged": 0}
    note = ""
    try:
        region = StartRegion.from_scene(scene, side)
    except ValueError as error:
        region, note = None, f"no start region: {error}"
    if "target" not in scene.landmarks:
        region, note = None, "the scene has no target landmark"
    rng = scene_rng(seed, scene_id)
    target = np.asarray(scene.landmarks.get("target", np.zeros(3)), dtype=np.float64)
    while region is not None and len(starts) < per_scene and counts["candidates"] < max_candidates:
        candidates = region.sample(rng, min(CHUNK, max_candidates - counts["candidates"]))
        counts["candidates"] += len(candidates)
        passed = reachable_mask(candidates, _INFERIOR, target, task.kappa, task.target_radius, task.max_insertion)
        counts["passed"] += int(passed.sum())
        for point in candidates[passed]:
            counts["judged"] += 1
            verdict = solvability(scene, point, target, target_radius=task.target_radius,
                                  needle_radius=task.needle_radius, kappa=task.kappa, step_length=task.step_length,
                                  max_insertion=task.max_insertion)
            if verdict.open:
                index = len(starts)
                starts.append([scene_id, path, index, *map(float, point), int(seed), side, digest])
                verdicts.append([scene_id, index, verdict.status, verdict.test, verdict.reason])
                if len(starts) == per_scene:
                    break
    if region is not None and not starts:
        note = f"no open start among {counts['candidates']} candidates of the start region (side {side})"
    screening = [scene_id, counts["candidates"], counts["passed"], counts["judged"], len(starts), len(starts),
                 per_scene - len(starts), per_scene, max_candidates, int(seed), side, digest, note]
    return starts, verdicts, screening


def screen_open_starts(scene_paths: Sequence[str | Path], per_scene: int, seed: int, *, side: str = "either",
                       max_candidates: int = DEFAULT_MAX_CANDIDATES, load: Callable[[str], Scene] = _load_scene,
                       progress: bool = False) -> OpenScreening:
    """Screen every scene (see the module docstring); scenes keep the order of ``scene_paths``.

    Raises ``ValueError`` for ``per_scene`` < 1, ``max_candidates`` < ``per_scene`` or
    repeated scene names.
    """
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    if int(per_scene) < 1:
        raise ValueError(f"starts per scene must be >= 1, got {per_scene!r}")
    if int(max_candidates) < int(per_scene):
        raise ValueError(f"max_candidates ({max_candidates}) must be >= the starts per scene ({per_scene})")
    ids = [scene_id_of(p) for p in scene_paths]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise ValueError(f"scene files must have distinct names; repeated: {', '.join(repeated)}")
    starts, verdicts, screening = [], [], []
    for path in tqdm([str(p) for p in scene_paths], desc="open starts", unit="scene", disable=not progress):
        rows, judged, summary = _screen_scene(load(path), path, int(per_scene), int(seed), side, int(max_candidates))
        starts += rows
        verdicts += judged
        screening.append(summary)
    return OpenScreening(pd.DataFrame(starts, columns=STARTS_COLUMNS), pd.DataFrame(verdicts, columns=ORACLE_COLUMNS),
                         pd.DataFrame(screening, columns=SCREENING_COLUMNS))


def read_screening(path: str | Path) -> pd.DataFrame:
    """Read a ``screening.csv``; raises ``ValueError`` naming the file if columns are missing."""
    return read_columns(path, SCREENING_COLUMNS, "screening", ("scene_id", "side", "scene_hash", "note"))


def load_or_screen(out_dir: str | Path, scene_paths: Sequence[str | Path], per_scene: int, seed: int, *,
                   side: str = "either", max_candidates: int = DEFAULT_MAX_CANDIDATES,
                   load: Callable[[str], Scene] = _load_scene, progress: bool = False) -> OpenScreening:
    """The open problems of ``scene_paths``: read from ``out_dir`` (``screening.csv``,
    ``starts.csv``, ``oracle.csv``) where already screened with the same settings and scene
    content, screened (and saved atomically) otherwise.

    Raises ``ValueError`` if the folder was screened with another seed, side, starts per
    scene or candidate limit (use a new folder for another protocol).
    """
    out_dir = Path(out_dir)
    files = {name: out_dir / f"{name}.csv" for name in ("screening", "starts", "oracle")}
    if files["screening"].exists():
        saved = OpenScreening(read_starts(files["starts"]), read_verdicts(files["oracle"]),
                              read_screening(files["screening"]))
    else:
        if files["starts"].exists():
            raise ValueError(f"{files['starts']} was written by the paper protocol; use another --out folder "
                             "for --protocol open")
        saved = OpenScreening(pd.DataFrame(columns=STARTS_COLUMNS), pd.DataFrame(columns=ORACLE_COLUMNS),
                              pd.DataFrame(columns=SCREENING_COLUMNS))
    for column, wanted in (("seed", int(seed)), ("side", side), ("per_scene", int(per_scene)),
                           ("max_candidates", int(max_candidates))):
        found = sorted({str(v) for v in saved.screening[column].unique()})
        if len(saved.screening) and found != [str(wanted)]:
            raise ValueError(f"{files['screening']} was screened with {column}={', '.join(found)}, not {wanted}; "
                             f"use another --out folder or the same setting")
    paths = [str(p) for p in scene_paths]
    wanted_ids = [scene_id_of(p) for p in paths]
    current = {scene_id_of(p): scene_digest(p) for p in paths if Path(p).is_file()}
    unchanged = np.array([current.get(i, h) == h for i, h in zip(saved.screening["scene_id"],
                                                                  saved.screening["scene_hash"])], dtype=bool)
    fresh = saved.screening[unchanged]
    todo = [p for p, i in zip(paths, wanted_ids) if i not in set(fresh["scene_id"])]
    if todo or len(fresh) < len(saved.screening):
        keep = set(fresh["scene_id"]) - {scene_id_of(p) for p in todo}
        new = screen_open_starts(todo, per_scene, seed, side=side, max_candidates=max_candidates, load=load,
                                 progress=progress)
        parts = [(frame[frame["scene_id"].isin(keep)], fresh_rows) for frame, fresh_rows in
                 ((saved.starts, new.starts), (saved.verdicts, new.verdicts), (saved.screening, new.screening))]
        saved = OpenScreening(*(pd.concat([a, b], ignore_index=True) if len(a) else b for a, b in parts))
        out_dir.mkdir(parents=True, exist_ok=True)
        write_starts(files["starts"], saved.starts)
        atomic_write_text(files["oracle"], saved.verdicts[ORACLE_COLUMNS].to_csv(index=False))
        atomic_write_text(files["screening"], saved.screening[SCREENING_COLUMNS].to_csv(index=False))
    rank = {scene_id: r for r, scene_id in enumerate(wanted_ids)}
    where = dict(zip(wanted_ids, paths))

    def select(frame: pd.DataFrame, by: list[str]) -> pd.DataFrame:
        frame = frame[frame["scene_id"].isin(rank)].copy()
        frame["_rank"] = frame["scene_id"].map(rank)
        return frame.sort_values(["_rank", *by]).drop(columns="_rank").reset_index(drop=True)

    starts = select(saved.starts, ["start_index"])
    starts["scene_path"] = starts["scene_id"].map(where)  # files may have moved since
    return OpenScreening(starts, select(saved.verdicts, ["start_index"]), select(saved.screening, []))


def shortfall_lines(screening: pd.DataFrame) -> list[str]:
    """Report lines: how many open problems the protocol found, and every scene short of them."""
    if not len(screening):
        return []
    per_scene = int(screening["per_scene"].max())
    kept, candidates = int(screening["kept"].sum()), int(screening["candidates"].sum())
    short = screening[screening["shortfall"] > 0]
    lines = [f"Open protocol: {kept} problems on {len(screening)} scene(s), up to {per_scene} per scene: the first "
             f"starts of the paper's start region (side {screening['side'].iloc[0]}, seed "
             f"{int(screening['seed'].iloc[0])}) that the solvability oracle does not prove unsolvable "
             f"({candidates} candidates drawn in all, at most {int(screening['max_candidates'].iloc[0])} per scene; "
             "`screening.csv`)."]
    if len(short):
        lines.append(f"{len(short)} scene(s) have fewer than {per_scene} open starts (shortfall "
                     f"{int(short['shortfall'].sum())} problems): "
                     + "; ".join(f"{r.scene_id} {int(r.kept)} of {per_scene}" + (f" ({r.note})" if r.note else "")
                                 for r in short.itertuples()) + ".")
    else:
        lines.append(f"Every scene has {per_scene} open starts.")
    return lines


def unplanned_lines(screening: pd.DataFrame, planned_scenes: Sequence[str]) -> list[str]:
    """A report line naming the screened scenes with open starts that have no plan rows (a run
    stopped early or limited with ``--scenes``), or nothing when every such scene was planned."""
    planned = set(map(str, planned_scenes))
    missing = [str(s) for s, kept in zip(screening["scene_id"], screening["kept"]) if kept > 0 and str(s) not in planned]
    if not missing:
        return []
    problems = int(screening.loc[screening["scene_id"].astype(str).isin(missing), "kept"].sum())
    return [f"{len(missing)} screened scene(s) with open starts ({problems} problems) have no plan rows (the run was "
            f"stopped or limited with --scenes): {', '.join(missing)}."]


def open_problems(split: str = "test", *, seed: int = 2023, per_scene: int = 10, side: str = "either",
                  limit: int | None = None, max_candidates: int = DEFAULT_MAX_CANDIDATES,
                  cache: str | Path | None = None, progress: bool = False) -> list[Problem]:
    """The open protocol's problems of a cohort split (``"test"`` or ``"train"``; its first
    ``limit`` scenes), as ``needlesim evaluate --protocol open`` draws them with the same
    ``seed`` (default 2023, the evaluation's) and ``side``.

    Screening costs about 3 s a scene (scene load and oracle); with ``cache`` (a folder, e.g.
    an ``evaluate --protocol open`` output folder) the screening is read from and saved there.
    Scenes short of open starts contribute what they have (see :func:`screen_open_starts`).
    """
    # lazy: the cohort module pulls in the anatomy pipeline
    from needlesim.anatomy.cohort import cohort_scene_paths

    if split not in ("test", "train"):
        raise ValueError(f"split must be 'test' or 'train', got {split!r}")
    paths = [str(p) for p in cohort_scene_paths(split, limit=limit)]
    if cache is not None:
        return load_or_screen(cache, paths, per_scene, seed, side=side, max_candidates=max_candidates,
                              progress=progress).problems
    return screen_open_starts(paths, per_scene, seed, side=side, max_candidates=max_candidates,
                              progress=progress).problems
