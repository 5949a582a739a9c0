"""FrameSkip for tf.data trajectory pipelines (RLDS; Octo / OpenVLA / dlimp-style loaders).

Trajectory-level pipelines map whole episodes (dicts of ``(T, ...)`` tensors) through
transforms such as action chunking and goal relabelling, then flatten them into frames,
shuffle and batch. FrameSkip enters as one more trajectory transform:

* :class:`TrajectoryRemap` gathers every per-step tensor at the remapped timesteps: step t
  becomes the first retained step >= t at the ratio, else the episode's last retained one
  (the same rule as the PyTorch ``FrameSkipDataset``). The trajectory keeps its length T,
  so a retained frame is served in proportion to the gap before it. Place it right after
  chunking (when each step already holds its own action chunk and goal), so every served
  step carries its true chunk; what follows it is unchanged. With ``decode=`` the named
  image tensors arrive encoded (TFDS ``SkipDecoding``, as dlimp reads them) and are decoded
  after the gather, once per distinct step: a pruned trajectory decodes about r of its
  images instead of all T.
* :func:`frameskip_batches` picks each batch from the full-frame or the pruned variant by
  the :class:`~frameskip.training.schedule.RatioSchedule` (warmup at r = 1.0, then 5
  pruned : 1 full). By default one reader serves the cycle: every flattened frame carries
  both variants (the pruned one decoded, the full one's images still encoded), one shuffle
  buffer holds them, and each batch keeps the variant its batch number asks for (decoding
  the full variant's images then). ``one_reader=False`` builds two pipelines instead
  (:func:`interleave_batches`: two readers, two shuffle buffers). The pattern depends on the
  batch number alone, so every host of a multi-host run serves the same ratio at every
  step (the same ratio per global batch) and a resumed run continues it with
  ``start_step``.

Episode identity: a trajectory is matched to its cached episode by the key the cache
records (``cache.manifest["dataset"]["episode_key"]``, see :class:`EpisodeIdentity`):
TFDS's ``tfds_id`` by default, or the fields scored with ``--episode-key`` (e.g.
``episode_metadata/file_path``), found where :func:`load_trajectories` or dlimp's
``from_rlds`` put them (``traj_metadata/...``, per step); a value the cache does not hold
fails with an error naming the key, the value and the split, never a silent association.

TensorFlow is imported when these are used (``import frameskip`` does not import it). The
cache is used through its public API only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from frameskip.cache import Cache
from frameskip.extras import require
from frameskip.prune import check_ratio
from frameskip.training.schedule import RatioSchedule

__all__ = [
    "EPISODE_KEY",
    "FRAMESKIP_KEY",
    "EpisodeIdentity",
    "OneReaderCycle",
    "TrajectoryRemap",
    "decode_image",
    "episode_id_lookup",
    "frameskip_batches",
    "interleave_batches",
    "load_trajectories",
    "remapped_timesteps",
    "schedule_choices",
]

EPISODE_KEY = "frameskip_episode"
"""Trajectory key of the source's episode id (what :func:`load_trajectories` adds)."""
FRAMESKIP_KEY = "frameskip"
"""Trajectory key of the per-step ``ratio``, ``timestep``, ``remapped_timestep`` (T,) and
``episode`` that :class:`TrajectoryRemap` adds (``add_keys=True``)."""
PRUNED_KEY, FULL_KEY = "frameskip_pruned", "frameskip_full"
"""The two variants of a frame in the one-reader cycle (:class:`OneReaderCycle`)."""


def _tf():
    import os

    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return require("tensorflow", "rlds", "the tf.data integration")


def _checked(value, condition, data: Sequence, summarize: int = 3):
    """``value`` once ``condition`` (a scalar bool tensor) holds; else an
    InvalidArgumentError whose text is ``data`` (strings and tensors, joined).

    Run eagerly (a trajectory remapped outside a pipeline) the check runs here and the
    error's text starts with FrameSkip's sentence; inside a ``tf.data`` pipeline it is an
    Assert op, and TensorFlow puts its own location before ``assertion failed: [...]``.
    """
    tf = _tf()
    if tf.executing_eagerly():
        if not bool(condition):
            raise tf.errors.InvalidArgumentError(
                None, None, " ".join(_shown(d, summarize) for d in data)
            )
        return value
    check = tf.debugging.Assert(condition, list(data), summarize=summarize)
    with tf.control_dependencies([check]):
        return tf.identity(value)


