"""Visual-action coherence: ``VAC(t) = ||v_t - v_{t-1}|| / (||a_t - a_{t-1}|| + eps)``.

Evaluated between consecutive *sampled* frames (at most ``max_frames`` per trajectory,
evenly spaced, first and last included), linearly interpolated back to every frame and
clipped at a percentile.
"""

from __future__ import annotations

import numpy as np


def sample_frames(length: int, max_frames: int = 16) -> np.ndarray:
    """Evenly spaced unique frame indices in [0, length), first and last included: (S,) int64.

    ``S = min(length, max_frames)``.
    """
    if length < 1:
        raise ValueError(f"cannot sample frames of a trajectory of length {length}")
    n = min(length, max_frames)
    return np.unique(np.round(np.linspace(0, length - 1, n)).astype(np.int64))


def vac_from_features(
    features: np.ndarray,
    frames: np.ndarray,
    actions: np.ndarray,
    *,
    eps: float = 1e-6,
    clip_percentile: float = 95.0,
) -> np.ndarray:
    """Raw VAC for one trajectory, interpolated to every frame and clipped: (T,).

    Args:
        features: (S, F) visual features of the sampled frames, in order.
        frames: (S,) strictly increasing frame indices of those features.
        actions: (T, D) the trajectory's actions (already scaled if scaling is used).
    Edge cases: one sampled frame gives zeros; the first sampled frame takes the value of
    the second (as AVI pads frame 0); frames outside [frames[0], frames[-1]] take the value
    at the nearest end.
    """
    t_len = actions.shape[0]
    if features.shape[0] != frames.shape[0]:
        raise ValueError(f"{features.shape[0]} feature rows for {frames.shape[0]} sampled frames")
    if frames.size < 2:
        return np.zeros(t_len)
    dv = np.linalg.norm(np.diff(features, axis=0), axis=1)
    da = np.linalg.norm(np.diff(actions[frames], axis=0), axis=1)
    at_samples = np.empty(frames.size)
    at_samples[1:] = dv / (da + eps)
    at_samples[0] = at_samples[1]
    full = np.interp(np.arange(t_len), frames, at_samples)
    return np.minimum(full, np.percentile(full, clip_percentile))
