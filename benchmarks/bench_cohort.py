"""How long one synthetic cohort subject takes to generate and prepare, beside baselines
measured in the same run on the same machine.

    .venv/bin/python benchmarks/bench_cohort.py            # one subject, ~30 s on a busy 2-core box

Figures printed (seconds, wall clock, best of ``--repeat`` runs):

* baseline: a naive conform - ``scipy.ndimage.affine_transform`` (trilinear) of the phantom
  T1 onto the full 256^3 grid, no cropping; the pipeline's resampling of the same array
  (bounding-box crop) beside it, and its whole conform (read + resample + scale);
* phantom: writing one subject's T1 / FastSurfer segmentation / MRA files (uncompressed, as
  the cohort cache does) and one BraTS-like tumor, with the shipped recipe's settings
  (``needlesim/data/scenes/cohort.json``, what ``needlesim prepare --cohort`` runs); beside it the
  phantom files with the other trunk geometry (generator v3's waypoint trunks when the recipe is
  v4, as shipped since session 4; v4's ``VesselTreeConfig.subarachnoid_trunks`` otherwise);
* prepare: the real pipeline on those files (conform, segment, threshold, place, compose);
* scene: ``Scene.from_labels`` (marching cubes) and ``save``;
* cohort estimate: 88 x (phantom + prepare + scene);
* the same subject with the previous generator's settings (generator v2: whole-head 1 mm MRA
  with the dense cortical tree and bright veins, template-sized brain, origin-shifted MRA
  prepared with the paper's origin alignment, tumors of radius 8-20 mm) as the baseline of
  the issue-#12 generator (IXI TOF slab, adult brain, BraTS-like tumor volumes); the limit is
  12 s for generate (subject files and its tumor) + prepare of one subject.

The load average (1, 5, 15 min) is printed before and after: the machine is shared, so the
ratio to the baseline measured in the same run is the figure to compare across runs.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def best_of(repeat: int, fn):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main(argv: list[str] | None = None) -> int:
    from scipy import ndimage

    from needlesim.anatomy.io import conform_intensities, conformed_affine, read_intensities, resample_to_grid
    from dataclasses import replace

    from needlesim.anatomy.cohort import load_recipe
    from needlesim.anatomy.phantom import WHOLE_HEAD_MRA, PhantomConfig, TumorPhantomConfig, write_brats_tumor, write_subject
    from needlesim.anatomy.prepare import PrepareConfig, prepare_subject
    from needlesim.anatomy.template import load_template
    from needlesim.anatomy.vessels import VesselConfig
    from needlesim.anatomy.vesseltree import VesselTreeConfig
    from needlesim.anatomy.warp import WarpConfig

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=1, help="runs per figure (best is reported)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also profile one more subject's generate + tumor + prepare (cProfile) and print the N "
                             "functions with the most own time")
    args = parser.parse_args(argv)
    if args.repeat < 1 or args.profile < 0:
        parser.error("--repeat must be >= 1 and --profile >= 0")

    print(f"load average before (1/5/15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}; cpus: {os.cpu_count()}")
    template = load_template()
    recipe = load_recipe()
    config, tumor_config = recipe.phantom_config(), recipe.tumor_config()
    other_trunks = not config.vessels.subarachnoid_trunks
    other_config = replace(config, vessels=replace(config.vessels, subarachnoid_trunks=other_trunks))
    t_depth, _ = best_of(1, lambda: template.signed_depth)
    t_tissue_depth, _ = best_of(1, lambda: template.tissue_depth)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t_phantom, files = best_of(args.repeat, lambda: write_subject(tmp / "ixi", 1, (1, 0, 0), template, config, compress=False))
        t_tumor, tumor = best_of(args.repeat, lambda: write_brats_tumor(tmp / "brats", 1, (1, 1), tumor_config))
        t_other, _ = best_of(args.repeat, lambda: write_subject(tmp / "other", 1, (1, 0, 0), template, other_config,
                                                               compress=False))
        data, affine = read_intensities(files.t1)
        target = conformed_affine(affine, data.shape)
        M = np.linalg.inv(np.linalg.solve(target, affine))
        t_naive, _ = best_of(args.repeat, lambda: ndimage.affine_transform(
            data, M[:3, :3], offset=M[:3, 3], output_shape=(256, 256, 256), order=1, prefilter=False))
        t_crop, _ = best_of(args.repeat, lambda: resample_to_grid(data, affine, target, order=1))
        t_conform, _ = best_of(args.repeat, lambda: conform_intensities(files.t1))
        t_prepare, volume = best_of(args.repeat, lambda: prepare_subject(files, [tumor], (1, 0)))
        t_scene, scene = best_of(args.repeat, volume.to_scene)
        t_save, _ = best_of(args.repeat, lambda: scene.save(tmp / "scene.npz"))
        old_config = PhantomConfig(warp=WarpConfig(mean_scale=1.0), vessels=VesselTreeConfig(recipe="cortical"),
                                   mra=WHOLE_HEAD_MRA, mra_origin_shift_mm=8.0, mra_noise=0.05, vein_brightness=0.9)
        old_tumor_config = TumorPhantomConfig(volume_median_ml=8.0, volume_range_ml=(2.0, 34.0))
        t_old_phantom, old_files = best_of(args.repeat, lambda: write_subject(tmp / "old", 1, (1, 0, 0), template, old_config,
                                                                             compress=False))
        t_old_tumor, old_tumor = best_of(args.repeat, lambda: write_brats_tumor(tmp / "oldbrats", 1, (1, 1), old_tumor_config))
        old_prepare = PrepareConfig(vessels=VesselConfig(alignment="origin"))
        t_old_prepare, old_volume = best_of(args.repeat, lambda: prepare_subject(old_files, [old_tumor], (1, 0), old_prepare))
        t_old_scene, old_scene = best_of(args.repeat, old_volume.to_scene)
        if args.profile:
            import cProfile
            import pstats

            profiler = cProfile.Profile()
            profiler.enable()
            prof_files = write_subject(tmp / "prof", 2, (1, 2, 0), template, config, compress=False)
            prof_tumor = write_brats_tumor(tmp / "profbrats", 2, (1, 2), tumor_config)
            prepare_subject(prof_files, [prof_tumor], (1, 2))
            profiler.disable()
            print(f"profile of one more subject's generate + tumor + prepare, top {args.profile} by own time:")
            pstats.Stats(profiler).sort_stats("tottime").print_stats(args.profile)
    per_subject = t_phantom + t_tumor + t_prepare + t_scene + t_save
    new_total, old_total = t_phantom + t_tumor + t_prepare, t_old_phantom + t_old_tumor + t_old_prepare
    rows = [
        ("baseline: naive 256^3 trilinear conform of the T1 (no crop)", t_naive),
        ("pipeline resampling of the same T1 (bounding-box crop)", t_crop),
        ("pipeline conform incl. file read and 0-255 scaling", t_conform),
        ("template signed depth (once per process)", t_depth),
        ("template tissue depth (once per process, generator v4 only)", t_tissue_depth),
        ("phantom: T1 + aseg + MRA files of one subject (shipped recipe)", t_phantom),
        (f"phantom: the same with generator {'v4' if other_trunks else 'v3'} trunks", t_other),
        ("phantom: one BraTS-like tumor file", t_tumor),
        ("prepare: conform, segment, threshold, place, compose", t_prepare),
        ("scene: Scene.from_labels (marching cubes)", t_scene),
        ("scene: save .npz", t_save),
        ("one subject, generate + tumor + prepare + scene + save", per_subject),
        ("cohort estimate, 88 subjects", 88 * per_subject),
        ("baseline (generator v2 settings): phantom files", t_old_phantom),
        ("baseline (generator v2 settings): tumor file", t_old_tumor),
        ("baseline (generator v2 settings): prepare", t_old_prepare),
        ("baseline (generator v2 settings): scene", t_old_scene),
        ("new: generate + tumor + prepare (limit 12 s)", new_total),
        ("baseline: generate + tumor + prepare", old_total),
    ]
    width = max(len(name) for name, _ in rows)
    print(f"{'step':<{width}}  seconds")
    for name, seconds in rows:
        print(f"{name:<{width}}  {seconds:8.2f}")
    faces = {name: len(mesh.faces) for name, mesh in scene.meshes.items()}
    print(f"mesh faces: {faces}; label voxels: {volume.metadata['label_counts']}")
    print(f"resampling speed-up from cropping: {t_naive / max(t_crop, 1e-9):.1f}x (naive / pipeline)")
    ratio = new_total / max(old_total, 1e-9)
    print(f"generate + tumor + prepare: new {new_total:.2f} s vs baseline {old_total:.2f} s "
          f"({ratio:.2f}x); within the 12 s limit: {'yes' if new_total <= 12.0 else 'NO'}")
    print(f"baseline label voxels: {old_volume.metadata['label_counts']}")
    print(f"load average after (1/5/15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
