"""Trajectory sources: read per-episode actions from datasets without touching images.

``open_source(path_or_obj)`` picks the reader:

* a LeRobot repo id (``lerobot/pusht``; ``root=``, ``revision=``) -> the dataset where
  LeRobot keeps it (``$HF_LEROBOT_HOME/<repo id>`` or ``root``), fetched through LeRobot
  when it is not on disk (:mod:`frameskip.sources.hub`); an existing path stays a path
* a directory with ``meta/info.json`` and ``codebase_version`` "v3.0" -> ``LeRobotV30Source``
* a directory with ``codebase_version`` "v2.1" or "v2.0" -> ``LeRobotV21Source``
* a ``.hdf5`` / ``.h5`` file (robomimic / LIBERO ``data/demo_N``) -> ``HDF5Source``
* a TFDS builder directory (``dataset_info.json``, ``features.json``, tfrecord shards) of
  an RLDS dataset, or a TFDS data_dir / name folder holding one -> ``RLDSSource`` (needs
  the ``rlds`` extra when opened)
* a URL (``gs://``...) is refused: datasets are read from local or mounted paths
* a list of ``(T, D)`` arrays -> ``MemorySource``
* an existing ``TrajectorySource`` is returned unchanged.
"""

from __future__ import annotations

import logging
import os
import re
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
from .hub import DatasetOrigin, ResolvedDataset, is_repo_id, lerobot_home, resolve_dataset
from .lerobot import LeRobotV21Source, LeRobotV30Source, lerobot_reader, open_lerobot, read_info
from .memory import MemorySource
from .rlds import RLDSSource, find_builder_dir, is_rlds_dir

__all__ = [
    "EXPECTED_LAYOUTS",
    "ActionTable",
    "DatasetNotFoundError",
    "DatasetOrigin",
    "EpisodeInfo",
    "HDF5Source",
    "LeRobotV21Source",
    "LeRobotV30Source",
    "MemorySource",
    "RLDSSource",
    "ResolvedDataset",
    "SourceError",
    "SourceKeyError",
    "Trajectory",
    "TrajectorySource",
    "check_local_path",
    "diff_fingerprint_details",
    "find_builder_dir",
    "fingerprint_from_details",
    "gripper_dims_from_names",
    "is_repo_id",
    "is_rlds_dir",
    "lerobot_home",
    "normalize_gripper_dims",
    "open_lerobot",
    "open_source",
    "read_info",
    "resolve_dataset",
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

logger = logging.getLogger(__name__)


def open_source(
    path_or_obj: Any,
    *,
    root: str | os.PathLike | None = None,
    revision: str | None = None,
    need: str = "data",
    **kw: Any,
) -> TrajectorySource:
    """Open a dataset path or LeRobot repo id (or wrap in-memory actions) as a
    ``TrajectorySource``.

    ``root`` / ``revision``: the folder and Hub revision of a repo id, as LeRobot takes
    them; ``need`` (``"meta"``, ``"data"``, ``"videos"``): what a repo id's dataset must
    hold on disk, fetched through LeRobot when missing (see :func:`resolve_dataset`, whose
    :class:`ResolvedDataset` may be passed instead). ``kw`` goes to the chosen constructor
    (``action_key``, ``gripper_dims``, ``state_keys``; for LeRobot also ``episodes``, a
    selection of episode ids; for lists ``tasks``, ``states``, ``fps``...). Raises
    ``DatasetNotFoundError`` (a ``FileNotFoundError`` and ``ValueError``) for a missing
    path or repo id and ``SourceError`` (a ``ValueError``) naming the path and the
    expected layouts for anything unrecognised.
    """
    if isinstance(path_or_obj, TrajectorySource):
        given = sorted({*kw, *(k for k, v in (("root", root), ("revision", revision)) if v)})
        if given:
            raise TypeError(
                f"open_source: options {given} cannot be applied to an already opened source"
            )
        return path_or_obj
    if isinstance(path_or_obj, (str, os.PathLike)):
        check_local_path(path_or_obj)
        path_or_obj = resolve_dataset(path_or_obj, root=root, revision=revision, need=need)
        if path_or_obj.note:
            logger.warning("%s", path_or_obj.note)
    if isinstance(path_or_obj, ResolvedDataset):
        source = _open_path(Path(path_or_obj.path), kw)
        source.origin = path_or_obj.origin
        return source
    if isinstance(path_or_obj, Sequence) and not isinstance(path_or_obj, (bytes, str)):
        if path_or_obj and all(isinstance(a, (np.ndarray, list, tuple)) for a in path_or_obj):
            return MemorySource(path_or_obj, **kw)
    raise SourceError(
        f"open_source: cannot open an object of type {type(path_or_obj).__name__}; pass a "
        f"dataset path, a list of (T, D) action arrays or a TrajectorySource; {EXPECTED_LAYOUTS}"
    )


def check_local_path(path: str | os.PathLike) -> None:
    """Refuse a URL (``gs://``, ``s3://``, ``https://``...) in one line: datasets are read
    from local (or mounted) paths."""
    text = os.fspath(path)
    scheme = re.match(r"^([A-Za-z][A-Za-z0-9+.-]*)://", str(text))
    if scheme:
        raise SourceError(
            f"{text}: {scheme.group(1)}:// paths are not read; FrameSkip reads datasets from "
            "local or mounted directories (copy it first, e.g. `gsutil -m cp -r URL DIR`, or "
            "mount the bucket with gcsfuse)"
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
        builder = find_builder_dir(path)  # a TFDS data_dir or name folder with one builder
        if builder is not None:
            return RLDSSource(builder, **kw)
        raise SourceError(f"{path} has no meta/info.json; {EXPECTED_LAYOUTS}")
    info = read_info(path)
    try:
        reader = lerobot_reader(info)
    except SourceError as err:
        raise SourceError(f"{info_path}: {err}; {EXPECTED_LAYOUTS}") from None
    return reader(path, **kw)
