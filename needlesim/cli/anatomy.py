"""``needlesim phantom`` and ``needlesim prepare`` (heavy imports stay inside the handlers)."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path
from dataclasses import replace
import json

from needlesim.commandline import bounded_int
from needlesim.limits import MAX_STARTS_PER_SCENE, MAX_SUBJECTS

log = logging.getLogger(__name__)


def _add_pipeline_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("pipeline parameters (paper defaults)")
    group.add_argument("--threshold", type=float, default=0.67, help="MRA vessel threshold, fraction of the maximum (default: %(default)s)")
    group.add_argument("--alignment", choices=("world", "origin"), default="world",
                       help="MRA to T1: 'world' = resample through both scanner affines, 'origin' = the paper's affine "
                            "correction (T1 origin given to the MRA); a difference over 2 mm is reported (default: %(default)s)")
    group.add_argument("--overlap", type=float, default=0.9, help="tumor placement: required overlap with the T1 > 0 mask (default: %(default)s)")
    group.add_argument("--max-tries", type=bounded_int(1, 1_000_000), default=2000,
                       help="tumor placement tries before giving up, 1-1,000,000 (default: %(default)s)")
    group.add_argument("--tumor-outside-brain", action="store_true",
                       help="accept placements with solid-tumor voxels outside the brain mask (the paper's rule only; "
                            "by default they are rejected and redrawn)")
    group.add_argument("--placement-mask", choices=("t1", "aseg"), default="t1",
                       help="mask for step 4: 't1' (T1 > 0, paper) or 'aseg' (segmented brain) (default: %(default)s)")


def _config(args: argparse.Namespace):
    # lazy: keeps `needlesim --help` fast
    from needlesim.anatomy.prepare import PrepareConfig
    from needlesim.anatomy.tumor import TumorConfig
    from needlesim.anatomy.vessels import VesselConfig

    return PrepareConfig(vessels=VesselConfig(args.threshold, args.alignment),
                         tumor=TumorConfig(overlap_fraction=args.overlap, max_tries=args.max_tries,
                                           inside_brain=not args.tumor_outside_brain),
                         placement_mask=args.placement_mask)


def prepare_handler(args: argparse.Namespace) -> int:
    """Prepare one subject, a dataset folder, or the synthetic cohort."""
    # lazy: keeps `needlesim --help` fast
    from needlesim.anatomy import prepare as prep
    from needlesim.atomic import check_output_dir, check_output_file

    if args.cohort:
        if args.limit is not None and args.limit < 1:
            raise ValueError(f"--limit must be >= 1, got {args.limit}")
        # lazy: keeps `needlesim --help` fast
        from needlesim.anatomy.cohort import cohort_scene_paths, load_recipe, verify_checksums, write_checksums

        recipe = load_recipe(args.recipe)
        if args.vessels:

            recipe = replace(recipe, vessels=args.vessels)
        paths = cohort_scene_paths(args.split, args.limit, progress=not args.no_progress, recipe=recipe, keep_raw=args.keep_raw)
        for path in paths:
            print(path)
        if args.write_checksums:
            log.info("wrote %s", write_checksums(paths, recipe))
        if args.verify:
            results = verify_checksums(paths, recipe)
            bad = [s for s, (here, rec) in results.items() if rec is not None and here != rec]
            missing = [s for s, (_, rec) in results.items() if rec is None]
            log.info("verified %d label volumes byte-identical, %d different, %d without a recorded checksum",
                     len(results) - len(missing) - len(bad), len(bad), len(missing))
            return 1 if bad else 0
        return 0
    config = _config(args)
    if args.ixi:
        if not args.brats or not args.out:
            raise ValueError("folder mode needs --ixi DIR, --brats DIR and --out DIR")
        check_output_dir(args.out, "--out")
        subjects = prep.discover_ixi(args.ixi, args.fastsurfer)
        tumors = prep.discover_brats(args.brats)
        index = prep.prepare_batch(subjects, tumors, args.out, seed=args.seed, n_train=args.n_train,
                                   config=config, progress=not args.no_progress)
        print(index)
        return 0
    if not (args.t1 and args.aseg and args.mra and args.tumor and args.out):
        raise ValueError("give --t1, --aseg, --mra, --tumor and --out (one subject), --ixi/--brats/--out (a folder) or --cohort")
    check_output_file(args.out, "--out", (".npz",))
    subject = args.subject or prep.subject_key(args.t1) or Path(args.t1).name.split(".")[0]
    files = prep.SubjectFiles(subject, Path(args.t1), Path(args.aseg), Path(args.mra))
    volume = prep.prepare_subject(files, [Path(p) for p in args.tumor], args.seed, config)
    print(volume.save(args.out))
    return 0


def phantom_handler(args: argparse.Namespace) -> int:
    """Write synthetic subjects in the IXI / FastSurfer / BraTS file formats."""
    # lazy: keeps `needlesim --help` fast
    from tqdm.auto import tqdm

    # lazy: keeps `needlesim --help` fast
    from needlesim.atomic import check_output_dir

    out = check_output_dir(args.out, "out")
    if args.subjects is not None and args.subjects < 1:
        raise ValueError(f"--subjects must be >= 1, got {args.subjects}")
    if args.cohort:
        # lazy: keeps `needlesim --help` fast
        from needlesim.anatomy.cohort import load_recipe, raw_dirs, write_phantom_subject, write_tumor
        from needlesim.anatomy.template import load_template


        # lazy: keeps `needlesim --help` fast
        from needlesim.anatomy.cohort import check_recipe_fits

        recipe = load_recipe(args.recipe)
        if args.vessels:
            recipe = replace(recipe, vessels=args.vessels)
        template = load_template()
        check_recipe_fits(recipe, template)
        count = recipe.n_subjects if args.subjects is None else min(args.subjects, recipe.n_subjects)
        for j in tqdm(range(recipe.n_tumors), desc="tumors", unit="tumor", disable=args.no_progress):
            write_tumor(recipe, j, out)  # the whole pool, so a folder prepare draws the same tumors
        for i in tqdm(range(count), desc="phantom", unit="subject", disable=args.no_progress):
            write_phantom_subject(recipe, i, out, template)
        ixi, brats = raw_dirs(out)
        print(f"IXI-like subjects: {ixi}\nBraTS-like tumors: {brats}\n"
              f"prepare with: needlesim prepare --ixi {ixi} --brats {brats} --out {out / 'scenes'} --seed {recipe.seed}")
        return 0
    # lazy: keeps `needlesim --help` fast (loads scipy)
    from needlesim.anatomy.phantom import PhantomConfig, write_brats_tumor, write_subject
    from needlesim.anatomy.template import load_template
    from needlesim.anatomy.vesseltree import VesselTreeConfig

    template = load_template()
    ixi, brats = out / "IXI", out / "BraTS"
    count = 1 if args.subjects is None else args.subjects
    if count < 1 or args.tumors < 1:
        raise ValueError("--subjects and --tumors must be >= 1")
    for j in tqdm(range(args.tumors), desc="tumors", unit="tumor", disable=args.no_progress):
        write_brats_tumor(brats, j + 1, (args.seed, 1_000_000 + j))
    for i in tqdm(range(count), desc="phantom", unit="subject", disable=args.no_progress):
        write_subject(ixi, i + 1, (args.seed, i, 0), template, PhantomConfig(vessels=VesselTreeConfig(recipe=args.vessels or "ixi")))
    print(f"IXI-like subjects: {ixi}\nBraTS-like tumors: {brats}")
    return 0


def cohort_report_handler(args: argparse.Namespace) -> int:
    """Print the cohort realism report for prepared scenes (files, folders or the cohort cache)."""

    # lazy: keeps `needlesim --help` fast
    from needlesim.anatomy.report import ReportConfig, cohort_report, figures_to_json, format_report
    from needlesim.atomic import atomic_write_text

    if args.json:
        out = Path(args.json)
        if out.exists() and out.is_dir():
            raise ValueError(f"--json {out} is a folder; give a file name")
        if not out.parent.is_dir():
            raise ValueError(f"--json {out}: folder {out.parent} does not exist")
    paths: list[Path] = []
    for entry in args.scenes:
        entry = Path(entry)
        if entry.is_dir():
            found = sorted(entry.glob("*.npz"))
            if not found:
                raise ValueError(f"scenes folder {entry} holds no .npz scene")
            paths += found
        elif entry.is_file():
            paths.append(entry)
        else:
            raise ValueError(f"scene {entry} does not exist")
    if args.cohort:
        # lazy: keeps `needlesim --help` fast
        from needlesim.anatomy.cohort import cached_scene_paths, load_recipe

        paths += cached_scene_paths(load_recipe(args.recipe), args.split, args.limit)
    if not paths:
        raise ValueError("give scene files/folders or --cohort")
    figures = cohort_report(paths, ReportConfig(starts_per_scene=args.starts, seed=args.seed), progress=not args.no_progress)
    print(format_report(figures))
    if args.json:
        atomic_write_text(Path(args.json), json.dumps(figures_to_json(figures), indent=1))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``phantom``, ``prepare`` and ``cohort-report`` to the ``needlesim`` command."""
    r = subparsers.add_parser(
        "cohort-report", help="measure prepared scenes: vessel distribution, start clearance, tumor sizes, reachability",
        description="Cohort realism report: vessel volume by thirds of brain height and outside the brain mask, "
                    "start-point clearance, solid tumor volumes beside BraTS 2020 tumor-core figures, fraction of "
                    "tumor inside the brain, and the fraction of the start region that can reach the target.")
    r.add_argument("scenes", nargs="*", help="scene .npz files or folders of them")
    r.add_argument("--cohort", action="store_true", help="the cached scenes of the synthetic cohort ($NEEDLESIM_DATA); "
                   "only subjects already prepared are measured")
    r.add_argument("--split", choices=("train", "test", "all"), default="all", help="cohort split (default: %(default)s)")
    r.add_argument("--limit", type=int, default=None, help="at most this many cohort subjects")
    r.add_argument("--recipe", default=None, help="recipe JSON (default: needlesim/data/scenes/cohort.json)")
    r.add_argument("--starts", type=bounded_int(1, MAX_STARTS_PER_SCENE), default=200,
                   help=f"start points per scene for the clearance figures, 1-{MAX_STARTS_PER_SCENE:,} (default: %(default)s)")
    r.add_argument("--seed", type=int, default=0, help="seed of the start draws (default: %(default)s)")
    r.add_argument("--json", default=None, help="also write the figures as JSON to this file")
    r.set_defaults(func=cohort_report_handler)

    p = subparsers.add_parser(
        "prepare", help="MRI files (IXI T1 + FastSurfer aseg, MRA, BraTS seg) -> prepared scenes",
        description="Run the paper's data preparation (III-A): conform to 256^3 at 1 mm RAS, ventricles and "
                    "brain-stem from the FastSurfer segmentation, vessels = MRA > 67 % of its maximum, tumor "
                    "placed above the brain-stem centroid with > 90 % overlap; writes Scene .npz files.")
    one = p.add_argument_group("one subject")
    one.add_argument("--t1", help="T1 volume (.nii/.nii.gz/.mgz), e.g. IXI002-Guys-0828-T1.nii.gz")
    one.add_argument("--aseg", help="FastSurfer segmentation: <sid>/mri/aparc.DKTatlas+aseg.deep.mgz (or aseg.mgz)")
    one.add_argument("--mra", help="TOF-MRA volume, e.g. IXI002-Guys-0828-MRA.nii.gz")
    one.add_argument("--tumor", nargs="+", help="BraTS 2020 *_seg.nii.gz file(s); one is drawn at random")
    one.add_argument("--subject", help="subject name (default: the IXI key of --t1)")
    folder = p.add_argument_group("a dataset folder")
    folder.add_argument("--ixi", help="folder with IXI*-T1.nii.gz and IXI*-MRA.nii.gz")
    folder.add_argument("--fastsurfer", help="FastSurfer subjects dir with <subject>/mri/... (default: the --ixi folder)")
    folder.add_argument("--brats", help="BraTS 2020 training folder (searched for *_seg.nii.gz)")
    folder.add_argument("--n-train", type=int, default=20, help="subjects in the train split (paper: 20; default: %(default)s)")
    cohort = p.add_argument_group("the synthetic cohort (needlesim/data/scenes/cohort.json)")
    cohort.add_argument("--cohort", action="store_true", help="generate + prepare the synthetic cohort into the cache")
    cohort.add_argument("--split", choices=("train", "test", "all"), default="all", help="cohort split (default: %(default)s)")
    cohort.add_argument("--limit", type=int, default=None, help="at most this many subjects of the split")
    cohort.add_argument("--recipe", default=None, help="recipe JSON (default: needlesim/data/scenes/cohort.json)")
    cohort.add_argument("--vessels", choices=("ixi", "cortical"), default=None,
                        help="override the recipe's vessel recipe ('cortical': dense surface vessels, a harder variant)")
    cohort.add_argument("--keep-raw", action="store_true", help="keep the phantom NIfTI/MGZ files in the cache")
    cohort.add_argument("--verify", action="store_true", help="compare label checksums with needlesim/data/scenes/cohort_checksums.json")
    cohort.add_argument("--write-checksums", action="store_true", help="record label checksums in needlesim/data/scenes/cohort_checksums.json")
    p.add_argument("--out", help="output scene .npz (one subject) or folder (folder mode)")
    p.add_argument("--seed", type=int, default=0, help="seed of tumor choice/placement and split (default: %(default)s)")
    _add_pipeline_options(p)
    p.set_defaults(func=prepare_handler)

    q = subparsers.add_parser(
        "phantom", help="write synthetic subjects as IXI/FastSurfer/BraTS files",
        description="Synthetic subjects in the real file formats (T1 and MRA NIfTI, FastSurfer .mgz, BraTS *_seg.nii.gz), "
                    "built on the MNI152 2009a template with a random deformation, vessel trees and tumors.")
    q.add_argument("out", help="output folder")
    q.add_argument("--subjects", type=bounded_int(1, MAX_SUBJECTS), default=None,
                   help=f"number of subjects, 1-{MAX_SUBJECTS:,} (default: 1, or the whole recipe with --cohort)")
    q.add_argument("--tumors", type=bounded_int(1, MAX_SUBJECTS), default=3, help="BraTS-like tumors to write (without --cohort; default: %(default)s)")
    q.add_argument("--seed", type=int, default=0, help="seed (without --cohort; default: %(default)s)")
    q.add_argument("--cohort", action="store_true", help="write the recipe's subjects (needlesim/data/scenes/cohort.json) and the tumors they draw")
    q.add_argument("--recipe", default=None, help="recipe JSON (default: needlesim/data/scenes/cohort.json)")
    q.add_argument("--vessels", choices=("ixi", "cortical"), default=None,
                   help="vessel recipe: 'ixi' (IXI-like TOF slab, basal arteries; default) or 'cortical' (dense surface vessels)")
    q.set_defaults(func=phantom_handler)
