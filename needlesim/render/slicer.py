"""Export a scene (and a plan) for 3D Slicer: label map, color table, meshes, markups.

:func:`export_scene` writes into one folder:

- ``<name>_label.nii.gz``: the label volume (uint8: 0 safe, 1 ventricle, 2 vessel, 3 tumor)
  with the scene's affine as both qform and sform (NIfTI world coordinates are RAS, which
  is the scene frame), so Slicer places it exactly where the scene is;
- ``<name>_labels.ctbl``: a Slicer color table naming those ids (``# Color table file``
  header, then ``id name R G B A`` rows, as Slicer's Colors module writes them);
- ``<name>_<structure>.stl``: one closed surface per structure present (the scene's own
  meshes, marching cubes at level 0.5), as binary STL **in LPS** with the header comment
  Slicer itself writes, ``3D Slicer output. SPACE=LPS``: Slicer reads the ``SPACE`` tag
  and converts to its internal RAS (without a tag it assumes LPS too), so the surfaces land
  on the label map;
- ``<name>_plan.mrk.json`` (with a plan): the path as a markups Curve and the target as a
  Fiducial (``needlesim.planners.export.slicer_markups_dict``, schema 1.0.3, RAS).

Every file goes through a temporary name and a rename. In Slicer: drag the folder's files
in; load ``*_label.nii.gz`` as a label map and pick the ``*_labels`` color table for it
(Volumes module, Display), or convert it to a segmentation.
"""

from __future__ import annotations

import gzip
import os
import struct
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from needlesim.atomic import atomic_write_bytes, atomic_write_text
from needlesim.labels import STRUCTURES
from needlesim.planners.export import save_slicer_markups
from needlesim.render.style import RenderStyle

if TYPE_CHECKING:
    import trimesh

    from needlesim.plan import Plan
    from needlesim.scene import Scene

__all__ = [
    "LABEL_COLORS",
    "SLICER_STL_HEADER",
    "color_table_text",
    "export_scene",
    "lps_from_ras",
    "read_stl",
    "stl_bytes",
    "write_label_map",
]

LABEL_COLORS: dict[int, tuple[str, tuple[int, int, int]]] = {
    0: ("background", (0, 0, 0)),
    **{label: (name, tuple(round(255 * c) for c in RenderStyle().structure_color(name)[:3]))
       for label, name in STRUCTURES.items()},
}
"""Label id -> (name, RGB 0-255) of the color table (names are ``needlesim.labels.STRUCTURES``): the
colours of :class:`needlesim.render.style.RenderStyle`, so Slicer shows every structure in the colour
of the frames, slices, entry maps and the viewer."""

SLICER_STL_HEADER = "3D Slicer output. SPACE=LPS"
"""The STL header comment Slicer writes for a model saved in LPS (read back by Slicer)."""

_LPS = np.array([-1.0, -1.0, 1.0])


def lps_from_ras(points: np.ndarray) -> np.ndarray:
    """(N, 3) RAS mm -> LPS mm (and back: the map is its own inverse)."""
    return np.asarray(points, dtype=np.float64) * _LPS


def color_table_text(name: str) -> str:
    """A Slicer color table (``.ctbl``) for the needlesim label ids; ``name`` goes in the header."""
    assert {LABEL_COLORS[i][0] for i in STRUCTURES} == set(STRUCTURES.values())
    lines = [f"# Color table file {name}", f"# {len(LABEL_COLORS)} values"]
    for label, (label_name, (r, g, b)) in sorted(LABEL_COLORS.items()):
        lines.append(f"{label} {label_name} {r} {g} {b} {0 if label == 0 else 255}")
    return "\n".join(lines) + "\n"


def write_label_map(scene: "Scene", path: str | os.PathLike[str]) -> Path:
    """The scene's labels as a NIfTI label map (``.nii.gz``), qform = sform = the scene affine."""
    # lazy: nibabel is needed only to read/write NIfTI files
    import nibabel as nib

    path = Path(path)
    if not path.name.endswith(".nii.gz"):
        raise ValueError(f"label map path {path} must end in .nii.gz")
    image = nib.Nifti1Image(np.asarray(scene.labels, dtype=np.uint8), scene.affine)
    image.set_qform(scene.affine, code=1)
    image.set_sform(scene.affine, code=1)
    image.header.set_xyzt_units("mm")
    image.header["descrip"] = b"needlesim labels: 1 ventricle 2 vessel 3 tumor"
    return atomic_write_bytes(path, gzip.compress(image.to_bytes(), compresslevel=6))


def stl_bytes(mesh: "trimesh.Trimesh", header: str = SLICER_STL_HEADER) -> bytes:
    """Binary STL of ``mesh`` *as given* (no frame change): 80-byte header, float32 facets."""
    encoded = header.encode("ascii")
    if len(encoded) > 80:
        raise ValueError(f"STL header must fit 80 bytes, got {len(encoded)}")
    triangles = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    record = np.zeros(len(triangles), dtype=[("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    record["normal"] = normals
    record["vertices"] = triangles
    return encoded.ljust(80, b" ") + struct.pack("<I", len(triangles)) + record.tobytes()


def read_stl(path: str | os.PathLike[str]) -> tuple[str, np.ndarray]:
    """(header text, (F, 3, 3) float64 triangle vertices) of a binary STL file."""
    data = Path(path).read_bytes()
    if len(data) < 84:
        raise ValueError(f"{path} is too short for a binary STL file")
    (count,) = struct.unpack("<I", data[80:84])
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    if len(data) != 84 + count * record.itemsize:
        raise ValueError(f"{path}: {count} facets announced, file size {len(data)} does not match")
    facets = np.frombuffer(data, dtype=record, count=count, offset=84)
    return data[:80].decode("ascii", errors="replace").rstrip(" \x00"), facets["vertices"].astype(np.float64)


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")


def export_scene(scene: "Scene", out: str | os.PathLike[str], plan: "Plan | None" = None,
                 name: str = "scene") -> dict[str, Path]:
    """Write the Slicer files of ``scene`` (and ``plan``) into folder ``out`` (see the module
    docstring); returns ``{"label_map", "color_table", "<structure>", "markups"}`` -> path."""

    out = Path(out)
    _check_out_dir(out)
    if not name or os.sep in name:
        raise ValueError(f"name must be a plain file stem, got {name!r}")
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    written["label_map"] = write_label_map(scene, out / f"{name}_label.nii.gz")
    table = out / f"{name}_labels.ctbl"
    written["color_table"] = atomic_write_text(table, color_table_text(table.name))
    for structure, mesh in sorted(scene.meshes.items()):
        lps = mesh.copy()
        lps.vertices = lps_from_ras(mesh.vertices)  # a rotation (det +1): winding stays outward
        written[structure] = atomic_write_bytes(out / f"{name}_{structure}.stl", stl_bytes(lps))
    if plan is not None:
        written["markups"] = save_slicer_markups(out / f"{name}_plan.mrk.json", plan, name=f"needle-{plan.planner}")
    return written
