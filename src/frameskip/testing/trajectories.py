"""Synthetic trajectories laid out flat for the batch API, the demo and benchmarks.

:func:`make_set` draws trajectory lengths and takes the actions of
:func:`frameskip.testing.make_pick_place_trajectories` (the one synthetic generator: a reach
with a hesitation, a grasp, a transport, a release and a retreat, with small noise), so the
arrays benchmarks time and the datasets tests write are the same kind of demonstration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frameskip.testing.datasets import MIN_LENGTH, make_pick_place_trajectories


@dataclass(frozen=True)
class SyntheticSet:
    """Trajectories concatenated: ``actions`` (N, 7) float64 with the gripper command last,
    ``lengths`` (E,), and the frames of each trajectory's grasp (gripper 0 -> 1) and release
    (1 -> 0), ``events`` (E, 2)."""

    actions: np.ndarray
    lengths: np.ndarray
    events: np.ndarray

    gripper_dims = (6,)

    def trajectory(self, i: int) -> np.ndarray:
        start = int(self.lengths[:i].sum())
        return self.actions[start : start + int(self.lengths[i])]


def gripper_events(gripper: np.ndarray) -> tuple[int, int]:
    """(grasp, release): the first frame the command is 1, the first 0 after it."""
    closed = np.flatnonzero(gripper > 0.5)
    if closed.size == 0 or closed[-1] + 1 >= gripper.size:
        raise ValueError("the gripper command never closes and reopens")
    return int(closed[0]), int(closed[-1]) + 1


def make_set(
    n_trajectories: int = 16, min_len: int = 60, max_len: int = 400, seed: int = 0
) -> SyntheticSet:
    """``n_trajectories`` pick-and-place trajectories with lengths uniform in
    [min_len, max_len] (``min_len`` >= 24), deterministic in the arguments."""
    if min_len < MIN_LENGTH or max_len < min_len:
        raise ValueError(
            f"synthetic trajectories need at least {MIN_LENGTH} frames and "
            f"min_len <= max_len, got {min_len}..{max_len}"
        )
    lengths = np.random.default_rng(seed).integers(min_len, max_len + 1, size=n_trajectories)
    episodes = make_pick_place_trajectories(n_trajectories, seed, lengths=lengths.tolist())
    actions = [np.asarray(ep["actions"], dtype=np.float64) for ep in episodes]
    return SyntheticSet(
        actions=np.concatenate(actions),
        lengths=lengths.astype(np.int64),
        events=np.asarray([gripper_events(a[:, 6]) for a in actions], dtype=np.int64),
    )
