"""The loaded cache: a read-only, memory-mapped, verified store of scores and retained views.

:meth:`Cache.load` opens the generation ``CURRENT`` names and checks it before handing out
a single frame (``verify=`` chooses how much; see :data:`VERIFY_LEVELS`). Arrays are
memory-mapped read-only, so DataLoader workers share pages; a cache pickles by path.

What was verified stays what is served: every array file's identity (device, inode, size,
modification and change times; :mod:`frameskip.fileid`) is recorded when it is verified,
through a descriptor kept beside its memory map, and :meth:`Cache.check_unchanged`
compares it again (the training dataset does before a process serves its first item). A
pickled cache carries the identities; the process that unpickles it reopens the files by
path and refuses them unless they are the same files, unchanged.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.cache.format import (
    MANIFEST,
    SCORE_FIELDS,
    CacheError,
    CacheMismatchError,
    array_dtype,
    array_names,
    check_real_dir,
    fd_checksum,
    follow_pointer,
    match_ratio,
    open_no_follow,
    ratio_key,
    read_manifest,
)
from frameskip.config import FrameSkipConfig, resolve_config
from frameskip.fileid import FileIdentity, OpenFiles
from frameskip.prune import RetainedView, prune_batch, target_counts
from frameskip.scoring import FrameScores
from frameskip.segments import Segments
from frameskip.selection import SELECTIONS, has_forced_set
from frameskip.sources.base import diff_fingerprint_details, fingerprint_from_details
from frameskip.validation import check_ratio

VERIFY_LEVELS = ("full", "structure", "headers")
"""What :meth:`Cache.load` checks.

* ``headers`` (O(1): no array is read): the manifest schema, that every array file is a
  regular file (no links), its size, dtype and shape as the manifest records them and
  consistent with the other arrays'. The values are not checked: a file rewritten with
  the same size and header loads. For a cache already verified by another process (a
  DataLoader worker reopening its parent's cache, refused if it was rebuilt since or if
  any file is not the very file its parent verified, unchanged).
* ``structure`` (adds, vectorised, O(E) + O(N)): the episode tables (ids ascending, lengths
  summing to the frame count, disjoint ranges), offsets monotone and ending at the frame
  count, retained frames ascending within each episode and inside its range, every
  episode's retained count equal to what the pruning rule gives (``K_r``, or its
  forced-set size), achieved ratios, finite scores in their ranges.
