"""Action variation importance: ``AVI(t) = ||a_t - a_{t-1}|| + lambda * MeanVar(a_{t+1..t+k})``."""

from __future__ import annotations

import numpy as np

from frameskip.segments import Segments


def action_scale(actions: np.ndarray, scaling: str) -> np.ndarray | None:
    """Per-dimension divisor (D,) for ``scaling`` in none | std | range, or None for none.

    Computed over the rows given (pass a whole dataset for dataset-wide statistics).
    Dimensions with zero spread get divisor 1 (left as stored).
    """
    if scaling == "none":
        return None
    if scaling == "std":
        spread = actions.std(axis=0)
    elif scaling == "range":
        spread = actions.max(axis=0) - actions.min(axis=0)
    else:
        raise ValueError(f"unknown action scaling {scaling!r}; valid: none, std, range")
    return np.where(spread > 0, spread, 1.0)


def median_filter(
    actions: np.ndarray, segments: Segments, width: int, block_rows: int = 1 << 16
) -> np.ndarray:
    """Running median of each action dimension over ``width`` frames, per trajectory: (N, D).

    The window is centred on t (``width`` odd) and clamped to the trajectory (edge frames
    repeated), so no trajectory reads another's actions. ``width <= 1`` returns ``actions``
    itself. Why a median: a brief out-and-back excursion (a corrective jitter: ``+v`` for a
    few frames, then ``-v`` back, then the plan resumes) has no lasting effect and is
    removed when it is shorter than about ``width`` frames, since the values on either side
    outnumber it in every window; a lasting change (a pause that starts, a gripper that
    closes, a new motion direction) is a step, which a median keeps in place. Computed in
    blocks of ``block_rows`` frames, so the (block, width, D) temporary stays bounded.
    """
    if width <= 1:
        return actions
    if width % 2 == 0:
        raise ValueError(f"the median filter width must be odd, got {width}")
    n = segments.n_frames
    half = width // 2
    out = np.empty_like(actions)
    first = segments.per_frame(segments.starts)
    last = segments.per_frame(segments.offsets[1:] - 1)
    taps = np.arange(-half, half + 1)
    for lo in range(0, n, block_rows):
        hi = min(lo + block_rows, n)
        rows = np.arange(lo, hi)[:, None] + taps[None, :]
        np.clip(rows, first[lo:hi, None], last[lo:hi, None], out=rows)
        out[lo:hi] = np.median(actions[rows], axis=1)
    return out


BLOCK_ROWS = 1 << 14
"""Rows per block of :func:`lag_square_norms`: its temporary stays in the CPU cache."""


def lag_square_norms(actions: np.ndarray, lag: int, out: np.ndarray | None = None) -> np.ndarray:
    """``||a_{t+lag} - a_t||^2`` for t = 0 .. N-lag-1: (N - lag,), across trajectory borders.

    Computed in blocks of :data:`BLOCK_ROWS` rows, so no (N, D) temporary is made; the values
    equal those of the one-shot difference exactly. ``actions``: (N, D) with N > lag.
    """
    n, d = actions.shape
    if out is None:
        out = np.empty(n - lag)
    buffer = np.empty((min(BLOCK_ROWS, n - lag), d))
    for lo in range(0, n - lag, BLOCK_ROWS):
        hi = min(lo + BLOCK_ROWS, n - lag)
        block = buffer[: hi - lo]
        np.subtract(actions[lo + lag : hi + lag], actions[lo:hi], out=block)
        np.einsum("ij,ij->i", block, block, out=out[lo:hi])
    return out


def action_change(
    actions: np.ndarray, segments: Segments, out: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Norm of the action difference to the previous frame, per frame.

    Args:
        actions: (N, D) float64, trajectories concatenated.
        out: (N,) array to hold ``raw``, if given.
    Returns:
        ``(padded, raw)``, both (N,): ``raw[t] = ||a_t - a_{t-1}||`` with ``raw[0] = 0``;
        ``padded`` equals raw except that frame 0 takes frame 1's value (0 when T = 1).
    """
    n = segments.n_frames
    raw = np.empty(n) if out is None else out
    raw[:1] = 0.0
    if n > 1:
        np.sqrt(lag_square_norms(actions, 1, out=raw[1:]), out=raw[1:])
    starts = segments.starts
    raw[starts] = 0.0
    padded = raw.copy()
    long_enough = segments.lengths >= 2
    padded[starts[long_enough]] = raw[starts[long_enough] + 1]
    return padded, raw


def lookahead_mean_variance(
    actions: np.ndarray, segments: Segments, k: int, change: np.ndarray | None = None
) -> np.ndarray:
    """Population variance of ``a_{t+1..t+k}`` per dimension, averaged over dimensions: (N,).

    The window is truncated at the trajectory's end; fewer than 2 frames give 0.
    Computed from pairwise differences, ``var = (1/c^2) sum_{i<j} ||a_i - a_j||^2 / D`` over
    the window's c frames, so each lag costs one pass over the actions. ``change`` (the raw
    action change of :func:`action_change`) saves the lag-1 pass when given.
    """
    n, d = actions.shape
    lag_sq = []  # lag_sq[lag-1][t] = ||a_{t+lag} - a_t||^2, zero-padded past the end
    for lag in range(1, k):
        sq = np.zeros(n + k)
        if lag == 1 and change is not None:
            np.square(change[1:], out=sq[: n - 1])
        elif n > lag:
            lag_square_norms(actions, lag, out=sq[: n - lag])
        lag_sq.append(sq)
    # Full windows: pairs (t+i, t+i+lag), i = 1 .. k - lag.
    var = np.zeros(n)
    for lag, sq in enumerate(lag_sq, start=1):
        for i in range(1, k - lag + 1):
            var += sq[i : i + n]
    var /= k * k * d
    # Truncated windows near each trajectory's end: recompute those few rows.
    short = _rows_near_end(segments, k)
    if short.size:
        count = np.minimum(segments.lengths[segments.seg[short]] - 1 - segments.t[short], k)
        sub = np.zeros(short.size)
        for lag, sq in enumerate(lag_sq, start=1):
            for i in range(1, k - lag + 1):
                sub += np.where(count >= i + lag, sq[short + i], 0.0)
        v = sub / (np.maximum(count, 1) ** 2 * d)
        v[count < 2] = 0.0
        var[short] = v
    return var


def _rows_near_end(segments: Segments, k: int) -> np.ndarray:
    """Flat positions of the last k frames of every trajectory (fewer when T < k), sorted."""
    ends = segments.offsets[1:]
    back = np.minimum(segments.lengths, k)
    rows = (
        np.repeat(ends, back)
        - (np.arange(back.sum()) - np.repeat(np.cumsum(back) - back, back))
        - 1
    )
    return np.sort(rows)


def avi(
    actions: np.ndarray,
    segments: Segments,
    *,
    k: int = 3,
    lam: float = 0.1,
    changes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Raw (unnormalised) AVI per frame: (N,).

    ``changes`` is the ``(padded, raw)`` pair of :func:`action_change` when already computed.
    """
    padded, raw = action_change(actions, segments) if changes is None else changes
    out = lookahead_mean_variance(actions, segments, k, change=raw)
    out *= lam
    out += padded
    return out
