"""Maximum-intensity projections of cohort vessels for docs/data.md (issue #12).

    python scripts/cohort_mips.py --old OLD_SCENE.npz --new NEW_SCENE.npz \
        [--mra NEW-MRA.nii] --out docs/images [--titles "v3 cohort" "v4 cohort" --name cohort_vessels_v3_v4.png]

Writes ``cohort_vessels_old_new.png`` (or ``--name``): the vessel label (after the 67 % threshold) of the old
and the new scene as axial / coronal / sagittal MIPs over the brain mask's outline, and with
``--mra`` ``cohort_mra_mip.png``: the raw synthetic TOF-MRA intensities (axial and coronal MIP).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _vessel_panels(ax_row, scene, title: str) -> None:
    from needlesim.labels import VESSEL

    vessel = scene.labels == VESSEL
    brain = scene.masks["brain"]
    views = (("axial (from above)", 2), ("coronal (from the front)", 1), ("sagittal (from the side)", 0))
    for ax, (name, axis) in zip(ax_row, views):
        mip = vessel.any(axis=axis).T.astype(float)
        outline = brain.any(axis=axis).T.astype(float)
        ax.imshow(0.25 * outline + 0.75 * mip, cmap="gray", origin="lower", vmin=0, vmax=1)
        ax.set_title(f"{title}: {name}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from needlesim.atomic import atomic_write_bytes
    from needlesim.scene import Scene

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--old", required=True, help="a scene of the old cohort (.npz)")
    parser.add_argument("--new", required=True, help="the same subject in the new cohort (.npz)")
    parser.add_argument("--mra", default=None, help="a raw synthetic MRA file (.nii/.nii.gz) to show as intensity MIPs")
    parser.add_argument("--out", default="docs/images", help="output folder (default: %(default)s)")
    parser.add_argument("--titles", nargs=2, default=("old cohort", "new cohort"), metavar=("OLD", "NEW"),
                        help="row titles (default: %(default)s)")
    parser.add_argument("--name", default="cohort_vessels_old_new.png",
                        help="file name of the vessel picture in --out (default: %(default)s)")
    args = parser.parse_args(argv)
    if not args.name.endswith(".png") or Path(args.name).name != args.name:
        raise SystemExit(f"--name {args.name!r} must be a plain file name ending in .png")
    out = Path(args.out)
    if not out.is_dir():
        raise SystemExit(f"--out {out} is not a folder")

    import io

    fig, axes = plt.subplots(2, 3, figsize=(11, 7.5))
    for row, path, title in zip(axes, (args.old, args.new), args.titles):
        _vessel_panels(row, Scene.load(path), title)
    fig.suptitle("Vessel voxels after the 67 % threshold (white) over the brain mask (grey)", fontsize=11)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=80)
    plt.close(fig)
    atomic_write_bytes(out / args.name, buffer.getvalue())
    print(out / args.name)
    if args.mra:
        import nibabel as nib

        img = nib.load(args.mra)
        data = np.asanyarray(img.dataobj).astype(np.float32)
        zooms = img.header.get_zooms()[:3]
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
        axes[0].imshow(data.max(axis=2).T, cmap="gray")
        axes[0].set_title("synthetic IXI-like TOF: axial MIP (stored LPS grid)", fontsize=9)
        axes[1].imshow(data.max(axis=1).T[::-1], cmap="gray", aspect=zooms[2] / zooms[0])
        axes[1].set_title("coronal MIP (80 mm slab)", fontsize=9)
        for ax in axes:
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout()
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=80)
        plt.close(fig)
        atomic_write_bytes(out / "cohort_mra_mip.png", buffer.getvalue())
        print(out / "cohort_mra_mip.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