def _shown(item, summarize: int) -> str:
    """One part of an eager check's message: text as it is, a tensor's first values."""
    if isinstance(item, str):
        return item
    values = np.asarray(item).reshape(-1)
    shown = [v.decode(errors="replace") if isinstance(v, bytes) else str(v) for v in values]
    more = ", ..." if values.size > summarize else ""
    return ", ".join(shown[:summarize]) + more if values.size != 1 else shown[0]


def remapped_timesteps(cache: Cache, ratio: float) -> list[np.ndarray]:
    """Per cached episode (in ``cache.episodes`` order), ``(T,)`` int64: the timestep each
    step t is served from at ``ratio`` (first retained >= t, else the last retained)."""
    ratio = cache.resolve_ratio(check_ratio(ratio))  # within 1e-6; KeyError names the cached
    out = []
    for ep, length in zip(cache.episodes.tolist(), cache.lengths.tolist(), strict=True):
        retained = cache.retained(int(ep), ratio)
        if retained.size == 0:
            raise ValueError(f"cache {cache.path}: episode {ep} keeps no frame at ratio {ratio}")
        at = np.minimum(np.searchsorted(retained, np.arange(int(length))), retained.size - 1)
        out.append(retained[at].astype(np.int64))
    return out


# -- which cached episode a trajectory is -------------------------------------------------------


@dataclass(frozen=True)
class EpisodeIdentity:
    """What identifies an episode of a cache, read from its manifest.

    ``kind``: ``"tfds_id"`` (TFDS's ``<shard file>__<record>``), ``"integer"`` (one integer
    field whose values are the episode ids), ``"string"`` (text fields, or several fields
    joined by ``|``; the ids are their ranks) or ``"dataset"`` (a cache of another format:
    the dataset's own integer ids). ``key`` names it (``"tfds_id"`` or the fields joined by
    ``,``), ``fields`` lists the fields, ``split`` the split (or None). ``values`` holds,
    for ``tfds_id`` and ``string``, the (E,) key of each cached episode in
    ``cache.episodes`` order (bytes), else None.
    """

    kind: str
    key: str
    fields: tuple[str, ...]
    split: str | None
    values: list[bytes] | None

    @classmethod
    def of(cls, cache: Cache) -> EpisodeIdentity:
        """The identity ``cache`` records (checked against its fingerprint); ValueError
        when the record is damaged or, for an RLDS cache, missing (rebuild it)."""
        from frameskip.sources.rlds import decode_keys

        dataset = cache.manifest["dataset"]
        record = dataset.get("episode_key")
        split = dataset.get("split")
        where = f"cache {cache.path}"
        if record is None:
            if dataset.get("format") == "rlds":
                raise ValueError(
                    f"{where} records no episode key (built by an older FrameSkip); rebuild it "
                    "with `frameskip score DATASET --force` so trajectories can be matched by it"
                )
            return cls("dataset", "episode id", (), split, None)
        kind, key, fields = record["kind"], record["key"], tuple(record["fields"])
        episodes = np.asarray(cache.episodes, dtype=np.int64)
        if kind == "tfds_id":
            names = [
                f"{name}__{i}".encode() for name, n in record.get("shards", []) for i in range(n)
            ]
            if episodes.size and (episodes[0] < 0 or episodes[-1] >= len(names)):
                raise ValueError(
                    f"{where}: episode ids {int(episodes[0])}..{int(episodes[-1])} do not fit "
                    f"the {len(names)} records its shards list (a damaged manifest)"
                )
            return cls(kind, key, fields, split, [names[int(e)] for e in episodes])
        if kind == "string":
            digest = dataset.get("details", {}).get("episode_keys_sha")
            values = decode_keys(record.get("values_zlib", ""), int(episodes.size), digest, where)
            return cls(kind, key, fields, split, values)
        if kind == "integer" and len(fields) == 1:
            return cls(kind, key, fields, split, None)
        raise ValueError(f"{where}: unknown episode key record {record!r}")

    def describe(self) -> str:
        split = f" (split {self.split})" if self.split else ""
        return f"{self.key}{split}"