* ``full`` (the default; adds): every array's xxh3-128 checksum against the manifest.
"""

_CHUNK = 1 << 22  # elements per step of the O(N) checks: bounded temporaries


@dataclass
class BuildTimings:
    """Seconds spent per stage of a build."""

    read: float = 0.0
    score: float = 0.0
    write: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def total(self) -> float:
        return self.read + self.score + self.write + sum(self.extra.values())


@dataclass(frozen=True)
class _RatioArrays:
    frames: np.ndarray  # (M,) global indices
    offsets: np.ndarray  # (E + 1,) int64
    achieved: np.ndarray  # (E,) float64
    stored: bool = True  # False: pruned in memory by with_ratios, not on disk


class Cache:
    """A loaded cache (use :meth:`load` or :meth:`build`, not the constructor).

    ``episodes``, ``lengths``, ``global_from`` are (E,) int64 read-only arrays; ``path`` is
    the cache directory the user named, ``generation_path`` the build actually read.

    A cache that cannot be reopened where it is unpickled (rebuilt, or a file changed since
    the sending process verified it) unpickles as a *refused* cache: every use raises the
    :class:`CacheError` that says why, so a DataLoader worker reports it from its first
    item (re-raised in the main process) instead of dying while it starts.
    """

    def __init__(
        self,
        path: Path,
        generation: str,
        manifest: dict,
        arrays: dict[str, np.ndarray],
        extra: dict[float, _RatioArrays] | None = None,
        timings: BuildTimings | None = None,
        files: OpenFiles | None = None,
    ):
        self.path = Path(path)
        self.generation = generation
        self.manifest = manifest
        self.timings = timings
        self._files = files if files is not None else OpenFiles()
        self.episodes: np.ndarray = arrays["episodes"]
        self.lengths: np.ndarray = arrays["lengths"]
        self.global_from: np.ndarray = arrays["global_from"]
        self._arrays = arrays
        self._score_arrays = {f: arrays[f"scores/{f}"] for f in SCORE_FIELDS}
        self._ratio_arrays: dict[float, _RatioArrays] = {}
        for ratio in manifest["ratios"]:
            key = ratio_key(ratio)
            self._ratio_arrays[float(ratio)] = _RatioArrays(
                frames=arrays[f"ratios/{key}/frames"],
                offsets=arrays[f"ratios/{key}/offsets"],
                achieved=arrays[f"ratios/{key}/achieved"],
            )
        self._ratio_arrays.update(extra or {})
        self._views: dict[float, RetainedView] = {}

    @cached_property
    def _episode_offsets(self) -> np.ndarray:
        """(E + 1,) int64: episode e's frames are ``[offsets[e], offsets[e + 1])`` of the
        flat score arrays (computed on first use, so that opening stays O(1))."""
        offsets = np.zeros(self.lengths.size + 1, dtype=np.int64)
        np.cumsum(self.lengths, out=offsets[1:])
        return offsets

    @property
    def generation_path(self) -> Path:
        return self.path / self.generation

    # -- pickling: by path, so a spawned worker maps the files again --------------------------
    def __getstate__(self) -> dict:
        if "_refusal" in self.__dict__:
            return self.__dict__["_state"]
        extra = {r: a for r, a in self._ratio_arrays.items() if not a.stored}
        return {
            "path": str(self.path),
            "build_id": self.build_id,
            "extra": extra,
            "files": self._files.identities(),
        }

    def __setstate__(self, state: dict) -> None:
        try:
            loaded = Cache.load(state["path"], verify="headers")
            if loaded.build_id != state["build_id"]:
                raise CacheError(
                    f"cache {state['path']} was rebuilt since this object was pickled (build "
                    f"{state['build_id']}, now {loaded.build_id}); load it again"
                )
            for name, sent in state.get("files", {}).items():
                now = loaded._files.identities()[name]
                if not sent.same(now):
                    loaded._judge(name, sent, now, "it was verified by the process that pickled it")
        except (CacheError, OSError) as err:
            self.__dict__.update(path=Path(state["path"]), _state=state, _refusal=str(err))
            return
        loaded._ratio_arrays.update(state["extra"])
        self.__dict__.update(loaded.__dict__)

    def __getattr__(self, name: str):
        refusal = self.__dict__.get("_refusal")
        if refusal is not None and not name.startswith("__"):  # protocol probes stay probes
            raise CacheError(refusal)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # -- the files stay the files that were verified ------------------------------------------
    def check_unchanged(self) -> None:
        """Raise :class:`CacheError` if an array file this cache maps is not the file it
        verified, unchanged: same device and inode, size, modification and change times.

        O(number of files) ``fstat`` calls on the descriptors kept beside the memory maps,
        so it checks the inodes actually mapped (also in a forked worker, and after a
        rebuild replaced the generation: this object keeps serving the one it verified).
        A change of the change time alone is a link added or removed (a new generation
        sharing the file, the old one deleted), accepted; with the link count unchanged
        (permissions changed, or a rewrite with its modification time set back) the file's
        checksum is compared again. Also raises the refusal of a refused cache.
        """
        refusal = self.__dict__.get("_refusal")
        if refusal is not None:
            raise CacheError(refusal)
        for name, recorded, now in self._files.changed():
            self._judge(name, recorded, now, "it was verified")
            self._files.accept(name, now)

    def _judge(self, name: str, recorded: FileIdentity, now: FileIdentity, since: str) -> None:
        """Accept the change of ``name`` from ``recorded`` to ``now`` or raise CacheError."""
        where = f"{self.generation}/{name}"
        expected = self.manifest["files"][name]["xxh3_128"]
        label = f"cache {self.path}: {where}"
        problem = self._files.unexplained(name, recorded, now, expected, label)
        if problem is not None:
            raise CacheError(
                f"cache {self.path} changed since {since}: {where}: {problem}; a memory map of "
                "it would not serve the bytes that were verified; load the cache again "
                "(Cache.load) to verify what it holds now, or rebuild it with "
                "`frameskip score --force`"
            )

    # -- facts --------------------------------------------------------------------------------
    @property
    def ratios(self) -> list[float]:
        """Ratios with views (ascending); others via :meth:`with_ratios`."""
        return sorted(self._ratio_arrays)

    @property
    def build_id(self) -> str:
        return self.manifest["build_id"]

    @property
    def config(self) -> FrameSkipConfig:
        return FrameSkipConfig.from_dict(self.manifest["config"])

    @property
    def config_hash(self) -> str:
        return self.manifest["config_hash"]

    @property
    def fingerprint(self) -> str:
        return self.manifest["dataset"]["fingerprint"]

    @property
    def num_frames(self) -> int:
        return int(self._score_arrays["combined"].shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episodes.size)

    @property
    def failures(self) -> list[dict]:
        return list(self.manifest["failures"])

    def __repr__(self) -> str:
        if "_refusal" in self.__dict__:
            return f"<Cache {str(self.path)!r} refused: {self.__dict__['_refusal']}>"
        return (
            f"<Cache {str(self.path)!r} episodes={self.num_episodes} frames={self.num_frames} "
            f"ratios={self.ratios} config={self.config_hash}>"
        )

    # -- lookups ------------------------------------------------------------------------------
    def resolve_ratio(self, ratio: float) -> float:
        """The cached ratio equal to ``ratio`` within 1e-6 (so 0.2 read back from float32
        matches 0.2); KeyError naming the cached ratios."""
        ratio = check_ratio(float(ratio) if isinstance(ratio, np.floating) else ratio)
        found = match_ratio(ratio, self._ratio_arrays)
        if found is None:
            raise KeyError(
                f"ratio {ratio} is not in the cache {self.path}; cached ratios: {self.ratios} "
                "(use Cache.with_ratios or `frameskip score --ratios` to add it)"
            )
        return found

    def position(self, episode_index: int) -> int:
        """Row of ``episode_index`` in the cache; KeyError if the cache does not hold it."""
        pos = int(np.searchsorted(self.episodes, episode_index))
        if pos >= self.episodes.size or self.episodes[pos] != episode_index:
            raise KeyError(f"episode {episode_index} is not in the cache {self.path}")
        return pos

    def retained_global(self, ratio: float) -> tuple[np.ndarray, np.ndarray]:
        """All retained frames at ``ratio`` as global indices (M,) and the (E + 1,) int64
        offsets that delimit each episode's share (both read-only, memory-mapped)."""
        arrays = self._ratio_arrays[self.resolve_ratio(ratio)]
        return arrays.frames, arrays.offsets

    def over_budget(self) -> dict[float, dict[str, int]]:
        """The cached ratios (< 1) at which some episode keeps more frames than the ratio's
        budget ``K_r = min(T, max(k_min, floor(r T)))``, because its forced keeps (first and
        last frames, gripper transitions, the largest action changes) or gap filling
        (``max_gap``) need more: ``{ratio: {"episodes": over it, "kept": frames kept,
        "budget": frames K_r allows, summed}}``. O(E) per ratio; empty when none, and for a
        selection that keeps the same frames at every ratio (``idle``: no budget applies)."""
        pruning = self.config.pruning
        if SELECTIONS[pruning.selection].exact:
            return {}
        lengths, k_min = np.asarray(self.lengths), pruning.k_min
        out = {}
        for ratio in self.ratios:
            if ratio == 1.0:
                continue
            counts = np.diff(np.asarray(self._ratio_arrays[ratio].offsets))
            budget = target_counts(lengths, ratio, k_min)
            over = counts > budget
            if over.any():
                out[ratio] = {
                    "episodes": int(over.sum()),
                    "kept": int(counts.sum()),
                    "budget": int(budget.sum()),
                }
        return out

    def achieved(self, ratio: float) -> np.ndarray:
        """(E,) float64 achieved ratio |kept| / T per episode."""
        return self._ratio_arrays[self.resolve_ratio(ratio)].achieved

    def view(self, ratio: float) -> RetainedView:
        """The view at ``ratio`` with within-episode indices ((M,) int64, built on first use)."""
        ratio = self.resolve_ratio(ratio)
        if ratio not in self._views:
            arrays = self._ratio_arrays[ratio]
            offsets = np.asarray(arrays.offsets)
            local = np.asarray(arrays.frames, dtype=np.int64) - np.repeat(
                np.asarray(self.global_from), np.diff(offsets)
            )
            self._views[ratio] = RetainedView(
                ratio=ratio, indices=local, offsets=offsets, achieved=arrays.achieved
            )
        return self._views[ratio]

    def retained(self, episode_index: int, ratio: float) -> np.ndarray:
        """Sorted retained timesteps (within the episode) at ``ratio``: (K,) int64."""
        frames, offsets = self.retained_global(ratio)
        pos = self.position(episode_index)
        part = frames[int(offsets[pos]) : int(offsets[pos + 1])]
        return np.asarray(part, dtype=np.int64) - int(self.global_from[pos])

    def scores(self, episode_index: int) -> FrameScores:
        """Stored per-frame scores of one episode (arrays of length T)."""
        pos = self.position(episode_index)
        lo, hi = int(self._episode_offsets[pos]), int(self._episode_offsets[pos + 1])
        one = Segments.from_lengths([hi - lo], [episode_index])
        return FrameScores(segments=one, **{f: self._score_arrays[f][lo:hi] for f in SCORE_FIELDS})

    def all_scores(self) -> dict[str, np.ndarray]:
        """The flat per-frame score arrays (memory-mapped), episodes concatenated."""
        return dict(self._score_arrays)

    def remap_global(self, global_index, ratio: float):
        """Map dataset global indices to the global index of the frame the view trains on.

        The first retained frame of the same episode at or after the index, else that
        episode's last retained frame. Vectorised over arrays (an int for an int); raises
        IndexError for an index outside every episode.
        """
        ratio = self.resolve_ratio(ratio)
        g = np.asarray(global_index, dtype=np.int64)
        pos = np.searchsorted(self.global_from, g, side="right") - 1
        valid = (pos >= 0) & (
            g < self.global_from[np.maximum(pos, 0)] + self.lengths[np.maximum(pos, 0)]
        )
        if not np.all(valid):
            bad = int(np.ravel(g)[np.argmin(np.ravel(valid))])
            raise IndexError(f"global index {bad} is not in any episode of the cache {self.path}")
        if ratio == 1.0:
            return int(g) if g.ndim == 0 else g.copy()
        arrays = self._ratio_arrays[ratio]
        frames = arrays.frames
        ends = arrays.offsets[pos + 1] - 1
        # Same dtype as the (memory-mapped) frames, or searchsorted converts them all.
        query = g if frames.dtype == g.dtype else g.astype(frames.dtype)
        hit = np.minimum(np.searchsorted(frames, query, side="left"), ends)
        out = np.asarray(frames[hit], dtype=np.int64)
        return int(out) if out.ndim == 0 else out

    # -- more ratios from stored scores -------------------------------------------------------
    def prune_stored(self, ratios: Sequence[float]) -> dict[float, RetainedView]:
        """Views for ``ratios`` from the stored scores (no cue is recomputed)."""
        return prune_batch(
            np.asarray(self._score_arrays["combined"]),
            None,
            Segments.from_lengths(self.lengths, self.episodes),
            ratios,
            config=self.config,
            change=np.asarray(self._score_arrays["action_change"]),
            transitions=np.asarray(self._score_arrays["transitions"]),
        )

    def with_ratios(self, ratios: Sequence[float], *, persist: bool = False) -> Cache:
        """A cache that also has views for ``ratios``, pruned from the stored scores.

        Never modifies this object. With ``persist`` the new views are written as a new
        generation of the cache directory (atomically; readers see the old or the new one).
        """
        wanted = sorted({check_ratio(r) for r in ratios})
        new = [r for r in wanted if match_ratio(r, self._ratio_arrays) is None]
        if not new:
            return self
        if persist:
            from frameskip.cache.build import add_ratios

            return add_ratios(self.path, new)
        extra = {
            r: _RatioArrays(
                frames=view.indices
                + np.repeat(np.asarray(self.global_from), np.diff(view.offsets)),
                offsets=view.offsets,
                achieved=view.achieved,
                stored=False,
            )
            for r, view in self.prune_stored(new).items()
        }
        extra.update({r: a for r, a in self._ratio_arrays.items() if not a.stored})
        # The manifest describes what is on disk; in-memory views show only in ``ratios``.
        return Cache(
            self.path,
            self.generation,
            self.manifest,
            self._arrays,
            extra,
            self.timings,
            self._files,
        )

    # -- compatibility ------------------------------------------------------------------------
    def check_compatible(self, source=None, config: FrameSkipConfig | None = None) -> None:
        """Raise CacheMismatchError naming what differs from ``source`` / ``config``."""
        details = source.fingerprint_details() if source is not None else None
        problems = mismatches(self.manifest, config, details)
        if problems:
            raise CacheMismatchError(
                f"cache {self.path} does not match: "
                + "; ".join(problems)
                + " (rebuild with `frameskip score --force`)"
            )

    def verify(self, level: str = "full") -> None:
        """Check this cache again at ``level`` (see :data:`VERIFY_LEVELS`) and that its files
        are the ones it verified before (:meth:`check_unchanged`); CacheError."""
        _check_level(level)
        self.check_unchanged()
        _verify_mapped(self, level)

    # -- entry points -------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        source=None,
        config: FrameSkipConfig | str | None = None,
        ratios: Sequence[float] | None = None,
        verify: str = "full",
    ) -> Cache:
        """Open the cache at ``path`` (memory-mapped) after checking it at ``verify``.

        With ``source`` / ``config`` it must match them (CacheMismatchError naming what
        differs); with ``ratios`` each must be cached (KeyError). A rebuild that switches
        generations while this runs is followed, never mixed.
        """
        _check_level(verify)
        root = Path(path)
        cache = _open_current(root, verify)
        if source is not None or config is not None:
            cache.check_compatible(source, None if config is None else resolve_config(config))
        for ratio in ratios or ():
            cache.view(ratio)
        return cache

    @classmethod
    def build(cls, source, **kwargs: Any) -> Cache:
        """Score ``source`` and write the cache; see :func:`frameskip.cache.build.build_cache`."""
        from frameskip.cache.build import build_cache

        return build_cache(source, **kwargs)


