"""Near-static ("idle") frames: one definition for the ``idle-trim`` preset, trimming and reports.

A frame's *motion* is read from the commanded actions, in one of two ways that match the two
kinds of action space robot datasets use (``signal``):

- ``change``: ``m_t = ||a_t - a_{t-1}||`` (frame 0 takes frame 1's value), for actions that
  are absolute targets (joint or end-effector positions: LeRobot's SO-100/101, Koch, ALOHA
  recordings). The robot is still when its target does not move.
- ``magnitude``: ``m_t = ||a_t||`` over the non-gripper dimensions, for actions that are
  deltas or velocities (Meta-World, many Open X-Embodiment datasets). The robot is still
  when the command is zero. A gripper transition counts as motion.

A frame is *near-static* when ``m_t <= threshold * P95_e(m)``, with ``P95_e`` the 95th
percentile of the motion over its own trajectory (the rule that chooses the threshold from
the data: scale-free, per trajectory, so the same frames are found however trajectories are
batched or streamed), **and** it lies in a run of at least ``min_run`` consecutive such
frames (a brief stop inside a movement, a zero crossing, is not idleness) or in a run that
spans its whole trajectory. A trajectory with no motion at all (``P95 = 0``) is
near-static throughout.

Runs are classified as the *head* (a run that starts at frame 0), the *tail* (a run that
ends at the last frame) and *internal* runs. Actions are scaled as the caller's
configuration says before the motion is computed. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from frameskip.cues.avi import action_change
from frameskip.cues.gripper import gripper_transitions
from frameskip.segments import Segments

IDLE_SIGNALS = ("change", "magnitude")
PERCENTILE = 95.0
"""The motion percentile (per trajectory) that ``threshold`` is a fraction of."""


@dataclass(frozen=True)
class IdleFrames:
    """Near-static frames of many trajectories.

    Attributes:
        mask: (N,) bool, near-static frames.
        motion: (N,) float64, the motion signal ``m_t``.
        thresholds: (E,) float64, the per-trajectory threshold in motion units.
        head, tail, internal: (E,) int64 near-static frames in the head run, the tail run
            and the internal runs of each trajectory (a trajectory idle throughout counts
            all its frames as head).
        internal_runs: (E,) int64 number of internal runs.
    """

    mask: np.ndarray
    motion: np.ndarray
    thresholds: np.ndarray
    head: np.ndarray
    tail: np.ndarray
    internal: np.ndarray
    internal_runs: np.ndarray

    @property
    def share(self) -> float:
        """Near-static share of all frames (0 for no frames)."""
        return float(self.mask.mean()) if self.mask.size else 0.0


def motion_signal(
    actions: np.ndarray | None,
    segments: Segments,
    *,
    signal: str = "change",
    gripper_dims: Sequence[int] | None = None,
    change: np.ndarray | None = None,
    transitions: np.ndarray | None = None,
    transition_tol: float = 0.05,
) -> np.ndarray:
    """Per-frame motion ``m_t`` (N,) float64 (see the module docstring).

    Args:
        actions: (N, D) scaled actions; may be None for ``change`` when ``change`` (the raw
            action change of :func:`frameskip.cues.avi.action_change`, 0 at frame 0) is given.
        gripper_dims: dimensions excluded from ``magnitude`` (their transitions count as
            motion: ``transitions`` (N,) bool, or computed from the actions with
            ``transition_tol``).
    """
    if signal not in IDLE_SIGNALS:
        raise ValueError(f"idle signal must be one of {', '.join(IDLE_SIGNALS)}, got {signal!r}")
    if signal == "change":
        if change is None:
            if actions is None:
                raise ValueError("the 'change' idle signal needs the actions or their change")
            _, change = action_change(np.asarray(actions, dtype=np.float64), segments)
        motion = np.array(change, dtype=np.float64)
        # frame 0 has no previous frame: it takes frame 1's value (0 when T = 1)
        second = np.minimum(segments.starts + 1, segments.offsets[1:] - 1)
        motion[segments.starts] = np.where(segments.lengths > 1, motion[second], 0.0)
        return motion
    if actions is None:
        raise ValueError(
            "the 'magnitude' idle signal needs the actions (stored scores keep only their change)"
        )
    actions = np.asarray(actions, dtype=np.float64)
    dims = sorted({d % actions.shape[1] for d in (gripper_dims or ())})
    keep = [d for d in range(actions.shape[1]) if d not in dims] or list(range(actions.shape[1]))
    motion = np.linalg.norm(actions[:, keep], axis=1)
    if dims:
        if transitions is None:
            transitions = gripper_transitions(actions, segments, tuple(dims), transition_tol)
        motion = np.where(transitions, np.inf, motion)
    return motion


def idle_frames(
    motion: np.ndarray, segments: Segments, *, threshold: float = 0.05, min_run: int = 5
) -> IdleFrames:
    """Near-static frames from a motion signal (N,) (see the module docstring).

    ``threshold`` in [0, 1) is the fraction of each trajectory's 95th-percentile motion below
    which (inclusive) a frame is still; ``min_run`` >= 1 frames the shortest run that counts.
    """
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"idle threshold must be in [0, 1), got {threshold}")
    if int(min_run) != min_run or min_run < 1:
        raise ValueError(f"idle min_run must be an integer >= 1, got {min_run}")
    motion = np.asarray(motion, dtype=np.float64)
    p95 = segment_percentile(motion, segments, PERCENTILE)
    thresholds = threshold * p95
    still = motion <= segments.per_frame(thresholds)
    starts, run_id, run_len = mask_runs(still, segments)
    # a run counts from min_run frames, or when it spans its whole (shorter) trajectory
    run_seg = segments.seg[starts]
    needed = np.minimum(int(min_run), segments.lengths[run_seg])
    mask = still.copy()
    mask[still] = (run_len >= needed)[run_id[still]]
    head, tail, internal, internal_runs = _classify(mask, segments)
    return IdleFrames(mask, motion, thresholds, head, tail, internal, internal_runs)


def mask_runs(mask: np.ndarray, segments: Segments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of consecutive true frames of ``mask`` (N,), never crossing a trajectory.

    Returns ``(starts, run_id, length)``: (R,) int64 the flat position of each run's first
    frame, (N,) int64 each frame's run (meaningful where ``mask`` holds), (R,) int64 each
    run's length in frames.
    """
    at_start = np.zeros(mask.size, dtype=bool)
    at_start[segments.starts] = True
    first = mask & (~np.r_[False, mask[:-1]] | at_start)
    run_id = np.cumsum(first) - 1
    starts = np.flatnonzero(first)
    length = np.bincount(run_id[mask], minlength=starts.size).astype(np.int64)
    return starts, run_id, length