def _get(tree: Any, path: str):
    """``tree["a"]["b"]`` for ``"a/b"``; None when a part is missing."""
    node = tree
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _candidates(field: str) -> list[str]:
    """Where a field can sit in a trajectory: as read by :func:`load_trajectories`, by
    dlimp's ``from_rlds`` (episode fields under ``traj_metadata``, repeated per step;
    steps at the top level)."""
    if field == "tfds_id":
        return ["tfds_id", "traj_metadata/tfds_id"]
    if field.startswith("steps/"):
        return [field[len("steps/") :], field]
    return [field, f"traj_metadata/{field}"]


def _keys_of(tree: Any, prefix: str = "") -> list[str]:
    if not isinstance(tree, Mapping):
        return [prefix.rstrip("/")]
    return [k for key, v in tree.items() for k in _keys_of(v, f"{prefix}{key}/")]


class _Identify:
    """Trajectory -> row of its episode in the cache (an int64 scalar tensor), by the
    cache's episode key; TF assertions name FrameSkip, the key, the value and the split."""

    def __init__(self, cache: Cache, episode_key) -> None:
        tf = self._tf = _tf()
        self.cache = cache
        self.identity = identity = EpisodeIdentity.of(cache)
        if identity.kind == "dataset" and episode_key is None:
            raise ValueError(
                f"cache {cache.path} is not an RLDS cache: pass episode_key= (where the "
                "trajectory holds its integer episode id)"
            )
        self.episode_key = episode_key
        if isinstance(episode_key, (str, list, tuple)) and identity.kind != "dataset":
            self._check_paths([episode_key] if isinstance(episode_key, str) else episode_key)
        rows = tf.range(cache.num_episodes, dtype=tf.int64)
        if identity.values is None:
            keys = tf.constant(np.asarray(cache.episodes, dtype=np.int64))
        else:
            keys = tf.constant(identity.values, dtype=tf.string)
        self.table = tf.lookup.StaticHashTable(
            tf.lookup.KeyValueTensorInitializer(keys, rows), default_value=-1
        )

    def _check_paths(self, paths: Sequence[str]) -> None:
        """A path given for a field must end with that field's name (``episode_id`` for
        ``episode_metadata/episode_id``): another field (dlimp's ``_traj_index``, the
        reading position) would be matched silently. A function bypasses the check."""
        fields = self.identity.fields or ("tfds_id",)
        if len(paths) != len(fields):
            raise ValueError(
                f"FrameSkip: episode_key gives {len(paths)} paths, the cache's key "
                f"{self.identity.key!r} has {len(fields)} fields"
            )
        for path, field in zip(paths, fields, strict=True):
            if str(path).rsplit("/", 1)[-1] != field.rsplit("/", 1)[-1]:
                raise ValueError(
                    f"FrameSkip: episode_key {path!r} is not the field the cache identifies "
                    f"episodes by ({self.identity.describe()}): give the path of "
                    f"{field.rsplit('/', 1)[-1]!r} in the trajectory (or a function "
                    "traj -> value, to match a renamed field)"
                )

    def _fields(self, traj) -> list[tuple[str, Any]]:
        """``(path, tensor)`` of each key field in ``traj``; KeyError naming what is missing."""
        identity, given = self.identity, self.episode_key
        if callable(given):
            values = given(traj)
            values = list(values) if isinstance(values, (list, tuple)) else [values]
            return [(f"{identity.key} (episode_key function)", v) for v in values]
        if given is not None:
            paths = [given] if isinstance(given, str) else list(given)
            options = [[p] for p in paths]
        else:
            options = [_candidates(f) for f in (identity.fields or ("tfds_id",))]
        out = []
        for option in options:
            found = next((p for p in option if _get(traj, p) is not None), None)
            if found is None:
                raise KeyError(self._missing(option, traj))
            out.append((found, _get(traj, found)))
        return out

    def _missing(self, looked: list[str], traj) -> str:
        identity = self.identity
        hint = (
            " (read the episodes with tfds.ReadConfig(add_tfds_id=True), or score with "
            "--episode-key episode_metadata/file_path: dlimp and Octo keep that field)"
            if identity.kind == "tfds_id"
            else " (keep that field through your trajectory transforms, or pass "
            "episode_key= with where it is)"
        )
        return (
            f"FrameSkip: the trajectory holds no {' or '.join(repr(p) for p in looked)}; the "
            f"cache {self.cache.path} identifies episodes by {identity.describe()}{hint}; "
            f"the trajectory holds {', '.join(_keys_of(traj)[:40])}"
        )

    def _scalar(self, path: str, x):
        """A per-step (T,) key checked constant, reduced to its value; a scalar as is."""
        tf = self._tf
        x = tf.convert_to_tensor(x)
        if x.shape.rank is None or x.shape.rank > 1:
            raise ValueError(
                f"FrameSkip: episode key {path!r} has shape {x.shape}; expected a scalar or a "
                "per-step (T,) vector"
            )
        if x.shape.rank == 0:
            return x
        same = tf.reduce_all(tf.equal(x, x[:1]))
        message = (
            f"FrameSkip: episode key {path!r} is a per-step vector that is not constant "
            "over the trajectory (or empty); one trajectory must be one episode. Values:"
        )
        held = tf.logical_and(tf.size(x) > 0, same)
        return _checked(x, held, [message, x], summarize=8)[0]

    def value(self, traj):
        """The trajectory's key as the table holds it (int64 or string scalar)."""
        tf = self._tf
        fields = [(p, self._scalar(p, v)) for p, v in self._fields(traj)]
        kind = self.identity.kind
        if kind in ("integer", "dataset"):
            path, x = fields[0]
            if not x.dtype.is_integer:
                raise TypeError(
                    f"FrameSkip: episode key {path!r} is {x.dtype.name}; the cache identifies "
                    f"episodes by {self.identity.describe()}, an integer"
                )
            return tf.cast(x, tf.int64)
        parts = []
        for path, x in fields:
            if x.dtype == tf.string:
                parts.append(x)
            elif x.dtype.is_integer and kind == "string" and len(fields) > 1:
                parts.append(tf.strings.as_string(x))
            else:
                raise TypeError(
                    f"FrameSkip: episode key {path!r} is {x.dtype.name}; the cache identifies "
                    f"episodes by {self.identity.describe()} (text)"
                )
        return parts[0] if len(parts) == 1 else tf.strings.join(parts, separator="|")

    def row(self, traj):
        """(row in the cache, key value): the row asserted to exist."""
        value = self.value(traj)
        row = self.table.lookup(value)
        message = [
            f"FrameSkip: no episode of the cache {self.cache.path} has "
            f"{self.identity.describe()} =",
            value,
            "(a trajectory of another split or dataset, or a key changed by a transform)",
        ]
        return _checked(row, row >= 0, message), value


