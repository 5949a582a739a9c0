"""RLDS datasets (Open X-Embodiment, Octo, OpenVLA): a TFDS builder directory of tfrecords.

Layout: ``dataset_info.json`` (splits, shard lengths), ``features.json`` (the feature spec)
and ``<name>-<split>.tfrecord-<i>-of-<n>`` shards; each record is one episode whose
``steps`` (a ``tfds.features.Dataset``) hold ``action``, ``observation/...``, ``is_first``,
``is_last``, ``is_terminal``... and whose ``episode_metadata`` holds per-episode fields.

Reading: TensorFlow Datasets interprets the directory (feature spec, splits, shard files);
the records are read in Python, both TFRecord checksums (CRC-32C) verified, parsed with
TFDS's ``tf.train.Example`` protobuf, and only the requested keys are converted, so images
are never decoded for actions. Measured (``benchmarks/bench_rlds.py``, figures in the
README): about 2x faster than TFDS's TensorFlow parser over the same keys in a tf.data
map, and over 100x faster than iterating ``builder.as_dataset`` step by step. Needs the
``rlds`` extra.

Keys are ``/``-separated paths into the feature spec: the action key defaults to
``steps/action``; several keys separated by commas are concatenated (e.g. RT-1's
``steps/action/world_vector,steps/action/rotation_delta,steps/action/gripper_closedness_action``).

Episode identity: by default the record's position in the split, counting shards in order
(the order ``builder.as_dataset(shuffle_files=False)`` yields; TFDS's ``tfds_id``
``<shard file>__<position>`` names the same record), which is stable as long as the
files are. With ``episode_key`` (e.g. ``episode_metadata/episode_id``) an integer
metadata field is the id instead. Episodes are returned in ascending id order and
``global_from`` counts frames in that order.

Step flags: ``is_first`` must be set on step 0 only, ``is_last`` on the final step only and
``is_terminal`` nowhere but the final step; a record that breaks this is an error naming
the episode, its shard and the step. Every step is kept (frame t is step t, the index a
tf.data trajectory pipeline sees). Default gripper dim: the last action dim (Open
X-Embodiment's convention). Task: the first step's ``language_instruction`` when the spec
has one. fps: RLDS declares none (None).
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

from .base import (
    ActionTable,
    DatasetNotFoundError,
    EpisodeInfo,
    SourceError,
    SourceKeyError,
    Trajectory,
    TrajectorySource,
    normalize_gripper_dims,
    select_episode_ids,
)

logger = logging.getLogger(__name__)

__all__ = ["RLDSSource", "is_rlds_dir"]

_FLAGS = ("is_first", "is_last", "is_terminal")
_TASK_KEY = "steps/language_instruction"
_RECORD_HEADER = 12  # uint64 length + uint32 masked CRC of the length
_RECORD_FOOTER = 4  # uint32 masked CRC of the data


def _tfds():
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return require("tensorflow_datasets", "rlds", "reading RLDS datasets")


def _example_pb2():
    from tensorflow_datasets.proto import tf_example_pb2

    return tf_example_pb2


def _masked_crc(data: bytes) -> int:
    """TFRecord's checksum: CRC-32C, rotated right by 15 bits plus a constant."""
    import google_crc32c

    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _read_record(fh, path: Path, offset: int) -> bytes | None:
    """The next record's data from an open tfrecord file, both checksums verified; None
    at the end of the file. Raises SourceError naming the file and byte offset."""
    header = fh.read(_RECORD_HEADER)
    if not header:
        return None
    if len(header) != _RECORD_HEADER:
        raise SourceError(f"cannot read RLDS shard {path}: truncated record at byte {offset}")
    (size,) = struct.unpack("<Q", header[:8])
    if _masked_crc(header[:8]) != struct.unpack("<I", header[8:])[0]:
        raise SourceError(
            f"cannot read RLDS shard {path}: corrupted record length at byte {offset} "
            "(checksum mismatch)"
        )
    data = fh.read(size)
    footer = fh.read(_RECORD_FOOTER)
    if len(data) != size or len(footer) != _RECORD_FOOTER:
        raise SourceError(f"cannot read RLDS shard {path}: truncated record at byte {offset}")
    if _masked_crc(data) != struct.unpack("<I", footer)[0]:
        raise SourceError(
            f"cannot read RLDS shard {path}: corrupted record at byte {offset} (checksum mismatch)"
        )
    return data


