"""Reading MRI files and conforming them to 256^3 voxels of 1 mm in RAS order (paper, III-A1).

Conformed grid: 256 x 256 x 256, 1 mm isotropic, axes i -> Right, j -> Anterior,
k -> Superior, centred like FreeSurfer's ``mri_convert --conform``: the world point at the
input's voxel ``shape / 2`` lands on conformed voxel (128, 128, 128). The conformed affine
keeps the input's scanner (RAS mm) frame, so plans can be reported in scanner coordinates.

Resampling is nearest-neighbour for label maps (integers stay integers) and trilinear for
intensities (FastSurfer's conform uses order 1 as well). When the input grid is the
conformed grid up to axis permutations, flips and whole-voxel shifts (FastSurfer's LIA
``.mgz`` output, for instance), the volume is reordered exactly without interpolation.
Intensities are then scaled linearly to 0-255 (uint8), as the paper describes.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from needlesim.scene_checks import check_voxel_count

CONFORMED_SHAPE: tuple[int, int, int] = (256, 256, 256)
"""The paper's conformed volume size (voxels), 1 mm isotropic."""

SUFFIXES: tuple[str, ...] = (".nii", ".nii.gz", ".mgz")
"""File formats read (NIfTI-1/2 and FreeSurfer MGH/MGZ, through nibabel)."""


class AnatomyInputError(ValueError):
    """A bad input file or argument; the message names the file and what is wrong."""


