"""FrameSkip for tf.data trajectory pipelines (RLDS; Octo / OpenVLA-style loaders).

Trajectory-level pipelines map whole episodes (dicts of ``(T, ...)`` tensors) through
transforms such as action chunking and goal relabelling, then flatten them into frames,
shuffle and batch. FrameSkip enters as one more trajectory transform:

* :class:`TrajectoryRemap` gathers every per-step tensor at the remapped timesteps: step t
  becomes the first retained step >= t at the ratio, else the episode's last retained one
  (the same rule as the PyTorch ``FrameSkipDataset``). The trajectory keeps its length T,
  so a retained frame is served in proportion to the gap before it. Place it right after
  chunking (when each step already holds its own action chunk and goal), so every served
  step carries its true chunk; what follows it is unchanged.
* :func:`interleave_batches` / :func:`frameskip_batches` pick each batch from a full-frame
  or a pruned branch by the :class:`~frameskip.training.schedule.RatioSchedule` (warmup at
  r = 1.0, then 5 pruned : 1 full). The pattern depends on the batch number alone, so every
  host of a multi-host run picks the same branch at every step (the same ratio per global
  batch) and a resumed run continues it with ``start_step``.

TensorFlow is imported when these are used (``import frameskip`` does not import it). The
cache is used through its public API only.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from frameskip.cache import Cache
from frameskip.extras import require
from frameskip.prune import check_ratio
from frameskip.training.schedule import RatioSchedule

__all__ = [
    "FRAMESKIP_KEY",
    "EPISODE_KEY",
    "TrajectoryRemap",
    "episode_id_lookup",
    "frameskip_batches",
    "interleave_batches",
    "load_trajectories",
    "remapped_timesteps",
    "schedule_choices",
]

EPISODE_KEY = "frameskip_episode"
"""Trajectory key of the episode id (what :func:`load_trajectories` adds)."""
FRAMESKIP_KEY = "frameskip"
"""Trajectory key of the per-step ``ratio``, ``timestep``, ``remapped_timestep`` (T,) and
``episode`` that :class:`TrajectoryRemap` adds (``add_keys=True``)."""


def _tf():
    import os

    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return require("tensorflow", "rlds", "the tf.data integration")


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


class TrajectoryRemap:
    """``traj -> traj`` for ``dataset.map``: per-step tensors gathered at remapped timesteps.

    Args:
        cache: a :class:`frameskip.Cache` (or its path) built for the dataset.
        ratio: the retention ratio (must be cached); 1.0 leaves the steps in place.
        episode_key: where the trajectory holds its scalar int64 episode id (the cache's
            ids): a ``/``-separated key path, or a function ``traj -> id tensor``.
        exclude: top-level keys that are not per-step (never gathered).
        add_keys: add ``traj["frameskip"]`` with per-step ``ratio`` (float32),
            ``timestep``, ``remapped_timestep`` and ``episode`` (int64), so the frames
            served can be logged or checked downstream.
        source: if given, the cache must match its fingerprint (checked now).

    Every tensor of rank >= 1 outside ``exclude`` is gathered along its first axis, which
    must have the episode's cached length T; a trajectory whose length differs, or whose
    episode the cache does not hold, fails with an InvalidArgumentError naming FrameSkip.
    """

    def __init__(
        self,
        cache: Cache | str,
        ratio: float,
        *,
        episode_key: str | Callable[[Any], Any] = EPISODE_KEY,
        exclude: Sequence[str] = ("episode_metadata",),
        add_keys: bool = True,
        source: Any = None,
    ) -> None:
        self._tf = tf = _tf()
        self.cache = cache if isinstance(cache, Cache) else Cache.load(cache)
        if source is not None:
            self.cache.check_compatible(source)
        self.ratio = check_ratio(ratio)
        self.episode_key = episode_key
        self.exclude = tuple(exclude)
        self.add_keys = add_keys
        per_episode = remapped_timesteps(self.cache, self.ratio)
        lengths = np.asarray(self.cache.lengths, dtype=np.int64)
        splits = np.zeros(lengths.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=splits[1:])
        self._flat = tf.constant(np.concatenate(per_episode), dtype=tf.int64)
        self._splits = tf.constant(splits, dtype=tf.int64)
        self._table = tf.lookup.StaticHashTable(
            tf.lookup.KeyValueTensorInitializer(
                tf.constant(np.asarray(self.cache.episodes, dtype=np.int64)),
                tf.range(lengths.size, dtype=tf.int64),
            ),
            default_value=-1,
        )

    def _episode(self, traj):
        if callable(self.episode_key):
            return self.episode_key(traj)
        value = traj
        for part in self.episode_key.split("/"):
            value = value[part]
        return value

    def indices(self, episode):
        """``(T,)`` int64 remapped timesteps of ``episode`` (a scalar int64 tensor)."""
        tf = self._tf
        episode = tf.cast(episode, tf.int64)
        row = self._table.lookup(episode)
        check = tf.debugging.Assert(
            row >= 0, [f"FrameSkip: episode not in the cache {self.cache.path}:", episode]
        )
        with tf.control_dependencies([check]):
            return self._flat[self._splits[row] : self._splits[row + 1]]

    def __call__(self, traj: Mapping[str, Any]) -> dict:
        tf = self._tf
        episode = tf.cast(self._episode(traj), tf.int64)
        index = self.indices(episode)
        length = tf.shape(index, out_type=tf.int64)[0]

        def gather(path, x):
            if path and path[0] in self.exclude:
                return x
            x = tf.convert_to_tensor(x)
            if x.shape.rank == 0:
                return x
            steps = tf.shape(x, out_type=tf.int64)[0]
            message = (
                f"FrameSkip: {'/'.join(map(str, path))} has a different number of steps than "
                f"the episode in the cache {self.cache.path} (a cache of another dataset?); "
                "episode, steps, cached length:"
            )
            check = tf.debugging.Assert(tf.equal(steps, length), [message, episode, steps, length])
            with tf.control_dependencies([check]):
                return tf.gather(x, index)

        out = _map_with_paths(gather, dict(traj))
        if self.add_keys:
            out[FRAMESKIP_KEY] = {
                "ratio": tf.fill([length], tf.constant(self.ratio, tf.float32)),
                "timestep": tf.range(length, dtype=tf.int64),
                "remapped_timestep": index,
                "episode": tf.fill([length], episode),
            }
        return out


def _map_with_paths(fn, tree, path=()):
    """``fn(path, leaf)`` over a nested dict (paths are tuples of keys)."""
    if isinstance(tree, Mapping):
        return {k: _map_with_paths(fn, v, (*path, k)) for k, v in tree.items()}
    return fn(path, tree)


def schedule_choices(schedule: RatioSchedule, *, start_step: int = 0):
    """An endless ``tf.data.Dataset`` of int64: 1 where batch n (from ``start_step``'s first
    batch) is pruned, 0 where it is full-frame — ``schedule.ratio_for_batch(n) != 1``."""
    tf = _tf()
    if not isinstance(schedule, RatioSchedule):
        raise TypeError(f"schedule must be a RatioSchedule, got {type(schedule).__name__}")
    if isinstance(start_step, bool) or not isinstance(start_step, int) or start_step < 0:
        raise ValueError(f"start_step must be an integer >= 0, got {start_step!r}")
    accumulation = schedule.accumulation_steps
    warmup, pruned_batches = schedule.warmup_steps, schedule.pruned_batches
    cycle = schedule.pruned_batches + schedule.full_batches
    if float(schedule.pruned_ratio) == 1.0:  # the full-frame baseline: never pruned

        def choice(n):
            return tf.zeros([], tf.int64)

    else:

        def choice(n):
            after = n // accumulation - warmup
            cut = tf.math.floormod(tf.maximum(after, 0), cycle) < pruned_batches
            return tf.cast((after >= 0) & cut, tf.int64)

    return tf.data.Dataset.range(start_step * accumulation, np.iinfo(np.int64).max).map(choice)


def interleave_batches(full, pruned, schedule: RatioSchedule, *, start_step: int = 0):
    """Batches taken from ``full`` or ``pruned`` (both batched, same structure, endless:
    ``.repeat()`` them) in the schedule's order; deterministic, one batch per choice."""
    tf = _tf()
    return tf.data.Dataset.choose_from_datasets(
        [full, pruned], schedule_choices(schedule, start_step=start_step)
    )