def segment_percentile(values: np.ndarray, segments: Segments, q: float) -> np.ndarray:
    """The ``q``-th percentile (linear interpolation, as numpy's default) of the finite values
    of each trajectory: (E,); 0 for a trajectory with none. One sort for all trajectories."""
    finite = np.isfinite(values)
    key = np.where(finite, values, np.inf)
    order = np.lexsort((key, segments.seg))
    ordered = key[order]
    count = segments.count(finite)
    pos = q / 100.0 * np.maximum(count - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(count - 1, 0))
    base = segments.starts
    a = ordered[np.minimum(base + lo, segments.n_frames - 1)]
    b = ordered[np.minimum(base + hi, segments.n_frames - 1)]
    out = a + (pos - lo) * np.where(hi > lo, b - a, 0.0)
    return np.where(count > 0, out, 0.0)


def _classify(mask: np.ndarray, segments: Segments) -> tuple[np.ndarray, ...]:
    """(head, tail, internal, internal_runs) per trajectory of a near-static mask."""
    e = segments.n_trajectories
    moving = ~mask
    idx = np.arange(segments.n_frames)
    big = np.iinfo(np.int64).max
    first_move = np.full(e, big, dtype=np.int64)
    last_move = np.full(e, -1, dtype=np.int64)
    seg = segments.seg[moving]
    np.minimum.at(first_move, seg, idx[moving])
    np.maximum.at(last_move, seg, idx[moving])
    none = first_move == big
    head = np.where(none, segments.lengths, first_move - segments.starts)
    tail = np.where(none, 0, segments.offsets[1:] - 1 - last_move)
    total = segments.count(mask)
    internal = total - head - tail
    starts, _, _ = mask_runs(mask, segments)
    runs = np.bincount(segments.seg[starts], minlength=e).astype(np.int64)
    internal_runs = runs - (head > 0) - ((tail > 0) & ~none)
    return head, tail, internal, internal_runs


def idle_table(idle: IdleFrames, segments: Segments) -> list[dict]:
    """One row per trajectory: episode, frames, head, tail, internal (frames, runs), share."""
    return [
        {
            "episode_index": int(segments.episode_indices[i]),
            "frames": int(segments.lengths[i]),
            "head": int(idle.head[i]),
            "tail": int(idle.tail[i]),
            "internal": int(idle.internal[i]),
            "internal_runs": int(idle.internal_runs[i]),
            "share": float((idle.head[i] + idle.tail[i] + idle.internal[i]) / segments.lengths[i]),
        }
        for i in range(segments.n_trajectories)
    ]


def idle_of_change(
    change: np.ndarray, segments: Segments, *, threshold: float = 0.05, min_run: int = 5
) -> IdleFrames:
    """Near-static frames from a stored action change (N,) (``||a_t - a_{t-1}||``, 0 at
    frame 0, as a cache keeps it): the ``change`` signal without the actions."""
    motion = motion_signal(None, segments, signal="change", change=change)
    return idle_frames(motion, segments, threshold=threshold, min_run=min_run)


def idle_summary(idle: IdleFrames, segments: Segments, top: int = 3) -> dict:
    """Shares of all frames (total, head, tail, internal) and the ``top`` episodes with the
    largest near-static share: ``{"share", "head", "tail", "internal", "episodes": [...]}``."""
    n = max(segments.n_frames, 1)
    rows = idle_table(idle, segments)
    worst = sorted(rows, key=lambda r: (-r["share"], r["episode_index"]))[:top]
    return {
        "share": idle.share,
        "head": float(idle.head.sum() / n),
        "tail": float(idle.tail.sum() / n),
        "internal": float(idle.internal.sum() / n),
        "episodes": worst,
    }