# -- decoding after the gather --------------------------------------------------------------


def decode_image(encoded):
    """The default image decoder: one encoded JPEG / PNG (a scalar string) -> (H, W, 3)
    uint8 (``tf.io.decode_image``)."""
    tf = _tf()
    return tf.io.decode_image(encoded, channels=3, expand_animations=False)


class _Decoders:
    """``{path: decoder}`` for encoded image tensors (any shape of strings); each decoder
    maps one scalar string to an image. ``None`` as a decoder: :func:`decode_image`."""

    def __init__(self, decode: Mapping[str, Callable | None] | Sequence[str] | None) -> None:
        tf = self._tf = _tf()
        if decode is None:
            decode = {}
        elif isinstance(decode, str):
            decode = {decode: None}
        elif not isinstance(decode, Mapping):
            decode = dict.fromkeys(decode)
        self.fns: dict[str, Callable] = {}
        self.specs: dict[str, Any] = {}
        for path, fn in decode.items():
            fn = fn or decode_image
            traced = tf.function(fn).get_concrete_function(tf.TensorSpec([], tf.string))
            out = traced.structured_outputs
            self.fns[path] = fn
            self.specs[path] = tf.TensorSpec(out.shape, out.dtype)

    def __bool__(self) -> bool:
        return bool(self.fns)

    def paths(self, traj) -> list[str]:
        for path in self.fns:
            if _get(traj, path) is None:
                raise KeyError(
                    f"FrameSkip: decode= names {path!r}, which the trajectory does not hold; "
                    f"it holds {', '.join(_keys_of(traj)[:40])}"
                )
        return list(self.fns)

    def decode(self, path: str, x):
        """Decode every string of ``x`` (shape S) into an (S, *image) tensor."""
        tf = self._tf
        x = tf.convert_to_tensor(x)
        if x.dtype != tf.string:
            raise TypeError(
                f"FrameSkip: decode= names {path!r}, a {x.dtype.name} tensor; it decodes "
                "encoded images (strings): read them with tfds.decode.SkipDecoding() "
                "(load_trajectories(..., decode_images=False))"
            )
        flat = tf.reshape(x, [-1])
        images = tf.map_fn(
            self.fns[path], flat, fn_output_signature=self.specs[path], parallel_iterations=64
        )
        shape = tf.concat([tf.shape(x), tf.shape(images)[1:]], axis=0)
        return tf.reshape(images, shape)


