"""The remapping dataset: same length and index space as the base, items from retained frames.

Item ``i`` (or ``(i, ratio)`` from :class:`FrameSkipBatchSampler`) maps to its episode and
timestep t; the first retained timestep >= t of that episode at the active ratio (else the
episode's last retained one) is loaded through ``base[...]``, so the base's transforms,
``delta_timestamps`` / action chunks and collation are unchanged. A retained frame is
therefore drawn in proportion to the gap before it. The model, loss and inference are
untouched. At ratio 1.0 without metadata an item *is* the base's item.

Optional metadata (``metadata=True``) travels as one small float64 tensor per item under
the key ``"frameskip"`` (a (B, 5) tensor in a batch), columns in :data:`METADATA_FIELDS`
order: ratio, requested timestep, loaded timestep, requested position, loaded position
(float64 holds every integer below 2**53 exactly). :func:`unpack_metadata` turns it into
named tensors.

Episode boundaries come from the base through a small protocol, checked in this order:

1. ``episodes=`` given to :class:`FrameSkipDataset`: an :class:`EpisodeLayout`;
2. ``base.frameskip_episodes()`` returning an :class:`EpisodeLayout` (or the tuple
   ``(episode_indices, starts, lengths)`` of (E,) int arrays, ``starts`` being dataset
   positions of each episode's frame 0);
3. a LeRobot ``LeRobotDataset`` (its ``episode_index`` / ``frame_index`` columns; also one
   restricted to a subset of episodes, whose positions differ from the global ``index``).
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch

from frameskip.cache import Cache
from frameskip.cache.format import CacheMismatchError, match_ratio
from frameskip.prune import check_ratio

METADATA_KEY = "frameskip"
RATIO_KEY = "frameskip.ratio"
TIMESTEP_KEY = "frameskip.timestep"
REMAPPED_TIMESTEP_KEY = "frameskip.remapped_timestep"
INDEX_KEY = "frameskip.index"
REMAPPED_INDEX_KEY = "frameskip.remapped_index"
METADATA_FIELDS = (RATIO_KEY, TIMESTEP_KEY, REMAPPED_TIMESTEP_KEY, INDEX_KEY, REMAPPED_INDEX_KEY)

PROTOCOL_HELP = (
    "FrameSkipDataset needs the base dataset's episode boundaries: pass "
    "episodes=EpisodeLayout(episode_indices, starts, lengths), or give the dataset a method "
    "frameskip_episodes() returning them (starts = dataset positions of each episode's "
    "frame 0), or use a lerobot LeRobotDataset"
)


@dataclass(frozen=True)
class EpisodeLayout:
    """Where each episode lies in a dataset's position space (all (E,) int64).

    Each episode occupies positions ``starts[e] .. starts[e] + lengths[e] - 1`` in frame
    order; episodes do not overlap.
    """

    episode_indices: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray

    @classmethod
    def of(cls, value: Any) -> EpisodeLayout:
        if isinstance(value, EpisodeLayout):
            return value
        ep, starts, lengths = (np.asarray(v, dtype=np.int64) for v in value)
        if not (ep.shape == starts.shape == lengths.shape) or ep.ndim != 1:
            raise ValueError("episode layout arrays must be 1-D and of equal length")
        order = np.argsort(starts, kind="stable")
        layout = cls(ep[order], starts[order], lengths[order])
        ends = layout.starts + layout.lengths
        if np.any(layout.lengths < 1) or np.any(layout.starts[1:] < ends[:-1]):
            raise ValueError("episode layout: episodes must be non-empty and must not overlap")
        return layout

    @classmethod
    def from_lerobot(cls, dataset: Any) -> EpisodeLayout:
        """Runs of equal ``episode_index`` in a LeRobotDataset's rows (its positions)."""
        table = dataset.hf_dataset.data
        episodes = table.column("episode_index").to_numpy().astype(np.int64)
        frames = table.column("frame_index").to_numpy().astype(np.int64)
        if episodes.size == 0:
            raise ValueError("the LeRobot dataset has no frames")
        cut = np.flatnonzero(np.diff(episodes) != 0) + 1
        starts = np.concatenate([[0], cut])
        lengths = np.diff(np.concatenate([starts, [episodes.size]]))
        expected = np.arange(episodes.size) - np.repeat(starts, lengths)
        if not np.array_equal(frames, expected):
            bad = int(episodes[np.argmax(frames != expected)])
            raise ValueError(
                f"LeRobot dataset episode {bad}: frame_index is not 0..T-1 in row order"
            )
        return cls.of((episodes[starts], starts, lengths))


