"""Ratio-aware pruning: which frames of each trajectory a compressed view keeps.

For a trajectory of T frames and retention ratio r:

- ``K_r = min(T, max(K_min, floor(r * T)))``; r = 1.0 keeps every frame.
- Forced set F (with ``preserve_transitions``): frame 0, frame T-1, gripper transitions and
  the ``ceil(fraction * T)`` frames with the largest non-zero ``||a_t - a_{t-1}||``.
- Candidates ``S = {t : I(t) >= Quantile(I, 1 - r)}``; count repair keeps F plus the
  highest-importance other candidates up to K_r, or adds frames in descending importance
  when there are too few. Because S is a prefix of the importance ranking, the result is
  exactly *F plus the top (K_r - |F|) other frames by importance*, ties to the earlier frame;
  it is computed that way, for all ratios from one ranking. |F| > K_r keeps F alone.
- The ranking and F come from the selection strategy named by ``pruning.selection``
  (:mod:`frameskip.selection`: ``importance`` ranks by I, ``random`` by a seeded hash).
- Optional gap filling (``max_gap``): evenly spaced frames are inserted into every gap
  between consecutive retained frames wider than max_gap, never duplicating an index.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from frameskip.config import FrameSkipConfig, resolve_config
from frameskip.segments import Segments
from frameskip.selection import SELECTIONS, SelectionInputs, forced_mask, random_keys
from frameskip.validation import check_ratio, check_ratios

__all__ = [
    "RetainedView",
    "check_ratio",
    "fill_gaps",
    "forced_mask",
    "prune_batch",
    "random_keys",
    "remap",
    "select_views",
    "stratified_key",
    "target_counts",
]

_EPS = 1e-9  # guards floor of products like 0.29 * 100 against rounding


@dataclass(frozen=True)
class RetainedView:
    """Retained frames of many trajectories at one ratio.

    ``indices`` (M,) int64 are timesteps within each trajectory, trajectories concatenated;
    ``offsets`` (E + 1,) delimit them. ``achieved`` (E,) is |kept| / T per trajectory.
    """

    ratio: float
    indices: np.ndarray
    offsets: np.ndarray
    achieved: np.ndarray

    def trajectory(self, i: int) -> np.ndarray:
        return self.indices[self.offsets[i] : self.offsets[i + 1]]


def target_counts(lengths: np.ndarray, ratio: float, k_min: int) -> np.ndarray:
    """``K_r = min(T, max(K_min, floor(r * T)))`` per trajectory: (E,) int64."""
    check_ratio(ratio)
    if ratio == 1.0:
        return lengths.copy()
    k = np.floor(ratio * lengths + _EPS).astype(np.int64)
    return np.minimum(lengths, np.maximum(k_min, k))


def fill_gaps(
    positions: np.ndarray, seg: np.ndarray, max_gap: int
) -> tuple[np.ndarray, np.ndarray]:
    """Insert evenly spaced positions so that no gap between consecutive retained frames of
    the same trajectory exceeds ``max_gap``.

    Args:
        positions: (M,) sorted flat frame positions; seg: (M,) their trajectory.
    Returns:
        (positions, seg) with the inserted frames, sorted, unique.
    """
    if positions.size < 2:
        return positions, seg
    gap = np.diff(positions)
    same = seg[1:] == seg[:-1]
    m = np.where(same & (gap > max_gap), (gap + max_gap - 1) // max_gap - 1, 0)
    total = int(m.sum())
    if total == 0:
        return positions, seg
    which = np.repeat(np.arange(gap.size), m)
    first = np.cumsum(m) - m
    j = np.arange(total) - first[which] + 1
    inserted = positions[which] + (j * gap[which]) // (m[which] + 1)
    out = np.concatenate([positions, inserted])
    out_seg = np.concatenate([seg, seg[which]])
    order = np.argsort(out, kind="stable")
    return out[order], out_seg[order]


def select_views(
    ranking_key: np.ndarray,
    forced: np.ndarray | None,
    segments: Segments,
    ratios: Sequence[float],
    *,
    k_min: int,
    max_gap: int | None,
    stratified: bool = False,
    exact: bool = False,
) -> dict[float, RetainedView]:
    """Retained views for several ratios from one ranking. ``forced`` None means no forced set.

    ``stratified``: per ratio, the non-forced frames are one per stratum
    (:func:`stratified_key`); ``exact``: every view keeps the forced set alone (at least the
    top-ranked frame of a trajectory without one), whatever the ratio.
    """
    ratios = check_ratios(ratios)
    rank = np.zeros(segments.n_frames, dtype=segments.rank_dtype)
    n_forced: np.ndarray | int = 0
    key = ranking_key
    if any(r < 1.0 for r in ratios):
        key = ranking_key if forced is None else np.where(forced, np.inf, ranking_key)
        if not stratified:
            rank = segments.rank_within(key)
        n_forced = segments.count(forced) if forced is not None else 0
    views = {}
    for ratio in ratios:
        if ratio == 1.0:  # the identity view
            positions, counts = None, segments.lengths
            indices = segments.t
        else:
            if exact:
                keep_n = np.maximum(np.asarray(n_forced, dtype=np.int64), 1)
            else:
                keep_n = np.maximum(target_counts(segments.lengths, ratio, k_min), n_forced)
            if stratified:
                strata = keep_n - n_forced
                rank = segments.rank_within(stratified_key(key, forced, segments, strata))
            positions = np.flatnonzero(rank < segments.per_frame(keep_n.astype(rank.dtype)))
            counts = keep_n
            if max_gap is not None:
                positions, seg = fill_gaps(positions, segments.seg[positions], max_gap)
                counts = np.bincount(seg, minlength=segments.n_trajectories)
            indices = segments.t[positions]
        offsets = np.zeros(segments.n_trajectories + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        views[ratio] = RetainedView(
            ratio=ratio, indices=indices, offsets=offsets, achieved=counts / segments.lengths
        )
    return views


def stratified_key(
    key: np.ndarray, forced: np.ndarray | None, segments: Segments, strata: np.ndarray
) -> np.ndarray:
    """A ranking key (N,) that puts, after the forced frames (+inf in ``key``), the best
    non-forced frame of each of ``strata[e]`` equal-length strata of trajectory e first.

    Stratum j of a trajectory of T frames holds the frames with ``floor(t * S / T) = j``;
    its chosen frame is its highest-``key`` non-forced frame (ties to the earlier one). The
    other frames follow in ``key`` order (they fill strata made only of forced frames).
    ``key`` must be finite outside the forced set.
    """
    n = segments.n_frames
    free = np.ones(n, dtype=bool) if forced is None else ~forced
    s = segments.per_frame(np.maximum(np.asarray(strata, dtype=np.int64), 0))
    stratum = (segments.t * s) // segments.per_frame(segments.lengths)
    finite = np.where(free, key, 0.0)
    span = float(np.max(finite) - np.min(finite)) if n else 0.0
    # one lexicographic sort: trajectory, stratum, key descending, earlier frame first
    candidates = np.flatnonzero(free & (s > 0))
    order = np.lexsort(
        (segments.t[candidates], -finite[candidates], stratum[candidates], segments.seg[candidates])
    )
    sorted_c = candidates[order]
    group = segments.seg[sorted_c] * (np.int64(n) + 1) + stratum[sorted_c]
    first = np.r_[True, group[1:] != group[:-1]] if sorted_c.size else np.zeros(0, dtype=bool)
    out = finite.copy()
    out[sorted_c[first]] += span + 1.0  # above every other non-forced frame
    return np.where(free, out, np.inf)


def prune_batch(
    combined: np.ndarray,
    actions: np.ndarray | None,
    segments: Segments,
    ratios: Sequence[float],
    *,
    gripper_dims: Sequence[int] | None = None,
    config: FrameSkipConfig | str | None = None,
    action_scale_: np.ndarray | None = None,
    change: np.ndarray | None = None,
    transitions: np.ndarray | None = None,
) -> dict[float, RetainedView]:
    """Prune many trajectories (laid out by ``segments``) for several ratios.

    Args:
        combined: (N,) final importance per frame (ignored by the ``random`` selection).
        actions: (N, D) raw actions (scaled here as the config says, for the forced set);
            None when ``change`` and ``transitions`` are given (re-pruning stored scores).
        change, transitions: the scaled raw action change and gripper transitions when the
            caller already computed them with the same config.
    """
    cfg = resolve_config(config)
    strategy = SELECTIONS[cfg.pruning.selection]
    key, forced = strategy.rank(
        SelectionInputs(
            combined=combined,
            actions=actions,
            segments=segments,
            config=cfg,
            gripper_dims=None if gripper_dims is None else tuple(gripper_dims),
            scale=action_scale_,
            change=change,
            transitions=transitions,
        )
    )
    pcfg = cfg.pruning
    return select_views(
        key,
        forced,
        segments,
        ratios,
        k_min=pcfg.k_min,
        max_gap=pcfg.max_gap,
        stratified=strategy.stratified,
        exact=strategy.exact,
    )


def remap(retained: np.ndarray, t):
    """First retained timestep >= t, else the last retained one. Vectorised over t.

    ``retained`` must be sorted, unique and non-empty.
    """
    retained = np.asarray(retained)
    if retained.size == 0:
        raise ValueError("remap needs at least one retained frame")
    pos = np.searchsorted(retained, t, side="left")
    pos = np.minimum(pos, retained.size - 1)
    out = retained[pos]
    return int(out) if np.ndim(out) == 0 else out