def _set(tree: dict, path: str, value) -> dict:
    """A copy of ``tree`` with ``path`` replaced (dicts along the path are copied)."""
    head, _, rest = path.partition("/")
    out = dict(tree)
    out[head] = _set(tree[head], rest, value) if rest else value
    return out


# -- the trajectory transform ---------------------------------------------------------------


class TrajectoryRemap:
    """``traj -> traj`` for ``dataset.map``: per-step tensors gathered at remapped timesteps.

    Args:
        cache: a :class:`frameskip.Cache` (or its path) built for the dataset.
        ratio: the retention ratio (must be cached); 1.0 leaves the steps in place.
        episode_key: None (the default): the trajectory is matched by the key the cache
            records (:class:`EpisodeIdentity`), looked up where :func:`load_trajectories`
            and dlimp put it. Else where the trajectory holds it: a ``/``-separated path
            ending with the field's name (a list of paths for a key of several fields), or
            a function ``traj -> tensor`` (tensors, one per field). Scalars and per-step
            ``(T,)`` vectors (checked constant) are accepted. A cache of another format
            needs it (its integer episode ids).
        exclude: top-level keys that are not per-step (never gathered).
        add_keys: add ``traj["frameskip"]`` with per-step ``ratio`` (float32),
            ``timestep``, ``remapped_timestep`` and ``episode`` (int64), so the frames
            served can be logged or checked downstream.
        source: if given, the cache must match its fingerprint (checked now).
        decode: paths of encoded image tensors (strings: ``(T,)``, or ``(T, window)`` after
            observation windowing) to decode after the gather, each distinct step once: a
            list of paths (decoded by :func:`decode_image`) or ``{path: fn}`` with ``fn``
            mapping one encoded image to a tensor (e.g. decode and resize).

    Every tensor of rank >= 1 outside ``exclude`` is gathered along its first axis, which
    must have the episode's cached length T; a trajectory whose length differs, or whose
    key the cache does not hold, fails with an InvalidArgumentError naming FrameSkip.
    """

    def __init__(
        self,
        cache: Cache | str,
        ratio: float,
        *,
        episode_key: str | Sequence[str] | Callable[[Any], Any] | None = None,
        exclude: Sequence[str] = ("episode_metadata",),
        add_keys: bool = True,
        source: Any = None,
        decode: Mapping[str, Callable | None] | Sequence[str] | None = None,
    ) -> None:
        self._tf = tf = _tf()
        self.cache = cache if isinstance(cache, Cache) else Cache.load(cache)
        if source is not None:
            self.cache.check_compatible(source)
        self.ratio = check_ratio(ratio)
        self.exclude = tuple(exclude)
        self.add_keys = add_keys
        self.identify = _Identify(self.cache, episode_key)
        self.decoders = _Decoders(decode)
        per_episode = remapped_timesteps(self.cache, self.ratio)
        lengths = np.asarray(self.cache.lengths, dtype=np.int64)
        splits = np.zeros(lengths.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=splits[1:])
        self._flat = tf.constant(np.concatenate(per_episode), dtype=tf.int64)
        self._splits = tf.constant(splits, dtype=tf.int64)
        self._episodes = tf.constant(np.asarray(self.cache.episodes, dtype=np.int64))

    @property
    def episode_key(self):
        return self.identify.episode_key

    def indices_of_row(self, row):
        """``(T,)`` int64 remapped timesteps of the episode in cache row ``row``."""
        return self._flat[self._splits[row] : self._splits[row + 1]]

    def indices(self, episode):
        """``(T,)`` int64 remapped timesteps of cached episode id ``episode`` (a scalar)."""
        tf = self._tf
        episode = tf.cast(episode, tf.int64)
        row = tf.searchsorted(self._episodes, episode[None])[0]
        row = tf.minimum(row, tf.size(self._episodes, out_type=tf.int64) - 1)
        found = tf.equal(tf.gather(self._episodes, row), episode)
        message = [f"FrameSkip: episode not in the cache {self.cache.path}:", episode]
        return self.indices_of_row(_checked(row, found, message))

    def locate(self, traj):
        """``(cache row, episode id, (T,) remapped timesteps)`` of a trajectory."""
        row, _ = self.identify.row(traj)
        return row, self._tf.gather(self._episodes, row), self.indices_of_row(row)

    def gather(self, traj: Mapping[str, Any], index, episode, *, decode: bool = True) -> dict:
        """Every per-step tensor of ``traj`` at ``index`` ((T,) steps), the images named by
        ``decode=`` decoded (each distinct step once) when ``decode``."""
        tf = self._tf
        length = tf.shape(index, out_type=tf.int64)[0]
        paths = set(self.decoders.paths(traj)) if self.decoders else set()
        if decode and paths:
            unique, position = tf.unique(index)
        else:
            unique = position = None

        def one(path, x):
            name = "/".join(map(str, path))
            if path and path[0] in self.exclude:
                return x
            x = tf.convert_to_tensor(x)
            if x.shape.rank == 0:
                return x
            steps = tf.shape(x, out_type=tf.int64)[0]
            message = (
                f"FrameSkip: {name} has a different number of steps than the episode in the "
                f"cache {self.cache.path} (a cache of another dataset?); episode, steps, "
                "cached length:"
            )
            x = _checked(x, tf.equal(steps, length), [message, episode, steps, length])
            if unique is not None and name in paths:
                decoded = self.decoders.decode(name, tf.gather(x, unique))
                return tf.gather(decoded, position)
            return tf.gather(x, index)

        return _map_with_paths(one, dict(traj))

    def metadata(self, index, episode, ratio: float) -> dict:
        tf = self._tf
        length = tf.shape(index, out_type=tf.int64)[0]
        return {
            "ratio": tf.fill([length], tf.constant(ratio, tf.float32)),
            "timestep": tf.range(length, dtype=tf.int64),
            "remapped_timestep": index,
            "episode": tf.fill([length], episode),
        }

    def __call__(self, traj: Mapping[str, Any]) -> dict:
        self.decoders.paths(traj)  # a missing image key fails before anything runs
        _, episode, index = self.locate(traj)
        out = self.gather(traj, index, episode)
        if self.add_keys:
            out[FRAMESKIP_KEY] = self.metadata(index, episode, self.ratio)
        return out


