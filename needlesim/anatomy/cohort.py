"""The synthetic cohort: a recipe in ``needlesim/data/scenes/cohort.json`` (88 subjects, 20 train / 68 test,
fixed seed) turned into prepared scenes on demand, cached under ``$NEEDLESIM_DATA``
(default ``~/.cache/needlesim``) in a folder keyed by the recipe's hash.

Subject ``i`` (0-based) is ``IXI<100+i+1>-Synth-<i+1>``: its phantom files are written with
the seed ``(seed, i, 0)``, BraTS-like tumor ``j`` with ``(seed, 1_000_000 + j)``, and it is
prepared with ``(seed, i)`` exactly as ``needlesim prepare`` prepares subject ``i`` of a
folder, so ``needlesim phantom --cohort`` followed by a folder ``prepare`` gives the same
label volumes. Every file is written to a temporary name and renamed, so a killed run
leaves nothing half-written and the next run carries on; a per-subject file lock lets
several processes (a training run and an evaluation, say) fill the same cache at once.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from needlesim.anatomy.io import AnatomyInputError
from needlesim.anatomy.prepare import (
    INDEX_FORMAT, PrepareConfig, SubjectFiles, pick_tumor_index, prepare_subject, split_subjects, write_json_atomic,
)
from needlesim.anatomy.template import TEMPLATE_NAME, scenes_dir
from dataclasses import replace
from needlesim.anatomy.template import load_template

SPLITS = ("train", "test", "all")
TUMOR_SEED_OFFSET = 1_000_000


@dataclass(frozen=True)
class CohortRecipe:
    """The cohort's definition (defaults are the paper's 88 = 20 + 68).

    Attributes:
        name: label of the cohort.
        generator_version: bumped whenever the phantom generator changes its output. 3: the
            IXI-like cohort of sessions 2-3; 4 (shipped since session 4): the same with the
            arterial trunks moved out of brain tissue into the cisterns and fissures
            (``VesselTreeConfig.subarachnoid_trunks``, docs/data.md).
        seed: root seed of every random choice.
        n_subjects: subjects (paper: 88).
        n_train: training subjects (paper: 20); the rest are test subjects (68).
        n_tumors: BraTS-like tumor volumes to pick from.
        vessels: ``"ixi"`` (IXI-like TOF slab, basal arteries brightest) or ``"cortical"``
            (the older dense surface vessels in a whole-head MRA, a harder variant).
        mra_slab_centre_mni: template (MNI) mm point the MRA slab is centred on (``"ixi"``).
        min_vessel_radius_mm: thinnest vessel grown (mm, > 0).
        trunk_radius_scale: factor on the arterial trunk radii (> 0).
        tumor_volume_ml: (lo, median, hi) of the solid-tumor volume distribution (ml).
    """

    name: str = "needlesim-synthetic-88"
    generator_version: int = 4
    seed: int = 20230511
    n_subjects: int = 88
    n_train: int = 20
    n_tumors: int = 88
    description: str = ""
    vessels: str = "ixi"
    mra_slab_centre_mni: tuple[float, float, float] = (0.0, -10.0, -10.0)
    min_vessel_radius_mm: float = 0.5
    trunk_radius_scale: float = 1.0
    tumor_volume_ml: tuple[float, float, float] = (3.0, 30.0, 100.0)

    def __post_init__(self) -> None:
        if self.n_subjects < 1 or not 0 <= self.n_train <= self.n_subjects or self.n_tumors < 1:
            raise ValueError(f"inconsistent cohort recipe: {self}")
        object.__setattr__(self, "mra_slab_centre_mni", tuple(float(v) for v in self.mra_slab_centre_mni))
        object.__setattr__(self, "tumor_volume_ml", tuple(float(v) for v in self.tumor_volume_ml))
        # lazy: loads scipy; needed only when this runs
        from needlesim.anatomy.vesseltree import VESSEL_RECIPES

        if self.vessels not in VESSEL_RECIPES:
            raise ValueError(f"cohort recipe field 'vessels' must be one of {VESSEL_RECIPES}, got {self.vessels!r}")
        for name in ("min_vessel_radius_mm", "trunk_radius_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"cohort recipe field {name!r} must be > 0, got {getattr(self, name)}")
        if len(self.mra_slab_centre_mni) != 3:
            raise ValueError(f"cohort recipe field 'mra_slab_centre_mni' must be 3 numbers (MNI mm), got {self.mra_slab_centre_mni}")
        if len(self.tumor_volume_ml) != 3 or not 0 < self.tumor_volume_ml[0] <= self.tumor_volume_ml[1] <= self.tumor_volume_ml[2]:
            raise ValueError(f"cohort recipe field 'tumor_volume_ml' must be (lo, median, hi) with 0 < lo <= median <= hi, "
                             f"got {self.tumor_volume_ml}")

    def phantom_config(self):
        """The :class:`~needlesim.anatomy.phantom.PhantomConfig` this recipe asks for."""

        # lazy: loads scipy; needed only when this runs
        from needlesim.anatomy.phantom import IXI_TOF, PhantomConfig
        from needlesim.anatomy.vesseltree import VesselTreeConfig

        vessels = VesselTreeConfig(recipe=self.vessels, min_radius_mm=self.min_vessel_radius_mm,
                                   trunk_radius_scale=self.trunk_radius_scale,
                                   subarachnoid_trunks=self.generator_version >= 4)
        mra = replace(IXI_TOF, slab_centre_mni=self.mra_slab_centre_mni) if self.vessels == "ixi" else None
        return PhantomConfig(vessels=vessels, mra=mra)

    def tumor_config(self):
        """The :class:`~needlesim.anatomy.phantom.TumorPhantomConfig` this recipe asks for."""
        # lazy: loads scipy; needed only when this runs
        from needlesim.anatomy.phantom import TumorPhantomConfig

        lo, median, hi = self.tumor_volume_ml
        return TumorPhantomConfig(volume_median_ml=median, volume_range_ml=(lo, hi))


def check_recipe_fits(recipe: CohortRecipe, template: Any) -> None:
    """Geometric checks against the template: the MRA slab must overlap the head, and the
    largest tumor must fit inside the brain above the brain-stem centroid.

    Raises:
        ValueError: naming the recipe field.
    """
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import IXI_TOF

    brain = np.argwhere(template.brain)
    lo_mm = template.affine[:3, :3] @ brain.min(axis=0) + template.affine[:3, 3]
    hi_mm = template.affine[:3, :3] @ brain.max(axis=0) + template.affine[:3, 3]
    if recipe.vessels == "ixi":
        centre = np.asarray(recipe.mra_slab_centre_mni)
        half = IXI_TOF.extent_mm / 2.0
        if np.any(centre + half <= lo_mm) or np.any(centre - half >= hi_mm):
            raise ValueError(
                f"cohort recipe field 'mra_slab_centre_mni' {tuple(centre)} puts the MRA slab "
                f"({IXI_TOF.extent_mm.tolist()} mm) outside the head (template brain x/y/z from {np.round(lo_mm).tolist()} "
                f"to {np.round(hi_mm).tolist()} mm)")
    stem = np.argwhere(template.aseg == 16).mean(axis=0)
    depth = template.signed_depth[:, :, int(np.ceil(stem[2])):]
    scale = 0.9  # WarpConfig.mean_scale: subjects are smaller than the template
    largest_ml = 4.0 / 3.0 * np.pi * (float(depth.max()) * scale) ** 3 / 1000.0
    if recipe.tumor_volume_ml[2] > largest_ml:
        raise ValueError(
            f"cohort recipe field 'tumor_volume_ml' asks for tumors up to {recipe.tumor_volume_ml[2]:.0f} ml, but the "
            f"largest ball that fits inside the brain above the brain-stem holds {largest_ml:.0f} ml")


def recipe_path() -> Path:
    """``needlesim/data/scenes/cohort.json``."""
    return scenes_dir() / "cohort.json"


def load_recipe(path: str | Path | None = None) -> CohortRecipe:
    """Read a cohort recipe JSON (default ``needlesim/data/scenes/cohort.json``)."""
    path = Path(path) if path is not None else recipe_path()
    if not path.is_file():
        raise AnatomyInputError(f"cohort recipe {path} does not exist")
    try:
        content = json.loads(path.read_text())
        return CohortRecipe(**content)
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise AnatomyInputError(f"cohort recipe {path} is not a valid recipe: {exc}") from None


def recipe_hash(recipe: CohortRecipe) -> str:
    """sha256 of the recipe (without its description) and of the shipped template file."""
    fields = {k: v for k, v in asdict(recipe).items() if k != "description"}
    digest = hashlib.sha256(json.dumps(fields, sort_keys=True).encode())
    digest.update((scenes_dir() / "template" / TEMPLATE_NAME).read_bytes())
    return digest.hexdigest()


def data_root() -> Path:
    """The cache root: ``$NEEDLESIM_DATA`` or ``~/.cache/needlesim``."""
    env = os.environ.get("NEEDLESIM_DATA")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "needlesim"


def cohort_dir(recipe: CohortRecipe) -> Path:
    """Where a recipe's files live: ``<data_root>/cohort-<hash[:12]>``."""
    return data_root() / f"cohort-{recipe_hash(recipe)[:12]}"


