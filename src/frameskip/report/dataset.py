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

    def __init__(self, cache, root: str | Path) -> None:
        from frameskip.sources import open_source

        self.cache = cache
        self.root = Path(root)
        kw = {}
        action_key = cache.manifest["dataset"].get("action_key")
        if action_key:
            kw["action_key"] = action_key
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


def dataset_root(cache, dataset: str | Path | None = None) -> Path | None:
    """``dataset`` if given (it must exist), else the root recorded in the manifest when it
    still exists, else None."""
    if dataset is not None:
        path = Path(dataset)
        if not path.exists():
            raise FileNotFoundError(f"dataset {path} does not exist")
        return path
    recorded = cache.manifest.get("dataset", {}).get("root")
    if recorded and Path(recorded).exists():
        return Path(recorded)
    return None


def open_dataset(cache, dataset: str | Path | None = None) -> DatasetLink | None:
    """The cache's dataset (see :func:`dataset_root`), or None when it is not available.

    A dataset given explicitly must open; the recorded root is only used when it opens.
    """
    root = dataset_root(cache, dataset)
    if root is None:
        return None
    if dataset is not None:
        return DatasetLink(cache, root)
    try:
        return DatasetLink(cache, root)
    except (ValueError, OSError) as err:
        logger.warning("not using the recorded dataset root %s: %s", root, err)
        return None
