"""LeRobot datasets (codebase v3.0 and v2.1/v2.0) read from a local root with pyarrow.

Only parquet columns are read (actions, ``episode_index``, optional state columns);
videos and images are never opened. The ``lerobot`` package is not needed.

Layouts:

* v3.0: ``meta/info.json``, ``meta/episodes/chunk-*/file-*.parquet`` (``episode_index``,
  ``length``, ``dataset_from_index``, ``tasks``, ``data/chunk_index``,
  ``data/file_index``) and ``data/chunk-<c>/file-<f>.parquet`` holding many episodes.
* v2.1 / v2.0: ``meta/info.json``, ``meta/episodes.jsonl`` (``episode_index``,
  ``tasks``, ``length``) and one ``data/chunk-<c>/episode_<e>.parquet`` per episode;
  ``global_from`` is the cumulative length in episode order, checked against the
  ``index`` column when the data has one.

Default gripper dims: action dims whose ``names`` entry in ``info.json`` contains
"gripper" (case-insensitive); None when the names are missing or mention no gripper.

``episodes=`` opens a selection of the episodes (LeRobot's ``episodes`` argument): the
source then reads, fingerprints and lists the files of those episodes alone
(``selection`` names them, None when they are every episode; ``total_episodes`` counts
the whole dataset).
"""

from __future__ import annotations

import abc
import json
import logging
import re
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

from .base import (
    CHUNK_FRAMES,
    ActionTable,
    DatasetNotFoundError,
    IndexedSource,
    SourceError,
    SourceKeyError,
    Trajectory,
    gripper_dims_from_names,
    normalize_gripper_dims,
    plan_chunks,
    select_episode_ids,
)

logger = logging.getLogger(__name__)

__all__ = ["LeRobotV21Source", "LeRobotV30Source", "lerobot_reader", "open_lerobot", "read_info"]

_CAMERA_DTYPES = ("video", "image")
_V3_DATA_DEFAULT = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
_V2_DATA_DEFAULT = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
_V3_VIDEO_DEFAULT = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
_V2_VIDEO_DEFAULT = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def _pa():
    names = ("pyarrow", "pyarrow.compute", "pyarrow.dataset", "pyarrow.parquet")
    return tuple(require(name, None, "reading LeRobot datasets") for name in names)


# --------------------------------------------------------------------------- info.json


def read_info(root: str | Path) -> dict:
    """Parse ``<root>/meta/info.json``; clear errors for a missing root or file."""
    root = Path(root)
    if not root.exists():
        raise DatasetNotFoundError(f"LeRobot dataset root {root} does not exist")
    if not root.is_dir():
        raise SourceError(f"LeRobot dataset root {root} is not a directory")
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise DatasetNotFoundError(
            f"{root}: missing {path}; a LeRobot dataset root holds meta/info.json, "
            "meta/episodes... and data/"
        )
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SourceError(f"cannot parse {path}: {exc}") from exc
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise SourceError(f"{path}: expected a JSON object with a 'features' mapping")
    _check_info(info, path)
    return info


_INFO_FIELDS = {
    "codebase_version": (str,),
    "fps": (int, float),
    "total_episodes": (int,),
    "total_frames": (int,),
    "chunks_size": (int,),
    "data_path": (str,),
    "video_path": (str,),
}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_info(info: dict, path: Path) -> None:
    """Types of every ``info.json`` field the reader uses; SourceError naming the field."""
    for key, kinds in _INFO_FIELDS.items():
        value = info.get(key)
        if value is None:
            continue
        ok = isinstance(value, kinds) and not isinstance(value, bool)
        if not ok:
            expected = " or ".join(k.__name__ for k in kinds)
            raise SourceError(f"{path}: field {key!r} must be {expected}, got {value!r}")
    for name, feature in info["features"].items():
        where = f"{path}: feature {name!r}"
        if not isinstance(feature, dict):
            raise SourceError(
                f"{where} must be an object, got {type(feature).__name__} {feature!r}"
            )
        if not isinstance(feature.get("dtype"), str):
            raise SourceError(f"{where}: 'dtype' must be a string, got {feature.get('dtype')!r}")
        shape = feature.get("shape")
        if shape is not None and not (
            isinstance(shape, list) and all(_is_int(d) and d >= 0 for d in shape)
        ):
            raise SourceError(
                f"{where}: 'shape' must be a list of non-negative integers, got {shape!r}"
            )
        names = feature.get("names")
        if names is not None and not isinstance(names, (list, dict)):
            raise SourceError(f"{where}: 'names' must be a list or an object, got {names!r}")


def _flatten_names(names: Any) -> tuple[str, ...] | None:
    """``names`` may be a list, or a dict such as ``{"motors": [...]}`` (values joined)."""
    if names is None:
        return None
    if isinstance(names, dict):
        flat: list[str] = []
        for v in names.values():
            if isinstance(v, (list, tuple)):
                flat.extend(str(x) for x in v)
            else:
                flat.append(str(v))
        return tuple(flat) or None
    if isinstance(names, (list, tuple)):
        if any(isinstance(x, (list, tuple, dict)) for x in names):
            return None
        return tuple(str(x) for x in names) or None
    return None


def _feature_width(feature: dict, key: str, where: str) -> int:
    shape = feature.get("shape")
    if shape is None:
        raise SourceError(f"{where}: feature {key!r} declares no shape")
    shape = tuple(int(s) for s in shape)
    if len(shape) == 0:
        return 1
    if len(shape) != 1:
        raise SourceError(
            f"{where}: feature {key!r} has shape {list(shape)}; only 1-D (or scalar) "
            "action/state features are supported"
        )
    return shape[0]


