"""RLDS datasets (Open X-Embodiment, Octo, OpenVLA): a TFDS builder directory of tfrecords.

Layout: ``dataset_info.json`` (splits, shard lengths), ``features.json`` (the feature spec)
and ``<name>-<split>.tfrecord-<i>-of-<n>`` shards; each record is one episode whose
``steps`` (a ``tfds.features.Dataset``) hold ``action``, ``observation/...``, ``is_first``,
``is_last``, ``is_terminal``... and whose ``episode_metadata`` holds per-episode fields.
:func:`find_builder_dir` also accepts a TFDS ``data_dir`` holding one builder
(``<name>/[<config>/]<version>``) or a dataset's name folder with one version.

Reading: TensorFlow Datasets interprets the directory (feature spec, splits, shard files);
the records are read in Python, both TFRecord checksums (CRC-32C) verified, parsed with
TFDS's ``tf.train.Example`` protobuf, and only the requested keys are converted, so images
are never decoded for actions. Measured (``benchmarks/bench_rlds.py``, figures in
``docs/guide/performance.md``): 1.9x and 3.2x as fast as TFDS's TensorFlow parser over the
same keys in a tf.data map on an idle 2-core machine, but only 1.0 - 2.3x (1.04x once) in
earlier runs under load, so how much this framing reader beats the library depends on the
machine; it is kept because it gives each record's byte offset (the frame reader then
reads one episode without scanning its shard) and loads no TensorFlow. Against iterating
``builder.as_dataset`` step by step it was 99x as fast (51 - 143x under load). Needs the
``rlds`` extra.

Keys are ``/``-separated paths into the feature spec: the action key defaults to
``steps/action``; several keys separated by commas are concatenated (e.g. RT-1's
``steps/action/world_vector,steps/action/rotation_delta,steps/action/gripper_closedness_action``).

Episode identity (:meth:`RLDSSource.identity`, recorded in the cache):

* default, ``tfds_id``: the record, named by TFDS's ``tfds_id`` ``<shard file>__<record>``
  (what ``tfds.ReadConfig(add_tfds_id=True)`` adds); the episode id is the record's
  position counting the shards in file order. This is *not* the order in which
  ``as_dataset`` yields episodes (TFDS interleaves 16 files in blocks of 16 records even
  with ``shuffle_files=False``): a trajectory must be matched by its ``tfds_id``.
* ``episode_key``: one or more (comma-separated) scalar fields, episode-level
  (``episode_metadata/file_path``) or per step (``steps/...``, which must be constant over
  the episode). A single integer field gives the ids itself; any string field, or several
  fields (joined by ``|``), gives string keys: the ids are their ranks in sorted order and
  the cache stores the keys (``Cache.episode_keys``). A key that names two episodes is an
  error naming both records.

Episodes are returned in ascending id order and ``global_from`` counts frames in that order.

Step flags: ``is_first`` must be set on step 0 only, ``is_last`` on the final step only and
``is_terminal`` nowhere but the final step; a record that breaks this is an error naming
the episode, its shard and the step. Every step is kept (frame t is step t, the index a
tf.data trajectory pipeline sees). Default gripper dims: the dims of action keys whose name
contains ``gripper``; else the last dim of ``steps/action`` (Open X-Embodiment's
convention) or of the only key; none otherwise (``gripper_dims=()`` asks for none). Task:
the first step's ``language_instruction`` (or RT-1's
``observation/natural_language_instruction``) when the spec has one. fps: RLDS declares
none (None).
"""

from __future__ import annotations

import base64
import hashlib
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

__all__ = ["RLDSSource", "find_builder_dir", "is_rlds_dir"]

_FLAGS = ("is_first", "is_last", "is_terminal")
_TASK_KEYS = (
    "steps/language_instruction",
    "steps/observation/natural_language_instruction",  # RT-1 / fractal
    "steps/observation/language_instruction",
)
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


