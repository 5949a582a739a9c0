import shutil

import numpy as np
import pytest

from frameskip.report.dataset import DatasetLink, dataset_root, open_dataset
from frameskip.sources import open_source

from .conftest import RATIOS


@pytest.fixture
def cache_and_root(lerobot_v30, tmp_path):
    from frameskip import Cache

    root = tmp_path / "ds"
    shutil.copytree(lerobot_v30, root)
    return Cache.build(root, ratios=RATIOS, out=tmp_path / "c"), root


def test_link_gives_tasks_and_the_gripper_command(cache_and_root):
    cache, root = cache_and_root
    link = DatasetLink(cache, root)
    source = open_source(root)
    assert link.tasks() == {e.episode_index: e.task for e in source.episodes()}
    assert link.task(3) == source.episodes()[3].task and link.task(999) is None
    table = source.read_actions([2])
    np.testing.assert_array_equal(link.gripper_command(2), table.actions[:, 6])
    assert link.camera_keys == ()
    with pytest.raises(ValueError, match="camera"):
        link.frames(0, [0, 1])


def test_a_dataset_of_other_episodes_is_refused(cache_and_root, tmp_path):
    from frameskip.testing import make_pick_place_trajectories, write_lerobot_v30_dataset

    cache, _ = cache_and_root
    other = write_lerobot_v30_dataset(tmp_path / "other", make_pick_place_trajectories(8, seed=5))
    with pytest.raises(ValueError, match="does not match the cache"):
        DatasetLink(cache, other)
    with pytest.raises(ValueError, match="does not match the cache"):
        open_dataset(cache, other)  # an explicit dataset must match


def test_the_recorded_root_is_used_while_it_exists(cache_and_root, tmp_path):
    cache, root = cache_and_root
    assert dataset_root(cache) == root
    assert open_dataset(cache).root == root
    with pytest.raises(FileNotFoundError, match="does not exist"):
        dataset_root(cache, tmp_path / "nowhere")
    shutil.rmtree(root)
    assert dataset_root(cache) is None and open_dataset(cache) is None