def _check_path(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.name.endswith(SUFFIXES):
        raise AnatomyInputError(f"{what} file {path}: unsupported format (expected one of {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise AnatomyInputError(f"{what} file {path} does not exist")
    if path.stat().st_size == 0:
        raise AnatomyInputError(f"{what} file {path} is empty (0 bytes)")
    return path


def load_image(path: str | Path, what: str) -> Any:
    """Load a 3-D NIfTI/MGZ image with nibabel (lazy data), or raise naming the file.

    A trailing singleton 4th dimension is accepted; a real 4-D (or a 2-D) volume is not.
    """
    # lazy: nibabel is needed only to read/write NIfTI files
    import nibabel as nib

    path = _check_path(path, what)
    try:
        img = nib.load(str(path))
    except Exception as exc:  # nibabel raises several types for corrupt files
        raise AnatomyInputError(f"{what} file {path} cannot be read as NIfTI/MGZ: {exc}") from None
    shape = tuple(int(n) for n in img.shape)
    while len(shape) > 3 and shape[-1] == 1:
        shape = shape[:-1]
    if len(shape) != 3:
        raise AnatomyInputError(f"{what} file {path} holds a {len(img.shape)}-D volume of shape {img.shape}; a 3-D volume is required")
    if min(shape) < 2:
        raise AnatomyInputError(f"{what} file {path} has a degenerate shape {img.shape}")
    try:
        check_voxel_count(shape, f"{what} file {path}")
    except ValueError as error:
        raise AnatomyInputError(str(error)) from None
    affine = np.asarray(img.affine, dtype=np.float64)
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-9:
        raise AnatomyInputError(f"{what} file {path} has an invalid affine:\n{affine}")
    _check_data_size(img, path, what)
    return img


def _check_data_size(img: Any, path: Path, what: str) -> None:
    """Refuse a file holding less data than its header claims, before allocating it.

    Uncompressed files are compared by size; gzip files (``.nii.gz``, ``.mgz``) by the
    uncompressed size their gzip trailer records (modulo 2^32, so only when the claim is
    below 4 GiB).
    """
    header = img.header
    try:
        dtype = np.dtype(header.get_data_dtype())
        offset = int(header.get_data_offset()) if hasattr(header, "get_data_offset") else 284
    except Exception as exc:  # noqa: BLE001 - a header nibabel cannot describe
        raise AnatomyInputError(f"{what} file {path} has an unreadable header: {exc}") from None
    needed = offset + int(np.prod([int(n) for n in img.shape])) * dtype.itemsize
    with open(path, "rb") as handle:
        compressed = handle.read(2) == b"\x1f\x8b"
        if compressed:
            handle.seek(-4, 2)
            stored = int.from_bytes(handle.read(4), "little")
        else:
            stored = path.stat().st_size
    if (not compressed or needed < 2**32) and stored < needed:
        raise AnatomyInputError(
            f"{what} file {path} is truncated or its header lies: it claims {needed:,} bytes of "
            f"header and voxel data but holds {stored:,}"
        )
    if compressed:
        _check_gzip_stream(path, what, needed + GZIP_SLACK_BYTES)


GZIP_SLACK_BYTES = 64 * 2**20
"""Bytes a gzip stream may hold beyond what its header claims (extensions, padding)."""


def _check_gzip_stream(path: Path, what: str, limit: int) -> None:
    """Decompress the whole gzip stream of ``path`` (in 1 MiB chunks, nothing kept) so its
    CRC-32 and length are checked: nibabel reads only the bytes it needs and never reaches the
    trailer, so a corrupted ``.nii.gz``/``.mgz`` would otherwise load with wrong voxels.
    A stream longer than ``limit`` bytes (a decompression bomb) is refused too."""
    import gzip
    import zlib

    total = 0
    try:
        with gzip.open(path, "rb") as stream:
            while chunk := stream.read(2**20):
                total += len(chunk)
                if total > limit:
                    raise AnatomyInputError(
                        f"{what} file {path} decompresses to more than {limit:,} bytes, far more than its "
                        "header claims")
    except (OSError, EOFError, zlib.error) as exc:  # BadGzipFile is an OSError
        raise AnatomyInputError(f"{what} file {path} is a corrupt gzip stream ({exc}); the file is damaged") from None


def _data3d(img: Any, path: Path, what: str = "image") -> np.ndarray:
    try:
        data = np.asanyarray(img.dataobj)
    except Exception as exc:  # noqa: BLE001 - nibabel/zlib raise many types for corrupt data
        raise AnatomyInputError(f"{what} file {path}: its voxel data cannot be read: {exc}") from None
    return data.reshape(data.shape[:3])


def read_labels(path: str | Path, what: str = "segmentation") -> tuple[np.ndarray, np.ndarray]:
    """Read a label map as integers: (labels (X, Y, Z), affine (4, 4) voxel -> RAS mm).

    Labels are read from the stored integers (``np.asanyarray(img.dataobj)``, keeping the
    file's integer dtype), never float-rounded; a float-typed file is accepted only if every
    value is a whole number (it is then returned as int32).
    """
    path = Path(path)
    img = load_image(path, what)
    data = _data3d(img, path, what)
    if not np.issubdtype(data.dtype, np.integer):
        if not np.all(np.isfinite(data)) or not np.array_equal(data, np.round(data)):
            raise AnatomyInputError(f"{what} file {path} stores non-integer values (dtype {data.dtype}); a label map is required")
        data = data.astype(np.int32)
    return data, np.asarray(img.affine, dtype=np.float64)


def read_intensities(path: str | Path, what: str = "image") -> tuple[np.ndarray, np.ndarray]:
    """Read an intensity volume: (data (X, Y, Z) float32 with scaling applied, affine (4, 4))."""
    path = Path(path)
    img = load_image(path, what)
    try:
        data = np.asarray(img.get_fdata(dtype=np.float32)).reshape(img.shape[:3])
    except Exception as exc:  # noqa: BLE001 - nibabel/zlib raise many types for corrupt data
        raise AnatomyInputError(f"{what} file {path}: its voxel data cannot be read: {exc}") from None
    if not np.all(np.isfinite(data)):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise AnatomyInputError(f"{what} file {path} holds {bad} NaN/infinite intensities")
    return data, np.asarray(img.affine, dtype=np.float64)


def world_extent(path: str | Path, what: str = "image") -> tuple[np.ndarray, np.ndarray]:
    """Scanner-frame box (lo (3,), hi (3,)) in mm covered by a volume's voxels (header only)."""
    img = load_image(path, what)
    shape = np.asarray(img.shape[:3], dtype=np.float64)
    corners = np.array([[i, j, k, 1.0] for i in (-0.5, shape[0] - 0.5) for j in (-0.5, shape[1] - 0.5) for k in (-0.5, shape[2] - 0.5)])
    world = (np.asarray(img.affine, dtype=np.float64) @ corners.T).T[:, :3]
    return world.min(axis=0), world.max(axis=0)


def format_extent(extent: tuple[np.ndarray, np.ndarray]) -> str:
    """``x [lo, hi] y [lo, hi] z [lo, hi] mm``."""
    return " ".join(f"{a} [{lo:.1f}, {hi:.1f}]" for a, lo, hi in zip("xyz", extent[0], extent[1])) + " mm"


def conformed_affine(affine: np.ndarray, shape: tuple[int, ...], size: tuple[int, int, int] = CONFORMED_SHAPE) -> np.ndarray:
    """The conformed grid's voxel -> RAS mm affine for an input of ``shape`` with ``affine``.

    1 mm RAS axes; the input's centre (voxel ``shape / 2``, FreeSurfer's c_ras) maps to the
    conformed voxel ``size / 2``.
    """
    centre = affine[:3, :3] @ (np.asarray(shape[:3], dtype=np.float64) / 2.0) + affine[:3, 3]
    out = np.eye(4)
    out[:3, 3] = centre - np.asarray(size, dtype=np.float64) / 2.0
    return out


def _exact_reorder(M: np.ndarray) -> tuple[list[int], list[int], np.ndarray] | None:
    """If the voxel map ``M`` (source -> target) is a signed permutation with whole-voxel shifts,
    return (source axis per target axis, sign per target axis, integer shift); else None."""
    R, t = M[:3, :3], M[:3, 3]
    if not np.allclose(np.abs(R).sum(axis=1), 1.0, atol=1e-6) or not np.allclose(np.abs(R).max(axis=1), 1.0, atol=1e-6):
        return None
    if not np.allclose(t, np.round(t), atol=1e-4):
        return None
    axes = [int(np.argmax(np.abs(R[a]))) for a in range(3)]
    if sorted(axes) != [0, 1, 2]:
        return None
    signs = [int(np.sign(R[a, axes[a]])) for a in range(3)]
    return axes, signs, np.round(t).astype(np.int64)


def _paste(block: np.ndarray, offset: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    out = np.zeros(shape, dtype=block.dtype)
    dst, src = [], []
    for a in range(3):
        lo, hi = int(offset[a]), int(offset[a]) + block.shape[a]
        clo, chi = max(lo, 0), min(hi, shape[a])
        if chi <= clo:
            return out
        dst.append(slice(clo, chi))
        src.append(slice(clo - lo, chi - lo))
    out[tuple(dst)] = block[tuple(src)]
    return out


def nonzero_box(data: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Voxel box ``(lo, hi)`` (inclusive lo, exclusive hi) of the non-zero voxels, or None."""
    nonzero = data != 0
    spans = []
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        idx = np.flatnonzero(nonzero.any(axis=other))
        if idx.size == 0:
            return None
        spans.append((idx[0], idx[-1] + 1))
    return np.array([a for a, _ in spans]), np.array([b for _, b in spans])


def _affine_block(src: np.ndarray, matrix: np.ndarray, offset: np.ndarray, out_shape: tuple[int, int, int],
                  order: int) -> np.ndarray:
    """``scipy.ndimage.affine_transform`` (target voxel -> source voxel ``matrix``/``offset``),
    arranged so the source is read in memory order: a Fortran-ordered source (as nibabel
    returns NIfTI data) is used through its C-ordered transpose, and for axis-aligned grids the
    output is computed in the source's axis order with scipy's separable diagonal path, then
    returned as a transposed view. Same interpolation either way."""
    # lazy: scipy is heavy; loaded only when this runs
    from scipy import ndimage

    if not src.flags.c_contiguous and src.T.flags.c_contiguous:
        src, matrix, offset = src.T, matrix[::-1], offset[::-1]  # source axes reversed
    axes = [int(np.argmax(np.abs(matrix[:, j]))) for j in range(3)]  # source axis of each target axis
    aligned = sorted(axes) == [0, 1, 2] and np.allclose(np.abs(matrix).sum(axis=0), np.abs(matrix).max(axis=0), atol=1e-12)
    if not aligned:
        return ndimage.affine_transform(src, matrix, offset=offset, output_shape=out_shape, order=order,
                                        mode="constant", cval=0.0, prefilter=False)
    perm = [axes.index(k) for k in range(3)]  # target axis read along source axis k
    diagonal = np.array([matrix[k, perm[k]] for k in range(3)])
    block = ndimage.affine_transform(src, diagonal, offset=offset, output_shape=tuple(out_shape[p] for p in perm),
                                     order=order, mode="constant", cval=0.0, prefilter=False)
    return np.transpose(block, np.argsort(perm))


def resample_box(
    data: np.ndarray,
    affine: np.ndarray,
    target_affine: np.ndarray,
    shape: tuple[int, int, int] = CONFORMED_SHAPE,
    *,
    order: int,
) -> tuple[np.ndarray, tuple[slice, ...]] | None:
    """Like :func:`resample_to_grid` but returns only (block, box): the resampled target voxels
    in ``box`` (everything outside it is 0), or None when the input covers no target voxel.
    The exact-reorder path returns the whole grid as the box."""
    M = np.linalg.solve(target_affine, affine)  # source voxel -> target voxel
    exact = _exact_reorder(M)
    if exact is not None:
        axes, signs, shift = exact
        block = np.transpose(data, axes)
        offset = shift.copy()
        for a in range(3):
            if signs[a] < 0:
                block = np.flip(block, axis=a)
                offset[a] = shift[a] - (block.shape[a] - 1)
        return _paste(np.ascontiguousarray(block), offset, shape), tuple(slice(0, n) for n in shape)
    box = nonzero_box(data)
    if box is None:
        return None
    lo, hi = box[0] - 1, box[1]
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    tcorners = (M @ corners.T).T[:, :3]
    tlo = np.clip(np.floor(tcorners.min(axis=0)).astype(int) - 1, 0, np.asarray(shape))
    thi = np.clip(np.ceil(tcorners.max(axis=0)).astype(int) + 2, 0, np.asarray(shape))
    if np.any(thi <= tlo):
        return None
    inv = np.linalg.inv(M)  # target voxel -> source voxel
    offset = inv[:3, :3] @ tlo + inv[:3, 3]
    src = data if order == 0 else data.astype(np.float32, copy=False)
    block = _affine_block(src, inv[:3, :3], offset, tuple(int(n) for n in thi - tlo), order)
    return block, tuple(slice(int(a), int(b)) for a, b in zip(tlo, thi))


def resample_to_grid(
    data: np.ndarray,
    affine: np.ndarray,
    target_affine: np.ndarray,
    shape: tuple[int, int, int] = CONFORMED_SHAPE,
    *,
    order: int,
) -> np.ndarray:
    """Resample ``data`` (voxel -> mm ``affine``) onto the grid ``target_affine``/``shape``.

    ``order`` 0 (nearest, labels keep their dtype) or 1 (trilinear). Outside the input
    the result is 0. Only the target box covering the input's non-zero voxels is computed.
    """
    result = resample_box(data, affine, target_affine, shape, order=order)
    out = np.zeros(shape, dtype=data.dtype if order == 0 else np.float32)
    if result is None:
        return out
    block, box = result
    if block.shape == tuple(shape):
        return block
    out[box] = block
    return out


def nearest_axis_aligned(data: np.ndarray, affine: np.ndarray, target_affine: np.ndarray,
                         shape: tuple[int, int, int]) -> np.ndarray:
    """Nearest-neighbour resampling between two axis-aligned grids (each target axis maps to
    one source axis, any spacing, flips allowed) as a separable gather, 0 outside the input.

    Raises:
        ValueError: if the voxel map between the grids mixes axes (a rotation).
    """
    M = np.linalg.solve(affine, target_affine)  # target voxel -> source voxel
    R = M[:3, :3]
    axes = [int(np.argmax(np.abs(R[:, t]))) for t in range(3)]  # source axis of each target axis
    if sorted(axes) != [0, 1, 2] or not np.allclose(np.abs(R).sum(axis=0), np.abs(R).max(axis=0), atol=1e-9):
        raise ValueError("nearest_axis_aligned needs grids whose axes are parallel")
    index, valid = [], []
    for t, src_axis in enumerate(axes):
        pos = R[src_axis, t] * np.arange(shape[t], dtype=np.float64) + M[src_axis, 3]
        idx = np.floor(pos + 0.5).astype(np.int64)
        ok = (idx >= 0) & (idx < data.shape[src_axis])
        index.append(np.clip(idx, 0, data.shape[src_axis] - 1))
        valid.append(ok)
    src = np.transpose(data, axes)  # source axes in target order
    out = src[np.ix_(*index)]
    mask = valid[0][:, None, None] & valid[1][None, :, None] & valid[2][None, None, :]
    if not mask.all():
        out = np.where(mask, out, np.zeros((), dtype=out.dtype))
    return out


def scale_to_uint8(data: np.ndarray, what: str = "image", value_range: tuple[float, float] | None = None) -> np.ndarray:
    """Scale intensities linearly so the minimum is 0 and the maximum 255 (uint8, rounded).

    ``value_range`` gives (min, max) when they are known (e.g. of a larger volume ``data`` is part of).
    """
    lo, hi = (float(np.min(data)), float(np.max(data))) if value_range is None else value_range
    if hi <= lo:
        raise AnatomyInputError(f"{what} is constant ({lo}); nothing to scale to 0-255")
    scaled = np.subtract(data, lo, dtype=np.float32)
    scaled *= np.float32(255.0 / (hi - lo))
    np.rint(scaled, out=scaled)
    np.clip(scaled, 0, 255, out=scaled)
    return scaled.astype(np.uint8)


def conform_labels(path: str | Path, target_affine: np.ndarray | None = None, what: str = "segmentation") -> tuple[np.ndarray, np.ndarray]:
    """Read and conform a label map: (integer (256, 256, 256) RAS labels, conformed affine).

    ``target_affine`` resamples onto an existing conformed grid (e.g. the T1's); by default
    the label map's own conformed grid is used.
    """
    data, affine = read_labels(path, what)
    target = conformed_affine(affine, data.shape) if target_affine is None else target_affine
    return resample_to_grid(data, affine, target, order=0), target


def conform_intensities(path: str | Path, target_affine: np.ndarray | None = None, what: str = "image") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read and conform an intensity volume.

    Returns (uint8 (256, 256, 256) RAS intensities scaled to 0-255, conformed affine,
    raw (unscaled) float32 maximum as a 0-d array).
    """
    data, affine = read_intensities(path, what)
    raw_max = np.asarray(data.max(), dtype=np.float32)
    if float(raw_max) <= 0.0:
        raise AnatomyInputError(f"{what} file {path}: the maximum intensity is {float(raw_max)} (an empty volume)")
    target = conformed_affine(affine, data.shape) if target_affine is None else target_affine
    result = resample_box(data, affine, target, order=1)
    out = np.zeros(CONFORMED_SHAPE, np.uint8)
    if result is None:
        raise AnatomyInputError(f"{what} file {path} covers none of the conformed grid")
    block, box = result
    if block.shape == CONFORMED_SHAPE:
        return scale_to_uint8(block, f"{what} file {path}"), target, raw_max
    # outside the box the resampled volume is 0: scale the box with the whole volume's range
    lo, hi = min(float(block.min()), 0.0), max(float(block.max()), 0.0)
    out[box] = scale_to_uint8(block, f"{what} file {path}", value_range=(lo, hi))
    if lo < 0.0:  # zeros outside the box map to the scaled 0
        zero = scale_to_uint8(np.array([lo, 0.0, hi], np.float32), what, value_range=(lo, hi))[1]
        outside = np.ones(CONFORMED_SHAPE, bool)
        outside[box] = False
        out[outside] = zero
    return out, target, raw_max