def frameskip_batches(
    build: Callable[[TrajectoryRemap], Any],
    cache: Cache | str,
    schedule: RatioSchedule,
    *,
    start_step: int = 0,
    **remap_options: Any,
):
    """The scheduled batch stream from one pipeline recipe.

    ``build(remap)`` returns the batched, endless dataset of a pipeline that applies
    ``remap`` (a :class:`TrajectoryRemap`) among its trajectory transforms; it is called
    for the full-frame branch (ratio 1.0) and the pruned one (``schedule.pruned_ratio``).
    ``remap_options`` go to :class:`TrajectoryRemap`.
    """
    cache = cache if isinstance(cache, Cache) else Cache.load(cache)
    full = build(TrajectoryRemap(cache, 1.0, **remap_options))
    pruned = build(TrajectoryRemap(cache, schedule.pruned_ratio, **remap_options))
    return interleave_batches(full, pruned, schedule, start_step=start_step)


def episode_id_lookup(source) -> Callable[[Any], Any]:
    """For an :class:`~frameskip.sources.rlds.RLDSSource`: ``tfds_id -> episode id``.

    TFDS adds ``tfds_id`` (``<shard file>__<position>``) to each episode when read with
    ``tfds.ReadConfig(add_tfds_id=True)``; this maps it to the source's episode id (also
    with shuffled files). Unknown ids give -1 (which :class:`TrajectoryRemap` refuses).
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
):
    """An RLDS split as a ``tf.data.Dataset`` of trajectories (one per episode).

    Each trajectory holds the episode's ``steps`` batched into ``(T, ...)`` tensors at the
    top level (``action``, ``observation``, ``is_first``...), ``episode_metadata`` when the
    dataset has it, and ``frameskip_episode`` (the source's episode id: from
    ``tfds_id``, or the source's ``episode_key``). ``decoders`` / ``read_config`` go to
    ``builder.as_dataset`` (``add_tfds_id`` is always set).
    """
    tf = _tf()
    import tensorflow_datasets as tfds

    config = read_config or tfds.ReadConfig()
    config.add_tfds_id = True
    dataset = source.builder.as_dataset(
        split=source.split, shuffle_files=shuffle_files, decoders=decoders, read_config=config
    )
    lookup = episode_id_lookup(source) if source.episode_key is None else None
    key = source.episode_key

    def to_trajectory(episode):
        steps = episode["steps"].batch(np.iinfo(np.int32).max).get_single_element()
        traj = dict(steps)
        if "episode_metadata" in episode:
            traj["episode_metadata"] = episode["episode_metadata"]
        if lookup is not None:
            traj[EPISODE_KEY] = lookup(episode["tfds_id"])
        else:
            value = episode
            for part in key.split("/"):
                value = value[part]
            traj[EPISODE_KEY] = tf.cast(value, tf.int64)
        return traj

    return dataset.map(to_trajectory, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