def _tfrecords(path: Path) -> Iterator[tuple[int, bytes]]:
    """``(byte offset, data)`` of every record of a tfrecord file, checksums verified."""
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed below; the generator may stop early
    except OSError as exc:
        raise SourceError(f"cannot read RLDS shard {path}: {exc}") from exc
    with fh:
        offset = 0
        while True:
            data = _read_record(fh, path, offset)
            if data is None:
                return
            yield offset, data
            offset += _RECORD_HEADER + len(data) + _RECORD_FOOTER


def is_rlds_dir(path: str | Path) -> bool:
    """Whether ``path`` looks like a TFDS builder directory (dataset_info.json + features.json)."""
    path = Path(path)
    return (path / "dataset_info.json").is_file() and (path / "features.json").is_file()


@dataclass(frozen=True)
class _Scan:
    """What one pass over the split's records found, in storage order (R records)."""

    ids: np.ndarray  # (R,) int64 episode ids
    lengths: np.ndarray  # (R,) int64
    shard: np.ndarray  # (R,) int64 shard number
    offset: np.ndarray  # (R,) int64 byte offset of the record in its shard
    terminal: np.ndarray  # (R,) bool: is_terminal on the last step
    tasks: list[str | None]
    actions: list[np.ndarray]  # (T, D) in the stored dtype
    states: dict[str, list[np.ndarray]]


def _open_builder(root: Path):
    """The TFDS builder of a builder directory; SourceError naming what is wrong."""
    tfds = _tfds()
    if not root.exists():
        raise DatasetNotFoundError(f"RLDS dataset {root} does not exist")
    if not is_rlds_dir(root):
        raise SourceError(
            f"{root}: not a TFDS builder directory (expected dataset_info.json and "
            "features.json beside the tfrecord shards)"
        )
    try:
        builder = tfds.builder_from_directory(str(root))
        builder.info.features  # noqa: B018 - parses features.json
    except Exception as exc:  # noqa: BLE001 - TFDS raises many types for bad metadata
        raise SourceError(f"{root}: cannot read dataset_info.json / features.json ({exc})") from exc
    file_format = str(getattr(builder.info.file_format, "value", "tfrecord"))
    if file_format != "tfrecord":
        raise SourceError(f"{root}: file format {file_format!r}; only tfrecord is read")
    return builder


def _choose_split(root: Path, splits: dict, split: str | None) -> str:
    """``split``, else ``train``, else the only split; SourceKeyError naming the splits."""
    if not splits:
        raise SourceError(f"{root}: dataset_info.json declares no split")
    if split is None:
        split = "train" if "train" in splits or len(splits) != 1 else next(iter(splits))
    if split not in splits:
        raise SourceKeyError(
            f"{root}: no split {split!r}; the dataset has {', '.join(sorted(splits))}"
        )
    return split