def subject_names(recipe: CohortRecipe) -> list[str]:
    """Subject keys in cohort order."""
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import subject_name

    return [subject_name(i + 1) for i in range(recipe.n_subjects)]


def cohort_split(recipe: CohortRecipe) -> dict[str, str]:
    """Subject key -> ``"train"``/``"test"`` (seeded, like ``needlesim prepare``)."""
    return split_subjects(subject_names(recipe), recipe.n_train, recipe.seed)


def selected_indices(recipe: CohortRecipe, split: str = "train", limit: int | None = None) -> list[int]:
    """0-based subject indices of a split in cohort order, at most ``limit`` of them."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if limit is not None and limit < 0:
        raise ValueError(f"limit must be >= 0 or None, got {limit}")
    splits = cohort_split(recipe)
    names = subject_names(recipe)
    chosen = [i for i, n in enumerate(names) if split == "all" or splits[n] == split]
    return chosen if limit is None else chosen[:limit]


def tumor_index(recipe: CohortRecipe, i: int) -> int:
    """The BraTS-like tumor subject ``i`` draws (the first draw of its prepare generator)."""
    return pick_tumor_index(np.random.default_rng((recipe.seed, i)), recipe.n_tumors)


def raw_dirs(root: Path) -> tuple[Path, Path]:
    """(IXI-like folder, BraTS-like folder) under a cohort directory."""
    return root / "raw" / "IXI", root / "raw" / "BraTS2020_TrainingData" / "MICCAI_BraTS2020_TrainingData"


def tumor_paths(recipe: CohortRecipe, root: Path) -> list[Path]:
    """The BraTS-like tumor files of the pool (written or not), in pool order."""
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import brats_name

    brats = raw_dirs(root)[1]
    return [brats / brats_name(j + 1) / f"{brats_name(j + 1)}_seg.nii.gz" for j in range(recipe.n_tumors)]


def write_tumor(recipe: CohortRecipe, j: int, root: Path) -> Path:
    """Write pool tumor ``j`` (0-based) if missing."""
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import write_brats_tumor

    path = tumor_paths(recipe, root)[j]
    if not path.is_file():
        write_brats_tumor(raw_dirs(root)[1], j + 1, (recipe.seed, TUMOR_SEED_OFFSET + j), recipe.tumor_config())
    return path


def write_phantom_subject(recipe: CohortRecipe, i: int, root: Path, template: Any,
                          compress: bool = True) -> tuple[SubjectFiles, list[Path]]:
    """Write subject ``i``'s phantom files and the tumor it draws (if missing).

    ``compress=False`` writes ``.nii`` T1/MRA (the cache's choice: faster, deleted after use).
    """
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import subject_name, write_subject

    ixi = raw_dirs(root)[0]
    tumor_files = tumor_paths(recipe, root)
    write_tumor(recipe, tumor_index(recipe, i), root)
    name = subject_name(i + 1)
    ext = ".nii.gz" if compress else ".nii"
    files = SubjectFiles(name, ixi / f"{name}-T1{ext}", ixi / name / "mri" / "aparc.DKTatlas+aseg.deep.mgz", ixi / f"{name}-MRA{ext}")
    if not all(p.is_file() for p in (files.t1, files.aseg, files.mra)):
        files = write_subject(ixi, i + 1, (recipe.seed, i, 0), template, recipe.phantom_config(), compress=compress)
    return files, tumor_files


def ensure_scene(recipe: CohortRecipe, i: int, root: Path, template: Any, keep_raw: bool = False) -> Path:
    """Generate and prepare subject ``i`` unless its scene is cached; returns the scene path."""
    # lazy: loads scipy; needed only when this runs
    from needlesim.anatomy.phantom import subject_name

    name = subject_name(i + 1)
    scene = root / "scenes" / f"{name}.npz"
    if scene.is_file():
        return scene
    with _subject_lock(root, name):  # another process may be making the same subject
        if scene.is_file():
            return scene
        files, tumor_files = write_phantom_subject(recipe, i, root, template, compress=False)
        prepare_subject(files, tumor_files, (recipe.seed, i), PrepareConfig()).save(scene)
        if not keep_raw:
            for path in (files.t1, files.mra):
                path.unlink(missing_ok=True)
            shutil.rmtree(files.aseg.parent.parent, ignore_errors=True)
    return scene


@contextlib.contextmanager
def _subject_lock(root: Path, name: str) -> Iterator[None]:
    """An exclusive advisory lock (``fcntl.flock``) on ``<root>/locks/<name>.lock``."""
    import fcntl  # lazy: fcntl is POSIX-only

    lock_dir = root / "locks"
    lock_dir.mkdir(parents=True, exist_ok=True)
    with open(lock_dir / f"{name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def write_index(recipe: CohortRecipe, root: Path) -> Path:
    """``<root>/scenes/index.json``: every subject, its split and whether it is prepared."""
    splits = cohort_split(recipe)
    entries = []
    for name in subject_names(recipe):
        scene = root / "scenes" / f"{name}.npz"
        entries.append({"subject": name, "scene": scene.name, "split": splits[name], "prepared": scene.is_file()})
    content = {"format": INDEX_FORMAT, "recipe": asdict(recipe), "recipe_hash": recipe_hash(recipe),
               "seed": recipe.seed, "n_train": recipe.n_train, "parameters": asdict(PrepareConfig()), "subjects": entries}
    return write_json_atomic(root / "scenes" / "index.json", content)


def cohort_scene_paths(split: str = "train", limit: int | None = None, progress: bool = True,
                       recipe: CohortRecipe | None = None, keep_raw: bool = False) -> list[Path]:
    """Prepared scene paths of a cohort split, generating and preparing only what is asked.

    Args:
        split: ``"train"`` (20), ``"test"`` (68) or ``"all"`` (88).
        limit: at most this many subjects of the split (the first ones in cohort order).
        progress: show a tqdm bar (on a terminal only: tqdm's ``disable=None``; callers such as
            ``needlesim evaluate --scenes test:2`` take the default).
        recipe: defaults to ``needlesim/data/scenes/cohort.json``.
        keep_raw: keep the phantom files (uncompressed ``.nii`` T1/MRA, ``.mgz`` segmentation)
            in the cache's ``raw/`` folder (default: delete them once the scene exists).

    Returns:
        Paths of ``.npz`` scenes (``Scene.load``) in cohort order; reused from the cache
        ``<$NEEDLESIM_DATA or ~/.cache/needlesim>/cohort-<hash>/scenes/`` when present.
    """
    # lazy: tqdm is needed only for progress bars
    from tqdm.auto import tqdm

    recipe = recipe if recipe is not None else load_recipe()
    indices = selected_indices(recipe, split, limit)
    root = cohort_dir(recipe)
    template = None
    paths = []
    for i in tqdm(indices, desc=f"cohort {split}", unit="subject", disable=None if progress else True):
        cached = root / "scenes" / f"{subject_names(recipe)[i]}.npz"
        if not cached.is_file() and template is None:

            template = load_template()
            check_recipe_fits(recipe, template)
        paths.append(ensure_scene(recipe, i, root, template, keep_raw))
    if paths:
        write_index(recipe, root)
    return paths


def cached_scene_paths(recipe: CohortRecipe, split: str = "all", limit: int | None = None) -> list[Path]:
    """Scene paths of a split that already exist in the cache (nothing is generated)."""
    root = cohort_dir(recipe)
    names = subject_names(recipe)
    paths = [root / "scenes" / f"{names[i]}.npz" for i in selected_indices(recipe, split, limit)]
    return [p for p in paths if p.is_file()]


def label_checksum(scene_path: str | Path) -> str:
    """sha256 of a prepared scene's uint8 label volume (C order bytes)."""
    with np.load(scene_path, allow_pickle=False) as data:
        labels = np.ascontiguousarray(data["labels"], dtype=np.uint8)
    return hashlib.sha256(labels.tobytes()).hexdigest()


def checksums_path() -> Path:
    """``needlesim/data/scenes/cohort_checksums.json``: label checksums measured when the recipe was made."""
    return scenes_dir() / "cohort_checksums.json"


def verify_checksums(paths: list[Path], recipe: CohortRecipe | None = None) -> dict[str, tuple[str, str | None]]:
    """Subject -> (checksum here, recorded checksum or None) for the given scenes."""
    recipe = recipe if recipe is not None else load_recipe()
    recorded: dict[str, str] = {}
    if checksums_path().is_file():
        content = json.loads(checksums_path().read_text())
        if content.get("recipe_hash") == recipe_hash(recipe):
            recorded = content.get("labels_sha256", {})
    return {p.stem: (label_checksum(p), recorded.get(p.stem)) for p in paths}


def write_checksums(paths: list[Path], recipe: CohortRecipe | None = None) -> Path:
    """Record the label checksums of ``paths`` in ``needlesim/data/scenes/cohort_checksums.json`` (merged with
    those already recorded for the same recipe hash)."""
    recipe = recipe if recipe is not None else load_recipe()
    digest = recipe_hash(recipe)
    recorded: dict[str, str] = {}
    if checksums_path().is_file():
        old = json.loads(checksums_path().read_text())
        if old.get("recipe_hash") == digest:
            recorded = dict(old.get("labels_sha256", {}))
    recorded.update({p.stem: label_checksum(p) for p in paths})
    content = {"recipe_hash": digest, "labels_sha256": dict(sorted(recorded.items()))}
    return write_json_atomic(checksums_path(), content)
