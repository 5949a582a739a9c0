"""The trajectory-source contract: episode metadata, actions and a content fingerprint.

A source reads actions (and optionally low-dimensional state) from a dataset without
touching images or videos. Every source offers two paths:

* ``read_actions()`` — the fast path: all requested episodes in one vectorised pass, as
  one ``(N, D)`` float64 array plus per-episode lengths.
* ``iter_trajectories()`` — one episode at a time, with chosen state columns.

Episodes are always addressed by the dataset's own episode id (``episode_index``), never
by position, and are returned in ascending episode id order.
"""

from __future__ import annotations

import abc
import hashlib
import json
import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.validation import check_gripper_dims

logger = logging.getLogger(__name__)

__all__ = [
    "CHUNK_FRAMES",
    "ActionTable",
    "DatasetNotFoundError",
    "EpisodeInfo",
    "SourceError",
    "SourceKeyError",
    "Trajectory",
    "IndexedSource",
    "TrajectorySource",
    "diff_fingerprint_details",
    "fingerprint_from_details",
    "gripper_dims_from_names",
    "normalize_gripper_dims",
    "plan_chunks",
]


# --------------------------------------------------------------------------- errors


class SourceError(ValueError):
    """A dataset on disk is malformed or disagrees with itself."""


class SourceKeyError(SourceError, KeyError):
    """A requested column, key or episode does not exist (also a ``KeyError``)."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class DatasetNotFoundError(SourceError, FileNotFoundError):
    """A dataset root or one of its files is missing (also a ``FileNotFoundError``)."""


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class EpisodeInfo:
    """Metadata of one episode.

    ``global_from`` is the dataset-wide frame ``index`` of the episode's frame 0
    (LeRobot ``dataset_from_index``); frame ``t`` of the episode has global index
    ``global_from + t``.
    """

    episode_index: int
    length: int
    global_from: int
    task: str | None


@dataclass(frozen=True)
class Trajectory:
    """One episode: ``actions`` is ``(T, D)`` float64; each state is ``(T, d)`` float64."""

    info: EpisodeInfo
    actions: np.ndarray
    states: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.actions.shape[0])


@dataclass(frozen=True)
class ActionTable:
    """Actions of several episodes, concatenated in ascending episode id order.

    ``actions`` is ``(N, D)`` float64 with ``N == lengths.sum()``; ``lengths``,
    ``episode_indices`` and ``global_from`` are ``(E,)`` int64.
    """

    actions: np.ndarray
    lengths: np.ndarray
    episode_indices: np.ndarray
    global_from: np.ndarray

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.actions.shape[0])

    @property
    def offsets(self) -> np.ndarray:
        """``(E + 1,)`` int64 row offsets: episode ``k`` is ``actions[offsets[k]:offsets[k+1]]``."""
        out = np.zeros(self.lengths.shape[0] + 1, dtype=np.int64)
        np.cumsum(self.lengths, out=out[1:])
        return out

    def split(self) -> list[np.ndarray]:
        """Per-episode ``(T_k, D)`` views into ``actions``."""
        return np.split(self.actions, self.offsets[1:-1])


# --------------------------------------------------------------------------- helpers


def gripper_dims_from_names(names: Sequence[str] | None) -> tuple[int, ...] | None:
    """Indices of action names containing ``"gripper"`` (case-insensitive); None if none."""
    if not names:
        return None
    dims = tuple(i for i, n in enumerate(names) if "gripper" in str(n).lower())
    return dims or None


def normalize_gripper_dims(
    dims: int | Sequence[int] | None, action_dim: int, dataset: str
) -> tuple[int, ...] | None:
    """:func:`frameskip.validation.check_gripper_dims` with errors naming ``dataset``."""
    return check_gripper_dims(dims, action_dim, where=dataset)


def select_episode_ids(
    available: np.ndarray, episodes: Sequence[int] | None, dataset: str
) -> np.ndarray:
    """Validate requested episode ids against ``available`` (sorted int64).

    Returns the sorted unique requested ids (all of ``available`` for None). Raises
    ``SourceKeyError`` naming unknown ids.
    """
    if episodes is None:
        return available
    req = np.unique(np.asarray(list(episodes), dtype=np.int64))
    if req.size == 0:
        raise ValueError(f"{dataset}: empty episode selection")
    missing = req[~np.isin(req, available)]
    if missing.size:
        shown = ", ".join(str(int(m)) for m in missing[:10])
        raise SourceKeyError(
            f"{dataset}: unknown episode id(s) {shown}; the dataset has {available.size} "
            f"episodes with ids {int(available[0])}..{int(available[-1])}"
        )
    return req


CHUNK_FRAMES = 1 << 20
"""Default frames per chunk of :meth:`TrajectorySource.iter_action_chunks` and so of a
streaming cache build (1,048,576: with 7-D actions a build peaked at 0.5 - 0.7 GiB, and
larger chunks were no faster)."""


def plan_chunks(lengths: np.ndarray, max_frames: int) -> list[tuple[int, int]]:
    """Split episodes of ``lengths`` (E,) into consecutive position ranges ``[a, b)`` of at
    most ``max_frames`` frames each (one episode alone when it is longer); every episode is
    in exactly one range, none is empty (no ranges for E = 0)."""
    if max_frames < 1:
        raise ValueError(f"max_frames must be a positive number of frames, got {max_frames}")
    bounds, lo, held = [], 0, 0
    for i, n in enumerate(np.asarray(lengths, dtype=np.int64).tolist()):
        if i > lo and held + n > max_frames:
            bounds.append((lo, i))
            lo, held = i, 0
        held += n
    if len(lengths):
        bounds.append((lo, len(lengths)))
    return bounds


DIGEST_PARTS = 8


class ActionDigest:
    """The action fingerprint computed incrementally: fed the actions of all episodes in
    ascending id order, chunk by chunk, it gives exactly what one pass over the whole
    table gives (SHA-256 of ``DIGEST_PARTS`` equal byte slices, then of their digests).

    ``n_frames`` (N) must be the dataset's total frame count; the slices depend only on
    the byte length N * D * 8.
    """

    def __init__(self, source: TrajectorySource, n_frames: int):
        self.source = source
        self.n_frames = int(n_frames)
        self._dim: int | None = None
        self._hashers = [hashlib.sha256() for _ in range(DIGEST_PARTS)]
        self._bounds: np.ndarray | None = None
        self._pos = 0
        self._ids: list[np.ndarray] = []
        self._lengths: list[np.ndarray] = []

    def update(self, table: ActionTable) -> None:
        """Feed the next chunk (the episodes after those already fed)."""
        actions = np.ascontiguousarray(table.actions, dtype="<f8")
        if self._dim is None:
            self._dim = int(actions.shape[1])
            total = self.n_frames * self._dim * 8
            q, r = divmod(total, DIGEST_PARTS)
            sizes = [q + 1] * r + [q] * (DIGEST_PARTS - r)
            self._bounds = np.concatenate([[0], np.cumsum(sizes)])
        elif actions.shape[1] != self._dim:
            raise ValueError(
                f"{self.source.name}: actions have {actions.shape[1]} dimensions in some "
                f"episodes and {self._dim} in others"
            )
        data = actions.reshape(-1).view(np.uint8).data
        start, end = self._pos, self._pos + len(data)
        assert self._bounds is not None
        jobs = []
        for k in range(DIGEST_PARTS):
            lo, hi = max(start, int(self._bounds[k])), min(end, int(self._bounds[k + 1]))
            if lo < hi:
                jobs.append((self._hashers[k], data[lo - start : hi - start]))
        if len(jobs) > 1:  # hashlib releases the GIL: large chunks hash on every core
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(min(len(jobs), os.cpu_count() or 1)) as pool:
                list(pool.map(lambda job: job[0].update(job[1]), jobs))
        elif jobs:
            jobs[0][0].update(jobs[0][1])
        self._pos = end
        self._ids.append(np.asarray(table.episode_indices, dtype="<i8"))
        self._lengths.append(np.asarray(table.lengths, dtype="<i8"))

    def details(self) -> dict:
        """The fingerprint details (see :meth:`TrajectorySource.fingerprint_details`)."""
        dim = self._dim or 0
        if self._pos != self.n_frames * dim * 8:
            raise ValueError(
                f"{self.source.name}: the episodes hold {self._pos // max(dim * 8, 1)} frames, "
                f"the dataset's metadata {self.n_frames}"
            )
        ids = np.concatenate(self._ids) if self._ids else np.zeros(0, dtype="<i8")
        lengths = np.concatenate(self._lengths) if self._lengths else np.zeros(0, dtype="<i8")
        ids_lengths = np.ascontiguousarray(np.stack([ids, lengths], axis=1), dtype="<i8")
        h = hashlib.blake2b(digest_size=20)
        h.update(np.asarray([self.n_frames, dim], dtype="<i8").tobytes())
        h.update(hashlib.sha256(b"".join(x.digest() for x in self._hashers)).digest())
        return {
            "format": self.source.format,
            "action_key": self.source.action_key,
            "action_dim": dim,
            "episodes": int(ids.size),
            "frames": self.n_frames,
            "lengths_sha": _sha(ids_lengths.reshape(-1).view(np.uint8)),
            "actions_sha": h.hexdigest(),
            **self.source.identity_details(),
        }


def _sha(data: Any) -> str:
    h = hashlib.blake2b(digest_size=20)
    h.update(data)
    return h.hexdigest()


def fingerprint_from_details(details: dict) -> str:
    """The fingerprint digest of a ``fingerprint_details`` mapping."""
    return _sha(json.dumps(details, sort_keys=True).encode())


def diff_fingerprint_details(old: dict, new: dict) -> list[str]:
    """Human-readable list of the parts in which two ``fingerprint_details`` differ."""
    labels = {
        "format": "dataset format",
        "action_key": "action column",
        "action_dim": "action dimension",
        "episodes": "number of episodes",
        "frames": "number of frames",
        "lengths_sha": "episode ids or lengths",
        "actions_sha": "action values",
        "split": "splits",
        "episode_key": "episode keys",
        "episode_keys_sha": "episode key values",
    }
    out = []
    for key, label in labels.items():
        if old.get(key) != new.get(key):
            out.append(f"{label} differ: {old.get(key)!r} != {new.get(key)!r}")
    return out


# --------------------------------------------------------------------------- contract


class TrajectorySource(abc.ABC):
    """Abstract reader of per-episode actions (and state) from one dataset.

    Attributes: ``format`` (``"lerobot-v3.0"``, ``"lerobot-v2.1"``,
    ``"hdf5-robomimic"``, ``"memory"``), ``root`` (dataset path or None),
    ``action_key``, ``fps`` (Hz or None), ``camera_keys`` (image/video keys the
    dataset declares; never read), ``gripper_dims`` (non-negative action dims holding
    a gripper command, or None), ``action_names`` (one per action dim, or None),
    ``selection`` (the episode ids a source opened on part of a dataset reads, or None:
    all), ``origin`` (a :class:`frameskip.sources.hub.DatasetOrigin` for a dataset named
    by a LeRobot repo id, else None).
    """

    format: str
    root: Path | None
    action_key: str
    fps: float | None
    camera_keys: tuple[str, ...]
    gripper_dims: tuple[int, ...] | None
    action_names: tuple[str, ...] | None
    selection: tuple[int, ...] | None = None
    origin: Any = None

    _fingerprint_cache: dict | None = None

    @abc.abstractmethod
    def episodes(self) -> list[EpisodeInfo]:
        """All episodes in ascending episode id order (metadata only, no data read)."""

    @abc.abstractmethod
    def read_actions(self, episodes: Sequence[int] | None = None) -> ActionTable:
        """Actions of the given episode ids (all if None), sorted by id, in one pass."""

    @abc.abstractmethod
    def iter_trajectories(
        self, episodes: Sequence[int] | None = None, state_keys: Sequence[str] = ()
    ) -> Iterator[Trajectory]:
        """Yield one ``Trajectory`` per episode id (ascending), with ``state_keys`` read.

        An empty ``state_keys`` falls back to the keys given to the constructor.
        """

    # ---- conveniences shared by all sources

    @property
    def name(self) -> str:
        """A short label for messages: the root path or the format."""
        return str(self.root) if self.root is not None else f"<{self.format} source>"

    @property
    def num_episodes(self) -> int:
        return len(self.episodes())

    @property
    def num_frames(self) -> int:
        return sum(e.length for e in self.episodes())

    def episode_ids(self) -> np.ndarray:
        """``(E,)`` int64 episode ids, ascending."""
        return np.asarray([e.episode_index for e in self.episodes()], dtype=np.int64)

    def iter_action_chunks(
        self, max_frames: int = CHUNK_FRAMES, reuse_buffers: bool = False
    ) -> Iterator[ActionTable]:
        """The actions of every episode in ascending id order, as tables of consecutive
        episodes holding at most ``max_frames`` frames each (one episode when longer), so
        a whole dataset can be processed in bounded memory.

        ``reuse_buffers=True`` lets a source read the chunks into two buffers that
        alternate (fewer fresh pages: faster where first-touching memory is slow); a
        chunk's ``actions`` then stay valid only until the chunk after the next one is
        requested. Sources without buffers ignore it.
        """
        ids = self.episode_ids()
        lengths = np.asarray([e.length for e in self.episodes()], dtype=np.int64)
        for a, b in plan_chunks(lengths, max_frames):
            yield self.read_actions(ids[a:b].tolist())

    def fingerprint_details(self, table: ActionTable | None = None) -> dict:
        """Parts of the content fingerprint, so a mismatch can be explained.

        Keys: ``format``, ``action_key``, ``action_dim``, ``episodes`` (E), ``frames``
        (N), ``lengths_sha`` (over episode ids and lengths) and ``actions_sha`` (over
        the float64 action bytes and their shape). Computed once and cached; pass the
        full ``read_actions()`` table when it is already in hand to avoid a second read.
        Without it the actions are streamed in bounded chunks.
        """
        if self._fingerprint_cache is None:
            digest = ActionDigest(self, self.num_frames if table is None else table.num_frames)
            chunks = [table] if table is not None else self.iter_action_chunks(reuse_buffers=True)
            for chunk in chunks:
                digest.update(chunk)
            self._fingerprint_cache = digest.details()
        return dict(self._fingerprint_cache)

    def identity_details(self) -> dict:
        """More fingerprint parts naming how episodes are identified (RLDS: split and
        episode key); empty for sources whose episode ids are the dataset's own."""
        return {}

    def fingerprint(self) -> str:
        """Hex digest over format, action key, episode ids + lengths and action bytes."""
        return fingerprint_from_details(self.fingerprint_details())

    def __repr__(self) -> str:
        root = f" root={str(self.root)!r}" if self.root is not None else ""
        return (
            f"<{type(self).__name__} format={self.format!r}{root} action_key={self.action_key!r}>"
        )


