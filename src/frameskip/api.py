"""The public entry points: score one trajectory, prune it, and do both for many at once."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from frameskip.config import resolve_config
from frameskip.cues.avi import action_scale as _action_scale
from frameskip.cues.tpi import ProgressPrior
from frameskip.prune import RetainedView, prune_batch
from frameskip.scoring import SCORE_FIELDS, FrameScores, score_batch, score_dtype
from frameskip.segments import Segments
from frameskip.validation import check_actions, check_ratio, check_ratios, check_vector


def prune(
    scores: FrameScores | np.ndarray,
    actions: np.ndarray,
    ratio: float,
    *,
    gripper_dims: Sequence[int] | None = None,
    config=None,
    action_scale: np.ndarray | None = None,
    episode_index: int = 0,
) -> np.ndarray:
    """Retained frame indices of one trajectory at ``ratio``: sorted, unique, int64.

    ``scores`` is a one-trajectory :class:`FrameScores` or a (T,) combined-score array;
    ``actions`` (T, D) gives the forced keeps (first, last, gripper transitions, top action
    change) when the config preserves transitions. ``episode_index`` seeds ``random``.
    """
    check_ratio(ratio)
    combined = scores.combined if isinstance(scores, FrameScores) else np.asarray(scores, float)
    if combined.ndim != 1 or combined.size == 0:
        raise ValueError(
            f"trajectory {episode_index}: scores must be a non-empty 1-D array, got shape "
            f"{combined.shape}"
        )
    actions = check_actions(actions)
    if actions.shape[0] != combined.size:
        raise ValueError(
            f"trajectory {episode_index}: {combined.size} scores but {actions.shape[0]} actions"
        )
    segments = Segments.from_lengths([combined.size], [episode_index])
    views = prune_batch(
        combined,
        actions,
        segments,
        [ratio],
        gripper_dims=gripper_dims,
        config=config,
        action_scale_=action_scale,
    )
    return views[float(ratio)].indices


@dataclass(frozen=True)
class BatchResult:
    """Scores of every trajectory and one :class:`RetainedView` per ratio (``result[0.2]``)."""

    scores: FrameScores
    views: dict[float, RetainedView]

    def __getitem__(self, ratio: float) -> RetainedView:
        try:
            return self.views[float(ratio)]
        except KeyError:
            raise KeyError(f"ratio {ratio} was not computed; have {sorted(self.views)}") from None

    @property
    def ratios(self) -> list[float]:
        return sorted(self.views)


CHUNK_FRAMES = 1 << 17
"""Frames per work unit of the batch path (whole trajectories; cache-friendly)."""


THREAD_MIN_FRAMES = 1 << 21
"""Frames each scoring thread must have before the default thread count adds it. Measured
on two cores: below about 4 M frames a second thread gained or lost up to 40% depending on
what else held the cores, from 7.5 M frames on it never lost (``benchmarks/bench_core.py``
prints the default against one thread)."""


def default_threads() -> int:
    """The CPUs this process may run on (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def thread_count(threads: int | None, n_frames: int) -> int:
    """Worker threads for a batch of ``n_frames`` frames: ``threads`` when given (at least
    1), else the usable CPUs but no more than one per :data:`THREAD_MIN_FRAMES` frames, so
    a small batch runs in the calling thread."""
    if threads:
        return max(1, int(threads))
    return max(1, min(default_threads(), int(n_frames) // THREAD_MIN_FRAMES))


def score_and_prune_batch(
    actions: np.ndarray,
    lengths: Sequence[int] | np.ndarray,
    ratios: Sequence[float],
    *,
    gripper_dims: Sequence[int] | None = None,
    config=None,
    vac: np.ndarray | None = None,
    tpi_prior: ProgressPrior | None = None,
    episode_indices: Sequence[int] | None = None,
    action_scale: np.ndarray | None = None,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    scores_out: dict[str, np.ndarray] | None = None,
) -> BatchResult:
    """Score and prune many trajectories for several ratios in one vectorised pass.

    Args:
        actions: (N, D) the trajectories' actions concatenated; ``lengths`` (E,) sum to N.
        ratios: retention ratios in (0, 1].
        vac: optional (N,) raw VAC per frame (see :func:`frameskip.vac_for_trajectory`).
        episode_indices: (E,) ids used in error messages and to seed ``random``
            (default 0..E-1).
        action_scale: per-dimension divisor; None derives it from the config over all rows.
        threads: worker threads over chunks of whole trajectories (default: the usable
            CPUs, one per :data:`THREAD_MIN_FRAMES` frames; see :func:`thread_count`).
            Results do not depend on it.
        progress: called with the number of frames finished so far, after each chunk.
        scores_out: arrays of at least N entries, one per :class:`FrameScores` field
            (float64; bool for ``transitions``), that receive the scores instead of fresh
            arrays (a caller scoring chunk after chunk reuses them); the result's scores
            are views of them.
    Returns:
        :class:`BatchResult`; equal to ``prune(score_trajectory(...))`` per trajectory when
        ``action_scale`` is given (or scaling is ``none``).
    """
    cfg = resolve_config(config)
    ratios = check_ratios(ratios)
    actions = check_actions(actions)
    segments = Segments.from_lengths(lengths, episode_indices)
    if segments.n_trajectories == 0:
        raise ValueError("no trajectories given (lengths is empty)")
    if actions.shape[0] != segments.n_frames:
        raise ValueError(
            f"actions have {actions.shape[0]} rows but the lengths sum to {segments.n_frames}"
        )
    if vac is not None:
        vac = check_vector(vac, segments.n_frames, "vac")
    if action_scale is None:
        action_scale = _action_scale(actions, cfg.importance.action_scaling)

    n_threads = thread_count(threads, segments.n_frames)
    bounds = _chunk_bounds(segments, CHUNK_FRAMES, n_threads)
    out = _score_buffers(segments.n_frames, scores_out)

    lock, finished = threading.Lock(), [0]

    def run(lo: int, hi: int) -> tuple[FrameScores | None, dict[float, RetainedView]]:
        a, b = int(segments.offsets[lo]), int(segments.offsets[hi])
        part = segments if len(bounds) == 1 else segments.slice(lo, hi)
        scores = score_batch(
            actions[a:b],
            part,
            vac_raw=None if vac is None else vac[a:b],
            gripper_dims=gripper_dims,
            tpi_prior=tpi_prior,
            config=cfg,
            action_scale_=action_scale,
            out={f: v[a:b] for f, v in out.items()},
        )
        views = prune_batch(
            scores.combined,
            actions[a:b],
            part,
            ratios,
            gripper_dims=gripper_dims,
            config=cfg,
            action_scale_=action_scale,
            change=scores.action_change,
            transitions=scores.transitions if gripper_dims is not None else None,
        )
        if len(bounds) == 1:
            done = b
        else:
            with lock:
                finished[0] += b - a
                done = finished[0]
        if progress is not None:
            progress(done)
        return (scores if len(bounds) == 1 else None), views

    n_threads = min(n_threads, len(bounds))
    if n_threads <= 1:
        parts = [run(lo, hi) for lo, hi in bounds]
    else:
        with ThreadPoolExecutor(n_threads) as pool:
            parts = list(pool.map(lambda b: run(*b), bounds))
    if len(parts) == 1:
        scores, views = parts[0]
        assert scores is not None  # one chunk returns its scores
        return BatchResult(scores=scores, views=views)
    scores = FrameScores(segments=segments, **out)
    return BatchResult(scores=scores, views=_concat_views([v for _, v in parts], segments, ratios))


def _score_buffers(n: int, given: dict[str, np.ndarray] | None) -> dict[str, np.ndarray]:
    """(N,) arrays for the score fields: the first N entries of ``given``'s, else fresh."""
    out = {}
    for f in SCORE_FIELDS:
        dtype, buffer = score_dtype(f), None if given is None else given.get(f)
        if buffer is None:
            out[f] = np.empty(n, dtype=dtype)
        elif buffer.dtype != dtype or buffer.ndim != 1 or buffer.shape[0] < n:
            raise ValueError(
                f"scores_out[{f!r}] must be a 1-D {dtype} array of at least {n} entries, "
                f"got {buffer.dtype} {buffer.shape}"
            )
        else:
            out[f] = buffer[:n]
    return out


def _chunk_bounds(segments: Segments, chunk_frames: int, threads: int = 1) -> list[tuple[int, int]]:
    """Trajectory ranges [lo, hi) of at most about ``chunk_frames`` frames each, cut into a
    multiple of ``threads`` equal parts (so that no thread is left with the tail alone)."""
    n = segments.n_frames
    per_round = chunk_frames * threads
    parts = 1 if n <= chunk_frames else threads * -(-n // per_round)
    size = -(-n // parts)
    cuts = np.searchsorted(segments.offsets, np.arange(size, n, size))
    edges = np.unique(np.concatenate([[0], cuts, [segments.n_trajectories]]))
    return [(int(lo), int(hi)) for lo, hi in zip(edges[:-1], edges[1:])]


def _concat_views(
    parts: list[dict[float, RetainedView]], segments: Segments, ratios: list[float]
) -> dict[float, RetainedView]:
    views = {}
    for ratio in ratios:
        chunks = [p[ratio] for p in parts]
        if ratio == 1.0:
            indices = segments.t
        else:
            indices = np.concatenate([v.indices for v in chunks])
        counts = np.concatenate([np.diff(v.offsets) for v in chunks])
        offsets = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        views[ratio] = RetainedView(
            ratio=ratio, indices=indices, offsets=offsets, achieved=counts / segments.lengths
        )
    return views
