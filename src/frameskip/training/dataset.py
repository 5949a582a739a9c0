"""The remapping dataset: same length and index space as the base, items from retained frames.

Item ``i`` (or ``(i, ratio)`` from :class:`FrameSkipBatchSampler`) maps to its episode and
timestep t; the first retained timestep >= t of that episode at the active ratio (else the
episode's last retained one) is loaded through ``base[...]``, so the base's transforms,
``delta_timestamps`` / action chunks and collation are unchanged. A retained frame is
therefore drawn in proportion to the gap before it. The model, loss and inference are
untouched.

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
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from frameskip.cache import Cache, CacheMismatchError
from frameskip.prune import check_ratio

RATIO_KEY = "frameskip.ratio"
TIMESTEP_KEY = "frameskip.timestep"
REMAPPED_TIMESTEP_KEY = "frameskip.remapped_timestep"
INDEX_KEY = "frameskip.index"
REMAPPED_INDEX_KEY = "frameskip.remapped_index"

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

    Items are the base's items (dicts) plus ``frameskip.ratio``, ``frameskip.timestep``
    (requested), ``frameskip.remapped_timestep`` (loaded), ``frameskip.index`` and
    ``frameskip.remapped_index`` (dataset positions). A base whose items are not dicts gives
    ``(item, metadata)``.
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
    ) -> None:
        self.base = base
        self.cache = cache if isinstance(cache, Cache) else Cache.load(cache)
        self.layout = EpisodeLayout.of(episodes) if episodes is not None else layout_of(base)
        self.ratio_map = {check_ratio(k): check_ratio(v) for k, v in (ratio_map or {}).items()}
        self.default_ratio = check_ratio(default_ratio)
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

            action_key = cache.manifest["dataset"].get("action_key") or "action"
            cache.check_compatible(source=open_source(root, action_key=action_key))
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
        """Retained frames at ``ratio`` as dataset positions (sorted) and each episode's last
        slot in that array."""
        if ratio not in self._kept:
            self._require_cached(ratio)
            cache, layout, rows = self.cache, self.layout, self._cache_rows
            frames, offsets = cache.retained_global(ratio)
            same_space = (
                rows.size == cache.episodes.size
                and np.array_equal(rows, np.arange(rows.size))
                and np.array_equal(layout.starts, cache.global_from)
            )
            if same_space:  # positions are the cache's global indices: share the mapped file
                kept = frames
                ends = np.asarray(offsets[1:]) - 1
            else:
                lo, hi = np.asarray(offsets[rows]), np.asarray(offsets[rows + 1])
                counts = hi - lo
                take = np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
                shift = np.repeat(layout.starts - cache.global_from[rows], counts)
                kept = np.asarray(frames[take], dtype=np.int64) + shift
                ends = np.cumsum(counts) - 1
            self._kept[ratio] = (kept, ends)
        return self._kept[ratio]

    def resolve_ratio(self, ratio: float) -> float:
        """This dataset's ratio for a schedule ratio (after ``ratio_map``)."""
        ratio = check_ratio(ratio)
        return self.ratio_map.get(ratio, ratio)

    def remap_index(self, index, ratio: float):
        """Dataset position(s) actually loaded for ``index`` at ``ratio``; vectorised."""
        if isinstance(index, (int, np.integer)):
            return self._remap_one(int(index), self.resolve_ratio(ratio))[0]
        ratio = self.resolve_ratio(ratio)
        idx = np.asarray(index, dtype=np.int64)
        if np.any((idx < 0) | (idx >= self._length)):
            bad = int(np.ravel(idx)[np.argmax(np.ravel((idx < 0) | (idx >= self._length)))])
            raise IndexError(f"index {bad} is out of range for a dataset of {self._length} items")
        if ratio == 1.0:
            return idx
        episode = np.searchsorted(self.layout.starts, idx, side="right") - 1
        kept, ends = self._kept_positions(ratio)
        # Query in the array's own dtype: a mixed-dtype searchsorted converts the whole
        # (memory-mapped) array on every call.
        slot = np.minimum(np.searchsorted(kept, idx.astype(kept.dtype), side="left"), ends[episode])
        return np.asarray(kept[slot], dtype=np.int64)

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

    # -- Dataset ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._length

    def __getitem__(self, item):
        if isinstance(item, tuple):
            index, ratio = item
        else:
            index, ratio = item, self.default_ratio
        index = int(index)
        if index < 0:
            index += self._length  # as a list would, so IndexError matches the base
        ratio = self.resolve_ratio(ratio)
        remapped, start = self._remap_one(index, ratio)
        sample = self.base[remapped]
        meta = {
            RATIO_KEY: ratio,
            TIMESTEP_KEY: index - start,
            REMAPPED_TIMESTEP_KEY: remapped - start,
            INDEX_KEY: index,
            REMAPPED_INDEX_KEY: remapped,
        }
        if isinstance(sample, dict):
            sample = dict(sample)
            sample.update(meta)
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
            d.check_ratios(ratios)

    def __getitem__(self, item):
        index, ratio = item if isinstance(item, tuple) else (item, None)
        index = int(index)
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} is out of range for a dataset of {len(self)} items")
        part = int(np.searchsorted(self.cumulative_sizes, index, side="right"))
        local = index - (self.cumulative_sizes[part - 1] if part else 0)
        child = self.datasets[part]
        return child[(local, child.default_ratio if ratio is None else ratio)]
