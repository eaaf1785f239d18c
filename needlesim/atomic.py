"""Write an output file through a temporary sibling and a rename (never half-written)."""

from __future__ import annotations

import contextlib
import glob
import os
import re
import secrets
from pathlib import Path
from typing import Iterator

__all__ = [
    "atomic_output",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output_dir",
    "check_output_file",
    "exclusive_folder",
    "remove_stray_temporaries",
]

LOCK_NAME = ".needlesim.lock"
"""The lock file :func:`exclusive_folder` holds in an output folder."""



_TEMP_NAME = re.compile(r"^\.(?P<stem>.*)\.(?P<pid>\d+)-[0-9a-f]{8}\.tmp(?P<suffix>.*)$")


def _parts(out_path: Path, suffix: str | None) -> tuple[str, str]:
    """(stem, suffix) of an output name; ``suffix`` may span several dots (``.nii.gz``)."""
    if suffix is None:
        return out_path.stem, out_path.suffix
    name = out_path.name
    return (name[: -len(suffix)] if suffix and name.endswith(suffix) else name), suffix


def _temp_name(out_path: Path, suffix: str | None = None) -> str:
    """``.<stem>.<pid>-<8 hex>.tmp<suffix>``: the writer's pid tells whether it is still alive."""
    stem, suffix = _parts(out_path, suffix)
    return f".{stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stray_temporaries(folder: str | os.PathLike[str], out_path: str | os.PathLike[str] | None = None,
                             suffix: str | None = None) -> list[Path]:
    """Remove temporary files in ``folder`` whose writing process is gone (a killed run's).

    With ``out_path`` only the temporaries of that output are considered. Returns the
    removed paths. :func:`atomic_output` calls this for its output, so a killed run's
    temporary file is removed by the next write of the same file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    wanted = None if out_path is None else _parts(Path(out_path), suffix)
    pattern = "*.tmp*" if wanted is None else f".{glob.escape(wanted[0])}.*.tmp{glob.escape(wanted[1])}"
    removed = []
    for candidate in folder.glob(pattern):
        match = _TEMP_NAME.match(candidate.name)
        if match is None or (wanted is not None and (match["stem"], match["suffix"]) != wanted):
            continue
        if int(match["pid"]) != os.getpid() and not _alive(int(match["pid"])):
            candidate.unlink(missing_ok=True)
            removed.append(candidate)
    return removed


def _reserve(out_path: Path, suffix: str | None = None) -> Path:
    """Create an empty, unique temporary sibling with the usual umask permissions (not mkstemp's 0600)."""
    for _ in range(100):
        candidate = out_path.with_name(_temp_name(out_path, suffix))
        try:
            os.close(os.open(candidate, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        except FileExistsError:
            continue
        return candidate
    raise FileExistsError(f"could not reserve a temporary file beside {out_path}")


@contextlib.contextmanager
def atomic_output(out_path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``out_path`` (same suffix); rename it onto ``out_path`` on success.

    ``suffix`` overrides the temporary file's suffix for writers that pick the format by a
    multi-dot name (``".nii.gz"``); default: ``out_path``'s last suffix.

    The parent folder is created. On any error the temporary file is removed and
    ``out_path`` is left as it was. Temporaries of ``out_path`` left by a killed process are
    removed first.
    """
    out_path = Path(out_path)
    if out_path.exists() and out_path.is_dir():
        raise IsADirectoryError(f"output path {out_path} is a directory, expected a file name")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    remove_stray_temporaries(out_path.parent, out_path, suffix)
    tmp_path = _reserve(out_path, suffix)
    try:
        yield tmp_path
        if not tmp_path.is_file() or tmp_path.stat().st_size == 0:
            raise RuntimeError(f"writing {out_path} produced no data")
        os.replace(tmp_path, out_path)
    finally:
        tmp_path.unlink(missing_ok=True)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def _first_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def _check_creatable(folder: Path, path: Path, arg_name: str) -> None:
    """``folder`` (the parent to write into) exists as a writable folder or can be created."""
    existing = _first_existing(folder)
    if not existing.is_dir():
        raise ValueError(f"{arg_name} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{arg_name} {path}: folder {existing} is not writable")


def check_output_file(path: str | os.PathLike[str], arg_name: str,
                      suffixes: tuple[str, ...] | None = None) -> Path:
    """Check, before any work, that a file can be written at ``path``; return it as a Path.

    Raises:
        ValueError: naming ``arg_name`` when ``path`` is a folder, an existing file cannot be
            replaced, a parent is a file or not writable, or the name lacks one of ``suffixes``.
    """
    path = Path(path).expanduser()
    if str(path) in ("", ".", "..") or path.name in ("", ".", ".."):
        raise ValueError(f"{arg_name} {str(path)!r} must be a file name, not a folder")
    if path.is_dir():
        raise ValueError(f"{arg_name} {path} is a folder; give a file name")
    if suffixes is not None and not path.name.lower().endswith(tuple(s.lower() for s in suffixes)):
        raise ValueError(f"{arg_name} {path} must end with one of {', '.join(suffixes)}")
    if path.exists() and not path.is_file():
        raise ValueError(f"{arg_name} {path} exists and is not a regular file")
    _check_creatable(path.parent, path, arg_name)
    return path


def check_output_dir(path: str | os.PathLike[str], arg_name: str) -> Path:
    """Check, before any work, that ``path`` is a folder or can be created as one; return it.

    Raises:
        ValueError: naming ``arg_name`` when ``path`` is a file, or its nearest existing
            ancestor is a file or not writable.
    """
    path = Path(path).expanduser()
    if str(path) == "":
        raise ValueError(f"{arg_name} must name a folder, got an empty path")
    if path.exists() and not path.is_dir():
        raise ValueError(f"{arg_name} {path} is a file, not a folder")
    _check_creatable(path, path, arg_name)
    return path


@contextlib.contextmanager
def exclusive_folder(folder: str | os.PathLike[str], arg_name: str) -> Iterator[Path]:
    """Hold an exclusive advisory lock (``fcntl.flock``) on ``folder`` (created if missing) while
    a run writes into it; a second run on the same folder is refused at once.

    The lock is the kernel's: it is released when the holder exits, even when killed, so a
    stale lock file never blocks a later run.

    Raises:
        ValueError: naming ``arg_name`` when another process holds the folder.
    """
    import fcntl  # lazy: fcntl is POSIX-only

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK_NAME, "a+", encoding="ascii") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "?"
            raise ValueError(f"{arg_name} {folder} is in use by another run (pid {holder}); wait for it to "
                             "finish (re-running then continues its work) or choose another folder") from None
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(str(os.getpid()))
            handle.flush()
            yield folder
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
