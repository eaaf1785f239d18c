"""The benchmark's problems: scenes and the same start points for every planner.

Start points are drawn once per scene from the paper's start region
(``needlesim.entry.region.sample_start_points``) with a generator seeded by the run seed and the
scene's id, so adding or removing scenes never changes the starts of the others. They are
saved as ``starts.csv``; a later run in the same folder reads them back instead of drawing.
"""

from __future__ import annotations

import functools
import hashlib
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from needlesim.atomic import atomic_write_text
from needlesim.entry.region import sample_start_points
from needlesim.scene import Scene

STARTS_COLUMNS = ["scene_id", "scene_path", "start_index", "x", "y", "z", "seed", "side", "scene_hash"]
#: Columns a starts file may lack (written by older versions); filled with "".
OPTIONAL_STARTS_COLUMNS = ("scene_hash",)


def scene_digest(path: str | Path) -> str:
    """Content hash of a scene file (SHA-256 of its bytes, 16 hex digits): the scene's identity
    for resuming, so a different file under the same name is never taken for the old one."""
    path = Path(path)
    stat = path.stat()
    return _digest(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=4096)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class Problem:
    """One planning problem: a start point (mm, scene frame) in one scene file."""

    scene_id: str
    scene_path: str
    start_index: int
    start: tuple[float, float, float]


def scene_id_of(path: str | Path) -> str:
    """The id of a scene file: its name without the ``.npz`` suffix."""
    name = Path(path).name
    return name[: -len(".npz")] if name.endswith(".npz") else Path(name).stem


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    """The generator that draws ``scene_id``'s starts for run seed ``seed``."""
    return np.random.default_rng([int(seed), zlib.crc32(scene_id.encode("utf-8"))])


def _load_scene(path: str) -> Scene:
    return Scene.load(path)


def draw_starts(scene_paths: Sequence[str | Path], n: int, seed: int, *, side: str = "either",
                load: Callable[[str], object] = _load_scene) -> pd.DataFrame:
    """Draw ``n`` start points per scene; one row per (scene, start) with columns
    :data:`STARTS_COLUMNS`."""
    if int(n) < 1:
        raise ValueError(f"starts per scene must be >= 1, got {n!r}")
    ids = [scene_id_of(p) for p in scene_paths]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ValueError(f"scene files must have distinct names; repeated: {', '.join(duplicates)}")
    rows = []
    for path, scene_id in zip(scene_paths, ids):
        points = np.asarray(sample_start_points(load(str(path)), int(n), scene_rng(seed, scene_id), side=side))
        if points.shape != (int(n), 3):
            raise ValueError(f"sample_start_points returned shape {points.shape} for {path}, expected ({n}, 3)")
        digest = scene_digest(path) if Path(path).is_file() else ""
        for index, (x, y, z) in enumerate(points):
            rows.append([scene_id, str(path), index, float(x), float(y), float(z), int(seed), side, digest])
    return pd.DataFrame(rows, columns=STARTS_COLUMNS)


def read_starts(path: str | Path) -> pd.DataFrame:
    """Read a ``starts.csv``; raises ``ValueError`` naming the file if columns are missing."""
    path = Path(path)
    frame = pd.read_csv(path, dtype={"scene_id": str, "scene_path": str, "side": str, "x": float, "y": float,
                                     "z": float, "scene_hash": str}, keep_default_na=False,
                        na_values={"x": ["", "nan"], "y": ["", "nan"], "z": ["", "nan"]})
    for column in OPTIONAL_STARTS_COLUMNS:
        if column not in frame.columns:
            frame[column] = ""
    missing = [c for c in STARTS_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"start file {path} lacks the column(s) {', '.join(missing)}")
    return frame[STARTS_COLUMNS]


def write_starts(path: str | Path, starts: pd.DataFrame) -> Path:
    """Write ``starts`` to ``path`` atomically (full float precision)."""
    return atomic_write_text(path, starts[STARTS_COLUMNS].to_csv(index=False, float_format="%.17g"))


def load_or_draw_starts(path: str | Path, scene_paths: Sequence[str | Path], n: int, seed: int, *,
                        side: str = "either", load: Callable[[str], object] = _load_scene) -> pd.DataFrame:
    """The starts of ``scene_paths``: read from ``path`` where already drawn, drawn (and saved) otherwise.

    Raises ``ValueError`` if the saved starts were drawn with another seed, side or fewer
    starts per scene than ``n`` (use a new output folder for another protocol).
    """
    path = Path(path)
    saved = read_starts(path) if path.exists() else pd.DataFrame(columns=STARTS_COLUMNS)
    dropped = 0
    if len(saved):
        # A scene whose file content changed since its starts were drawn gets new starts (a
        # file under an old name is another scene); the same content keeps them.
        digests = {scene_id_of(p): scene_digest(p) for p in scene_paths if Path(p).is_file()}
        stale = saved["scene_id"].map(digests).fillna(saved["scene_hash"]) != saved["scene_hash"]
        saved = saved[~stale].reset_index(drop=True)
        dropped = int(stale.sum())
    for column, wanted in (("seed", int(seed)), ("side", side)):
        found = sorted({str(v) for v in saved[column].unique()})
        if len(saved) and found != [str(wanted)]:
            raise ValueError(f"{path} holds starts drawn with {column}={', '.join(found)}, not {wanted}; "
                             f"use another --out folder or the same {column}")
    wanted_ids = [scene_id_of(p) for p in scene_paths]
    counts = saved.groupby("scene_id")["start_index"].nunique() if len(saved) else pd.Series(dtype=int)
    short = [i for i in wanted_ids if i in counts.index and counts[i] < n]
    if short:
        raise ValueError(f"{path} holds fewer than {n} starts for {', '.join(short)}; use another --out folder")
    todo = [p for p, i in zip(scene_paths, wanted_ids) if i not in counts.index]
    if todo or dropped:
        drawn = draw_starts(todo, n, seed, side=side, load=load) if todo else saved.iloc[:0]
        saved = pd.concat([saved, drawn], ignore_index=True) if len(saved) else drawn
        write_starts(path, saved)
    selected = saved[saved["scene_id"].isin(wanted_ids) & (saved["start_index"] < n)].copy()
    current = dict(zip(wanted_ids, (str(p) for p in scene_paths)))
    selected["scene_path"] = selected["scene_id"].map(current)  # files may have moved since
    selected["rank"] = selected["scene_id"].map({scene_id: r for r, scene_id in enumerate(wanted_ids)})
    selected = selected.sort_values(["rank", "start_index"]).drop(columns="rank")
    return selected.reset_index(drop=True)


def problems_from_starts(starts: pd.DataFrame) -> list[Problem]:
    """One :class:`Problem` per row of a starts table."""
    return [Problem(str(r.scene_id), str(r.scene_path), int(r.start_index), (float(r.x), float(r.y), float(r.z)))
            for r in starts.itertuples(index=False)]
