"""The cache on disk: layout, the manifest schema, checksums and the generation pointer.

A cache directory holds immutable *generations* behind one pointer file::

    CACHE/
      CURRENT                     "gen-<build id>": the generation readers open
      gen-<build id>/             one complete build, never modified once CURRENT names it
        manifest.json             the schema below; ``files`` gives every array's size,
                                  dtype, shape and xxh3-128 checksum
        episodes.npy              (E,) int64 episode ids, ascending
        lengths.npy               (E,) int64 frames per episode (>= 1)
        global_from.npy           (E,) int64 global index of each episode's frame 0
        scores/<field>.npy        (N,) combined, action_change (float64); avi, vac, tpi,
                                  gripper (float32, in [0, 1]); transitions (bool)
        ratios/r<ratio>/frames.npy    (M,) retained frames as global indices, ascending
                                      within each episode (int32 when all fit, else int64)
        ratios/r<ratio>/offsets.npy   (E + 1,) int64 delimiting each episode's frames
        ratios/r<ratio>/achieved.npy  (E,) float64 |kept| / T
    CACHE.lock                    taken by every writer (``frameskip.fileio.locked``)

A build writes a new generation into a temporary folder, makes its files read-only (mode
0o444), renames it to ``gen-<id>`` and then atomically replaces ``CURRENT``; older
generations are deleted afterwards under the lock. A reader that finds its generation
deleted under it re-reads ``CURRENT`` and opens the new one, so it always sees exactly one
whole build. Symbolic links anywhere inside the
cache are refused.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from frameskip.fileid import fd_checksum
from frameskip.scoring import SCORE_FIELDS

CACHE_FORMAT = "frameskip-cache/2"
POINTER = "CURRENT"
MANIFEST = "manifest.json"
GENERATION_RE = re.compile(r"^gen-[0-9a-f]{32}$")
T = TypeVar("T")
RATIO_TOLERANCE = 1e-6
"""Ratios closer than this are the same ratio (a float32 round trip moves 0.2 by 3e-9)."""

DISPLAY_FIELDS = ("avi", "vac", "tpi", "gripper")
"""Stored as float32 (reports only); ``combined`` and ``action_change`` stay float64, since
re-pruning a new ratio from them must reproduce a fresh build exactly."""
EPISODE_ARRAYS = ("episodes", "lengths", "global_from")
RATIO_ARRAYS = ("frames", "offsets", "achieved")


class CacheError(ValueError):
    """A cache is missing, incomplete, corrupt or not readable by this version."""


class CacheMismatchError(CacheError):
    """A cache was built for another dataset or another result-affecting configuration."""


def ratio_key(ratio: float) -> str:
    """Folder name of a ratio: ``0.2`` -> ``r0.2``; round-trips through ``float``."""
    return f"r{float(ratio)!r}"


def match_ratio(ratio: float, available: Iterable[float]) -> float | None:
    """The member of ``available`` within :data:`RATIO_TOLERANCE` of ``ratio``, else None."""
    for r in available:
        if abs(r - ratio) <= RATIO_TOLERANCE:
            return r
    return None


def array_dtype(name: str, frames_dtype: str = "int64") -> np.dtype:
    """The dtype an array of the layout must have (``name`` relative, without ``.npy``)."""
    if name in EPISODE_ARRAYS:
        return np.dtype("<i8")
    if name.startswith("scores/"):
        field = name.split("/", 1)[1]
        if field == "transitions":
            return np.dtype("|b1")
        return np.dtype("<f4" if field in DISPLAY_FIELDS else "<f8")
    kind = name.rsplit("/", 1)[1]
    return np.dtype({"frames": frames_dtype, "offsets": "<i8", "achieved": "<f8"}[kind])


def array_names(ratios: Iterable[float]) -> list[str]:
    """Every array of a generation, relative to it, without ``.npy``."""
    names = list(EPISODE_ARRAYS) + [f"scores/{f}" for f in SCORE_FIELDS]
    for ratio in ratios:
        names += [f"ratios/{ratio_key(ratio)}/{n}" for n in RATIO_ARRAYS]
    return names


# -- checksums ------------------------------------------------------------------------------------


def file_checksum(path: Path, chunk: int = 1 << 20) -> str:
    """xxh3-128 hex digest of a file's bytes (about 7 GB/s on one core)."""
    with open_no_follow(path) as fh:
        return fd_checksum(fh.fileno(), chunk)