def _map_with_paths(fn, tree, path=()):
    """``fn(path, leaf)`` over a nested dict (paths are tuples of keys)."""
    if isinstance(tree, Mapping):
        return {k: _map_with_paths(fn, v, (*path, k)) for k, v in tree.items()}
    return fn(path, tree)


# -- the batch schedule ---------------------------------------------------------------------


def schedule_choices(schedule: RatioSchedule, *, start_step: int = 0):
    """An endless ``tf.data.Dataset`` of int64: 1 where batch n (from ``start_step``'s first
    batch) is pruned, 0 where it is full-frame — ``schedule.ratio_for_batch(n) != 1``."""
    tf = _tf()
    _check_schedule(schedule, start_step)
    first = start_step * schedule.accumulation_steps
    return tf.data.Dataset.range(first, np.iinfo(np.int64).max).map(_choice_fn(schedule))


def _check_schedule(schedule, start_step) -> None:
    if not isinstance(schedule, RatioSchedule):
        raise TypeError(f"schedule must be a RatioSchedule, got {type(schedule).__name__}")
    if isinstance(start_step, bool) or not isinstance(start_step, int) or start_step < 0:
        raise ValueError(f"start_step must be an integer >= 0, got {start_step!r}")


def _choice_fn(schedule: RatioSchedule):
    """``n -> 1`` (int64 tensor) where batch n is pruned, else 0."""
    tf = _tf()
    accumulation = schedule.accumulation_steps
    warmup, pruned_batches = schedule.warmup_steps, schedule.pruned_batches
    cycle = schedule.pruned_batches + schedule.full_batches
    never = float(schedule.pruned_ratio) == 1.0  # the full-frame baseline: never pruned

    def choice(n):
        if never:
            return tf.zeros([], tf.int64)
        after = n // accumulation - warmup
        cut = tf.math.floormod(tf.maximum(after, 0), cycle) < pruned_batches
        return tf.cast((after >= 0) & cut, tf.int64)

    return choice


