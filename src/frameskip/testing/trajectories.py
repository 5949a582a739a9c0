"""Synthetic pick-and-place trajectories for the demo, tests and benchmarks (numpy only).

Each trajectory is a reach with a hesitation, a grasp (gripper flips 0 -> 1), a transport
and a release (1 -> 0), then a short retreat, with small noise: mostly smooth motion with a
few decisive frames, as in real teleoperated demonstrations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SyntheticSet:
    """Trajectories concatenated: ``actions`` (N, 7) with the gripper last, ``lengths`` (E,),
    and the frames of each trajectory's grasp and release, ``events`` (E, 2)."""

    actions: np.ndarray
    lengths: np.ndarray
    events: np.ndarray

    gripper_dims = (6,)

    def trajectory(self, i: int) -> np.ndarray:
        start = int(self.lengths[:i].sum())
        return self.actions[start : start + int(self.lengths[i])]


def make_trajectory(length: int, rng: np.random.Generator) -> tuple[np.ndarray, int, int]:
    """One (T, 7) pick-and-place action sequence plus its grasp and release frames."""
    if length < 12:
        raise ValueError(f"synthetic trajectories need at least 12 frames, got {length}")
    grasp = int(length * rng.uniform(0.3, 0.45))
    release = int(length * rng.uniform(0.65, 0.8))
    t = np.arange(length)
    # Velocity-like xyz deltas: a smooth bump per phase, near zero while grasping/releasing.
    phase_edges = [0, grasp - 2, grasp + 2, release - 2, release + 2, length]
    xyz = np.zeros((length, 3))
    for lo, hi, amp in zip(phase_edges[:-1], phase_edges[1:], (1.0, 0.05, 0.8, 0.05, 0.5)):
        if hi <= lo:
            continue
        u = (t[lo:hi] - lo) / max(hi - lo - 1, 1)
        xyz[lo:hi] = amp * np.sin(np.pi * u)[:, None] * rng.uniform(-1, 1, size=3)
    # A hesitation in the approach: the operator pauses, then corrects.
    pause = int(grasp * rng.uniform(0.4, 0.7))
    xyz[pause : pause + max(2, length // 20)] *= 0.05
    rot = 0.05 * np.cumsum(rng.normal(size=(length, 3)), axis=0) / np.sqrt(length)
    noise = rng.normal(scale=0.01, size=(length, 6))
    gripper = ((t >= grasp) & (t < release)).astype(np.float64)
    actions = np.concatenate([xyz + noise[:, :3], rot + noise[:, 3:], gripper[:, None]], axis=1)
    return actions, grasp, release


def make_set(
    n_trajectories: int = 16, min_len: int = 60, max_len: int = 400, seed: int = 0
) -> SyntheticSet:
    """``n_trajectories`` trajectories with lengths uniform in [min_len, max_len]."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(min_len, max_len + 1, size=n_trajectories)
    parts, events = [], []
    for length in lengths:
        actions, grasp, release = make_trajectory(int(length), rng)
        parts.append(actions)
        events.append((grasp, release))
    return SyntheticSet(
        actions=np.concatenate(parts),
        lengths=lengths.astype(np.int64),
        events=np.asarray(events, dtype=np.int64),
    )