# -- opening a generation -------------------------------------------------------------------------


def _check_level(level: str) -> None:
    if level not in VERIFY_LEVELS:
        raise ValueError(f"verify must be one of {list(VERIFY_LEVELS)}, got {level!r}")


def _open_current(root: Path, verify: str) -> Cache:
    """Open the generation ``CURRENT`` names, following a concurrent switch (a generation
    that vanishes while it is opened was replaced: the pointer is read again)."""
    return follow_pointer(root, lambda generation: open_generation(root, generation, verify))


def open_generation(root: Path, generation: str, verify: str = "full") -> Cache:
    """Open one generation folder of ``root`` and check it at ``verify``."""
    gen = root / generation
    check_real_dir(gen)
    manifest = read_manifest(gen / MANIFEST)
    ratios = [float(r) for r in manifest["ratios"]]
    for folder in ("scores", "ratios", *(f"ratios/{ratio_key(r)}" for r in ratios)):
        check_real_dir(gen / folder)
    files = manifest["files"]
    arrays = {}
    opened = OpenFiles()
    for name in array_names(ratios):
        arrays[name] = _map_array(gen, name, files[f"{name}.npy"], opened)
    _check_shapes(gen, manifest, arrays)
    cache = Cache(root, generation, manifest, arrays, files=opened)
    _verify_mapped(cache, verify)
    return cache


