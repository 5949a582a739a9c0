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
        t = np.arange(offsets[-1], dtype=np.int64) - offsets[:-1][seg]
        return cls(lengths=lengths, offsets=offsets, seg=seg, t=t, episode_indices=episodes)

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
        """Broadcast a per-trajectory (E,) array to frames (N,)."""
        return values[self.seg]

    def locate(self, flat_index: int) -> tuple[int, int]:
        """(episode id, timestep) of a flat frame position, for error messages."""
        e = int(self.seg[flat_index])
        return int(self.episode_indices[e]), int(self.t[flat_index])

    def minmax(self, x: np.ndarray, uniform: float = 1.0) -> np.ndarray:
        """Min-max normalise x (N,) within each trajectory to [0, 1].

        A trajectory whose values are constant (max - min <= 1e-12 * max(1, |max|, |min|))
        gets the value ``uniform`` on every frame.
        """
        lo = np.minimum.reduceat(x, self.starts)
        hi = np.maximum.reduceat(x, self.starts)
        span = hi - lo
        constant = span <= 1e-12 * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        safe = np.where(constant, 1.0, span)
        out = (x - lo[self.seg]) / safe[self.seg]
        out[constant[self.seg]] = uniform
        return out

    def rank_within(self, key: np.ndarray) -> np.ndarray:
        """Rank (0 = first) of every frame within its trajectory by *descending* key.

        Ties go to the earlier frame. ``key`` (N,) float may hold +inf to put frames first;
        the order *among* +inf frames is unspecified (callers keep all of them anyway).
        Implementation: one integer sort of a 64-bit composite (trajectory in the high
        bits, the key's order-preserving bit pattern, inverted and truncated, below); runs
        that the truncation makes equal are re-sorted exactly by key, then by position.
        """
        n = self.n_frames
        seg_bits = max(1, int(self.n_trajectories - 1).bit_length())
        key_bits = 64 - seg_bits
        bits = np.ascontiguousarray(key, dtype=np.float64).view(np.uint64)
        negative = (bits >> np.uint64(63)).astype(bool)
        # Ascending float order as unsigned integers, then inverted for descending keys.
        ordered = np.where(negative, ~bits, bits | np.uint64(1 << 63))
        composite = (self.seg.astype(np.uint64) << np.uint64(key_bits)) | (
            ~ordered >> np.uint64(seg_bits)
        )
        order = np.argsort(composite)
        sorted_c = composite[order]
        # Equal neighbours are ties to resolve, except among +inf keys (order unspecified).
        low = np.uint64((1 << key_bits) - 1)
        inf_low = ~np.uint64((0x7FF << 52) | (1 << 63)) >> np.uint64(seg_bits)
        same = (sorted_c[1:] == sorted_c[:-1]) & ((sorted_c[1:] & low) != inf_low)
        if same.any():
            tied = np.zeros(n, dtype=bool)
            tied[1:] |= same
            tied[:-1] |= same
            slots = np.flatnonzero(tied)
            run = np.cumsum(~np.concatenate([[False], same]))[slots]
            members = order[slots]
            fixed = np.lexsort((members, -np.asarray(key, dtype=np.float64)[members], run))
            order[slots] = members[fixed]
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n, dtype=np.int64) - self.offsets[:-1][self.seg[order]]
        return rank

    def count(self, mask: np.ndarray) -> np.ndarray:
        """Number of true frames per trajectory: (E,) int64."""
        return np.add.reduceat(mask.astype(np.int64), self.starts)


def check_finite(values: np.ndarray, segments: Segments, what: str) -> None:
    """Raise ValueError naming the trajectory and frame of the first NaN/inf row of ``values``."""
    finite = np.isfinite(values)
    if finite.all():
        return
    if finite.ndim > 1:
        finite = finite.reshape(finite.shape[0], -1).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        episode, t = segments.locate(i)
        raise ValueError(
            f"trajectory {episode}: non-finite {what} at frame {t}; expected finite numbers"
        )