def interleave_batches(full, pruned, schedule: RatioSchedule, *, start_step: int = 0):
    """Batches taken from ``full`` or ``pruned`` (both batched, same structure, endless:
    ``.repeat()`` them) in the schedule's order; deterministic, one batch per choice."""
    tf = _tf()
    return tf.data.Dataset.choose_from_datasets(
        [full, pruned], schedule_choices(schedule, start_step=start_step)
    )


class OneReaderCycle:
    """The trajectory transform and batch chooser of the one-reader cycle.

    ``cycle(traj)`` (a trajectory transform, in place of :class:`TrajectoryRemap`) returns
    ``{"frameskip_pruned": ..., "frameskip_full": ...}``: the trajectory's per-step tensors
    gathered at the pruned ratio's remapped timesteps (``decode=`` images decoded, each
    distinct step once) and as they are (images still encoded), each with its
    ``"frameskip"`` metadata; episode-level entries (rank 0, ``exclude``) are dropped, so
    the result flattens into frames directly. ``cycle.choose(batches, first_batch)`` keeps,
    for batch n, the variant the schedule asks for, and decodes the full variant's images
    when it is the one kept. Memory: one shuffle buffer whose frames hold the decoded pruned
    images and the encoded full ones.
    """

    def __init__(
        self,
        cache: Cache | str,
        schedule: RatioSchedule,
        *,
        decode: Mapping[str, Callable | None] | Sequence[str] | None = None,
        **remap_options: Any,
    ) -> None:
        self._tf = _tf()
        self.schedule = schedule
        self.pruned = TrajectoryRemap(cache, schedule.pruned_ratio, decode=decode, **remap_options)
        self.cache = self.pruned.cache
        self._choice = _choice_fn(schedule)

    def _per_step(self, tree: dict) -> dict:
        tf = self._tf

        def keep(path, x):
            return (
                not (path and path[0] in self.pruned.exclude)
                and tf.convert_to_tensor(x).shape.rank != 0
            )

        return _filter_with_paths(keep, tree)

    def __call__(self, traj: Mapping[str, Any]) -> dict:
        tf = self._tf
        remap = self.pruned
        remap.decoders.paths(traj)
        _, episode, index = remap.locate(traj)
        steps = self._per_step(dict(traj))
        pruned = remap.gather(steps, index, episode)
        pruned[FRAMESKIP_KEY] = remap.metadata(index, episode, remap.ratio)
        full = dict(steps)
        full[FRAMESKIP_KEY] = remap.metadata(
            tf.range(tf.size(index, out_type=tf.int64)), episode, 1.0
        )
        return {PRUNED_KEY: pruned, FULL_KEY: full}

    def decode_full(self, batch: dict) -> dict:
        """The full variant of a batch with its ``decode=`` images decoded."""
        out = batch
        for path in self.pruned.decoders.fns:
            out = _set(out, path, self.pruned.decoders.decode(path, _get(batch, path)))
        return out

    def choose(self, batches, first_batch: int = 0):
        """``batches`` (of pairs) -> batches of the variant batch n's ratio asks for."""
        tf = self._tf

        def pick(n, pair):
            return tf.cond(
                tf.equal(self._choice(n), 1),
                lambda: pair[PRUNED_KEY],
                lambda: self.decode_full(pair[FULL_KEY]),
            )

        return batches.enumerate(start=first_batch).map(pick, num_parallel_calls=tf.data.AUTOTUNE)


def _filter_with_paths(keep, tree, path=()):
    out = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            sub = _filter_with_paths(keep, v, (*path, k))
            if sub:
                out[k] = sub
        elif keep((*path, k), v):
            out[k] = v
    return out


