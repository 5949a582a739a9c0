"""Fixtures for the training tests: a small real LeRobot dataset and its cache."""

import numpy as np
import pytest
import torch

from frameskip import Cache
from frameskip.training import EpisodeLayout


class ToyEpisodes(torch.utils.data.Dataset):
    """A map-style dataset following the episode-layout protocol: item = (episode, t)."""

    def __init__(self, lengths, episode_ids=None):
        self.lengths = np.asarray(lengths)
        self.ids = np.arange(len(lengths)) if episode_ids is None else np.asarray(episode_ids)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])

    def __len__(self):
        return int(self.lengths.sum())

    def __getitem__(self, i):
        if not 0 <= i < len(self):
            raise IndexError(i)
        e = int(np.searchsorted(self.starts, i, side="right") - 1)
        return {"episode": int(self.ids[e]), "t": int(i - self.starts[e])}

    def frameskip_episodes(self):
        return EpisodeLayout.of((self.ids, self.starts, self.lengths))


@pytest.fixture(scope="session")
def toy_cache(tmp_path_factory):
    from frameskip.sources import MemorySource
    from frameskip.testing import make_set

    data = make_set(6, min_len=30, max_len=60, seed=11)
    source = MemorySource([data.trajectory(i) for i in range(6)], gripper_dims=[6])
    cache = Cache.build(source, ratios=[0.2, 0.5], out=tmp_path_factory.mktemp("toy") / "c")
    return cache, ToyEpisodes(data.lengths)


@pytest.fixture(scope="session")
def lerobot_cache(lerobot_v30_real, tmp_path_factory):
    return Cache.build(lerobot_v30_real, ratios=[0.2, 0.5], out=tmp_path_factory.mktemp("lr") / "c")


@pytest.fixture(scope="session")
def lerobot_images_real(tmp_path_factory, hf_offline):
    """A LeRobot v3.0 dataset made by the real ``lerobot`` with PNG image frames (no video)."""
    pytest.importorskip("lerobot")
    from frameskip.testing import make_lerobot_demo_dataset

    root = tmp_path_factory.mktemp("images") / "pick_place"
    return make_lerobot_demo_dataset(root, n_episodes=4, seed=3, use_videos=False)


@pytest.fixture(scope="session")
def lerobot_images_cache(lerobot_images_real, tmp_path_factory):
    return Cache.build(
        lerobot_images_real, ratios=[0.2, 0.5], out=tmp_path_factory.mktemp("lri") / "c"
    )
