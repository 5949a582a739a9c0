"""An in-memory source built from a list of per-episode action arrays."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from frameskip.validation import check_actions

from .base import (
    ActionTable,
    IndexedSource,
    SourceKeyError,
    Trajectory,
    gripper_dims_from_names,
    normalize_gripper_dims,
)

__all__ = ["MemorySource"]


def _episode_arrays(actions: Sequence[Any]) -> list[np.ndarray]:
    """Per-episode (T_k, D) float64 arrays: at least one episode, T_k >= 1, one D."""
    if isinstance(actions, np.ndarray) and actions.ndim == 2:
        raise ValueError(
            "MemorySource: pass a list of per-episode (T, D) arrays, not one 2-D array"
        )
    arrays = [check_actions(a, where=f"MemorySource episode {i}") for i, a in enumerate(actions)]
    if not arrays:
        raise ValueError("MemorySource: the dataset has zero episodes")
    dim = arrays[0].shape[1]
    for i, a in enumerate(arrays):
        if a.shape[0] == 0:
            raise ValueError(f"MemorySource episode {i}: zero frames")
        if a.shape[1] != dim:
            raise ValueError(f"MemorySource episode {i}: D={a.shape[1]}, episode 0 has D={dim}")
    return arrays


def _episode_states(i: int, states: Mapping[str, Any], rows: int) -> dict[str, np.ndarray]:
    """Episode ``i``'s states as (T, d) float64 arrays of ``rows`` rows each."""
    out = {}
    for k, v in states.items():
        m = check_actions(v, f"state {k!r}", where=f"MemorySource episode {i}")
        if m.shape[0] != rows:
            raise ValueError(
                f"MemorySource episode {i}: state {k!r} has {m.shape[0]} rows, actions have {rows}"
            )
        out[k] = m
    return out


class MemorySource(IndexedSource):
    """Episodes held in memory.

    ``actions``: one ``(T_k, D)`` array per episode (1-D becomes ``(T_k, 1)``); every
    episode needs ``T_k >= 1`` and the same D. ``tasks``: one string (or None) per
    episode. ``states``: one mapping ``{key: (T_k, d) array}`` per episode.
    ``episode_indices`` default to ``0..E-1`` and must be unique; episodes are kept in
    ascending id order and ``global_from`` is the cumulative length in that order.
    Arrays are copied to float64.
    """

    format = "memory"

    def __init__(
        self,
        actions: Sequence[Any],
        *,
        tasks: Sequence[str | None] | None = None,
        states: Sequence[Mapping[str, Any]] | None = None,
        episode_indices: Sequence[int] | None = None,
        fps: float | None = None,
        gripper_dims: int | Sequence[int] | None = None,
        action_names: Sequence[str] | None = None,
        camera_keys: Sequence[str] = (),
        action_key: str = "action",
        state_keys: Sequence[str] = (),
    ) -> None:
        arrays = _episode_arrays(actions)
        n, dim = len(arrays), arrays[0].shape[1]
        ids = (
            np.arange(n, dtype=np.int64)
            if episode_indices is None
            else np.asarray(list(episode_indices), dtype=np.int64)
        )
        if ids.shape != (n,):
            raise ValueError(f"MemorySource: {ids.size} episode_indices for {n} episodes")
        if np.unique(ids).size != n:
            raise ValueError("MemorySource: episode_indices must be unique")
        if tasks is not None and len(tasks) != n:
            raise ValueError(f"MemorySource: {len(tasks)} tasks for {n} episodes")
        if states is not None and len(states) != n:
            raise ValueError(f"MemorySource: {len(states)} state mappings for {n} episodes")
        state_dicts = [
            _episode_states(i, states[i] if states is not None else {}, arrays[i].shape[0])
            for i in range(n)
        ]

        order = np.argsort(ids, kind="stable")
        self._ids = ids[order]
        self._actions = [arrays[i] for i in order]
        self._states = [state_dicts[i] for i in order]
        task_list = [None] * n if tasks is None else [tasks[i] for i in order]
        lengths = np.asarray([a.shape[0] for a in self._actions], dtype=np.int64)
        global_from = np.zeros(n, dtype=np.int64)
        np.cumsum(lengths[:-1], out=global_from[1:])
        self._set_episodes(self._ids, lengths, global_from, task_list)

        self.root = None
        self.action_key = action_key
        self.action_dim = int(dim)
        self.fps = None if fps is None else float(fps)
        self.camera_keys = tuple(camera_keys)
        if action_names is not None:
            action_names = tuple(str(x) for x in action_names)
            if len(action_names) != dim:
                raise ValueError(f"MemorySource: {len(action_names)} action_names for D={dim}")
        self.action_names = action_names
        if gripper_dims is None:
            self.gripper_dims = gripper_dims_from_names(action_names)
        else:
            self.gripper_dims = normalize_gripper_dims(gripper_dims, dim, "MemorySource")
        self.state_keys = tuple(state_keys)

    def read_actions(self, episodes: Sequence[int] | None = None) -> ActionTable:
        sel, pos = self._select(episodes)
        return self._action_table(np.concatenate([self._actions[p] for p in pos]), sel, pos)

    def iter_trajectories(
        self, episodes: Sequence[int] | None = None, state_keys: Sequence[str] = ()
    ) -> Iterator[Trajectory]:
        keys = tuple(state_keys) or self.state_keys
        sel, _ = self._select(episodes)
        for e in sel:
            p = self._pos[int(e)]
            states = {}
            for k in keys:
                if k not in self._states[p]:
                    raise SourceKeyError(
                        f"MemorySource episode {int(e)}: no state {k!r}; available: "
                        f"{', '.join(self._states[p]) or '(none)'}"
                    )
                states[k] = self._states[p][k].copy()
            yield Trajectory(info=self._infos[p], actions=self._actions[p].copy(), states=states)