def frameskip_batches(
    build: Callable[[Any], Any],
    cache: Cache | str,
    schedule: RatioSchedule,
    *,
    start_step: int = 0,
    one_reader: bool = True,
    decode: Mapping[str, Callable | None] | Sequence[str] | None = None,
    **remap_options: Any,
):
    """The scheduled batch stream from one pipeline recipe.

    ``build(transform)`` returns the batched, endless dataset of a pipeline that applies
    ``transform`` as its last trajectory transform (after chunking, before flattening).

    * ``one_reader=True`` (default): during warmup ``transform`` is a full-frame
      :class:`TrajectoryRemap`; then it is an :class:`OneReaderCycle`, whose pairs of
      frames the recipe shuffles and batches as frames, and each batch keeps the variant
      the schedule gives its number. One reader and one shuffle buffer at a time.
    * ``one_reader=False``: ``build`` is called for a full-frame and a pruned
      :class:`TrajectoryRemap`, two pipelines that :func:`interleave_batches` picks from.

    ``decode`` (paths of encoded images, see :class:`TrajectoryRemap`) and
    ``remap_options`` (``episode_key``, ``exclude``, ``source``...) go to the transforms.
    """
    _check_schedule(schedule, start_step)
    cache = cache if isinstance(cache, Cache) else Cache.load(cache)
    options = {"decode": decode, **remap_options}
    first = start_step * schedule.accumulation_steps
    if float(schedule.pruned_ratio) == 1.0:
        return build(TrajectoryRemap(cache, 1.0, **options))
    if not one_reader:
        full = build(TrajectoryRemap(cache, 1.0, **options))
        pruned = build(TrajectoryRemap(cache, schedule.pruned_ratio, **options))
        return interleave_batches(full, pruned, schedule, start_step=start_step)
    warmup = schedule.warmup_steps * schedule.accumulation_steps
    cycle = OneReaderCycle(cache, schedule, **options)
    cycled = cycle.choose(build(cycle), first_batch=max(first, warmup))
    if first >= warmup:
        return cycled
    full = build(TrajectoryRemap(cache, 1.0, **options))
    return full.take(warmup - first).concatenate(cycled)


# -- reading an RLDS split --------------------------------------------------------------------


def episode_id_lookup(source) -> Callable[[Any], Any]:
    """For an :class:`~frameskip.sources.rlds.RLDSSource`: ``tfds_id -> episode id``.

    TFDS adds ``tfds_id`` (``<shard file>__<position>``) to each episode when read with
    ``tfds.ReadConfig(add_tfds_id=True)``; this maps it to the source's episode id (also
    with shuffled files). Unknown ids give -1.
    """
    tf = _tf()
    ids = source.tfds_ids()
    table = tf.lookup.StaticHashTable(
        tf.lookup.KeyValueTensorInitializer(
            tf.constant(list(ids), dtype=tf.string),
            tf.constant(list(ids.values()), dtype=tf.int64),
        ),
        default_value=-1,
    )
    return table.lookup


def load_trajectories(
    source,
    *,
    shuffle_files: bool = False,
    decoders: Any = None,
    read_config: Any = None,
    decode_images: bool = True,
):
    """An RLDS split as a ``tf.data.Dataset`` of trajectories (one per episode).

    Each trajectory holds the episode's ``steps`` batched into ``(T, ...)`` tensors at the
    top level (``action``, ``observation``, ``is_first``...), every episode-level field as
    the dataset has it (``episode_metadata``, or the fields an ``rlds_base`` builder keeps
    beside ``steps``, such as ``episode_id``: what ``--episode-key`` can name), ``tfds_id``
    and ``frameskip_episode`` (the source's episode id). With
    ``decode_images=False`` the cameras stay encoded (``tfds.decode.SkipDecoding``), to be
    decoded after FrameSkip's gather (``decode=``). ``decoders`` / ``read_config`` go to
    ``builder.as_dataset`` (``add_tfds_id`` is always set).
    """
    tf = _tf()
    import tensorflow_datasets as tfds

    config = read_config or tfds.ReadConfig()
    config.add_tfds_id = True
    if not decode_images and decoders is None:
        decoders = {}
        for camera in source.camera_keys:
            node = decoders
            *parents, leaf = camera.split("/")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = tfds.decode.SkipDecoding()
    dataset = source.builder.as_dataset(
        split=source.split, shuffle_files=shuffle_files, decoders=decoders, read_config=config
    )
    lookup = episode_id_lookup(source)

    def to_trajectory(episode):
        steps = episode["steps"]
        if isinstance(steps, tf.data.Dataset):
            steps = steps.batch(np.iinfo(np.int32).max).get_single_element()
        traj = dict(steps)
        for name, value in episode.items():  # episode_metadata, or rlds_base's own fields
            if name == "steps":
                continue
            if name in traj:
                raise ValueError(
                    f"FrameSkip: {source.root}: episode field {name!r} has the name of a step "
                    "field; the trajectory cannot hold both (read it with builder.as_dataset)"
                )
            traj[name] = value
        traj[EPISODE_KEY] = lookup(episode["tfds_id"])
        return traj

    return dataset.map(to_trajectory, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