# --------------------------------------------------------------------------- arrow helpers


def _to_matrix(
    col, name: str, width: int | None, where: str, out: np.ndarray | None = None
) -> np.ndarray:
    """Convert a (chunked) list / fixed-size-list / numeric column to ``(n, w)`` float64.

    No Python loop over rows: each chunk's child values are viewed through numpy. ``out``,
    a float64 buffer of at least ``n`` rows (of the column's width), receives the values
    (its first ``n`` rows are returned) instead of a fresh array.
    """
    pa, _, _, _ = _pa()
    t = col.type
    # list views exist from pyarrow 16 on; look the predicates up by name
    is_list = any(
        getattr(pa.types, f"is_{kind}", lambda _t: False)(t)
        for kind in ("list", "large_list", "list_view", "large_list_view")
    )
    is_fixed = pa.types.is_fixed_size_list(t)
    is_scalar = pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)
    if not (is_list or is_fixed or is_scalar):
        raise SourceError(f"{where}: column {name!r} has unsupported type {t}")
    if col.null_count:
        raise SourceError(f"{where}: column {name!r} has {col.null_count} null rows")
    n = len(col)
    matrix: np.ndarray | None = None
    pos = 0
    for chunk in col.chunks:
        m = len(chunk)
        if m == 0:
            continue
        if is_scalar:
            vals = chunk.to_numpy(zero_copy_only=False).reshape(m, 1)
        else:
            vals = _list_chunk_values(chunk, is_list, name, where, pos)
        if matrix is None:
            w = vals.shape[1]
            if out is not None and out.shape[0] >= n and out.shape[1] == w:
                matrix = out[:n]
            else:
                matrix = np.empty((n, w), dtype=np.float64)
        elif vals.shape[1] != matrix.shape[1]:
            raise SourceError(
                f"{where}: column {name!r} changes width from {matrix.shape[1]} to {vals.shape[1]}"
            )
        matrix[pos : pos + m] = vals
        pos += m
    if matrix is None:
        matrix = np.empty((0, width or 0), dtype=np.float64)
    if width is not None and n and matrix.shape[1] != width:
        raise SourceError(
            f"{where}: column {name!r} has {matrix.shape[1]} values per row but "
            f"meta/info.json declares shape [{width}]"
        )
    return matrix


def _list_chunk_values(chunk, is_list: bool, name: str, where: str, pos: int) -> np.ndarray:
    """The ``(m, w)`` values of one chunk of a (fixed-size) list column; rows start at ``pos``."""
    pa, pc, _, _ = _pa()
    if is_list:
        lens = pc.list_value_length(chunk).to_numpy(zero_copy_only=False)
        bad = np.flatnonzero(lens != lens[0])
        if bad.size:
            raise SourceError(
                f"{where}: column {name!r} is ragged: row {pos + int(bad[0])} has "
                f"{int(lens[bad[0]])} values, row {pos} has {int(lens[0])}"
            )
    child = chunk.flatten()
    t = child.type
    if not (pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)):
        raise SourceError(f"{where}: column {name!r} has unsupported element type {t}")
    return child.to_numpy(zero_copy_only=False).reshape(len(chunk), -1)


def _to_int(col, name: str, where: str) -> np.ndarray:
    pa, _, _, _ = _pa()
    if not pa.types.is_integer(col.type):
        raise SourceError(f"{where}: column {name!r} should be integer, got {col.type}")
    if col.null_count:
        raise SourceError(f"{where}: column {name!r} has {col.null_count} null rows")
    return np.asarray(col.to_numpy(), dtype=np.int64)


def _diagnose_corrupt(files: Sequence[Path], columns: Sequence[str], exc: Exception) -> SourceError:
    """Find which parquet file fails to read and build an error naming it."""
    _, _, _, pq = _pa()
    for f in files:
        try:
            pq.ParquetFile(f).read(columns=list(columns))
        except Exception as inner:  # noqa: BLE001 - any failure identifies the culprit
            return SourceError(f"cannot read parquet file {f}: {inner}")
    return SourceError(f"cannot read {len(files)} parquet file(s) starting with {files[0]}: {exc}")


def _read_parquet(files: Sequence[Path], columns: Sequence[str], dataset: str):
    """Read ``columns`` from all ``files`` at once (multi-threaded) as one arrow Table."""
    pa, _, pads, _ = _pa()
    for f in files:
        if not f.is_file():
            raise DatasetNotFoundError(
                f"{dataset}: data file {f} is missing (referenced by the episode metadata)"
            )
    try:
        dset = pads.dataset([str(f) for f in files], format="parquet")
    except (pa.ArrowException, OSError) as exc:
        raise _diagnose_corrupt(files, [], exc) from exc
    names = dset.schema.names
    absent = [c for c in columns if c not in names]
    if absent:
        raise SourceKeyError(
            f"{dataset}: column {absent[0]!r} not found in {files[0]}; available columns: "
            f"{', '.join(names)}"
        )
    try:
        return dset.to_table(columns=list(columns), use_threads=True)
    except (pa.ArrowException, OSError) as exc:
        raise _diagnose_corrupt(files, columns, exc) from exc


def _parquet_schema_names(path: Path) -> list[str]:
    _, _, _, pq = _pa()
    try:
        return pq.read_schema(path).names
    except Exception as exc:  # noqa: BLE001
        raise SourceError(f"cannot read parquet file {path}: {exc}") from exc