class RLDSSource(TrajectorySource):
    """Episodes of one split of an RLDS / TFDS builder directory."""

    format = "rlds"

    def __init__(
        self,
        root: str | Path,
        *,
        action_key: str = "steps/action",
        gripper_dims: int | Sequence[int] | None = None,
        state_keys: Sequence[str] = (),
        split: str | None = None,
        episode_key: str | None = None,
    ) -> None:
        self.root = Path(root)
        self.builder = _open_builder(self.root)
        self.features = self.builder.info.features
        splits = dict(self.builder.info.splits)
        split = _choose_split(self.root, splits, split)
        self.split = split
        info = splits[split]
        self.shards = tuple(Path(p) for p in info.filepaths)
        self.shard_lengths = tuple(int(n) for n in info.shard_lengths)
        for path in self.shards:
            if not path.is_file():
                raise DatasetNotFoundError(
                    f"{self.root}: shard {path.name} of split {split!r} is missing "
                    f"(dataset_info.json lists {len(self.shards)} shards)"
                )
        self._leaves = _leaf_features(self.features)
        self.action_key = action_key
        self._action_keys = tuple(k.strip() for k in action_key.split(",") if k.strip())
        if not self._action_keys:
            raise ValueError(f"{self.root}: empty action key {action_key!r}")
        widths = [self._numeric_step_key(k, "action key") for k in self._action_keys]
        self.action_dim = int(sum(widths))
        self.state_keys = tuple(state_keys)
        for k in self.state_keys:
            self._numeric_step_key(k, "state key")
        self.episode_key = episode_key
        if episode_key is not None:
            self._check_episode_key(episode_key)
        self.camera_keys = tuple(
            k for k, f in self._leaves.items() if _is_image(f) and k.startswith("steps/")
        )
        self.fps = None
        self.action_names = None
        dims = -1 if gripper_dims is None else gripper_dims
        self.gripper_dims = normalize_gripper_dims(dims, self.action_dim, str(self.root))
        self._scan_lock = threading.Lock()
        self._scan: _Scan | None = None

    # ---- the feature spec

    def _feature(self, key: str, what: str):
        if key not in self._leaves:
            raise SourceKeyError(
                f"{self.root}: {what} {key!r} is not in features.json; available keys: "
                f"{', '.join(self._leaves)}"
            )
        return self._leaves[key]

    def _numeric_step_key(self, key: str, what: str) -> int:
        feature = self._feature(key, what)
        if not key.startswith("steps/"):
            raise SourceError(f"{self.root}: {what} {key!r} is not a per-step key (steps/...)")
        dtype = np.dtype(feature.np_dtype) if hasattr(feature, "np_dtype") else None
        if _is_image(feature) or dtype is None or dtype.kind not in "biuf":
            raise SourceError(
                f"{self.root}: {what} {key!r} is a {type(feature).__name__} of dtype {dtype}; "
                "a numeric tensor is needed"
            )
        shape = tuple(feature.shape)
        if any(s is None for s in shape) or len(shape) > 1:
            raise SourceError(
                f"{self.root}: {what} {key!r} has shape {shape}; only scalars and fixed 1-D "
                "vectors per step are supported"
            )
        return int(np.prod(shape)) if shape else 1

    def _check_episode_key(self, key: str) -> None:
        feature = self._feature(key, "episode key")
        dtype = np.dtype(getattr(feature, "np_dtype", object))
        if key.startswith("steps/") or tuple(feature.shape) != () or dtype.kind not in "iu":
            raise SourceError(
                f"{self.root}: episode key {key!r} must be a scalar integer episode-level "
                f"field (e.g. episode_metadata/episode_id); it is {type(feature).__name__} "
                f"{dtype} shape {tuple(feature.shape)}"
            )

    # ---- reading records

    def _decode(self, example: Any, keys: Sequence[str], where: str) -> dict[str, np.ndarray]:
        """``{key: array}`` for ``keys`` of a parsed ``tf.train.Example`` (TFDS's layout):
        per-step keys ``(T, *shape)``, episode-level keys ``shape``; text and images stay
        bytes (``(T,)`` object arrays)."""
        features = example.features.feature
        out = {}
        for key in keys:
            if key not in features:
                raise SourceError(
                    f"{where}: the record has no {key!r} (features.json declares it); "
                    f"the record holds {', '.join(sorted(features))}"
                )
            feature = self._leaves[key]
            proto = features[key]
            kind = proto.WhichOneof("kind")
            values = getattr(proto, kind).value if kind else []
            per_step = key.startswith("steps/")
            shape = tuple(getattr(feature, "shape", ()) or ())
            dtype = np.dtype(getattr(feature, "np_dtype", object))
            encoding = _encoding(feature)
            if dtype.kind in "OSU" or _is_image(feature):
                out[key] = np.asarray(list(values), dtype=object)
            elif encoding != "none":  # each value: one step's raw (maybe zlib) bytes
                raw = [zlib.decompress(v) if encoding == "zlib" else v for v in values]
                cells = [np.frombuffer(v, dtype=dtype).reshape(shape) for v in raw]
                out[key] = np.stack(cells) if per_step else cells[0]
            else:
                stored = np.asarray(values, dtype=np.int64 if kind == "int64_list" else None)
                if dtype == np.uint64:
                    stored = stored.view(np.uint64)
                value = stored.astype(dtype, copy=False)
                size = int(np.prod(shape)) if shape else 1
                if per_step:
                    if value.size % max(size, 1):
                        raise SourceError(
                            f"{where}: {key!r} holds {value.size} values, not a multiple of "
                            f"its per-step shape {shape}"
                        )
                    out[key] = value.reshape(-1, *shape)
                else:
                    if value.size != size:
                        raise SourceError(f"{where}: {key!r} holds {value.size} values")
                    out[key] = value.reshape(shape)
        return out

    def _records(self, keys: Sequence[str]) -> Iterator[tuple[int, int, int, dict]]:
        """Yield ``(shard, position, byte offset, {key: array})`` for every record."""
        example_pb2 = _example_pb2()
        for s, path in enumerate(self.shards):
            count = 0
            for offset, data in _tfrecords(path):
                where = f"RLDS shard {path} (record {count})"
                try:
                    example = example_pb2.Example.FromString(data)
                except Exception as exc:  # noqa: BLE001 - protobuf's DecodeError and kin
                    raise SourceError(
                        f"cannot read {where}: not a tf.train.Example ({exc})"
                    ) from None
                yield s, count, offset, self._decode(example, keys, where)
                count += 1
            if count != self.shard_lengths[s]:
                raise SourceError(
                    f"RLDS shard {path} holds {count} episodes but dataset_info.json lists "
                    f"{self.shard_lengths[s]} (truncated or replaced shard?)"
                )

    def read_record(self, shard: int, offset: int, keys: Sequence[str]) -> dict:
        """``{key: array}`` of the record at byte ``offset`` of shard number ``shard``."""
        path = self.shards[shard]
        with open(path, "rb") as fh:
            fh.seek(offset)
            data = _read_record(fh, path, offset)
        if data is None:
            raise SourceError(f"RLDS shard {path}: no record at byte {offset}")
        where = f"RLDS shard {path} (record at byte {offset})"
        try:
            example = _example_pb2().Example.FromString(data)
        except Exception as exc:  # noqa: BLE001
            raise SourceError(f"cannot read {where}: not a tf.train.Example ({exc})") from None
        return self._decode(example, keys, where)

    def _scanned(self) -> _Scan:
        with self._scan_lock:
            if self._scan is None:
                self._scan = self._scan_records()
            return self._scan

    def _scan_records(self) -> _Scan:
        keys = [*self._action_keys, *self.state_keys]
        flags = [f"steps/{f}" for f in _FLAGS if f"steps/{f}" in self._leaves]
        task = [_TASK_KEY] if _TASK_KEY in self._leaves else []
        ep_key = [self.episode_key] if self.episode_key else []
        read = list(dict.fromkeys([*keys, *flags, *task, *ep_key]))
        ids: list[int] = []
        lengths: list[int] = []
        shard: list[int] = []
        offset: list[int] = []
        terminal: list[bool] = []
        tasks: list[str | None] = []
        actions: list[np.ndarray] = []
        states: dict[str, list[np.ndarray]] = {k: [] for k in self.state_keys}
        for s, pos, off, parsed in self._records(read):
            record = len(ids)
            ep = int(parsed[self.episode_key]) if self.episode_key else record
            where = f"episode {ep} ({self.shards[s].name}, record {pos})"
            parts = [np.asarray(parsed[k]).reshape(len(parsed[k]), -1) for k in self._action_keys]
            n = parts[0].shape[0]
            for k, p in zip(self._action_keys, parts, strict=True):
                if p.shape[0] != n:
                    raise SourceError(f"{where}: {k!r} has {p.shape[0]} steps, expected {n}")
            action = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
            bad = ~np.isfinite(action.astype(np.float64, copy=False)).all(axis=1)
            if bad.any():
                raise SourceError(
                    f"{where}: non-finite action at step {int(np.argmax(bad))} "
                    f"({self.action_key}); expected finite numbers"
                )
            is_terminal = self._check_flags(parsed, n, where)
            for k in self.state_keys:
                value = np.asarray(parsed[k]).reshape(len(parsed[k]), -1)
                if value.shape[0] != n:
                    raise SourceError(f"{where}: state {k!r} has {value.shape[0]} steps, not {n}")
                states[k].append(value)
            text = None
            if task and len(parsed[_TASK_KEY]):
                text = parsed[_TASK_KEY][0].decode("utf-8", "replace") or None
            ids.append(ep)
            lengths.append(n)
            shard.append(s)
            offset.append(off)
            terminal.append(is_terminal)
            tasks.append(text)
            actions.append(action)
        if not ids:
            raise SourceError(f"{self.root}: split {self.split!r} has zero episodes")
        ids_arr = np.asarray(ids, dtype=np.int64)
        if self.episode_key and np.unique(ids_arr).size != ids_arr.size:
            values, counts = np.unique(ids_arr, return_counts=True)
            dup = int(values[np.argmax(counts > 1)])
            raise SourceError(
                f"{self.root}: episode key {self.episode_key!r} is not unique: episode id "
                f"{dup} appears {int(counts.max())} times"
            )
        return _Scan(
            ids=ids_arr,
            lengths=np.asarray(lengths, dtype=np.int64),
            shard=np.asarray(shard, dtype=np.int64),
            offset=np.asarray(offset, dtype=np.int64),
            terminal=np.asarray(terminal, dtype=bool),
            tasks=tasks,
            actions=actions,
            states=states,
        )

    def _check_flags(self, parsed: dict, n: int, where: str) -> bool:
        """Validate is_first / is_last / is_terminal of one episode; whether it terminates."""
        if n == 0:
            raise SourceError(f"{where}: the episode has no steps")
        expected = {"is_first": 0, "is_last": n - 1}
        for flag, step in expected.items():
            key = f"steps/{flag}"
            if key not in parsed:
                continue
            value = np.asarray(parsed[key], dtype=bool)
            if value.shape[0] != n:
                raise SourceError(f"{where}: {key} has {value.shape[0]} steps, expected {n}")
            if not value[step]:
                raise SourceError(f"{where}: {flag} is not set on step {step}")
            others = np.flatnonzero(value)
            others = others[others != step]
            if others.size:
                raise SourceError(
                    f"{where}: {flag} is set on step {int(others[0])} (only step {step} may "
                    "carry it: one record is one episode)"
                )
        key = "steps/is_terminal"
        if key not in parsed:
            return False
        value = np.asarray(parsed[key], dtype=bool)
        if value.shape[0] != n:
            raise SourceError(f"{where}: {key} has {value.shape[0]} steps, expected {n}")
        early = np.flatnonzero(value[:-1])
        if early.size:
            raise SourceError(
                f"{where}: is_terminal is set on step {int(early[0])} before the last step {n - 1}"
            )
        return bool(value[-1])

    # ---- the contract

    def _order(self) -> np.ndarray:
        """Record positions in ascending episode id order."""
        return np.argsort(self._scanned().ids, kind="stable")

    def episodes(self) -> list[EpisodeInfo]:
        scan, order = self._scanned(), self._order()
        lengths = scan.lengths[order]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        return [
            EpisodeInfo(int(scan.ids[r]), int(lengths[k]), int(starts[k]), scan.tasks[r])
            for k, r in enumerate(order)
        ]

    def _positions(self, episodes: Sequence[int] | None) -> tuple[np.ndarray, np.ndarray]:
        """(selected ids ascending, their record positions)."""
        scan, order = self._scanned(), self._order()
        sel = select_episode_ids(scan.ids[order], episodes, str(self.root))
        return sel, order[np.searchsorted(scan.ids[order], sel)]

    def read_actions(self, episodes: Sequence[int] | None = None) -> ActionTable:
        scan = self._scanned()
        sel, records = self._positions(episodes)
        infos = {e.episode_index: e for e in self.episodes()}
        lengths = scan.lengths[records]
        if records.size:
            actions = np.concatenate([scan.actions[r] for r in records]).astype(np.float64)
        else:  # pragma: no cover - select_episode_ids refuses an empty selection
            actions = np.empty((0, self.action_dim))
        return ActionTable(
            actions=actions.reshape(-1, self.action_dim),
            lengths=lengths.copy(),
            episode_indices=sel.copy(),
            global_from=np.asarray([infos[int(e)].global_from for e in sel], dtype=np.int64),
        )

    def iter_trajectories(
        self, episodes: Sequence[int] | None = None, state_keys: Sequence[str] = ()
    ) -> Iterator[Trajectory]:
        keys = tuple(state_keys) or self.state_keys
        for k in keys:
            self._numeric_step_key(k, "state key")
        scan = self._scanned()
        sel, records = self._positions(episodes)
        infos = {e.episode_index: e for e in self.episodes()}
        extra = [k for k in keys if k not in scan.states]
        for e, r in zip(sel, records, strict=True):
            states = {k: scan.states[k][r].astype(np.float64) for k in keys if k in scan.states}
            if extra:
                parsed = self.read_record(int(scan.shard[r]), int(scan.offset[r]), extra)
                for k in extra:
                    states[k] = np.asarray(parsed[k], dtype=np.float64).reshape(
                        int(scan.lengths[r]), -1
                    )
            yield Trajectory(
                info=infos[int(e)],
                actions=scan.actions[r].astype(np.float64),
                states=states,
            )

    # ---- RLDS specifics

    def locate(self, episode_index: int) -> tuple[int, int, int]:
        """``(shard number, position in the shard, byte offset)`` of an episode's record."""
        scan = self._scanned()
        hit = np.flatnonzero(scan.ids == int(episode_index))
        if hit.size == 0:
            raise SourceKeyError(f"{self.root}: no episode {episode_index} in split {self.split!r}")
        r = int(hit[0])
        start = int(np.searchsorted(np.cumsum(self.shard_lengths), r, side="right"))
        position = r - int(sum(self.shard_lengths[:start]))
        return int(scan.shard[r]), position, int(scan.offset[r])

    def tfds_ids(self) -> dict[str, int]:
        """TFDS's ``tfds_id`` of every record (``<shard file>__<position>``) -> episode id."""
        scan = self._scanned()
        out = {}
        r = 0
        for s, path in enumerate(self.shards):
            for pos in range(self.shard_lengths[s]):
                out[f"{path.name}__{pos}"] = int(scan.ids[r])
                r += 1
        return out

    def is_terminal(self, episode_index: int) -> bool:
        """Whether the episode ends in a terminal state (``is_terminal`` on its last step)."""
        scan = self._scanned()
        hit = np.flatnonzero(scan.ids == int(episode_index))
        if hit.size == 0:
            raise SourceKeyError(f"{self.root}: no episode {episode_index} in split {self.split!r}")
        return bool(scan.terminal[int(hit[0])])

    def describe(self) -> dict:
        """A JSON-able summary: name, split, shards, keys."""
        return {
            "name": self.builder.info.name,
            "version": str(self.builder.info.version),
            "split": self.split,
            "shards": [p.name for p in self.shards],
            "action_key": self.action_key,
            "episode_key": self.episode_key,
            "camera_keys": list(self.camera_keys),
        }

    def __repr__(self) -> str:
        return (
            f"<RLDSSource root={str(self.root)!r} split={self.split!r} "
            f"action_key={self.action_key!r} shards={len(self.shards)}>"
        )


def _encoding(feature: Any) -> str:
    """A TFDS Tensor's storage encoding: ``none``, ``bytes`` or ``zlib``."""
    try:
        return str(getattr(feature.to_json_content(), "encoding", "") or "none")
    except Exception:  # noqa: BLE001 - features without a JSON form are stored plainly
        return "none"


def _is_image(feature: Any) -> bool:
    return type(feature).__name__ == "Image"


def _leaf_features(features: Any, prefix: str = "") -> dict[str, Any]:
    """``{"steps/observation/image": feature, ...}``: every leaf of a TFDS feature tree."""
    out: dict[str, Any] = {}
    node = features
    while hasattr(node, "feature") and not hasattr(node, "keys"):  # Dataset / Sequence
        node = node.feature
    if hasattr(node, "keys") and hasattr(node, "__getitem__"):
        for key in node.keys():
            out.update(_leaf_features(node[key], f"{prefix}{key}/"))
        return out
    out[prefix.rstrip("/")] = features
    return out
