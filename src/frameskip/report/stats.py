"""Numbers behind the report, vectorised over all episodes (numpy only).

Definitions:

* gap: the distance ``b - a`` in frames between consecutive retained frames ``a < b`` of one
  episode (1 = adjacent; ``max_gap`` in the pruning config bounds the same quantity).
* achieved ratio: ``|kept| / T`` per episode; frame-weighted over the dataset it is
  ``sum |kept| / sum T``.
* cue correlation: Pearson correlation between per-frame score arrays over the frames of all
  episodes pooled (a seeded subsample above ``max_frames``); a constant array has none (NaN).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from frameskip.prune import target_counts

CUES = ("avi", "vac", "tpi", "gripper", "combined")
CUE_LABELS = {
    "avi": "AVI",
    "vac": "VAC",
    "tpi": "TPI",
    "gripper": "gripper g(t)",
    "combined": "combined",
}


def default_ratios(cache) -> list[float]:
    """The cached ratios below 1.0 (1.0 keeps every frame), or [1.0] if there are none."""
    return [r for r in cache.ratios if r < 1.0] or [1.0]


def sample_episodes(episodes: Sequence[int] | np.ndarray, k: int | None, seed: int = 0):
    """Up to ``k`` episode ids drawn without replacement (seeded), ascending; all when ``k`` is
    None or not smaller than their number."""
    ids = np.asarray(episodes, dtype=np.int64)
    if k is None or k >= ids.size:
        return np.sort(ids)
    if k < 0:
        raise ValueError(f"the number of sampled episodes must be >= 0, got {k}")
    return np.sort(np.random.default_rng(seed).choice(ids, size=k, replace=False))


def gap_lengths(indices: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Gaps ``b - a`` between consecutive retained frames within each episode: (G,) int64.

    ``indices`` are within-episode timesteps, sorted per episode and delimited by ``offsets``
    (a :class:`frameskip.prune.RetainedView`'s arrays).
    """
    indices = np.asarray(indices, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.int64)
    if indices.size < 2:
        return np.zeros(0, dtype=np.int64)
    d = np.diff(indices)
    boundary = np.zeros(d.size, dtype=bool)
    ends = offsets[1:-1] - 1  # last retained frame of each episode but the final one
    ends = ends[(ends >= 0) & (ends < d.size)]
    boundary[ends] = True
    return d[~boundary]


def gap_summary(gaps: np.ndarray) -> dict[str, float | int | None]:
    """Count, median, 90th percentile, mean and maximum of gap lengths (None when empty)."""
    gaps = np.asarray(gaps)
    if gaps.size == 0:
        return {"count": 0, "median": None, "p90": None, "mean": None, "max": None}
    return {
        "count": int(gaps.size),
        "median": float(np.median(gaps)),
        "p90": float(np.percentile(gaps, 90)),
        "mean": float(gaps.mean()),
        "max": int(gaps.max()),
    }


@dataclass(frozen=True)
class RatioSummary:
    """Retention at one ratio over the whole cache."""

    ratio: float
    kept_frames: int
    frames: int
    frame_weighted: float
    mean: float
    min: float
    max: float
    above_target: int
    """Episodes that keep more than ``K_r`` frames (forced keeps or gap filling)."""
    achieved: np.ndarray
    gaps: dict


def ratio_summaries(cache, ratios: Sequence[float]) -> list[RatioSummary]:
    """A :class:`RatioSummary` per ratio (each must be cached, or added with ``with_ratios``)."""
    lengths = np.asarray(cache.lengths, dtype=np.int64)
    k_min = cache.config.pruning.k_min
    out = []
    for ratio in ratios:
        view = cache.view(ratio)
        counts = np.diff(np.asarray(view.offsets))
        achieved = np.asarray(view.achieved, dtype=np.float64)
        target = target_counts(lengths, ratio, k_min)
        out.append(
            RatioSummary(
                ratio=float(ratio),
                kept_frames=int(counts.sum()),
                frames=int(lengths.sum()),
                frame_weighted=float(counts.sum() / max(1, lengths.sum())),
                mean=float(achieved.mean()) if achieved.size else float("nan"),
                min=float(achieved.min()) if achieved.size else float("nan"),
                max=float(achieved.max()) if achieved.size else float("nan"),
                above_target=int(np.count_nonzero(counts > target)),
                achieved=achieved,
                gaps=gap_summary(gap_lengths(view.indices, view.offsets)),
            )
        )
    return out


