"""robomimic / LIBERO HDF5 files read with h5py.

Layout: ``data/demo_N/<action_key>`` (``(T, D)``, default key ``"actions"``),
``data/demo_N/obs/<key>`` for observations and optional per-demo attribute
``num_samples``. Demos are sorted by their integer ``N``, which becomes the episode id;
``global_from`` is the cumulative length in that order. Image observations
(``uint8`` datasets with 3+ dims) are listed in ``camera_keys`` and never read.

Default gripper dim: the last action dim. robomimic and LIBERO store 7-D OSC actions
``(dx, dy, dz, droll, dpitch, dyaw, gripper)`` whose last entry is the gripper command
(-1 open, +1 close).

Task: LIBERO's ``data.attrs["problem_info"]`` JSON ``language_instruction`` when
present, else None. fps: ``env_kwargs.control_freq`` in ``data.attrs["env_args"]``
when present, else None.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

from .base import (
    ActionTable,
    DatasetNotFoundError,
    IndexedSource,
    SourceError,
    SourceKeyError,
    Trajectory,
    normalize_gripper_dims,
)

logger = logging.getLogger(__name__)

__all__ = ["HDF5Source"]

_DEMO_RE = re.compile(r"^demo_(\d+)$")


def _h5py():
    return require("h5py", "data", "reading HDF5 datasets")


def _json_attr(attrs: Any, key: str) -> dict | None:
    if key not in attrs:
        return None
    raw = attrs[key]
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        val = json.loads(str(raw))
    except (json.JSONDecodeError, TypeError):
        return None
    return val if isinstance(val, dict) else None


def _task_and_rate(attrs: Any) -> tuple[str | None, float | None, dict]:
    """The task (LIBERO ``problem_info.language_instruction``), the control rate (robomimic
    ``env_args.env_kwargs.control_freq``) and the parsed ``env_args``, when present."""
    problem = _json_attr(attrs, "problem_info") or {}
    task = problem.get("language_instruction")
    if isinstance(task, (list, tuple)):
        task = " ".join(str(t) for t in task)
    env_args = _json_attr(attrs, "env_args") or {}
    freq = (env_args.get("env_kwargs") or {}).get("control_freq")
    fps = float(freq) if isinstance(freq, (int, float)) else None
    return (str(task) if task else None), fps, env_args


class HDF5Source(IndexedSource):
    """Episodes of a robomimic / LIBERO HDF5 file (one demo group per episode)."""

    format = "hdf5-robomimic"
    root: Path

    def __init__(
        self,
        root: str | Path,
        *,
        action_key: str = "actions",
        gripper_dims: int | Sequence[int] | None = None,
        state_keys: Sequence[str] = (),
    ) -> None:
        h5py = _h5py()
        self.root = Path(root)
        self.action_key = action_key
        self.state_keys = tuple(state_keys)
        if not self.root.exists():
            raise DatasetNotFoundError(f"HDF5 dataset {self.root} does not exist")
        if not self.root.is_file():
            raise SourceError(f"HDF5 dataset {self.root} is not a file")
        try:
            fh = h5py.File(self.root, "r")
        except OSError as exc:
            raise SourceError(f"cannot open HDF5 file {self.root}: {exc}") from exc
        with fh:
            if "data" not in fh or not isinstance(fh["data"], h5py.Group):
                raise SourceError(
                    f"{self.root}: no 'data' group; expected the robomimic/LIBERO layout "
                    "data/demo_N/actions"
                )
            data = fh["data"]
            demos = self._demo_groups(data)
            self._names = [name for _, name in demos]
            self._ids = np.asarray([n for n, _ in demos], dtype=np.int64)
            self._lengths, self.action_dim = self._action_shapes(data)
            self._from = np.zeros(self._ids.size, dtype=np.int64)
            np.cumsum(self._lengths[:-1], out=self._from[1:])

            first = data[self._names[0]]
            obs = first.get("obs")
            cams = []
            if isinstance(obs, h5py.Group):
                for k, v in obs.items():
                    if isinstance(v, h5py.Dataset) and v.dtype == np.uint8 and v.ndim >= 3:
                        cams.append(k)
            self.camera_keys = tuple(cams)
            for k in self.state_keys:
                self._resolve(first, k)
            self._task, self.fps, env_args = _task_and_rate(data.attrs)
        self.env_args = env_args
        self.action_names = None
        dims = -1 if gripper_dims is None else gripper_dims
        self.gripper_dims = normalize_gripper_dims(dims, self.action_dim, str(self.root))
        self._set_episodes(self._ids, self._lengths, self._from, [self._task] * self._ids.size)

    def _demo_groups(self, data) -> list[tuple[int, str]]:
        """``(N, "demo_N")`` for every demo group, sorted by N."""
        demos = []
        for name in data.keys():
            m = _DEMO_RE.match(name)
            if m:
                demos.append((int(m.group(1)), name))
            else:
                logger.debug("%s: ignoring non-demo group data/%s", self.root, name)
        if not demos:
            raise SourceError(f"{self.root}: the dataset has zero episodes (no data/demo_N)")
        return sorted(demos)

    def _action_shapes(self, data) -> tuple[np.ndarray, int]:
        """Per-demo lengths (E,) and the common action width D, checked."""
        h5py = _h5py()
        lengths, dim = [], None
        for i, name in enumerate(self._names):
            grp = data[name]
            ds = grp.get(self.action_key)
            where = f"{self.root}: data/{name}"
            if ds is None or not isinstance(ds, h5py.Dataset):
                raise SourceKeyError(
                    f"{where} has no dataset {self.action_key!r}; available "
                    f"keys: {', '.join(sorted(grp.keys()))}"
                )
            if ds.ndim not in (1, 2):
                raise SourceError(
                    f"{where}/{self.action_key} has shape {ds.shape}; expected (T, D)"
                )
            d = 1 if ds.ndim == 1 else int(ds.shape[1])
            if dim is not None and d != dim:
                raise SourceError(f"{where}/{self.action_key} has D={d}, earlier demos D={dim}")
            dim = d
            n = int(ds.shape[0])
            if "num_samples" in grp.attrs and int(grp.attrs["num_samples"]) != n:
                raise SourceError(
                    f"episode {int(self._ids[i])} ({where}): attribute "
                    f"num_samples={int(grp.attrs['num_samples'])} disagrees with {n} rows in "
                    f"{self.action_key}"
                )
            lengths.append(n)
        return np.asarray(lengths, dtype=np.int64), int(dim)  # type: ignore[arg-type]

    def _resolve(self, grp: Any, key: str) -> Any:
        """``obs/<key>`` if it exists, else ``<key>`` directly under the demo group."""
        h5py = _h5py()
        obs = grp.get("obs")
        if isinstance(obs, h5py.Group) and isinstance(obs.get(key), h5py.Dataset):
            return obs[key]
        if isinstance(grp.get(key), h5py.Dataset):
            return grp[key]
        avail = sorted(obs.keys()) if isinstance(obs, h5py.Group) else []
        raise SourceKeyError(
            f"{self.root}: {grp.name} has no state key {key!r} (looked in obs/ and the demo "
            f"group); obs keys: {', '.join(avail)}; demo keys: {', '.join(sorted(grp.keys()))}"
        )

    def _open(self):
        try:
            return _h5py().File(self.root, "r")
        except OSError as exc:
            raise SourceError(f"cannot open HDF5 file {self.root}: {exc}") from exc

    def read_actions(self, episodes: Sequence[int] | None = None) -> ActionTable:
        sel, pos = self._select(episodes)
        lengths = self._lengths[pos]
        out = np.empty((int(lengths.sum()), self.action_dim), dtype=np.float64)
        row = 0
        with self._open() as fh:
            data = fh["data"]
            for p, n in zip(pos, lengths, strict=True):
                name = self._names[p]
                try:
                    arr = data[name][self.action_key][()]
                except (OSError, KeyError) as exc:
                    raise SourceError(
                        f"{self.root}: cannot read data/{name}/{self.action_key}: {exc}"
                    ) from exc
                out[row : row + int(n)] = arr.reshape(int(n), self.action_dim)
                row += int(n)
        return self._action_table(out, sel, pos)

    def iter_trajectories(
        self, episodes: Sequence[int] | None = None, state_keys: Sequence[str] = ()
    ) -> Iterator[Trajectory]:
        keys = tuple(state_keys) or self.state_keys
        sel, _ = self._select(episodes)
        with self._open() as fh:
            data = fh["data"]
            for e in sel:
                p = self._pos[int(e)]
                grp = data[self._names[p]]
                n = int(self._lengths[p])
                actions = np.asarray(grp[self.action_key][()], dtype=np.float64).reshape(n, -1)
                states = {}
                for k in keys:
                    arr = np.asarray(self._resolve(grp, k)[()], dtype=np.float64)
                    if arr.shape[0] != n:
                        raise SourceError(
                            f"episode {int(e)} ({self.root}: {grp.name}): state {k!r} has "
                            f"{arr.shape[0]} rows, actions have {n}"
                        )
                    states[k] = arr.reshape(n, -1)
                yield Trajectory(info=self._infos[p], actions=actions, states=states)