def _verify_mapped(cache: Cache, level: str) -> None:
    """The checks of ``level`` on what ``cache`` maps (checksums through the descriptors of
    the mapped files), then that no file changed meanwhile (``headers`` reads no value)."""
    if level == "headers":
        return
    _check_episode_tables(cache)
    check_structure(cache)
    if level == "full":
        check_checksums(cache)
    for name, what in cache._files.settle():  # a link added or removed is no change
        raise CacheError(
            f"cache {cache.path}: {cache.generation}/{name} changed while it was verified: {what}"
        )


def _map_array(gen: Path, name: str, entry: dict, opened: OpenFiles) -> np.ndarray:
    """Memory-map one ``.npy`` file read-only after checking its header against ``entry``;
    its descriptor and identity go to ``opened``."""
    file = gen / f"{name}.npy"
    fmt = np.lib.format
    with open_no_follow(file) as fh:
        opened.add(f"{name}.npy", fh.fileno())
        size = _fstat_size(fh)
        if size != entry["bytes"]:
            raise _corrupt(gen, name, f"has {size} bytes, the manifest records {entry['bytes']}")
        try:
            version = fmt.read_magic(fh)
            reader = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, fortran, dtype = reader(fh)
        except Exception as err:  # numpy's header parser raises many kinds on garbage
            raise _corrupt(gen, name, f"is not a readable .npy file ({err!r})") from None
        if name.endswith("/frames") and entry["dtype"] not in ("<i4", "<i8"):
            raise _corrupt(gen, name, f"is recorded as {entry['dtype']!r}, expected <i4 or <i8")
        expected = array_dtype(name, entry["dtype"] if name.endswith("/frames") else "<i8")
        if dtype != expected or dtype.str != entry["dtype"]:
            raise _corrupt(gen, name, f"has dtype {dtype.str}, expected {expected.str}")
        if len(shape) != 1 or fortran or list(shape) != entry["shape"]:
            raise _corrupt(gen, name, f"has shape {shape}, the manifest records {entry['shape']}")
        offset = fh.tell()
        if offset + shape[0] * dtype.itemsize != size:
            raise _corrupt(gen, name, "is truncated or has trailing bytes")
        if shape[0] == 0:
            array = np.empty(0, dtype=dtype)
            array.flags.writeable = False
            return array
        return np.memmap(fh, dtype=dtype, mode="r", offset=offset, shape=shape)


