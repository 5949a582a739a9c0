"""Trajectory sources: read per-episode actions from datasets without touching images.

``open_source(path_or_obj)`` picks the reader:

* a directory with ``meta/info.json`` and ``codebase_version`` "v3.0" -> ``LeRobotV30Source``
* a directory with ``codebase_version`` "v2.1" or "v2.0" -> ``LeRobotV21Source``
* a ``.hdf5`` / ``.h5`` file (robomimic / LIBERO ``data/demo_N``) -> ``HDF5Source``
* a TFDS builder directory (``dataset_info.json``, ``features.json``, tfrecord shards) of
  an RLDS dataset -> ``RLDSSource`` (needs the ``rlds`` extra when opened)
* a list of ``(T, D)`` arrays -> ``MemorySource``
* an existing ``TrajectorySource`` is returned unchanged.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .base import (
    ActionTable,
    DatasetNotFoundError,
    EpisodeInfo,
    SourceError,
    SourceKeyError,
    Trajectory,
    TrajectorySource,
    diff_fingerprint_details,
    fingerprint_from_details,
    gripper_dims_from_names,
    normalize_gripper_dims,
)
from .hdf5 import HDF5Source
from .lerobot import LeRobotV21Source, LeRobotV30Source, lerobot_reader, open_lerobot, read_info
from .memory import MemorySource
from .rlds import RLDSSource, is_rlds_dir

__all__ = [
    "EXPECTED_LAYOUTS",
    "ActionTable",
    "DatasetNotFoundError",
    "EpisodeInfo",
    "HDF5Source",
    "LeRobotV21Source",
    "LeRobotV30Source",
    "MemorySource",
    "RLDSSource",
    "SourceError",
    "SourceKeyError",
    "Trajectory",
    "TrajectorySource",
    "diff_fingerprint_details",
    "fingerprint_from_details",
    "gripper_dims_from_names",
    "is_rlds_dir",
    "normalize_gripper_dims",
    "open_lerobot",
    "open_source",
    "read_info",
]

EXPECTED_LAYOUTS = (
    "expected one of: a LeRobot v3.0 root (meta/info.json with codebase_version 'v3.0', "
    "meta/episodes/chunk-*/file-*.parquet, data/chunk-*/file-*.parquet); a LeRobot v2.1/v2.0 "
    "root (meta/info.json with codebase_version 'v2.1' or 'v2.0', meta/episodes.jsonl, "
    "data/chunk-*/episode_*.parquet); a robomimic/LIBERO HDF5 file (*.hdf5 or *.h5 with "
    "data/demo_N/actions); an RLDS / TFDS builder directory (dataset_info.json, features.json, "
    "<name>-<split>.tfrecord-<i>-of-<n> shards)"
)

_HDF5_SUFFIXES = (".hdf5", ".h5")


def open_source(path_or_obj: Any, **kw: Any) -> TrajectorySource:
    """Open a dataset path (or wrap in-memory actions) as a ``TrajectorySource``.

    ``kw`` goes to the chosen constructor (``action_key``, ``gripper_dims``,
    ``state_keys``; for lists also ``tasks``, ``states``, ``fps``...). Raises
    ``DatasetNotFoundError`` (a ``FileNotFoundError`` and ``ValueError``) for a missing
    path and ``SourceError`` (a ``ValueError``) naming the path and the expected
    layouts for anything unrecognised.
    """
    if isinstance(path_or_obj, TrajectorySource):
        if kw:
            raise TypeError(
                f"open_source: options {sorted(kw)} cannot be applied to an already opened source"
            )
        return path_or_obj
    if isinstance(path_or_obj, (str, os.PathLike)):
        return _open_path(Path(path_or_obj), kw)
    if isinstance(path_or_obj, Sequence) and not isinstance(path_or_obj, (bytes, str)):
        if path_or_obj and all(isinstance(a, (np.ndarray, list, tuple)) for a in path_or_obj):
            return MemorySource(path_or_obj, **kw)
    raise SourceError(
        f"open_source: cannot open an object of type {type(path_or_obj).__name__}; pass a "
        f"dataset path, a list of (T, D) action arrays or a TrajectorySource; {EXPECTED_LAYOUTS}"
    )


def _open_path(path: Path, kw: dict) -> TrajectorySource:
    if not path.exists():
        raise DatasetNotFoundError(f"{path} does not exist; {EXPECTED_LAYOUTS}")
    if path.is_file():
        if path.suffix.lower() in _HDF5_SUFFIXES:
            return HDF5Source(path, **kw)
        raise SourceError(f"{path} is not a recognised dataset file; {EXPECTED_LAYOUTS}")
    if is_rlds_dir(path):
        return RLDSSource(path, **kw)
    info_path = path / "meta" / "info.json"
    if not info_path.is_file():
        versions = sorted(p.parent.name for p in path.glob("*/dataset_info.json"))
        if versions:
            raise SourceError(
                f"{path} is not a dataset root but holds the RLDS version directories "
                f"{', '.join(versions)}; pass one of them (e.g. {path / versions[-1]})"
            )
        raise SourceError(f"{path} has no meta/info.json; {EXPECTED_LAYOUTS}")
    info = read_info(path)
    try:
        reader = lerobot_reader(info)
    except SourceError as err:
        raise SourceError(f"{info_path}: {err}; {EXPECTED_LAYOUTS}") from None
    return reader(path, **kw)