def layout_of(base: Any) -> EpisodeLayout:
    """The base dataset's :class:`EpisodeLayout` through the protocol (module docstring)."""
    if hasattr(base, "frameskip_episodes"):
        return EpisodeLayout.of(base.frameskip_episodes())
    if hasattr(base, "hf_dataset") and hasattr(base, "meta"):
        return EpisodeLayout.from_lerobot(base)
    raise TypeError(f"{PROTOCOL_HELP}; got {type(base).__name__}")


def unpack_metadata(metadata: torch.Tensor) -> dict[str, torch.Tensor]:
    """Named columns of a ``"frameskip"`` metadata tensor ((5,) per item or (B, 5) batched).

    Returns ``{RATIO_KEY: float64, TIMESTEP_KEY, REMAPPED_TIMESTEP_KEY, INDEX_KEY,
    REMAPPED_INDEX_KEY: int64}``, each of shape () or (B,).
    """
    metadata = torch.as_tensor(metadata)
    if metadata.shape[-1:] != (len(METADATA_FIELDS),):
        raise ValueError(
            f"a frameskip metadata tensor has {len(METADATA_FIELDS)} columns "
            f"({', '.join(METADATA_FIELDS)}); got shape {tuple(metadata.shape)}"
        )
    out = {RATIO_KEY: metadata[..., 0].to(torch.float64)}
    for column, key in enumerate(METADATA_FIELDS[1:], start=1):
        out[key] = metadata[..., column].to(torch.int64)
    return out