class IndexedSource(TrajectorySource):
    """A source whose episode table (ids, lengths, global offsets, tasks) is known when it is
    opened: subclasses call :meth:`_set_episodes` once and get ``episodes()``, episode
    selection and the :class:`ActionTable` layout."""

    _ids: np.ndarray
    _lengths: np.ndarray
    _from: np.ndarray
    _pos: dict[int, int]
    _infos: list[EpisodeInfo]

    def _set_episodes(
        self,
        ids: np.ndarray,
        lengths: np.ndarray,
        global_from: np.ndarray,
        tasks: Sequence[str | None],
    ) -> None:
        """Record the episode table, sorted by id (all (E,); ``global_from`` int64)."""
        self._ids, self._lengths, self._from = ids, lengths, global_from
        self._pos = {int(e): i for i, e in enumerate(ids)}
        self._infos = [
            EpisodeInfo(int(e), int(n), int(g), None if t is None else str(t))
            for e, n, g, t in zip(ids, lengths, global_from, tasks, strict=True)
        ]

    def episodes(self) -> list[EpisodeInfo]:
        return list(self._infos)

    def _select(self, episodes: Sequence[int] | None) -> tuple[np.ndarray, np.ndarray]:
        """The requested episode ids (sorted, checked) and their positions in the table."""
        sel = select_episode_ids(self._ids, episodes, self.name)
        return sel, np.asarray([self._pos[int(e)] for e in sel], dtype=np.int64)

    def _action_table(self, actions: np.ndarray, sel: np.ndarray, pos: np.ndarray) -> ActionTable:
        """The :class:`ActionTable` of episodes ``sel`` (positions ``pos``) from their rows."""
        return ActionTable(
            actions=actions,
            lengths=self._lengths[pos].copy(),
            episode_indices=sel.copy(),
            global_from=self._from[pos].copy(),
        )