def _fstat_size(fh) -> int:
    return os.fstat(fh.fileno()).st_size


def _corrupt(gen: Path, name: str, what: str) -> CacheError:
    return CacheError(f"cache {gen.parent} is corrupt: {gen.name}/{name}.npy {what}")


def _check_shapes(gen: Path, manifest: dict, arrays: dict[str, np.ndarray]) -> None:
    n_eps, n_frames = manifest["dataset"]["episodes"], manifest["dataset"]["frames"]
    for name, arr in arrays.items():
        if name.startswith("scores/"):
            expect = n_frames
        elif name.endswith("/offsets"):
            expect = n_eps + 1
        elif name.endswith("/frames"):
            continue  # checked against the offsets
        else:
            expect = n_eps
        if arr.shape[0] != expect:
            raise _corrupt(gen, name, f"has {arr.shape[0]} entries, expected {expect}")


def _check_episode_tables(cache: Cache) -> None:
    """The O(E) invariants: ids ascending, lengths >= 1 summing to N, global ranges apart,
    offsets that start at 0, never decrease and end at the frame count."""
    gen, n_frames = cache.generation_path, cache.manifest["dataset"]["frames"]
    ep, lengths, starts = (
        np.asarray(a) for a in (cache.episodes, cache.lengths, cache.global_from)
    )
    if ep.size > 1 and np.any(np.diff(ep) <= 0):
        raise _corrupt(gen, "episodes", "is not strictly ascending")
    if np.any(lengths < 1):
        raise _corrupt(gen, "lengths", "has an episode with no frames")
    if int(lengths.sum()) != n_frames:
        raise _corrupt(gen, "lengths", f"sums to {int(lengths.sum())}, not {n_frames} frames")
    if starts.size and (starts[0] < 0 or np.any(starts[1:] < starts[:-1] + lengths[:-1])):
        raise _corrupt(gen, "global_from", "and lengths.npy give overlapping or descending ranges")
    for ratio, arrays in cache._ratio_arrays.items():
        name = f"ratios/{ratio_key(ratio)}/offsets"
        offsets = np.asarray(arrays.offsets)
        if offsets[0] != 0 or np.any(np.diff(offsets) < 0):
            raise _corrupt(gen, name, "does not start at 0 and ascend")
        if offsets[-1] != arrays.frames.shape[0]:
            raise _corrupt(
                gen,
                name,
                f"ends at {int(offsets[-1])}, but frames.npy has {arrays.frames.shape[0]}",
            )
    pruning = cache.config.pruning  # parsed once for every ratio
    forced = _forced_sizes(cache, pruning.k_min)
    for ratio, arrays in cache._ratio_arrays.items():
        name = f"ratios/{ratio_key(ratio)}/offsets"
        _check_counts(cache, ratio, np.diff(np.asarray(arrays.offsets)), name, pruning, forced)