def describe_file(path: Path, dtype: np.dtype, shape: tuple[int, ...]) -> dict[str, Any]:
    """The manifest entry of one written array: size in bytes, dtype, shape, checksum."""
    return {
        "bytes": path.stat().st_size,
        "dtype": np.dtype(dtype).str,
        "shape": [int(s) for s in shape],
        "xxh3_128": file_checksum(path),
    }


# -- no links out ---------------------------------------------------------------------------------


def open_no_follow(path: Path):
    """Open a regular file for reading, refusing a symbolic link (CacheError)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError as err:
        if Path(path).is_symlink():
            raise CacheError(
                f"{path} is a symbolic link; a cache must not point outside itself"
            ) from err
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise CacheError(f"{path} is not a regular file")
    return os.fdopen(fd, "rb")


def check_real_dir(path: Path) -> None:
    """Refuse ``path`` if it is a symbolic link or not a directory (CacheError)."""
    if path.is_symlink():
        raise CacheError(f"{path} is a symbolic link; a cache must not point outside itself")
    if not path.is_dir():
        raise CacheError(f"{path} is missing or not a directory")


# -- the generation pointer -----------------------------------------------------------------------


def read_pointer(root: Path) -> str:
    """The generation ``CURRENT`` names; CacheError when there is no valid pointer."""
    file = root / POINTER
    if not root.is_dir():
        raise CacheError(
            f"no cache at {root} (build it with `frameskip score DATASET --out {root}`)"
        )
    if not file.exists() and not file.is_symlink():
        if (root / MANIFEST).is_file():
            raise CacheError(
                f"cache {root} was written by an older FrameSkip (no {POINTER} pointer); "
                "rebuild it with `frameskip score --force`"
            )
        raise CacheError(f"{root} is not a complete FrameSkip cache: {POINTER} is missing")
    with open_no_follow(file) as fh:
        raw = fh.read(256)
    name = parse_pointer(raw)
    if name is None:
        raise CacheError(f"cache {root} is corrupt: {POINTER} holds {raw[:80]!r}, not gen-<32 hex>")
    return name


def parse_pointer(raw: bytes) -> str | None:
    """The generation a pointer file's bytes name (``gen-<32 hex>``, surrounding whitespace
    allowed), or None when they name none."""
    try:
        name = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        return None
    return name if GENERATION_RE.match(name) else None


def follow_pointer(
    root: Path,
    open_one: Callable[[str], T],
    read: Callable[[Path], str] = read_pointer,
    error: type[ValueError] = CacheError,
    attempts: int = 8,
) -> T:
    """``open_one(generation)`` for the generation ``read(root)`` names, following a
    concurrent switch: a generation that vanishes while it is opened (FileNotFoundError or
    ``error``) was replaced, so the pointer is read again, up to ``attempts`` times. The
    error of a generation that is still the current one is raised as it is (``error``)."""
    last_error: Exception | None = None
    for _ in range(attempts):
        generation = read(root)
        try:
            return open_one(generation)
        except (FileNotFoundError, error) as err:
            last_error = err
            try:
                moved = read(root) != generation
            except error:
                moved = False
            if not moved and (root / generation).is_dir():
                break  # a real defect of this generation, not a switch
    if isinstance(last_error, error):
        raise last_error
    raise error(f"{root} is incomplete: {last_error}")


# -- the manifest schema --------------------------------------------------------------------------


class _Schema:
    """Typed reads from a parsed manifest; every failure is a CacheError naming the file
    and the dotted field."""

    def __init__(self, file: Path):
        self.file = file

    def fail(self, field: str, expected: str, value: Any = ...) -> CacheError:
        got = "" if value is ... else f", got {_short(value)}"
        return CacheError(f"cache manifest {self.file}: field {field!r} must be {expected}{got}")

    def get(self, obj: dict, key: str, field: str, kind: str, *, optional: bool = False) -> Any:
        if key not in obj:
            if optional:
                return None
            raise CacheError(f"cache manifest {self.file}: field {field!r} is missing")
        value = obj[key]
        if value is None and optional:
            return None
        if not _is_kind(value, kind):
            raise self.fail(field, _KIND_TEXT[kind] + (" or null" if optional else ""), value)
        return value

    def section(self, obj: dict, key: str, field: str) -> dict:
        return self.get(obj, key, field, "object")

    def list_of(self, obj: dict, key: str, field: str, kind: str, *, optional=False) -> Any:
        values = self.get(obj, key, field, "list", optional=optional)
        if values is None:
            return None
        for i, v in enumerate(values):
            if not _is_kind(v, kind):
                raise self.fail(f"{field}[{i}]", _KIND_TEXT[kind], v)
        return values


_KIND_TEXT = {
    "str": "a string",
    "bool": "true or false",
    "int": "an integer",
    "number": "a finite number",
    "object": "an object",
    "list": "a list",
}


def _is_kind(value: Any, kind: str) -> bool:
    if kind == "str":
        return isinstance(value, str)
    if kind == "bool":
        return isinstance(value, bool)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return (
            isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        )
    if kind == "object":
        return isinstance(value, dict)
    return isinstance(value, list)


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def read_manifest(file: Path) -> dict:
    """Parse and validate a generation's ``manifest.json``; CacheError naming the field.

    Returns the manifest as a plain dict whose every field used by the library has been
    type-checked; the arrays it lists are checked against it by the loader.
    """
    with open_no_follow(file) as fh:
        raw = fh.read()
    if not raw.strip():
        raise CacheError(f"cache manifest {file} is empty")
    try:
        manifest = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CacheError(f"cache manifest {file} is not JSON ({err})") from None
    if not isinstance(manifest, dict):
        raise CacheError(f"cache manifest {file} must hold a JSON object")
    validate_manifest(manifest, file)
    return manifest


def validate_manifest(m: dict, file: Path) -> None:
    """Check every field of a manifest (see :func:`read_manifest`)."""
    s = _Schema(file)
    fmt = s.get(m, "format", "format", "str")
    if fmt != CACHE_FORMAT:
        raise CacheError(
            f"cache manifest {file}: format {fmt!r}, expected {CACHE_FORMAT!r} "
            "(rebuild with `frameskip score --force`)"
        )
    if s.get(m, "complete", "complete", "bool") is not True:
        raise CacheError(f"cache manifest {file}: field 'complete' is false (an unfinished build)")
    for key in ("library_version", "created", "build_id", "config_hash"):
        s.get(m, key, key, "str")
    _validate_config(s, m)
    _validate_dataset(s, s.section(m, "dataset", "dataset"))
    s.list_of(m, "gripper_dims", "gripper_dims", "int", optional=True)
    s.list_of(m, "action_scale", "action_scale", "number", optional=True)
    s.get(s.section(m, "tpi_prior", "tpi_prior"), "kind", "tpi_prior.kind", "str")
    ratios = _validate_ratios(s, m)
    _validate_achieved(s, m, ratios)
    _validate_vac(s, s.section(m, "vac", "vac"))
    for i, item in enumerate(s.list_of(m, "failures", "failures", "object")):
        s.get(item, "episode", f"failures[{i}].episode", "int")
        s.get(item, "reason", f"failures[{i}].reason", "str")
    for key, value in s.section(m, "timings", "timings").items():
        if not _is_kind(value, "number"):
            raise s.fail(f"timings.{key}", "a finite number", value)
    _validate_files(s, s.section(m, "files", "files"), ratios)


def _validate_config(s: _Schema, m: dict) -> None:
    from frameskip.config import FrameSkipConfig

    config = s.section(m, "config", "config")
    try:
        cfg = FrameSkipConfig.from_dict(config)
    except (ValueError, TypeError) as err:
        raise CacheError(f"cache manifest {s.file}: field 'config' is invalid ({err})") from None
    if cfg.hash() != m["config_hash"]:
        raise CacheError(
            f"cache manifest {s.file}: field 'config_hash' is {m['config_hash']!r} but the "
            f"stored config hashes to {cfg.hash()!r} (edited by hand, or written by another "
            "scoring version; rebuild with `frameskip score --force`)"
        )


def _validate_dataset(s: _Schema, d: dict) -> None:
    for key in ("name", "format", "fingerprint"):
        s.get(d, key, f"dataset.{key}", "str")
    for key in ("root", "action_key", "repo_id", "revision", "requested_root"):
        s.get(d, key, f"dataset.{key}", "str", optional=True)
    s.get(d, "subset", "dataset.subset", "bool", optional=True)
    s.section(d, "details", "dataset.details")
    for key in ("episodes", "frames"):
        if s.get(d, key, f"dataset.{key}", "int") < 0:
            raise s.fail(f"dataset.{key}", "a non-negative integer", d[key])
    s.get(d, "fps", "dataset.fps", "number", optional=True)
    s.list_of(d, "camera_keys", "dataset.camera_keys", "str")
    s.list_of(d, "action_names", "dataset.action_names", "str", optional=True)
    s.get(d, "split", "dataset.split", "str", optional=True)
    identity = s.get(d, "episode_key", "dataset.episode_key", "object", optional=True)
    if identity is not None:  # RLDS: what identifies an episode (sources.rlds.identity)
        for key in ("key", "kind"):
            s.get(identity, key, f"dataset.episode_key.{key}", "str")
        s.list_of(identity, "fields", "dataset.episode_key.fields", "str")


def _validate_ratios(s: _Schema, m: dict) -> list[float]:
    ratios = s.list_of(m, "ratios", "ratios", "number")
    for i, r in enumerate(ratios):
        if not 0 < r <= 1:
            raise s.fail(f"ratios[{i}]", "a ratio in (0, 1]", r)
    if ratios != sorted(set(ratios)) or 1.0 not in ratios:
        raise s.fail("ratios", "ascending, unique and include 1.0", ratios)
    return [float(r) for r in ratios]


def _validate_achieved(s: _Schema, m: dict, ratios: list[float]) -> None:
    achieved = s.section(m, "achieved", "achieved")
    expected = {ratio_key(r) for r in ratios}
    if set(achieved) != expected:
        raise s.fail("achieved", f"keyed by exactly {sorted(expected)}", sorted(achieved))
    for key, item in achieved.items():
        if not isinstance(item, dict):
            raise s.fail(f"achieved.{key}", "an object", item)
        s.get(item, "kept_frames", f"achieved.{key}.kept_frames", "int")
        for name in ("ratio", "frame_weighted", "mean", "min", "max"):
            s.get(item, name, f"achieved.{key}.{name}", "number")


def _validate_vac(s: _Schema, vac: dict) -> None:
    key = s.section(vac, "key", "vac.key")
    s.get(key, "encoder", "vac.key.encoder", "str")
    s.get(vac, "encoder", "vac.encoder", "str", optional=True)
    s.get(vac, "label", "vac.label", "str", optional=True)


def _validate_files(s: _Schema, files: dict, ratios: list[float]) -> None:
    expected = {f"{name}.npy" for name in array_names(ratios)}
    if set(files) != expected:
        extra, missing = sorted(set(files) - expected), sorted(expected - set(files))
        raise s.fail("files", f"the layout's arrays (unexpected {extra}, missing {missing})")
    for name, entry in files.items():
        if not isinstance(entry, dict):
            raise s.fail(f"files.{name}", "an object", entry)
        if s.get(entry, "bytes", f"files.{name}.bytes", "int") < 0:
            raise s.fail(f"files.{name}.bytes", "a non-negative integer", entry["bytes"])
        s.get(entry, "dtype", f"files.{name}.dtype", "str")
        s.list_of(entry, "shape", f"files.{name}.shape", "int")
        digest = s.get(entry, "xxh3_128", f"files.{name}.xxh3_128", "str")
        if not re.fullmatch(r"[0-9a-f]{32}", digest):
            raise s.fail(f"files.{name}.xxh3_128", "32 hex digits", digest)


__all__ = [
    "CACHE_FORMAT",
    "DISPLAY_FIELDS",
    "SCORE_FIELDS",
    "CacheError",
    "CacheMismatchError",
    "array_dtype",
    "array_names",
    "fd_checksum",
    "follow_pointer",
    "match_ratio",
    "parse_pointer",
    "ratio_key",
    "read_manifest",
    "read_pointer",
]