class FrameSkipDataset(torch.utils.data.Dataset):
    """Wraps ``base`` so that item ``(i, ratio)`` loads the retained frame for position i.

    Args:
        base: a map-style dataset (LeRobotDataset or one following the protocol).
        cache: a :class:`frameskip.Cache` (or its path) built for the base's data.
        episodes: the base's layout, when it cannot report one itself.
        ratio_map: ``{schedule ratio: this dataset's ratio}``, e.g. ``{0.2: 0.3}`` in a
            mixture where this dataset should be pruned less; identity by default.
        schedule: if given, its ratios must be cached (checked now, not mid-training).
        default_ratio: ratio of a plain integer index (default 1.0: the base unchanged).
        verify: for a LeRobotDataset, compare the dataset's fingerprint with the cache's
            (reads the action column once); always compare episode lengths.
        metadata: add the ``"frameskip"`` metadata tensor (module docstring) to every item.
            Off by default: the wrapper is then invisible (at r = 1.0 an item equals the
            base's, key for key), nothing extra crosses from the DataLoader workers, and
            LeRobot's preprocessor would drop an unknown key anyway; the batch's ratio is
            known from the sampler (``FrameSkipBatchSampler.ratio_of_batch``). Turn it on to
            log which frames were loaded.
        frames: a retained-frame store (:class:`frameskip.framestore.FrameStore` or its
            path, from ``frameskip materialize``) for a LeRobotDataset base: images of
            pruned items come from it instead of the video decoder when it holds them,
            and items are assembled from numpy copies of the dataset's columns
            (:class:`frameskip.framestore.LeRobotRows`; full-frame items too, their frames
            decoded by LeRobot as before).

    Indexing follows the base: an integer (also negative, numpy or 0-d torch integer), a
    slice (a list of items) or ``(index, ratio)``; a bad index raises the base's own error.
    ``__getitems__`` loads a whole batch (what ``torch.utils.data`` calls with a batch
    sampler): one vectorised remap, then the base's own ``__getitems__`` when it has one.
    A base whose items are not dicts gives ``(item, metadata)`` with metadata on.

    Before a process (the main one, or each DataLoader worker) serves its first item, the
    cache's and the store's files are checked to be the very files that were verified,
    unchanged (:meth:`frameskip.Cache.check_unchanged`); a cache a worker could not reopen
    (rebuilt or changed since it was pickled) is refused there too. The error names the
    file and what changed, and a DataLoader re-raises it in the main process.
    """

    def __init__(
        self,
        base: Any,
        cache: Cache | str,
        *,
        episodes: EpisodeLayout | Sequence | None = None,
        ratio_map: dict[float, float] | None = None,
        schedule: Any = None,
        default_ratio: float = 1.0,
        verify: bool = True,
        metadata: bool = False,
        frames: Any = None,
    ) -> None:
        self.base = base
        self.cache = cache if isinstance(cache, Cache) else Cache.load(cache)
        self.layout = EpisodeLayout.of(episodes) if episodes is not None else layout_of(base)
        self.ratio_map = {check_ratio(k): check_ratio(v) for k, v in (ratio_map or {}).items()}
        self.default_ratio = check_ratio(default_ratio)
        self.metadata = bool(metadata)
        self._length = len(base)
        last = self.layout.starts[-1] + self.layout.lengths[-1]
        if last > self._length:
            raise ValueError(
                f"episode layout reaches position {int(last)} but the dataset has {self._length}"
            )
        self._cache_rows = self._match_cache(verify)
        self._kept: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._starts = self.layout.starts.tolist()  # for bisect on the per-item path
        self.check_ratios([self.default_ratio])
        if schedule is not None:
            self.check_ratios(schedule.ratios)
        self.store = None
        if frames is not None:
            from frameskip.framestore import StoreServer

            self.store = StoreServer(frames, base, self.cache)
        self._checked_in: int | None = None  # the process whose first item checked the files

    def check_files(self) -> None:
        """Raise CacheError / StoreError unless the cache's (and frame store's) files are the
        files they verified, unchanged; done once per process before its first item."""
        self.cache.check_unchanged()
        if self.store is not None:
            self.store.store.check_unchanged()
        self._checked_in = os.getpid()

    # -- validation ---------------------------------------------------------------------------
    def _match_cache(self, verify: bool) -> np.ndarray:
        cache, layout = self.cache, self.layout
        rows = np.searchsorted(cache.episodes, layout.episode_indices)
        rows = np.minimum(rows, cache.episodes.size - 1)
        missing = cache.episodes[rows] != layout.episode_indices
        if missing.any():
            ep = int(layout.episode_indices[np.argmax(missing)])
            raise CacheMismatchError(
                f"episode {ep} of the dataset is not in the cache {cache.path}; "
                "the cache was built for another dataset"
            )
        wrong = cache.lengths[rows] != layout.lengths
        if wrong.any():
            i = int(np.argmax(wrong))
            raise CacheMismatchError(
                f"episode {int(layout.episode_indices[i])} has {int(layout.lengths[i])} frames in "
                f"the dataset but {int(cache.lengths[rows[i]])} in the cache {cache.path}; the "
                "cache was built for another dataset (rebuild it with `frameskip score --force`)"
            )
        root = getattr(self.base, "root", None)
        if verify and root is not None and hasattr(self.base, "meta"):
            from frameskip.sources import open_source

            recorded = cache.manifest["dataset"]
            kw = {"action_key": recorded.get("action_key") or "action"}
            if recorded.get("subset"):  # a cache of some episodes: fingerprint those alone
                kw["episodes"] = cache.episodes.tolist()
            cache.check_compatible(source=open_source(root, **kw))
        return rows

    def check_ratios(self, ratios: Iterable[float]) -> None:
        """Raise KeyError if a (mapped) ratio is not cached, naming the cached ones."""
        for ratio in ratios:
            self._require_cached(self.resolve_ratio(ratio))

    def _require_cached(self, ratio: float) -> None:
        if ratio not in self.cache.ratios:
            raise KeyError(
                f"ratio {ratio} is not in the cache {self.cache.path} (cached: "
                f"{self.cache.ratios}); add it with `frameskip score --ratios ...`"
            )

    # -- remapping ----------------------------------------------------------------------------
    def _kept_positions(self, ratio: float) -> tuple[np.ndarray, np.ndarray]:
        """Retained frames at ``ratio`` as dataset positions (sorted, (K,) int64) and each
        episode's last slot in that array ((E,) int64)."""
        if ratio not in self._kept:
            self._require_cached(ratio)
            view = self.cache.view(ratio)
            rows = self._cache_rows
            lo, hi = view.offsets[rows], view.offsets[rows + 1]
            counts = hi - lo
            first = np.cumsum(counts) - counts
            take = np.repeat(lo - first, counts) + np.arange(int(counts.sum()))
            kept = view.indices[take] + np.repeat(self.layout.starts, counts)
            self._kept[ratio] = (kept.astype(np.int64), np.cumsum(counts) - 1)
        return self._kept[ratio]

    def resolve_ratio(self, ratio: float) -> float:
        """This dataset's ratio for a schedule ratio (after ``ratio_map``), as cached: ratios
        match within 1e-6, so one read back from a float32 tensor is found."""
        ratio = check_ratio(ratio)
        mapped = match_ratio(ratio, self.ratio_map)
        ratio = self.ratio_map[mapped] if mapped is not None else ratio
        return match_ratio(ratio, self.cache.ratios) or ratio

    def remap_index(self, index, ratio: float):
        """Dataset position(s) actually loaded for ``index`` at ``ratio``; vectorised."""
        if isinstance(index, (int, np.integer)):
            return self._remap_one(int(index), self.resolve_ratio(ratio))[0]
        idx = np.asarray(index, dtype=np.int64)
        out_of_range = (idx < 0) | (idx >= self._length)
        if np.any(out_of_range):
            bad = int(np.ravel(idx)[np.argmax(np.ravel(out_of_range))])
            raise IndexError(f"index {bad} is out of range for a dataset of {self._length} items")
        return self._remap_array(idx, self.resolve_ratio(ratio))

    def _remap_array(self, idx: np.ndarray, ratio: float) -> np.ndarray:
        if ratio == 1.0:
            return idx
        episode = np.searchsorted(self.layout.starts, idx, side="right") - 1
        kept, ends = self._kept_positions(ratio)
        slot = np.minimum(np.searchsorted(kept, idx, side="left"), ends[episode])
        return kept[slot]

    def _remap_one(self, index: int, ratio: float) -> tuple[int, int]:
        """(loaded position, start of its episode) for one position: the per-item path
        (binary searches with ``bisect``; no per-call array allocation)."""
        if not 0 <= index < self._length:
            raise IndexError(f"index {index} is out of range for a dataset of {self._length} items")
        episode = bisect.bisect_right(self._starts, index) - 1
        start = self._starts[episode]
        if ratio == 1.0:
            return index, start
        kept, ends = self._kept_positions(ratio)
        slot = min(bisect.bisect_left(kept, index), int(ends[episode]))
        return int(kept[slot]), start

    # -- indexing as the base does it -----------------------------------------------------------
    def _split(self, item) -> tuple[Any, float]:
        if isinstance(item, tuple):
            if len(item) != 2:
                raise TypeError(
                    f"a FrameSkipDataset item is an index or (index, ratio), got a tuple of "
                    f"{len(item)}"
                )
            return item
        return item, self.default_ratio

    def _position(self, index) -> int:
        """The position of an integer index (negative counts from the end); any other index
        raises the base's own error for it (TypeError / IndexError if the base has none)."""
        if isinstance(index, (int, np.integer)) and not isinstance(index, bool):
            value = int(index)
        elif (
            isinstance(index, torch.Tensor)
            and index.ndim == 0
            and not (index.is_floating_point() or index.is_complex() or index.dtype == torch.bool)
        ):
            value = int(index)
        else:
            self._raise_as_base(
                index,
                TypeError(
                    f"a FrameSkipDataset index is an integer or a slice, got {type(index).__name__}"
                ),
            )
        position = value + self._length if value < 0 else value
        if not 0 <= position < self._length:
            self._raise_as_base(
                value,
                IndexError(f"index {value} is out of range for a dataset of {self._length} items"),
            )
        return position

    def _raise_as_base(self, index, fallback: Exception):
        """Raise what ``base[index]`` raises; ``fallback`` if it accepts the index."""
        try:
            self.base[index]
        except Exception as error:  # noqa: BLE001 - the base's own error, whatever it is
            raise error from None
        raise fallback

    # -- Dataset ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._length

    def __getitem__(self, item):
        if self._checked_in != os.getpid():
            self.check_files()
        index, ratio = self._split(item)
        if isinstance(index, slice):
            positions = range(*index.indices(self._length))
            return self.__getitems__([(i, ratio) for i in positions]) if positions else []
        position = self._position(index)
        ratio = self.resolve_ratio(ratio)
        if ratio == 1.0 and not self.metadata and self.store is None:
            return self.base[position]
        remapped, start = self._remap_one(position, ratio)
        sample = self._load([remapped])[0]
        if not self.metadata:
            return sample
        meta = torch.tensor(
            [ratio, position - start, remapped - start, position, remapped], dtype=torch.float64
        )
        return self._with_metadata(sample, meta)

    def __getitems__(self, items: Sequence) -> list:
        """Items of a whole batch (``int``s or ``(index, ratio)`` pairs), in order."""
        if self._checked_in != os.getpid():
            self.check_files()
        pairs = [self._split(item) for item in items]
        positions = np.fromiter((self._position(i) for i, _ in pairs), np.int64, len(pairs))
        ratios = [self.resolve_ratio(r) for _, r in pairs]
        remapped = positions.copy()
        for ratio in set(ratios) - {1.0}:
            sel = np.fromiter((r == ratio for r in ratios), bool, len(ratios))
            remapped[sel] = self._remap_array(positions[sel], ratio)
        samples = self._load(remapped.tolist())
        if not self.metadata:
            return samples
        starts = self.layout.starts[np.searchsorted(self.layout.starts, positions, "right") - 1]
        meta = torch.from_numpy(
            np.stack(
                [
                    np.asarray(ratios, dtype=np.float64),
                    positions - starts,
                    remapped - starts,
                    positions,
                    remapped,
                ],
                axis=1,
            ).astype(np.float64)
        )
        return [self._with_metadata(s, m) for s, m in zip(samples, meta)]

    def _load(self, positions: list[int]) -> list:
        """The base's items at ``positions``; images the store holds come from it."""
        if self.store is not None:
            return self.store.items(positions)
        return self._fetch(positions)

    def _fetch(self, positions: list[int]) -> list:
        many = getattr(self.base, "__getitems__", None)
        if many is not None and len(positions) > 1:
            return list(many(positions))
        base = self.base
        return [base[p] for p in positions]

    @staticmethod
    def _with_metadata(sample, meta: torch.Tensor):
        if isinstance(sample, dict):
            sample = dict(sample)
            sample[METADATA_KEY] = meta
            return sample
        return sample, meta

    # -- forwarding, pickling -----------------------------------------------------------------
    def __getattr__(self, name: str):
        # Forward .meta, .episodes, .num_frames, .fps, ... to the base (LeRobot's trainer
        # reads them).
        if name.startswith("_") or name in ("base",):
            raise AttributeError(name)
        return getattr(self.base, name)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_kept"] = {}  # recomputed lazily in the worker from the memory-mapped cache
        state["_checked_in"] = None  # the receiving process checks before its first item
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)