def _check_counts(cache: Cache, ratio, counts, name: str, pruning, forced) -> None:
    """Each episode keeps exactly what the pruning rule gives for its length and ratio
    (``forced``: the per-episode forced-set sizes the views imply)."""
    gen, lengths = cache.generation_path, np.asarray(cache.lengths)
    if ratio == 1.0:
        bad = counts != lengths
    else:
        target = target_counts(lengths, ratio, pruning.k_min)
        if pruning.max_gap is not None:  # gap filling adds frames, up to the whole episode
            bad = (counts < np.minimum(target, lengths)) | (counts > lengths)
        elif SELECTIONS[pruning.selection].exact:  # the same kept set at every ratio
            bad = (counts < 1) | (counts > lengths) | (counts != forced)
        elif has_forced_set(cache.config):
            bad = counts != np.maximum(target, forced)
        else:
            bad = counts != target
    if np.any(bad):
        i = int(np.argmax(bad))
        raise _corrupt(
            gen,
            name,
            f"gives episode {int(cache.episodes[i])} {int(counts[i])} retained frames, which "
            f"the pruning rule does not give for {int(lengths[i])} frames at ratio {ratio}",
        )
    achieved = np.asarray(cache._ratio_arrays[ratio].achieved)
    if not np.array_equal(achieved, counts / lengths):
        i = int(np.argmax(achieved != counts / lengths))
        raise _corrupt(
            gen,
            f"ratios/{ratio_key(ratio)}/achieved",
            f"says {achieved[i]!r} for episode {int(cache.episodes[i])}, not "
            f"{int(counts[i])}/{int(lengths[i])}",
        )
    _check_summary(cache, ratio, counts, achieved)


