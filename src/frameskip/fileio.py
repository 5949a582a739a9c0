"""Crash-safe file writing shared by every on-disk artefact (caches, frame stores, annotations,
benchmark results): atomic files and directories, durable ``.npy`` arrays, and a cross-process
lock.

A reader either sees the old content or the whole new content, never a mix: files are written
to a temporary sibling, flushed to disk and renamed over the target; a killed writer leaves
only a temporary (``.<name>.tmp-*``) that :func:`remove_temporaries` deletes later.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

TMP_MARK = ".tmp-"


def temporary_sibling(path: Path) -> Path:
    """A unique hidden sibling of ``path``: ``.<name>.tmp-<pid>-<random>``."""
    return path.parent / f".{path.name}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}"


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable (no-op where directories cannot be fsynced)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (a reader never sees a partial file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_text_atomic(path: str | Path, text: str) -> None:
    """:func:`write_bytes_atomic` for UTF-8 text."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented, key-sorted JSON atomically."""
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def save_npy(path: str | Path, array: np.ndarray) -> None:
    """Write one ``.npy`` file (no pickle) and flush it to disk; the caller renames the
    directory that holds it into place."""
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array), allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())


READ_ONLY = 0o444


def make_read_only(folder: str | Path) -> None:
    """Drop every write permission of the regular files under ``folder`` (mode 0o444).

    For a finished artefact that is never written again: a tool that opens one of its
    files for writing is refused (except a superuser's). Files already read-only are left
    alone, so a file shared by a hard link keeps its status-change time. Folders stay
    writable: the artefact can still be deleted.
    """
    for root, _dirs, names in os.walk(folder):
        for name in names:
            path = os.path.join(root, name)
            st = os.lstat(path)
            if stat.S_ISREG(st.st_mode) and st.st_mode & 0o7777 != READ_ONLY:
                os.chmod(path, READ_ONLY)


@contextlib.contextmanager
def atomic_directory(path: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Yield an empty temporary sibling directory; on success rename it to ``path``.

    On an exception the temporary is removed and ``path`` is untouched. With ``replace`` an
    existing ``path`` is swapped out (renamed aside, then deleted); without it an existing
    ``path`` raises FileExistsError.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    tmp.mkdir()
    try:
        yield tmp
        fsync_dir(tmp)
        if path.exists() or path.is_symlink():
            if not replace:
                raise FileExistsError(f"{path} already exists")
            old = temporary_sibling(path)
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_temporaries(path: str | Path) -> list[Path]:
    """Delete the temporary siblings of ``path`` left by killed writers; call it only while
    holding the lock that every writer of ``path`` takes. Returns what was removed."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    removed = []
    for stale in path.parent.glob(f".{path.name}{TMP_MARK}*"):
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)
        removed.append(stale)
    return removed


@contextlib.contextmanager
def locked(path: str | Path, *, timeout: float = -1) -> Iterator[None]:
    """A cross-process lock on ``<path>.lock`` (``filelock``; released if the holder dies).

    ``timeout`` in seconds (-1 waits forever); raises ``filelock.Timeout`` when it expires.
    """
    from filelock import FileLock

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path.parent / f"{path.name}.lock"), timeout=timeout):
        yield


__all__ = [
    "atomic_directory",
    "fsync_dir",
    "locked",
    "make_read_only",
    "remove_temporaries",
    "save_npy",
    "temporary_sibling",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]