def find_builder_dir(path: str | Path) -> Path | None:
    """The TFDS builder directory ``path`` names: itself, or the only one below it.

    Accepts a builder directory, a dataset's name folder (``<name>/<version>``), a config
    folder and a TFDS ``data_dir`` holding one builder (``<name>/[<config>/]<version>``).
    None when there is none; SourceError listing them all (at every depth) when there are
    several: name one by its path.
    """
    path = Path(path)
    if is_rlds_dir(path):
        return path
    if not path.is_dir():
        return None
    found: list[Path] = []  # every depth: <name>/<version> beside <name>/<config>/<version>
    for depth in ("*", "*/*", "*/*/*"):
        found += [p.parent for p in sorted(path.glob(f"{depth}/dataset_info.json"))]
    found = sorted({p for p in found if is_rlds_dir(p)})
    if len(found) > 1:
        shown = ", ".join(str(p.relative_to(path)) for p in found[:10])
        raise SourceError(
            f"{path} holds {len(found)} RLDS builder directories ({shown}"
            f"{', ...' if len(found) > 10 else ''}); pass one of them (e.g. {found[-1]})"
        )
    return found[0] if found else None


@dataclass(frozen=True)
class _Scan:
    """What one pass over the split's records found, in storage order (R records)."""

    ids: np.ndarray  # (R,) int64 episode ids
    keys: list[bytes] | None  # (R,) string keys (string identity), else None
    lengths: np.ndarray  # (R,) int64
    shard: np.ndarray  # (R,) int64 shard number
    position: np.ndarray  # (R,) int64 record number within its shard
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
    """Episodes of one split of an RLDS / TFDS builder directory.

    ``gripper_dims``: None for the default (see the module), ``()`` for none.
    ``episode_key``: None (TFDS ids) or comma-separated scalar fields (see the module).
    """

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
        found = find_builder_dir(root)
        self.root = Path(root) if found is None else found
        self.builder = _open_builder(self.root)
        self.features = self.builder.info.features
        self.dataset_name = str(self.builder.info.name)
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
        self.action_names = _dim_names(self._action_keys, widths)
        self.state_keys = tuple(state_keys)
        for k in self.state_keys:
            self._numeric_step_key(k, "state key")
        self.episode_key = None
        self._key_fields: tuple[str, ...] = ()
        self._key_kind = "tfds_id"
        if episode_key is not None and str(episode_key).strip():
            self._key_fields = tuple(k.strip() for k in str(episode_key).split(",") if k.strip())
            if not self._key_fields:
                raise ValueError(
                    f"{self.root}: episode key {episode_key!r} names no field; expected "
                    "field names separated by commas, e.g. episode_metadata/file_path"
                )
            self.episode_key = ",".join(self._key_fields)
            kinds = [self._check_episode_key(k) for k in self._key_fields]
            single_int = len(kinds) == 1 and kinds[0] == "integer"
            self._key_kind = "integer" if single_int else "string"
        self._task_key = next((k for k in _TASK_KEYS if k in self._leaves), None)
        self.camera_keys = tuple(
            k for k, f in self._leaves.items() if _is_image(f) and k.startswith("steps/")
        )
        self.fps = None
        self.gripper_dims = self._gripper_dims(gripper_dims, widths)
        self._scan_lock = threading.Lock()
        self._scan: _Scan | None = None

    # ---- the feature spec

    def _available(self) -> str:
        """The spec's keys for messages, sorted."""
        return ", ".join(sorted(self._leaves))

    def _feature(self, key: str, what: str):
        if key not in self._leaves:
            inside = sorted(k for k in self._leaves if k.startswith(key + "/"))
            if inside:
                parts = ", ".join(f"{k} {_describe(self._leaves[k])}" for k in inside)
                numeric = [k for k in inside if _is_numeric(self._leaves[k])]
                example = ",".join(_conventional_order(numeric))
                hint = f"; e.g. --action-key {example}" if what == "action key" and example else ""
                raise SourceKeyError(
                    f"{self.root}: {what} {key!r} is a dict of {len(inside)} fields ({parts}); "
                    "name the fields to use, separated by commas (they are concatenated in "
                    f"that order){hint}"
                )
            raise SourceKeyError(
                f"{self.root}: {what} {key!r} is not in features.json; available keys: "
                f"{self._available()}"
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

    def _check_episode_key(self, key: str) -> str:
        """``integer`` or ``string``: the kind of one episode-key field (scalar, episode-level
        or per step); SourceError otherwise."""
        feature = self._feature(key, "episode key")
        dtype = np.dtype(getattr(feature, "np_dtype", object))
        ok = not _is_image(feature) and tuple(feature.shape) == () and dtype.kind in "iuOSU"
        if not ok:
            raise SourceError(
                f"{self.root}: episode key {key!r} must be a scalar integer or text field, "
                "episode-level (e.g. episode_metadata/file_path, episode_metadata/episode_id) "
                f"or per step (constant over each episode); it is {type(feature).__name__} "
                f"{dtype} shape {tuple(feature.shape)}"
            )
        return "integer" if dtype.kind in "iu" else "string"

    def _gripper_dims(self, dims, widths: Sequence[int]) -> tuple[int, ...] | None:
        if dims is not None:
            return normalize_gripper_dims(dims, self.action_dim, str(self.root))
        starts = np.concatenate([[0], np.cumsum(widths)]).astype(int)
        named = [
            d
            for k, key in enumerate(self._action_keys)
            if "gripper" in key.rsplit("/", 1)[-1].lower()
            for d in range(int(starts[k]), int(starts[k + 1]))
        ]
        if named:
            return tuple(named)
        if "steps/action" in self._action_keys:  # Open X-Embodiment: its last dim
            return (int(starts[self._action_keys.index("steps/action") + 1]) - 1,)
        if len(self._action_keys) == 1:
            return (self.action_dim - 1,)
        logger.warning(
            "%s: none of the action keys %s names a gripper: no gripper dims (pass "
            "gripper_dims / --gripper-dims to name them)",
            self.root,
            self.action_key,
        )
        return None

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

    def _key_value(self, parsed: dict, n: int, where: str) -> int | bytes:
        """The episode's key: an int (integer identity) or bytes (fields joined by ``|``);
        a per-step field must hold one value on every step."""
        parts: list[int | bytes] = []
        for key in self._key_fields:
            value = np.asarray(parsed[key])
            if key.startswith("steps/"):
                if value.shape[0] != n:
                    raise SourceError(f"{where}: {key!r} has {value.shape[0]} steps, not {n}")
                changed = np.flatnonzero(value != value[0])
                if changed.size:
                    raise SourceError(
                        f"{where}: episode key {key!r} changes within the episode (step 0 "
                        f"has {value[0]!r}, step {int(changed[0])} {value[changed[0]]!r}); "
                        "a per-step episode key must be constant over the episode"
                    )
                value = value[0]
            item = value.item() if isinstance(value, np.ndarray) else value
            parts.append(item if isinstance(item, bytes) else int(item))
        if self._key_kind == "integer":
            return int(parts[0])
        text = b"|".join(p if isinstance(p, bytes) else str(p).encode() for p in parts)
        if b"\x00" in text:
            raise SourceError(f"{where}: episode key {self.episode_key!r} holds a NUL byte")
        return text

    def _scan_records(self) -> _Scan:
        keys = [*self._action_keys, *self.state_keys]
        flags = [f"steps/{f}" for f in _FLAGS if f"steps/{f}" in self._leaves]
        task = [self._task_key] if self._task_key else []
        read = list(dict.fromkeys([*keys, *flags, *task, *self._key_fields]))
        key_values: list[int | bytes] = []
        lengths: list[int] = []
        shard: list[int] = []
        position: list[int] = []
        offset: list[int] = []
        terminal: list[bool] = []
        tasks: list[str | None] = []
        actions: list[np.ndarray] = []
        states: dict[str, list[np.ndarray]] = {k: [] for k in self.state_keys}
        for s, pos, off, parsed in self._records(read):
            where = f"{self.shards[s].name}, record {pos}"
            parts = [np.asarray(parsed[k]).reshape(len(parsed[k]), -1) for k in self._action_keys]
            n = parts[0].shape[0]
            key = self._key_value(parsed, n, f"RLDS {where}") if self._key_fields else len(lengths)
            if isinstance(key, int):
                where = f"episode {key} ({where})"
            else:
                where = f"episode {key.decode('utf-8', 'replace')!r} ({where})"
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
            if task and len(parsed[self._task_key]):
                text = parsed[self._task_key][0].decode("utf-8", "replace") or None
            key_values.append(key)
            lengths.append(n)
            shard.append(s)
            position.append(pos)
            offset.append(off)
            terminal.append(is_terminal)
            tasks.append(text)
            actions.append(action)
        if not lengths:
            raise SourceError(f"{self.root}: split {self.split!r} has zero episodes")
        shard_arr = np.asarray(shard, dtype=np.int64)
        position_arr = np.asarray(position, dtype=np.int64)
        string_keys = None
        ids: np.ndarray
        if self._key_kind == "string":
            string_keys = [k for k in key_values if isinstance(k, bytes)]
            order = sorted(range(len(string_keys)), key=string_keys.__getitem__)
            ids = np.empty(len(order), dtype=np.int64)
            ids[np.asarray(order, dtype=np.int64)] = np.arange(len(order), dtype=np.int64)
            sorted_keys = [string_keys[r] for r in order]
            self._refuse_duplicates(sorted_keys, order, shard_arr, position_arr)
        else:
            ids = np.asarray(key_values, dtype=np.int64)
            if self._key_kind == "integer":
                order = np.argsort(ids, kind="stable").tolist()
                self._refuse_duplicates(ids[order].tolist(), order, shard_arr, position_arr)
        return _Scan(
            ids=ids,
            keys=string_keys,
            lengths=np.asarray(lengths, dtype=np.int64),
            shard=shard_arr,
            position=position_arr,
            offset=np.asarray(offset, dtype=np.int64),
            terminal=np.asarray(terminal, dtype=bool),
            tasks=tasks,
            actions=actions,
            states=states,
        )

    def _refuse_duplicates(self, values: list, order: list, shard, position) -> None:
        """SourceError naming the first key (of the sorted ``values``) two records share."""
        for i in range(1, len(values)):
            if values[i] == values[i - 1]:
                a, b = order[i - 1], order[i]
                value = values[i]
                shown = value.decode("utf-8", "replace") if isinstance(value, bytes) else value
                count = values.count(value)
                hint = ""
                if "episode_metadata/episode_id" in self._leaves and len(self._key_fields) == 1:
                    hint = (
                        f" (combine fields, e.g. --episode-key {self.episode_key},"
                        "episode_metadata/episode_id)"
                    )
                raise SourceError(
                    f"{self.root}: episode key {self.episode_key!r} is not unique in split "
                    f"{self.split!r}: {shown!r} names {count} episodes "
                    f"({self.shards[int(shard[a])].name} record {int(position[a])} and "
                    f"{self.shards[int(shard[b])].name} record {int(position[b])}); an "
                    f"episode key must name one episode{hint}"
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

    # ---- identity

    def identity(self) -> dict:
        """What identifies an episode, as the cache records it (JSON-able).

        ``{"key": "tfds_id" | the episode key, "kind": "tfds_id" | "integer" | "string",
        "fields": [...], "shards": [[file name, records], ...], "values_zlib": ...}``:
        ``shards`` for ``tfds_id`` (the TFDS ids of the split follow from them),
        ``values_zlib`` for string keys (:func:`encode_keys` of :meth:`episode_keys`).
        """
        out: dict = {
            "key": self.episode_key or "tfds_id",
            "kind": self._key_kind,
            "fields": list(self._key_fields),
        }
        if self._key_kind == "tfds_id":
            out["shards"] = [
                [p.name, int(n)] for p, n in zip(self.shards, self.shard_lengths, strict=True)
            ]
        keys = self.episode_keys()
        if keys is not None:
            out["values_zlib"] = encode_keys(keys.tolist())
        return out

    def identity_details(self) -> dict:
        """The identity's part of the fingerprint: split, key and (string keys) a digest of
        the keys, so a cache of another split or key never matches."""
        out = {"split": self.split, "episode_key": self.episode_key or "tfds_id"}
        keys = self.episode_keys()
        if keys is not None:
            out["episode_keys_sha"] = keys_digest(keys.tolist())
        return out

    def episode_keys(self) -> np.ndarray | None:
        """``(E,)`` bytes (``|S<w>``): the string key of each episode in ascending id order
        (sorted, unique); None unless the identity is ``string``."""
        scan = self._scanned()
        if scan.keys is None:
            return None
        keys = [scan.keys[r] for r in self._order()]
        return np.asarray(keys, dtype=f"S{max(1, max(len(k) for k in keys))}")

    def locate(self, episode_index: int) -> tuple[int, int, int]:
        """``(shard number, position in the shard, byte offset)`` of an episode's record."""
        scan = self._scanned()
        r = self._record(episode_index)
        return int(scan.shard[r]), int(scan.position[r]), int(scan.offset[r])

    def _record(self, episode_index: int) -> int:
        hit = np.flatnonzero(self._scanned().ids == int(episode_index))
        if hit.size == 0:
            raise SourceKeyError(f"{self.root}: no episode {episode_index} in split {self.split!r}")
        return int(hit[0])

    def tfds_ids(self) -> dict[str, int]:
        """TFDS's ``tfds_id`` of every record (``<shard file>__<position>``) -> episode id."""
        scan = self._scanned()
        return {
            f"{self.shards[int(s)].name}__{int(p)}": int(e)
            for s, p, e in zip(scan.shard, scan.position, scan.ids, strict=True)
        }

    def is_terminal(self, episode_index: int) -> bool:
        """Whether the episode ends in a terminal state (``is_terminal`` on its last step)."""
        return bool(self._scanned().terminal[self._record(episode_index)])

    def describe(self) -> dict:
        """A JSON-able summary: name, split, shards, keys."""
        return {
            "name": self.dataset_name,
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


def _is_numeric(feature: Any) -> bool:
    dtype = getattr(feature, "np_dtype", None)
    return not _is_image(feature) and dtype is not None and np.dtype(dtype).kind in "biuf"


def _describe(feature: Any) -> str:
    """``float32 (3,)``: a leaf's dtype and shape for messages."""
    if _is_image(feature):
        return "image"
    dtype = np.dtype(getattr(feature, "np_dtype", object))
    return f"{'text' if dtype.kind == 'O' else dtype} {tuple(getattr(feature, 'shape', ()))}"


def _dim_names(keys: Sequence[str], widths: Sequence[int]) -> tuple[str, ...]:
    """One label per action dim: the key, with ``[i]`` for vector keys."""
    names: list[str] = []
    for key, width in zip(keys, widths, strict=True):
        short = key[len("steps/") :] if key.startswith("steps/") else key
        names += [short] if width == 1 else [f"{short}[{i}]" for i in range(width)]
    return tuple(names)


def keys_digest(keys: Sequence[bytes]) -> str:
    """The fingerprint's digest of string episode keys (in id order)."""
    return hashlib.blake2b(b"\x00".join(keys), digest_size=20).hexdigest()


def encode_keys(keys: Sequence[bytes]) -> str:
    """String episode keys as the manifest stores them: NUL-joined, zlib, base64 text
    (paths share long prefixes: a few bytes per key)."""
    return base64.b64encode(zlib.compress(b"\x00".join(keys), 9)).decode("ascii")


def decode_keys(text: str, count: int, digest: str | None, where: str) -> list[bytes]:
    """Inverse of :func:`encode_keys`, checked: ``count`` sorted unique keys whose
    :func:`keys_digest` is ``digest``; ValueError naming ``where`` otherwise."""
    try:
        keys = zlib.decompress(base64.b64decode(text.encode("ascii"), validate=True)).split(b"\x00")
    except (ValueError, zlib.error) as exc:
        raise ValueError(f"{where}: the stored episode keys cannot be read ({exc})") from None
    if len(keys) != count or any(a >= b for a, b in zip(keys, keys[1:], strict=False)):
        raise ValueError(
            f"{where}: the stored episode keys are {len(keys)} values, expected {count} "
            "sorted unique ones (a damaged manifest)"
        )
    if digest is not None and keys_digest(keys) != digest:
        raise ValueError(f"{where}: the stored episode keys do not match the fingerprint")
    return keys


def _conventional_order(keys: Sequence[str]) -> list[str]:
    """Action fields in the usual order of a flat action (translation, rotation, gripper,
    the rest), episode-termination flags left out: the example an error message gives."""

    def rank(key: str) -> int:
        name = key.rsplit("/", 1)[-1].lower()
        for i, words in enumerate(_ACTION_ORDER):
            if any(w in name for w in words):
                return i
        return len(_ACTION_ORDER)

    kept = [k for k in keys if "terminate" not in k.rsplit("/", 1)[-1].lower()] or list(keys)
    return sorted(kept, key=lambda k: (rank(k), k))


_ACTION_ORDER = (
    ("world_vector", "translation", "position", "xyz", "delta_pos"),
    ("rotation", "orientation", "rot", "euler", "quat"),
    ("gripper",),
)