def _check_summary(cache: Cache, ratio: float, counts: np.ndarray, achieved: np.ndarray) -> None:
    """The manifest's achieved-ratio summary must describe the arrays it sits beside."""
    key = ratio_key(ratio)
    item = cache.manifest["achieved"][key]
    kept = int(counts.sum())
    expected = {
        "ratio": ratio,
        "kept_frames": kept,
        "frame_weighted": kept / max(cache.num_frames, 1),
        "mean": float(achieved.mean()),
        "min": float(achieved.min()),
        "max": float(achieved.max()),
    }
    for name, value in expected.items():
        if not np.isclose(item[name], value, rtol=1e-9, atol=0):
            raise CacheError(
                f"cache manifest {cache.generation_path / MANIFEST}: field "
                f"'achieved.{key}.{name}' is {item[name]!r}, but the arrays give {value!r}"
            )


def _forced_sizes(cache: Cache, k_min: int) -> np.ndarray:
    """Per episode, the forced-set size implied by the views: an episode keeps
    max(K_r, |F|) frames at every ratio, so any count above K_r is |F|. For a selection that
    keeps its set whatever the ratio (``idle``), the count of the first pruned view."""
    lengths = np.asarray(cache.lengths)
    forced = np.zeros(lengths.size, dtype=np.int64)
    exact = SELECTIONS[cache.config.pruning.selection].exact
    for ratio, arrays in cache._ratio_arrays.items():
        if ratio == 1.0 or not arrays.stored:
            continue
        counts = np.diff(np.asarray(arrays.offsets))
        if exact:
            return counts
        target = target_counts(lengths, ratio, k_min)
        forced = np.maximum(forced, np.where(counts > target, counts, 0))
    return forced


def check_structure(cache: Cache) -> None:
    """The O(N) invariants of :data:`VERIFY_LEVELS` ``structure``, in bounded chunks."""
    gen = cache.generation_path
    for field_name, arr in cache._score_arrays.items():
        name = f"scores/{field_name}"
        for lo in range(0, arr.shape[0], _CHUNK):
            part = np.asarray(arr[lo : lo + _CHUNK])
            if field_name == "transitions":
                if np.any(part.view(np.uint8) > 1):
                    raise _corrupt(gen, name, "holds values other than true/false")
                continue
            if not np.all(np.isfinite(part)):
                raise _corrupt(gen, name, "holds a non-finite value")
            upper = np.inf if field_name in ("combined", "action_change") else 1.0 + 1e-6
            if np.any(part < 0) or np.any(part > upper):
                raise _corrupt(gen, name, f"holds a value outside [0, {upper:g}]")
    lengths, starts = np.asarray(cache.lengths), np.asarray(cache.global_from)
    for ratio, arrays in cache._ratio_arrays.items():
        _check_frames(gen, f"ratios/{ratio_key(ratio)}/frames", arrays, lengths, starts, cache)