# --------------------------------------------------------------------------- sources


@dataclass(frozen=True)
class _EpisodeMeta:
    """Per-episode metadata sorted by id: ``ids``, ``lengths``, ``global_from`` (E,) int64,
    ``tasks`` (E,) and, for v3.0, ``file_key`` (E, 2) (chunk, file) of each episode's data."""

    ids: np.ndarray
    lengths: np.ndarray
    global_from: np.ndarray
    tasks: list[str | None]
    file_key: np.ndarray | None = None


class _LeRobotSource(IndexedSource):
    """Shared logic of the v3.0 and v2.1 readers."""

    format = "lerobot"
    root: Path
    _versions: tuple[str, ...] = ()

    def __init__(
        self,
        root: str | Path,
        *,
        action_key: str = "action",
        gripper_dims: int | Sequence[int] | None = None,
        state_keys: Sequence[str] = (),
        episodes: Sequence[int] | None = None,
    ) -> None:
        self.root = Path(root)
        self.info = read_info(self.root)
        self.codebase_version = str(self.info.get("codebase_version", ""))
        if self._versions and self.codebase_version not in self._versions:
            raise SourceError(
                f"{self.root}: meta/info.json has codebase_version "
                f"{self.codebase_version!r}; {type(self).__name__} reads "
                f"{' / '.join(self._versions)}"
            )
        features: dict = self.info["features"]
        self.features = features
        self.action_key = action_key
        if action_key not in features:
            raise SourceKeyError(
                f"{self.root}: action key {action_key!r} is not a feature in meta/info.json; "
                f"available features: {', '.join(features)}"
            )
        if features[action_key].get("dtype") in (*_CAMERA_DTYPES, "string"):
            raise SourceError(
                f"{self.root}: feature {action_key!r} has dtype "
                f"{features[action_key].get('dtype')!r}; actions must be numeric"
            )
        self.action_dim = _feature_width(features[action_key], action_key, str(self.root))
        self.state_keys = tuple(state_keys)
        self._check_state_keys(self.state_keys)
        fps = self.info.get("fps")
        self.fps = float(fps) if fps is not None else None
        self.camera_keys = tuple(
            k for k, ft in features.items() if ft.get("dtype") in _CAMERA_DTYPES
        )
        names = _flatten_names(features[action_key].get("names"))
        if names is not None and len(names) != self.action_dim:
            logger.warning(
                "%s: %d action names for action dimension %d; ignoring the names",
                self.root,
                len(names),
                self.action_dim,
            )
            names = None
        self.action_names = names
        if gripper_dims is None:
            self.gripper_dims = gripper_dims_from_names(names)
        else:
            self.gripper_dims = normalize_gripper_dims(
                gripper_dims, self.action_dim, str(self.root)
            )

        meta = self._load_episode_meta()
        # Every episode's data file, selected or not: which files hold other episodes too.
        self._all_file_key = meta.file_key
        self.total_episodes = int(meta.ids.size)
        if meta.ids.size == 0:
            raise SourceError(f"{self.root}: the dataset has zero episodes")
        if np.any(meta.ids[1:] == meta.ids[:-1]):
            dup = int(meta.ids[1:][meta.ids[1:] == meta.ids[:-1]][0])
            raise SourceError(f"{self.root}: episode {dup} appears twice in the episode metadata")
        if episodes is not None:
            chosen = select_episode_ids(meta.ids, episodes, str(self.root))
            if chosen.size < meta.ids.size:  # every episode: the whole dataset, no selection
                meta = _select_meta(meta, chosen)
                self.selection = tuple(int(e) for e in meta.ids)
        self._set_episodes(meta.ids, meta.lengths, meta.global_from, meta.tasks)
        self._file_key = meta.file_key
        logger.debug(
            "%s: %s, %d episodes, %d frames, action %r D=%d",
            self.root,
            self.format,
            len(self._infos),
            int(self._lengths.sum()),
            action_key,
            self.action_dim,
        )

    # ---- hooks for subclasses

    @abc.abstractmethod
    def _load_episode_meta(self) -> _EpisodeMeta:
        """The episode metadata, sorted by episode id."""

    @abc.abstractmethod
    def _file_groups(self, sel: np.ndarray) -> list[tuple[list[Path], np.ndarray, bool]]:
        """Split ``sel`` into ``(files, episode ids, files_hold_other_episodes)`` groups."""

    @abc.abstractmethod
    def _episode_file(self, ep: int) -> Path | None:
        """The data file holding episode ``ep`` (None when unknown)."""

    @abc.abstractmethod
    def video_files(self) -> list[Path]:
        """Every video file the (selected) episodes' video cameras are stored in."""

    def data_files(self) -> list[Path]:
        """Every parquet data file the (selected) episodes are read from (they may be
        missing: a dataset whose ``meta/`` alone was downloaded)."""
        return list(dict.fromkeys(f for group in self._file_groups(self._ids) for f in group[0]))

    @property
    def video_keys(self) -> tuple[str, ...]:
        """The cameras stored as video (``dtype`` "video")."""
        return tuple(k for k in self.camera_keys if self.features[k].get("dtype") == "video")

    _check_index_column = False

    # ---- shared

    def _check_state_keys(self, keys: Sequence[str]) -> None:
        for k in keys:
            if k not in self.features:
                raise SourceKeyError(
                    f"{self.root}: state key {k!r} is not a feature in meta/info.json; "
                    f"available features: {', '.join(self.features)}"
                )
            if self.features[k].get("dtype") in (*_CAMERA_DTYPES, "string"):
                raise SourceError(f"{self.root}: state key {k!r} is not a numeric feature")

    def _where(self, files: Sequence[Path]) -> str:
        if len(files) == 1:
            return str(files[0])
        return f"{self.root}/data ({len(files)} files)"

    def _read_group(
        self,
        files: list[Path],
        sel: np.ndarray,
        needs_filter: bool,
        keys: Sequence[str],
        action_out: np.ndarray | None = None,
    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Read ``keys`` for episodes ``sel`` from ``files``; rows sorted by episode.

        Returns the column matrices and ``(E + 1,)`` row offsets, after checking that
        every episode's row count matches its metadata length. ``action_out``: a buffer
        for the action column (see :func:`_to_matrix`).
        """
        pa, pc, _, _ = _pa()
        where = self._where(files)
        columns = ["episode_index", *keys]
        if self._check_index_column and "index" in _parquet_schema_names(files[0]):
            columns.append("index")
        table = _read_parquet(files, list(dict.fromkeys(columns)), str(self.root))
        if needs_filter:
            table = table.filter(pc.is_in(table["episode_index"], value_set=pa.array(sel)))
        ep = _to_int(table["episode_index"], "episode_index", where)
        cols: dict[str, np.ndarray] = {}
        for k in keys:
            width = _feature_width(self.features[k], k, str(self.root))
            out = action_out if k == self.action_key else None
            cols[k] = _to_matrix(table[k], k, width, where, out=out)
        index = _to_int(table["index"], "index", where) if "index" in table.column_names else None
        if ep.size > 1 and np.any(ep[1:] < ep[:-1]):
            order = np.argsort(ep, kind="stable")
            ep = ep[order]
            cols = {k: v[order] for k, v in cols.items()}
            if index is not None:
                index = index[order]
        offsets = self._check_lengths(ep, sel, where)
        if index is not None:
            self._check_global_from(index, offsets, sel)
        return cols, offsets

    def _check_lengths(self, ep: np.ndarray, sel: np.ndarray, where: str) -> np.ndarray:
        """Row offsets per selected episode from a sorted ``ep`` column, checked."""
        if ep.size:
            starts = np.concatenate([[0], np.flatnonzero(ep[1:] != ep[:-1]) + 1])
            found = ep[starts]
            found_counts = np.diff(np.concatenate([starts, [ep.size]]))
        else:
            found = np.empty(0, dtype=np.int64)
            found_counts = np.empty(0, dtype=np.int64)
        extra = found[~np.isin(found, sel)]
        if extra.size:
            raise SourceError(
                f"{where}: data rows for episode {int(extra[0])} which the episode "
                "metadata does not list"
            )
        counts = np.zeros(sel.size, dtype=np.int64)
        counts[np.searchsorted(sel, found)] = found_counts
        expected = self._lengths[[self._pos[int(e)] for e in sel]]
        bad = np.flatnonzero(counts != expected)
        if bad.size:
            e = int(sel[bad[0]])
            raise SourceError(
                f"episode {e}: metadata length {int(expected[bad[0]])} disagrees with "
                f"{int(counts[bad[0]])} data rows in {self._episode_file(e) or where}"
            )
        offsets = np.zeros(sel.size + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets

    def _check_global_from(self, index: np.ndarray, offsets: np.ndarray, sel: np.ndarray) -> None:
        nonempty = np.flatnonzero(np.diff(offsets) > 0)
        if nonempty.size == 0:
            return
        first = index[offsets[nonempty]]
        expected = self._from[[self._pos[int(sel[k])] for k in nonempty]]
        bad = np.flatnonzero(first != expected)
        if bad.size:
            e = int(sel[nonempty[bad[0]]])
            raise SourceError(
                f"episode {e}: the episode metadata implies global index "
                f"{int(expected[bad[0]])} for frame 0 but {self._episode_file(e)} starts at "
                f"index {int(first[bad[0]])}"
            )

    def read_actions(
        self, episodes: Sequence[int] | None = None, *, out: np.ndarray | None = None
    ) -> ActionTable:
        """As the base; ``out``, a float64 buffer of at least N rows, may hold the actions
        (the table's ``actions`` is then a view of it)."""
        t0 = time.perf_counter()
        sel, pos = self._select(episodes)
        groups = self._file_groups(sel)
        files = [f for g in groups for f in g[0]]
        needs_filter = any(g[2] for g in groups)
        cols, offsets = self._read_group(
            files, sel, needs_filter, [self.action_key], action_out=out
        )
        table = self._action_table(cols[self.action_key], sel, pos)  # lengths were checked
        logger.debug(
            "%s: read %d actions of %d episodes from %d files in %.3fs",
            self.root,
            table.num_frames,
            table.num_episodes,
            len(files),
            time.perf_counter() - t0,
        )
        return table

    def iter_trajectories(
        self, episodes: Sequence[int] | None = None, state_keys: Sequence[str] = ()
    ) -> Iterator[Trajectory]:
        keys = tuple(state_keys) or self.state_keys
        self._check_state_keys(keys)
        sel, _ = self._select(episodes)
        groups = self._file_groups(sel)
        # Episodes are yielded in ascending id order; read everything at once in the
        # (unusual) case where file groups interleave episode ids.
        if any(a[1][-1] > b[1][0] for a, b in zip(groups, groups[1:], strict=False)):
            files = list(dict.fromkeys(f for g in groups for f in g[0]))
            groups = [(files, sel, any(g[2] for g in groups))]
        read_keys = list(dict.fromkeys([self.action_key, *keys]))
        for files, ids, needs_filter in groups:
            cols, offsets = self._read_group(files, ids, needs_filter, read_keys)
            for k, e in enumerate(ids):
                a, b = int(offsets[k]), int(offsets[k + 1])
                yield Trajectory(
                    info=self._infos[self._pos[int(e)]],
                    actions=cols[self.action_key][a:b],
                    states={s: cols[s][a:b] for s in keys},
                )


class LeRobotV30Source(_LeRobotSource):
    """LeRobot codebase v3.0: episodes concatenated in ``data/chunk-*/file-*.parquet``."""

    format = "lerobot-v3.0"
    _versions = ("v3.0",)

    def _episode_meta_files(self) -> list[Path]:
        """``meta/episodes/chunk-*/file-*.parquet`` in chunk, file order."""
        meta_dir = self.root / "meta" / "episodes"
        pattern = re.compile(r"chunk-(\d+)/file-(\d+)\.parquet$")
        found = []
        for p in meta_dir.glob("chunk-*/file-*.parquet"):
            m = pattern.search(p.as_posix())
            if m:
                found.append((int(m.group(1)), int(m.group(2)), p))
        if not found:
            if int(self.info.get("total_episodes", 0) or 0) == 0:
                raise SourceError(f"{self.root}: the dataset has zero episodes")
            raise DatasetNotFoundError(
                f"{self.root}: no episode metadata under {meta_dir} "
                "(expected meta/episodes/chunk-<c>/file-<f>.parquet)"
            )
        return [p for _, _, p in sorted(found)]

    def _load_episode_meta(self) -> _EpisodeMeta:
        pa, _, _, pq = _pa()
        meta_dir = self.root / "meta" / "episodes"
        wanted = [
            "episode_index",
            "length",
            "dataset_from_index",
            "dataset_to_index",
            "tasks",
            "data/chunk_index",
            "data/file_index",
        ]
        tables = []
        for p in self._episode_meta_files():
            names = _parquet_schema_names(p)
            for req in ("episode_index", "length"):
                if req not in names:
                    raise SourceError(
                        f"{p}: episode metadata lacks column {req!r}; columns: {', '.join(names)}"
                    )
            try:
                tables.append(pq.read_table(p, columns=[c for c in wanted if c in names]))
            except Exception as exc:  # noqa: BLE001
                raise SourceError(f"cannot read parquet file {p}: {exc}") from exc
        meta = pa.concat_tables(tables, promote_options="default")
        where = str(meta_dir)
        ids = _to_int(meta["episode_index"], "episode_index", where)
        lengths = _to_int(meta["length"], "length", where)
        order = np.argsort(ids, kind="stable")
        ids, lengths = ids[order], lengths[order]
        if np.any(lengths < 0):
            e = int(ids[np.flatnonzero(lengths < 0)[0]])
            raise SourceError(f"episode {e}: negative length in {where}")
        gfrom = _global_from(meta, ids, lengths, order, where)
        tasks: list[str | None] = [None] * ids.size
        if "tasks" in meta.column_names:
            raw = meta["tasks"].to_pylist()
            tasks = [_first_task(raw[i]) for i in order]
        if "data/chunk_index" in meta.column_names and "data/file_index" in meta.column_names:
            chunk = _to_int(meta["data/chunk_index"], "data/chunk_index", where)[order]
            fidx = _to_int(meta["data/file_index"], "data/file_index", where)[order]
            file_key = np.stack([chunk, fidx], axis=1)
        else:
            file_key = None
        return _EpisodeMeta(ids, lengths, gfrom, tasks, file_key)

    def _data_path(self, chunk: int, file: int) -> Path:
        template = self.info.get("data_path") or _V3_DATA_DEFAULT
        return self.root / template.format(chunk_index=chunk, file_index=file)

    def _all_data_files(self) -> list[Path]:
        files = sorted((self.root / "data").glob("**/*.parquet"))
        if not files:
            raise DatasetNotFoundError(f"{self.root}: no parquet files under {self.root / 'data'}")
        return files

    read_batch_rows = 1 << 16
    """Rows per record batch that :meth:`iter_action_chunks` reads from a data file."""

    def iter_action_chunks(
        self,
        max_frames: int = CHUNK_FRAMES,
        reuse_buffers: bool = False,
        *,
        batch_rows: int | None = None,
    ) -> Iterator[ActionTable]:
        """As the base (chunks planned from the episode metadata alone), reading each data
        file record batch by record batch (``batch_rows`` rows of the episode index and
        action columns, default :attr:`read_batch_rows`) straight into the chunk's buffer:
        an episode may span batches, row groups, files and the end of a chunk's reading,
        and memory follows the chunk, not the data file.

        Every batch is checked against the metadata (the expected episodes, each whole,
        in ascending order). A data file whose rows are not so (episodes out of order, rows
        of other episodes) is read whole instead, which sorts and filters its rows or names
        what is wrong, as :meth:`read_actions` does.
        """
        groups = self._stream_groups()
        if groups is None:  # no file per episode, or files whose episodes interleave
            yield from super().iter_action_chunks(max_frames, reuse_buffers)
            return
        rows_per_batch = int(batch_rows or self.read_batch_rows)
        if rows_per_batch < 1:
            raise ValueError(f"batch_rows must be a positive number of rows, got {batch_rows}")
        width = _feature_width(self.features[self.action_key], self.action_key, str(self.root))
        asm = _ChunkAssembler(self, plan_chunks(self._lengths, max_frames), width, reuse_buffers)
        yield from asm.advance(0)
        row = 0  # rows of the files before this one
        for path, a, b, needs_filter in groups:
            try:
                for column in self._ordered_batches(path, a, b, needs_filter, rows_per_batch):
                    yield from asm.place_arrow(column, self.action_key, str(path))
            except _OutOfOrder:
                table = self.read_actions(self._ids[a:b].tolist())
                skip = asm.rewind(row)  # rows already handed out are those of the whole read
                yield from asm.place(table.actions[skip:])
            row += int(self._lengths[a:b].sum())
        if asm.pending:
            raise SourceError(f"{self.root}: the data files hold fewer rows than the metadata")

    def _stream_groups(self) -> list[tuple[Path, int, int, bool]] | None:
        """``(data file, first, end position, file holds other episodes)`` per file in
        episode order, or None when episodes are not grouped by file that way."""
        if self._file_key is None or self._ids.size == 0:
            return None
        out, a = [], 0
        for files, ids, needs_filter in self._file_groups(self._ids):
            b = a + ids.size
            if not np.array_equal(ids, self._ids[a:b]):
                return None
            out.append((files[0], a, b, needs_filter))
            a = b
        return out

    def _ordered_batches(
        self, path: Path, a: int, b: int, needs_filter: bool, batch_rows: int
    ) -> Iterator[Any]:
        """The action column of ``path``'s record batches holding episodes ``a .. b-1``
        (positions), checked batch by batch against their metadata; raises
        :class:`_OutOfOrder` at the first row that is not the next expected one."""
        pa, pc, _, pq = _pa()
        if not path.is_file():
            raise DatasetNotFoundError(
                f"{self.root}: data file {path} is missing (referenced by the episode metadata)"
            )
        try:
            reader = pq.ParquetFile(path)
        except Exception as exc:  # noqa: BLE001 - any failure names the file
            raise SourceError(f"cannot read parquet file {path}: {exc}") from exc
        names = reader.schema_arrow.names
        columns = list(dict.fromkeys(["episode_index", self.action_key]))
        absent = [c for c in columns if c not in names]
        if absent:
            raise SourceKeyError(
                f"{self.root}: column {absent[0]!r} not found in {path}; available columns: "
                f"{', '.join(names)}"
            )
        ids, lengths = self._ids[a:b], self._lengths[a:b]
        nonempty = lengths > 0
        expected_ids = ids[nonempty]
        starts = np.zeros(expected_ids.size + 1, dtype=np.int64)
        np.cumsum(lengths[nonempty], out=starts[1:])
        value_set = pa.array(ids) if needs_filter else None
        done = 0
        for batch in _record_batches(reader, columns, batch_rows, path):
            if value_set is not None:
                batch = batch.filter(pc.is_in(batch.column("episode_index"), value_set=value_set))
            if batch.num_rows == 0:
                continue
            column = pa.chunked_array([batch.column("episode_index")])
            ep = _to_int(column, "episode_index", str(path))
            if not _rows_follow(ep, done, starts, expected_ids):
                raise _OutOfOrder
            done += ep.size
            yield batch.column(self.action_key)
        if done != int(starts[-1]):
            raise _OutOfOrder

    def _file_groups(self, sel: np.ndarray) -> list[tuple[list[Path], np.ndarray, bool]]:
        if self._file_key is None:
            return [(self._all_data_files(), sel, sel.size != self.total_episodes)]
        pos = np.asarray([self._pos[int(e)] for e in sel], dtype=np.int64)
        keys = self._file_key[pos]
        uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        groups = []
        for g, (c, f) in enumerate(uniq):
            ids = sel[inverse == g]
            n_in_file = int(np.all(self._all_file_key == (c, f), axis=1).sum())
            groups.append(([self._data_path(int(c), int(f))], ids, n_in_file != ids.size))
        groups.sort(key=lambda g: int(g[1][0]))
        return groups

    def _episode_file(self, ep: int) -> Path | None:
        if self._file_key is None:
            return None
        c, f = self._file_key[self._pos[ep]]
        return self._data_path(int(c), int(f))

    def video_files(self) -> list[Path]:
        """From each camera's ``videos/<key>/chunk_index`` / ``file_index`` columns of the
        episode metadata and ``video_path`` of info.json."""
        _, _, _, pq = _pa()
        if not self.video_keys:
            return []
        template = self.info.get("video_path") or _V3_VIDEO_DEFAULT
        found: dict[Path, None] = {}
        for p in self._episode_meta_files():
            names = _parquet_schema_names(p)
            for key in self.video_keys:
                cols = [f"videos/{key}/chunk_index", f"videos/{key}/file_index"]
                absent = [c for c in cols if c not in names]
                if absent:
                    raise SourceError(
                        f"{p}: episode metadata lacks column {absent[0]!r} for video {key!r}"
                    )
                try:
                    table = pq.read_table(p, columns=["episode_index", *cols])
                except Exception as exc:  # noqa: BLE001
                    raise SourceError(f"cannot read parquet file {p}: {exc}") from exc
                ep = _to_int(table["episode_index"], "episode_index", str(p))
                chunk = _to_int(table[cols[0]], cols[0], str(p))
                file = _to_int(table[cols[1]], cols[1], str(p))
                keep = np.isin(ep, self._ids)
                for c, f in sorted(set(zip(chunk[keep].tolist(), file[keep].tolist()))):
                    rel = template.format(video_key=key, chunk_index=c, file_index=f)
                    found[self.root / rel] = None
        return list(found)


class LeRobotV21Source(_LeRobotSource):
    """LeRobot codebase v2.1 (and v2.0): one parquet file per episode."""

    format = "lerobot-v2.1"
    _versions = ("v2.1", "v2.0")
    _check_index_column = True

    @property
    def _chunks_size(self) -> int:
        return int(self.info.get("chunks_size") or 1000)

    def _load_episode_meta(self) -> _EpisodeMeta:
        path = self.root / "meta" / "episodes.jsonl"
        if not path.is_file():
            raise DatasetNotFoundError(f"{self.root}: missing episode metadata {path}")
        rows = []
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SourceError(f"cannot read {path}: {exc}") from exc
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                rows.append(
                    (int(row["episode_index"]), int(row["length"]), _first_task(row.get("tasks")))
                )
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise SourceError(
                    f"{path}, line {lineno}: expected a JSON object with integer "
                    f"'episode_index' and 'length' ({exc})"
                ) from exc
        rows.sort(key=lambda r: r[0])
        ids = np.asarray([r[0] for r in rows], dtype=np.int64)
        lengths = np.asarray([r[1] for r in rows], dtype=np.int64)
        if np.any(lengths < 0):
            e = int(ids[np.flatnonzero(lengths < 0)[0]])
            raise SourceError(f"episode {e}: negative length in {path}")
        gfrom = np.zeros(ids.size, dtype=np.int64)
        if ids.size:
            np.cumsum(lengths[:-1], out=gfrom[1:])
        return _EpisodeMeta(ids, lengths, gfrom, [r[2] for r in rows])

    def _episode_file(self, ep: int) -> Path:
        template = self.info.get("data_path") or _V2_DATA_DEFAULT
        return self.root / template.format(episode_chunk=ep // self._chunks_size, episode_index=ep)

    def video_files(self) -> list[Path]:
        """One per episode and video camera, from ``video_path`` of info.json."""
        template = self.info.get("video_path") or _V2_VIDEO_DEFAULT
        return [
            self.root
            / template.format(
                video_key=key, episode_chunk=int(e) // self._chunks_size, episode_index=int(e)
            )
            for key in self.video_keys
            for e in self._ids
        ]

    def _file_groups(self, sel: np.ndarray) -> list[tuple[list[Path], np.ndarray, bool]]:
        return [([self._episode_file(int(e))], sel[i : i + 1], False) for i, e in enumerate(sel)]


def _select_meta(meta: _EpisodeMeta, ids: np.ndarray) -> _EpisodeMeta:
    """The rows of ``meta`` for episode ids ``ids`` (sorted, all present)."""
    rows = np.searchsorted(meta.ids, ids)
    return _EpisodeMeta(
        meta.ids[rows],
        meta.lengths[rows],
        meta.global_from[rows],
        [meta.tasks[i] for i in rows.tolist()],
        None if meta.file_key is None else meta.file_key[rows],
    )


# --------------------------------------------------------------------------- chunks from batches


class _OutOfOrder(Exception):
    """A data file's rows are not the expected episodes, each whole, in ascending order."""


def _rows_follow(ep: np.ndarray, done: int, starts: np.ndarray, ids: np.ndarray) -> bool:
    """Whether episode ids ``ep`` (k,) are rows ``done .. done+k-1`` of the expected rows:
    the episodes ``ids`` (non-empty ones) one after the other, episode j from row
    ``starts[j]`` (``starts`` (n + 1,) ends with the row count)."""
    k = ep.size
    if done + k > int(starts[-1]):
        return False
    first = int(np.searchsorted(starts, done, side="right"))  # episode of row `done`, plus 1
    last = int(np.searchsorted(starts, done + k, side="left"))
    cuts = np.flatnonzero(ep[1:] != ep[:-1]) + 1
    return (
        int(ep[0]) == int(ids[first - 1])
        and np.array_equal(cuts, starts[first:last] - done)
        and np.array_equal(ep[cuts], ids[first:last])
    )


def _record_batches(reader, columns: list[str], batch_rows: int, path: Path) -> Iterator[Any]:
    """``reader``'s record batches of ``columns``, at most ``batch_rows`` rows each, read
    over runs of consecutive row groups of about ``batch_rows`` rows (one reader per run:
    pyarrow keeps what one reader has read until it is closed)."""
    pa, _, _, _ = _pa()
    meta = reader.metadata
    runs: list[list[int]] = [[]]
    held = 0
    for g in range(meta.num_row_groups):
        if held >= batch_rows:
            runs.append([])
            held = 0
        runs[-1].append(g)
        held += meta.row_group(g).num_rows
    for run in runs:
        if not run:
            continue
        batches = reader.iter_batches(
            batch_size=batch_rows, row_groups=run, columns=columns, use_threads=True
        )
        while True:
            try:
                batch = next(batches, None)
            except (pa.ArrowException, OSError) as exc:
                raise SourceError(f"cannot read parquet file {path}: {exc}") from exc
            if batch is None:
                break
            yield batch


class _ChunkAssembler:
    """Chunks of planned episode ranges (``bounds``, positions into the source's episode
    table) assembled from rows that arrive in order: rows are written into the current
    chunk's buffer, and a chunk is handed out as soon as all its frames are in. With
    ``reuse`` two buffers of the largest chunk's size alternate."""

    def __init__(self, source, bounds: list[tuple[int, int]], width: int, reuse: bool):
        self.source, self.bounds, self.width, self.reuse = source, bounds, width, reuse
        offsets = np.zeros(source._lengths.size + 1, dtype=np.int64)
        np.cumsum(source._lengths, out=offsets[1:])
        self.sizes = [int(offsets[b] - offsets[a]) for a, b in bounds]
        self.k = 0  # the chunk being filled
        self.start = 0  # stream row of its first frame
        self.filled = 0
        self._spare: list[np.ndarray | None] = [None, None]
        self._buffer = self._buffer_for(0) if bounds else np.empty((0, width))

    @property
    def pending(self) -> bool:
        """Whether some planned chunk is not handed out yet."""
        return self.k < len(self.bounds)

    def _buffer_for(self, k: int) -> np.ndarray:
        if not self.reuse:
            return np.empty((self.sizes[k], self.width), dtype=np.float64)
        if self._spare[k % 2] is None:
            self._spare[k % 2] = np.empty((max(self.sizes), self.width), dtype=np.float64)
        buffer = self._spare[k % 2]
        assert buffer is not None
        return buffer

    def _room(self, where: str) -> int:
        if not self.pending:
            raise SourceError(f"{where}: more data rows than the episode metadata lists")
        return self.sizes[self.k] - self.filled

    def advance(self, m: int) -> Iterator[ActionTable]:
        """Count ``m`` more rows written; yield every chunk thereby complete."""
        self.filled += m
        while self.pending and self.filled == self.sizes[self.k]:
            a, b = self.bounds[self.k]
            src = self.source
            table = src._action_table(
                self._buffer[: self.sizes[self.k]], src._ids[a:b], np.arange(a, b)
            )
            self.start += self.sizes[self.k]
            self.k, self.filled = self.k + 1, 0
            if self.pending:
                self._buffer = self._buffer_for(self.k)
            yield table

    def place(self, rows: np.ndarray) -> Iterator[ActionTable]:
        """Append ``rows`` (m, width) float64; yield the chunks they complete."""
        done = 0
        while done < rows.shape[0]:
            take = min(self._room(str(self.source.root)), rows.shape[0] - done)
            self._buffer[self.filled : self.filled + take] = rows[done : done + take]
            done += take
            yield from self.advance(take)

    def place_arrow(self, column, key: str, where: str) -> Iterator[ActionTable]:
        """Append the rows of an arrow action column, converted into the buffer in place."""
        pa, _, _, _ = _pa()
        done, n = 0, len(column)
        while done < n:
            take = min(self._room(where), n - done)
            out = self._buffer[self.filled : self.filled + take]
            piece = pa.chunked_array([column.slice(done, take)])
            values = _to_matrix(piece, key, self.width, where, out=out)
            if not np.shares_memory(values, out):
                out[...] = values
            done += take
            yield from self.advance(take)

    def rewind(self, row: int) -> int:
        """Write again from stream row ``row``: the current chunk's rows from there on are
        dropped; returns how many rows from ``row`` on were handed out already."""
        if row >= self.start:
            self.filled = row - self.start
            return 0
        self.filled = 0
        return self.start - row


def _global_from(meta, ids: np.ndarray, lengths: np.ndarray, order: np.ndarray, where: str):
    """Each episode's global index of frame 0: ``dataset_from_index`` (checked against
    ``dataset_to_index`` when present), else the cumulative length in id order."""
    if "dataset_from_index" not in meta.column_names:
        return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    gfrom = _to_int(meta["dataset_from_index"], "dataset_from_index", where)[order]
    if "dataset_to_index" in meta.column_names:
        gto = _to_int(meta["dataset_to_index"], "dataset_to_index", where)[order]
        bad = np.flatnonzero(gto - gfrom != lengths)
        if bad.size:
            e = int(ids[bad[0]])
            raise SourceError(
                f"episode {e}: length {int(lengths[bad[0]])} disagrees with "
                "dataset_to_index - dataset_from_index = "
                f"{int(gto[bad[0]] - gfrom[bad[0]])} in {where}"
            )
    return gfrom


def _first_task(tasks: Any) -> str | None:
    """The episode's task string: the first of its ``tasks`` list (or the string itself)."""
    if tasks is None:
        return None
    if isinstance(tasks, str):
        return tasks
    if isinstance(tasks, (list, tuple)) and tasks:
        return None if tasks[0] is None else str(tasks[0])
    return None


_READERS: dict[str, type[LeRobotV30Source] | type[LeRobotV21Source]] = {
    v: cls for cls in (LeRobotV30Source, LeRobotV21Source) for v in cls._versions
}


def lerobot_reader(info: dict) -> type[LeRobotV30Source] | type[LeRobotV21Source]:
    """The reader class for a parsed ``meta/info.json`` (by its ``codebase_version``)."""
    version = str(info.get("codebase_version", ""))
    if version not in _READERS:
        raise SourceError(
            f"unsupported codebase_version {version!r} in meta/info.json "
            f"(supported: {', '.join(_READERS)})"
        )
    return _READERS[version]


def open_lerobot(root: str | Path, **kwargs: Any) -> LeRobotV30Source | LeRobotV21Source:
    """Open a LeRobot root, choosing the reader by ``codebase_version`` in meta/info.json."""
    info = read_info(root)
    try:
        reader = lerobot_reader(info)
    except SourceError as err:
        raise SourceError(f"{root}: {err}") from None
    return reader(root, **kwargs)
