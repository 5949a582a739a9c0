"""The dataset behind a cache: tasks, gripper commands and decoded frames for the report.

A cache stores scores and retained frames but no images and no task strings; those come
from the dataset, found through ``--dataset`` or the root recorded in the manifest.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from frameskip.visual.frames import FrameReader

logger = logging.getLogger(__name__)

THUMBNAIL_MAX_SIDE = 160
"""Decoded frames are subsampled (by an integer stride) to at most about this many pixels."""


class DatasetLink:
    """A cache's dataset, opened for metadata, actions and frames.

    Raises ValueError when the dataset's episode lengths disagree with the cache's for an
    episode both hold (the cache was built for other data). When only the content differs
    (the dataset's fingerprint changed since the build) it warns, and ``mismatches`` says
    what differs: the timelines stay the cache's, the thumbnails come from the dataset.
    """

    def __init__(self, cache, root: str | Path, split: str | None = None) -> None:
        from frameskip.sources import open_source

        self.cache = cache
        self.root = Path(root)
        kw: dict = {}
        recorded = cache.manifest["dataset"]
        if recorded.get("action_key"):
            kw["action_key"] = recorded["action_key"]
        kw.update(rlds_options(cache, split))
        if recorded.get("subset"):  # a cache of some episodes: compare those alone
            kw["episodes"] = cache.episodes.tolist()
        self.source = open_source(self.root, **kw)
        self.infos = {int(e.episode_index): e for e in self.source.episodes()}
        lengths = dict(zip(cache.episodes.tolist(), cache.lengths.tolist()))
        for episode, info in self.infos.items():
            if episode in lengths and int(info.length) != int(lengths[episode]):
                raise ValueError(
                    f"the dataset {self.root} does not match the cache {cache.path}: episode "
                    f"{episode} has {info.length} frames there and {lengths[episode]} in the cache"
                )
        self._readers: dict[str | None, FrameReader] = {}
        self.mismatches = self._fingerprint_mismatches()
        if self.mismatches:
            logger.warning(
                "the dataset %s no longer matches the cache %s (%s): the figures show the "
                "cache's scores beside the dataset's current frames",
                self.root,
                cache.path,
                "; ".join(self.mismatches),
            )

    def _fingerprint_mismatches(self) -> list[str]:
        """What differs between the dataset now and the one the cache was built from."""
        from frameskip.cache.store import mismatches

        return mismatches(self.cache.manifest, details=self.source.fingerprint_details())

    @property
    def camera_keys(self) -> tuple[str, ...]:
        return tuple(self.source.camera_keys)

    def tasks(self) -> dict[int, str | None]:
        """Task string per episode id (None where the dataset has none)."""
        return {episode: info.task for episode, info in self.infos.items()}

    def task(self, episode: int) -> str | None:
        info = self.infos.get(int(episode))
        return None if info is None else info.task

    def gripper_command(self, episode: int) -> np.ndarray | None:
        """The first declared gripper dimension of the episode's actions, (T,) float64, or
        None when the cache declares no gripper dimension or the actions cannot be read."""
        dims = self.cache.manifest.get("gripper_dims")
        if not dims:
            return None
        try:
            table = self.source.read_actions([int(episode)])
        except (ValueError, KeyError, OSError) as err:
            logger.warning("episode %d: cannot read the gripper actions (%s)", episode, err)
            return None
        return np.asarray(table.actions[:, int(dims[0])], dtype=np.float64)

    def frames(self, episode: int, timesteps: Sequence[int], camera: str | None = None):
        """RGB frames (K, H, W, 3) uint8 of ``timesteps`` (ascending), subsampled to at most
        about ``THUMBNAIL_MAX_SIDE`` pixels a side. Raises ValueError when the dataset has no
        camera and ``FrameError`` when decoding fails."""
        from frameskip.visual.frames import open_frames

        if camera not in self._readers:
            self._readers[camera] = open_frames(self.source, camera)
        images = self._readers[camera].read(int(episode), np.asarray(timesteps, dtype=np.int64))
        step = max(1, int(np.ceil(max(images.shape[1:3]) / THUMBNAIL_MAX_SIDE)))
        return np.ascontiguousarray(images[:, ::step, ::step])


def rlds_options(cache, split: str | None = None) -> dict:
    """``split`` / ``episode_key`` to reopen the RLDS dataset of ``cache`` as it was scored
    (the manifest records both); ``split`` overrides a cache that records none. ValueError
    when it names another split than the recorded one."""
    recorded = cache.manifest["dataset"]
    if recorded.get("format") != "rlds":
        if split is not None:
            raise ValueError(f"--split applies to RLDS caches; {cache.path} is not one")
        return {}
    kw: dict = {}
    stored = recorded.get("split")
    if split is not None and stored is not None and split != stored:
        raise ValueError(
            f"the cache {cache.path} was scored on split {stored!r}, not {split!r} (score that "
            f"split into its own cache: `frameskip score DATASET --split {split}`)"
        )
    if split or stored:
        kw["split"] = split or stored
    identity = recorded.get("episode_key") or {}
    if identity.get("fields"):
        kw["episode_key"] = ",".join(identity["fields"])
    return kw


def dataset_root(cache, dataset=None, need: str = "videos") -> Path | None:
    """The cache's dataset on disk, or None.

    ``dataset`` if given: a path, a LeRobot repo id or a
    :class:`frameskip.sources.ResolvedDataset` (a repo id is resolved and fetched as LeRobot
    does; it must exist). Else the dataset the manifest records: its root when it still
    exists, else (named by repo id) the repo id resolved again, fetched when missing. For
    a LeRobot repo id ``need`` says what must be on disk (``"videos"``: also the videos,
    for thumbnails; ``"data"``). A recorded dataset that cannot be found is None (warned).
    """
    from frameskip.sources import DatasetNotFoundError, ResolvedDataset, resolve_dataset
    from frameskip.sources.hub import resolve_recorded

    if dataset is not None:
        resolved = (
            dataset if isinstance(dataset, ResolvedDataset) else resolve_dataset(dataset, need=need)
        )
        if not resolved.path.exists():
            raise FileNotFoundError(f"dataset {resolved.path} does not exist")
        return resolved.path
    try:
        recorded = resolve_recorded(cache.manifest.get("dataset", {}), need)
    except DatasetNotFoundError as err:
        logger.warning("the cache's dataset is not available: %s", err)
        return None
    if recorded is None:
        return None
    if recorded.note:
        logger.warning("%s", recorded.note)
    return recorded.path


def open_dataset(
    cache, dataset=None, need: str = "videos", split: str | None = None
) -> DatasetLink | None:
    """The cache's dataset (see :func:`dataset_root`), or None when it is not available.

    A dataset given explicitly must open; the recorded root is only used when it opens.
    An RLDS dataset is opened at the recorded split (or ``split``) and episode key.
    """
    root = dataset_root(cache, dataset, need)
    if root is None:
        return None
    if dataset is not None or split is not None:
        return DatasetLink(cache, root, split)
    try:
        return DatasetLink(cache, root)
    except (ValueError, OSError) as err:
        logger.warning("not using the recorded dataset root %s: %s", root, err)
        return None