def _check_frames(gen, name, arrays: _RatioArrays, lengths, starts, cache: Cache) -> None:
    """Retained frames inside their episode's range and strictly ascending within it.

    Episode ranges are ascending and disjoint and every episode keeps >= 1 frame (both
    checked before), so this holds exactly when the whole array strictly ascends and each
    episode's first and last retained frames lie inside its range: one comparison per
    frame, in bounded chunks, plus O(E) gathers.
    """
    frames, offsets = arrays.frames, np.asarray(arrays.offsets)
    for lo in range(0, max(frames.shape[0] - 1, 0), _CHUNK):
        part = np.asarray(frames[lo : lo + _CHUNK + 1])
        rising = part[1:] > part[:-1]
        if not rising.all():
            i = lo + int(np.argmin(rising)) + 1
            episode = int(cache.episodes[np.searchsorted(offsets, i, side="right") - 1])
            raise _corrupt(gen, name, f"is not strictly ascending (episode {episode})")
    kept = np.diff(offsets) > 0
    first = np.asarray(frames[offsets[:-1][kept]], dtype=np.int64)
    last = np.asarray(frames[offsets[1:][kept] - 1], dtype=np.int64)
    lo_ok = first >= starts[kept]
    hi_ok = last < starts[kept] + lengths[kept]
    if not (lo_ok.all() and hi_ok.all()):
        bad = int(np.argmin(lo_ok & hi_ok))
        e = np.flatnonzero(kept)[bad]
        frame = int(first[bad] if not lo_ok[bad] else last[bad])
        raise _corrupt(
            gen,
            name,
            f"holds global index {frame}, which global_from.npy places at frame "
            f"{frame - int(starts[e])} of episode {int(cache.episodes[e])}, outside its "
            f"{int(lengths[e])} frames",
        )


def check_checksums(cache: Cache) -> None:
    """Every mapped array file's xxh3-128 digest against the manifest (read through the
    descriptor kept beside its memory map: the bytes checked are the bytes served)."""
    gen = cache.generation_path
    for name, entry in cache.manifest["files"].items():
        digest = fd_checksum(cache._files.fd(name))
        if digest != entry["xxh3_128"]:
            raise CacheError(
                f"cache {cache.path} is corrupt: {gen.name}/{name} fails its checksum "
                f"(xxh3-128 {digest}, the manifest records {entry['xxh3_128']})"
            )


# -- compatibility --------------------------------------------------------------------------------


def mismatches(manifest: dict, cfg=None, details: dict | None = None, vac=None) -> list[str]:
    """What differs between a cache's manifest and a config, dataset details and VAC key
    (each checked only when given)."""
    problems = [] if cfg is None else _config_differences(manifest["config"], cfg)
    if vac is not None:
        stored = manifest["vac"]["key"]
        if stored != vac:
            problems.append(f"VAC source: cache has {stored}, asked {vac}")
    if (
        details is not None
        and fingerprint_from_details(details) != manifest["dataset"]["fingerprint"]
    ):
        diffs = diff_fingerprint_details(manifest["dataset"]["details"], details)
        problems += [f"dataset: {d}" for d in diffs] or ["dataset fingerprint differs"]
    return problems


def _config_differences(stored: dict, cfg: FrameSkipConfig) -> list[str]:
    old = FrameSkipConfig.from_dict(stored)
    if old.hash() == cfg.hash():
        return []
    out = []
    for section in ("importance", "pruning"):
        a, b = getattr(old, section), getattr(cfg, section)
        for name in a.__dataclass_fields__:
            if getattr(a, name) != getattr(b, name):
                out.append(
                    f"config {section}.{name}: cache has {getattr(a, name)!r}, "
                    f"asked {getattr(b, name)!r}"
                )
    return out or [f"config hash {old.hash()} != {cfg.hash()}"]


def describe(manifest: dict[str, Any]) -> dict[str, Any]:
    """A compact summary of a manifest for display."""
    return {
        "dataset": manifest["dataset"]["name"],
        "episodes": manifest["dataset"]["episodes"],
        "frames": manifest["dataset"]["frames"],
        "preset": manifest["config"]["preset"],
        "config_hash": manifest["config_hash"],
        "ratios": manifest["ratios"],
        "failures": len(manifest["failures"]),
    }


__all__ = ["VERIFY_LEVELS", "BuildTimings", "Cache", "check_structure", "describe", "mismatches"]