def cue_correlation(
    scores: Mapping[str, np.ndarray],
    names: Sequence[str] = CUES,
    *,
    max_frames: int = 2_000_000,
    seed: int = 0,
) -> tuple[list[str], np.ndarray, int]:
    """Pearson correlations between the named per-frame arrays, pooled over all frames.

    Returns (names, (C, C) matrix with NaN where an array is constant, frames used). Above
    ``max_frames`` frames a seeded uniform subsample of that size is used.
    """
    names = [n for n in names if n in scores]
    n = int(np.asarray(scores[names[0]]).shape[0]) if names else 0
    take = None
    if n > max_frames:
        take = np.sort(np.random.default_rng(seed).choice(n, size=max_frames, replace=False))
    cols = []
    for name in names:
        x = np.asarray(scores[name], dtype=np.float64)
        cols.append(x if take is None else x[take])
    used = n if take is None else max_frames
    c = len(names)
    matrix = np.full((c, c), np.nan)
    if used < 2:
        return names, matrix, used
    x = np.stack(cols)
    x = x - x.mean(axis=1, keepdims=True)
    norm = np.sqrt((x * x).sum(axis=1))
    scale = np.maximum(1.0, np.abs(np.stack(cols)).max(axis=1))
    valid = norm > 1e-12 * scale * np.sqrt(used)
    cov = x @ x.T
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(norm, norm)
    ok = np.outer(valid, valid)
    matrix[ok] = np.clip(corr[ok], -1.0, 1.0)
    return names, matrix, used


@dataclass(frozen=True)
class TaskRetention:
    """Retention of the episodes of one task (``task`` None: episodes without a task)."""

    task: str | None
    episodes: int
    frames: int
    kept: dict[float, int]

    def achieved(self, ratio: float) -> float:
        return self.kept[ratio] / self.frames if self.frames else float("nan")


def retention_by_task(
    cache, tasks: Mapping[int, str | None], ratios: Sequence[float]
) -> list[TaskRetention]:
    """Frame-weighted retention per task, most frames first. ``tasks`` maps episode ids to
    task strings; cached episodes missing from it count as task None."""
    episodes = np.asarray(cache.episodes).tolist()
    labels = [tasks.get(int(e)) for e in episodes]
    names = sorted(set(labels), key=lambda t: (t is None, "" if t is None else t))
    code = {name: i for i, name in enumerate(names)}
    group = np.array([code[t] for t in labels], dtype=np.int64)
    lengths = np.asarray(cache.lengths, dtype=np.int64)
    n_eps = np.bincount(group, minlength=len(names))
    frames = np.bincount(group, weights=lengths, minlength=len(names))
    kept = {}
    for ratio in ratios:
        counts = np.diff(np.asarray(cache.view(ratio).offsets))
        kept[ratio] = np.bincount(group, weights=counts, minlength=len(names))
    rows = [
        TaskRetention(
            task=name,
            episodes=int(n_eps[i]),
            frames=int(frames[i]),
            kept={r: int(kept[r][i]) for r in ratios},
        )
        for i, name in enumerate(names)
    ]
    return sorted(rows, key=lambda row: -row.frames)


def cache_idle(cache):
    """Near-static frames of a cached dataset from its stored action change, with the
    cache's ``idle_threshold`` / ``idle_min_run`` (the ``idle-trim`` criterion, signal
    ``change``): ``(IdleFrames, Segments)``."""
    from frameskip.idle import idle_of_change
    from frameskip.segments import Segments

    p = cache.config.pruning
    segments = Segments.from_lengths(np.asarray(cache.lengths), np.asarray(cache.episodes))
    change = np.asarray(cache.all_scores()["action_change"])
    idle = idle_of_change(change, segments, threshold=p.idle_threshold, min_run=p.idle_min_run)
    return idle, segments