class FrameSkipConcatDataset(torch.utils.data.ConcatDataset):
    """A mixture of FrameSkipDatasets, each with its own cache and ``ratio_map``.

    Item ``(i, ratio)`` goes to the dataset holding position i, which applies its own
    ratio. Sampling weights over the concatenated index space work unchanged.
    """

    def __init__(self, datasets: Sequence[FrameSkipDataset]) -> None:
        for d in datasets:
            if not isinstance(d, FrameSkipDataset):
                raise TypeError(f"expected FrameSkipDataset parts, got {type(d).__name__}")
        super().__init__(datasets)

    def check_ratios(self, ratios: Iterable[float]) -> None:
        ratios = list(ratios)
        for d in self.datasets:
            cast(FrameSkipDataset, d).check_ratios(ratios)

    def __getitem__(self, item):
        index, ratio = item if isinstance(item, tuple) else (item, None)
        if isinstance(index, slice):
            return [
                self[(i, ratio) if ratio is not None else i]
                for i in range(*index.indices(len(self)))
            ]
        if isinstance(index, bool) or not isinstance(index, (int, np.integer, torch.Tensor)):
            raise TypeError(f"a dataset index is an integer or a slice, got {type(index).__name__}")
        index = int(index)
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} is out of range for a dataset of {len(self)} items")
        part = int(np.searchsorted(self.cumulative_sizes, index, side="right"))
        local = index - (self.cumulative_sizes[part - 1] if part else 0)
        child = self.datasets[part]
        return child[(local, child.default_ratio if ratio is None else ratio)]
