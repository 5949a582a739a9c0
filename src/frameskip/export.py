"""FrameSkip's scores and views written into a LeRobot dataset, as per-frame columns.

:func:`export_columns` turns a cache into columns over the dataset's global frame index:

- ``frameskip.importance`` (the final importance), ``frameskip.avi``, ``frameskip.vac``,
  ``frameskip.tpi`` (the normalised components, each in [0, 1]), float32;
- ``frameskip.keep_r<ratio>`` for every pruned ratio of the cache (``frameskip.keep_r0.2``):
  bool, true on the frames the view at that ratio retains.

:func:`write_export` adds them to a copy of the dataset through LeRobot's own feature tool
(``lerobot.datasets.dataset_tools.add_features``) and records the cache's identity (config
hash, generation, dataset fingerprint, ratios) in ``meta/frameskip_export.json``, so any
parquet-reading loader can filter or weight frames with FrameSkip's selection and no
FrameSkip code. The copy is built in a temporary folder beside ``out`` and renamed into place
when complete. :func:`read_columns` and :func:`retained_from_columns` read them back;
``examples/sampler_from_columns.py`` builds the remap and the 5:1 schedule from them alone.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

EXPORT_FILE = "meta/frameskip_export.json"
EXPORT_FORMAT = "frameskip-export/1"
PREFIX = "frameskip."
SCORE_COLUMNS = {"importance": "combined", "avi": "avi", "vac": "vac", "tpi": "tpi"}
"""Exported score column (after the prefix) -> the cache's score field."""
_TEMP_PREFIX = ".frameskip-export-"


def keep_column(ratio: float) -> str:
    """The keep flag's column name of a ratio: ``frameskip.keep_r0.2``."""
    return f"{PREFIX}keep_r{float(ratio):g}"


def export_columns(cache: Any, num_frames: int) -> dict[str, np.ndarray]:
    """Columns (N,) over global frame indices 0..num_frames-1 (see the module docstring).

    Raises ValueError when the cache's episodes do not lie within ``num_frames`` frames or
    do not cover every frame (a cache of a subset of episodes cannot be exported whole).
    """
    starts = np.asarray(cache.global_from, dtype=np.int64)
    lengths = np.asarray(cache.lengths, dtype=np.int64)
    if int(lengths.sum()) != int(num_frames) or (starts.size and starts.max() >= num_frames):
        raise ValueError(
            f"the cache {cache.path} covers {int(lengths.sum()):,} frames of "
            f"{cache.num_episodes} episodes, the dataset has {num_frames:,}: export needs a "
            "cache of every episode (score the dataset without --episodes)"
        )
    position = np.repeat(starts, lengths) + _within(lengths)
    scores = cache.all_scores()
    out: dict[str, np.ndarray] = {}
    for name, field in SCORE_COLUMNS.items():
        column = np.full(num_frames, np.nan, dtype=np.float32)
        column[position] = np.asarray(scores[field], dtype=np.float32)
        out[PREFIX + name] = column
    for ratio in cache.ratios:
        if ratio == 1.0:
            continue
        frames, _ = cache.retained_global(ratio)
        flag = np.zeros(num_frames, dtype=bool)
        flag[np.asarray(frames, dtype=np.int64)] = True
        out[keep_column(ratio)] = flag
    return out


def _within(lengths: np.ndarray) -> np.ndarray:
    """(sum(lengths),) the position of every frame within its episode."""
    offsets = np.zeros(lengths.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return np.arange(offsets[-1], dtype=np.int64) - np.repeat(offsets[:-1], lengths)


def _feature(values: np.ndarray) -> dict:
    return {"dtype": "bool" if values.dtype == bool else "float32", "shape": [1], "names": None}


def write_export(
    dataset_root: str | Path, cache: Any, out: str | Path, *, repo_id: str | None = None
) -> Path:
    """Write a copy of the LeRobot v3.0 dataset at ``dataset_root`` with the cache's columns
    at ``out`` (which must not exist); returns ``out``."""
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frameskip.trim import check_output

    dataset_root, out = Path(dataset_root), Path(out)
    check_output(dataset_root, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for stale in out.parent.glob(f"{_TEMP_PREFIX}{out.name}-*"):
        shutil.rmtree(stale, ignore_errors=True)
    repo = repo_id or f"frameskip/{out.name}"
    source = LeRobotDataset(repo, root=dataset_root)
    columns = export_columns(cache, int(source.meta.total_frames))
    clash = sorted(set(columns) & set(source.meta.features))
    if clash:
        raise ValueError(
            f"{dataset_root} already has {', '.join(clash)}; export from the dataset without "
            "FrameSkip's columns"
        )
    tmp = Path(tempfile.mkdtemp(prefix=f"{_TEMP_PREFIX}{out.name}-", dir=out.parent))
    try:
        target = tmp / "dataset"
        features = {k: (v.reshape(-1, 1), _feature(v)) for k, v in columns.items()}
        add_features(source, features, output_dir=target, repo_id=repo)
        record = {
            "format": EXPORT_FORMAT,
            "cache": str(Path(cache.path).resolve()),
            "config_hash": cache.config_hash,
            "preset": cache.config.preset,
            "generation": cache.generation,
            "fingerprint": cache.fingerprint,
            "ratios": [float(r) for r in cache.ratios if r < 1.0],
            "columns": sorted(columns),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        (target / EXPORT_FILE).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        os.replace(target, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def read_columns(root: str | Path) -> dict[str, np.ndarray]:
    """FrameSkip's exported columns of a dataset plus ``index`` and ``episode_index``, all
    (N,) in global index order, read from its parquet files with pyarrow alone."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    root = Path(root)
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/*/*.parquet files")
    parts = []
    for path in files:
        names = pq.read_schema(path).names
        wanted = ["index", "episode_index", *(n for n in names if n.startswith(PREFIX))]
        parts.append(pq.read_table(path, columns=wanted))
    import pyarrow as pa

    table = pa.concat_tables(parts)
    table = table.take(pc.sort_indices(table, [("index", "ascending")]))
    out = {}
    for name in table.column_names:
        column = table.column(name)
        if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
            column = pc.list_flatten(column)
        out[name] = column.to_numpy(zero_copy_only=False)
    return out


def retained_from_columns(columns: dict[str, np.ndarray], ratio: float) -> dict[int, np.ndarray]:
    """Episode index -> its retained global indices (sorted) at ``ratio``, from the columns."""
    keep = np.asarray(columns[keep_column(ratio)], dtype=bool)
    episodes = np.asarray(columns["episode_index"])
    index = np.asarray(columns["index"])
    return {int(e): index[keep & (episodes == e)] for e in np.unique(episodes)}
