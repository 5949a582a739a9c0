"""Flat storage of many trajectories: frames concatenated, delimited by offsets.

Every per-trajectory operation of the method is written once over a :class:`Segments`
layout, so one trajectory is simply the case ``len(lengths) == 1``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segments:
    """Layout of E trajectories with N frames in total.

    Attributes:
        lengths: (E,) int64, each >= 1.
        offsets: (E + 1,) int64, ``offsets[e]:offsets[e+1]`` are trajectory e's frames.
        seg: (N,) int64, trajectory position of each frame.
        t: (N,) int64, timestep of each frame within its trajectory.
        episode_indices: (E,) int64, the dataset's episode ids (used in messages and seeds).
    """

    lengths: np.ndarray
    offsets: np.ndarray
    seg: np.ndarray
    t: np.ndarray
    episode_indices: np.ndarray

    @classmethod
    def from_lengths(
        cls,
        lengths: Sequence[int] | np.ndarray,
        episode_indices: Sequence[int] | np.ndarray | None = None,
    ) -> Segments:
        lengths = np.asarray(lengths)
        if lengths.ndim != 1 or (lengths.size and not np.issubdtype(lengths.dtype, np.integer)):
            raise ValueError(f"lengths must be a 1-D array of integers, got {lengths!r}")
        lengths = lengths.astype(np.int64)
        episodes: np.ndarray
        if episode_indices is None:
            episodes = np.arange(lengths.size, dtype=np.int64)
        else:
            episodes = np.asarray(episode_indices, dtype=np.int64)
            if episodes.shape != lengths.shape:
                raise ValueError(
                    f"episode_indices has {episodes.size} entries but lengths has {lengths.size}"
                )
        bad = np.flatnonzero(lengths < 1)
        if bad.size:
            e = int(bad[0])
            raise ValueError(
                f"trajectory {int(episodes[e])}: length {int(lengths[e])}; "
                "every trajectory needs at least 1 frame"
            )
        offsets = np.zeros(lengths.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        seg = np.repeat(np.arange(lengths.size, dtype=np.int64), lengths)
        t = np.arange(offsets[-1], dtype=np.int64)
        t -= np.repeat(offsets[:-1], lengths)
        return cls(lengths=lengths, offsets=offsets, seg=seg, t=t, episode_indices=episodes)

    def slice(self, lo: int, hi: int) -> Segments:
        """The layout of trajectories ``lo .. hi-1`` alone (their frames renumbered from 0);
        ``t`` is a view of this layout's."""
        a, b = int(self.offsets[lo]), int(self.offsets[hi])
        return Segments(
            lengths=self.lengths[lo:hi],
            offsets=self.offsets[lo : hi + 1] - a,
            seg=self.seg[a:b] - lo,
            t=self.t[a:b],
            episode_indices=self.episode_indices[lo:hi],
        )

    @property
    def n_frames(self) -> int:
        return int(self.offsets[-1])

    @property
    def n_trajectories(self) -> int:
        return int(self.lengths.size)

    @property
    def starts(self) -> np.ndarray:
        return self.offsets[:-1]

    def per_frame(self, values: np.ndarray) -> np.ndarray:
        """Broadcast a per-trajectory (E, ...) array to frames (N, ...) (a sequential repeat,
        cheaper than gathering through ``seg``)."""
        return np.repeat(values, self.lengths, axis=0)

    def locate(self, flat_index: int) -> tuple[int, int]:
        """(episode id, timestep) of a flat frame position, for error messages."""
        e = int(self.seg[flat_index])
        return int(self.episode_indices[e]), int(self.t[flat_index])

    def minmax(
        self, x: np.ndarray, uniform: float = 1.0, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Min-max normalise x (N,) within each trajectory to [0, 1] (into ``out`` if given).

        A trajectory whose values are constant (max - min <= 1e-12 * max(1, |max|, |min|))
        gets the value ``uniform`` on every frame.
        """
        lo = np.minimum.reduceat(x, self.starts)
        hi = np.maximum.reduceat(x, self.starts)
        span = hi - lo
        constant = span <= 1e-12 * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        span[constant] = 1.0
        out = np.subtract(x, self.per_frame(lo), out=out)
        out /= self.per_frame(span)
        if constant.any():
            out[self.per_frame(constant)] = uniform
        return out

    def rank_within(self, key: np.ndarray) -> np.ndarray:
        """Rank (0 = first) of every frame within its trajectory by *descending* key:
        (N,) of :attr:`rank_dtype`.

        Ties go to the earlier frame. ``key`` (N,) float may hold +inf to put frames first;
        the order *among* +inf frames is unspecified (callers keep all of them anyway).

        Implementation: one sort of 64-bit words packing the trajectory (high bits), the
        key's order-preserving bit pattern inverted and truncated, and the timestep (low
        bits), so the sorted words carry their own frame and no argsort or random scatter
        is needed. Exact ties are already in timestep order; neighbours that only the
        truncation made equal are re-sorted exactly. With too few bits left for the key
        (very many or very long trajectories) a lexicographic sort is used instead.
        """
        n = self.n_frames
        layout = self._rank_layout()
        key = np.asarray(key, dtype=np.float64)
        if layout is None:
            return self._rank_by_lexsort(key)
        key_bits, t_bits, position_words, block_start, timesteps = layout
        words = (key + 0.0).view(np.uint64)  # a fresh buffer; -0.0 becomes 0.0
        # Descending float order as unsigned integers: with no negative key, all bits
        # inverted; else all but the sign bit of non-negative keys, negative keys as they are.
        if key.min() >= 0:
            np.invert(words, out=words)
        else:
            flip = words >> np.uint64(63)
            flip -= np.uint64(1)
            flip >>= np.uint64(1)
            words ^= flip
        words >>= np.uint64(64 - key_bits)
        words <<= np.uint64(t_bits)
        words |= position_words
        words.sort()
        frame = np.bitwise_and(words, np.uint64((1 << t_bits) - 1)).view(np.int64)
        frame += block_start  # position p of the sorted words lies in frame p's block
        words >>= np.uint64(t_bits)
        tied = np.flatnonzero(words[1:] == words[:-1])
        # Equal truncated keys: the exact order differs only where the full keys differ.
        if tied.size and (key[frame[tied]] != key[frame[tied + 1]]).any():
            same = np.zeros(n - 1, dtype=bool)
            same[tied] = True
            self._resolve_truncation_ties(key, frame, same)
        rank = np.empty(n, dtype=self.rank_dtype)
        rank[frame] = timesteps
        return rank

    @property
    def rank_dtype(self) -> np.dtype:
        """int32 when every timestep fits (the usual case; half the memory traffic), else int64."""
        small = self.n_frames == 0 or int(self.lengths.max()) < 2**31
        return np.dtype(np.int32 if small else np.int64)

    def _rank_layout(self) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray] | None:
        """(key bits, timestep bits, trajectory|timestep words (N,), block start per frame
        (N,), ``t`` as :attr:`rank_dtype` (N,)) for :meth:`rank_within`, computed once per
        layout; None if under 24 bits would be left for the key."""
        cached = self.__dict__.get("_rank_layout_cache", False)
        if cached is not False:
            return cached
        seg_bits = max(1, int(self.n_trajectories - 1).bit_length())
        t_bits = max(1, int(self.lengths.max() - 1).bit_length()) if self.n_frames else 1
        key_bits = 64 - seg_bits - t_bits
        layout = None
        if key_bits >= 24:
            words = self.seg.astype(np.uint64) << np.uint64(64 - seg_bits)
            words |= self.t.astype(np.uint64)
            block_start = np.arange(self.n_frames) - self.t
            layout = (key_bits, t_bits, words, block_start, self.t.astype(self.rank_dtype))
        object.__setattr__(self, "_rank_layout_cache", layout)
        return layout

    def _resolve_truncation_ties(self, key: np.ndarray, frame: np.ndarray, same: np.ndarray):
        """Re-sort in place, exactly by (descending key, timestep), the runs of ``frame``
        (frames in sorted order) whose truncated keys are equal (``same`` (N-1,))."""
        tied = np.zeros(frame.size, dtype=bool)
        tied[1:] |= same
        tied[:-1] |= same
        slots = np.flatnonzero(tied)
        run = np.cumsum(~np.concatenate([[False], same]))[slots]
        members = frame[slots]
        frame[slots] = members[np.lexsort((members, -key[members], run))]

    def _rank_by_lexsort(self, key: np.ndarray) -> np.ndarray:
        order = np.lexsort((np.arange(self.n_frames), -key, self.seg))
        rank = np.empty(self.n_frames, dtype=self.rank_dtype)
        rank[order] = self.t
        return rank

    def count(self, mask: np.ndarray) -> np.ndarray:
        """Number of true frames per trajectory: (E,) int64."""
        return np.add.reduceat(mask.astype(np.int64), self.starts)


def check_finite(values: np.ndarray, segments: Segments, what: str) -> None:
    """Raise ValueError naming the trajectory and frame of the first NaN/inf row of ``values``."""
    with np.errstate(over="ignore", invalid="ignore"):
        if np.isfinite(np.sum(values)):  # a NaN or inf anywhere makes the sum non-finite
            return
    finite = np.isfinite(values)
    if finite.ndim > 1:
        finite = finite.reshape(finite.shape[0], -1).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        episode, t = segments.locate(i)
        raise ValueError(
            f"trajectory {episode}: non-finite {what} at frame {t}; expected finite numbers"
        )
