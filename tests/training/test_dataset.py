import pickle

import numpy as np
import pytest
import torch

import frameskip
from frameskip import CacheMismatchError
from frameskip.training import (
    EpisodeLayout,
    FrameSkipBatchSampler,
    FrameSkipConcatDataset,
    FrameSkipDataset,
    RatioSchedule,
)

lerobot = pytest.importorskip("lerobot")
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def open_lerobot(root, **kw):
    return LeRobotDataset("demo/pick_place", root=root, **kw)


def expected_position(cache, layout, index, ratio):
    e = int(np.searchsorted(layout.starts, index, side="right") - 1)
    t = index - int(layout.starts[e])
    kept = cache.retained(int(layout.episode_indices[e]), ratio)
    return int(layout.starts[e]) + frameskip.remap(kept, t)


def test_real_lerobot_dataset_with_delta_timestamps(lerobot_v30_real, lerobot_cache):
    base = open_lerobot(lerobot_v30_real, delta_timestamps={"action": [0.0, 0.1, 0.2, 0.3]})
    ds = FrameSkipDataset(base, lerobot_cache, schedule=RatioSchedule(warmup_steps=10))
    assert len(ds) == len(base)
    for index in (0, 5, 37, len(base) - 1):
        for ratio in (0.2, 0.5, 1.0):
            item = ds[(index, ratio)]
            pos = expected_position(lerobot_cache, ds.layout, index, ratio)
            reference = base[pos]
            assert item["frameskip.remapped_index"] == pos and item["frameskip.index"] == index
            assert item["frameskip.ratio"] == ratio
            assert item["frameskip.remapped_timestep"] == int(reference["frame_index"])
            for key in ("action", "action_is_pad", "observation.state", "observation.images.front"):
                torch.testing.assert_close(item[key], reference[key])
            assert int(item["index"]) == int(reference["index"])
    # A plain integer index is the base's item unchanged.
    plain = ds[12]
    torch.testing.assert_close(plain["action"], base[12]["action"])
    assert plain["frameskip.ratio"] == 1.0 and plain["frameskip.remapped_index"] == 12
    # Forwarded attributes LeRobot's trainer relies on.
    assert ds.meta is base.meta and ds.num_frames == base.num_frames and ds.fps == base.fps


def test_episode_subset_positions_differ_from_global_index(lerobot_v30_real, lerobot_cache):
    sub = open_lerobot(lerobot_v30_real, episodes=[2, 5, 6])
    ds = FrameSkipDataset(sub, lerobot_cache)
    assert ds.layout.episode_indices.tolist() == [2, 5, 6] and ds.layout.starts[0] == 0
    kept5 = lerobot_cache.retained(5, 0.2)
    first5 = int(ds.layout.starts[1])
    for t in (0, 3, 20, int(ds.layout.lengths[1]) - 1):
        item = ds[(first5 + t, 0.2)]
        assert int(item["episode_index"]) == 5
        assert (
            int(item["frame_index"])
            == frameskip.remap(kept5, t)
            == item["frameskip.remapped_timestep"]
        )
    global_index = int(sub[first5]["index"])
    assert global_index != first5  # positions are not global indices here


def test_remap_index_vectorised_matches_items(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache)
    idx = np.arange(len(ds))
    mapped = ds.remap_index(idx, 0.2)
    assert [ds[(int(i), 0.2)]["frameskip.remapped_index"] for i in idx] == mapped.tolist()
    for i in idx:
        assert mapped[i] == expected_position(cache, ds.layout, int(i), 0.2)
    assert np.array_equal(ds.remap_index(idx, 1.0), idx)
    assert set(mapped.tolist()) == set(cache.remap_global(idx, 0.2).tolist())


def test_protocol_dataset_and_non_dict_items(toy_cache):
    cache, toy = toy_cache

    class Pairs(torch.utils.data.Dataset):
        def __len__(self):
            return len(toy)

        def __getitem__(self, i):
            return (i, i * 2)

    ds = FrameSkipDataset(Pairs(), cache, episodes=toy.frameskip_episodes())
    item, meta = ds[(3, 0.5)]
    assert item[0] == meta["frameskip.remapped_index"] and meta["frameskip.ratio"] == 0.5


def test_mixture_with_own_caches_and_ratios(toy_cache, lerobot_v30_real, lerobot_cache):
    cache, toy = toy_cache
    a = FrameSkipDataset(toy, cache)
    b = FrameSkipDataset(open_lerobot(lerobot_v30_real), lerobot_cache, ratio_map={0.2: 0.5})
    mix = FrameSkipConcatDataset([a, b])
    assert len(mix) == len(a) + len(b)
    first = mix[(4, 0.2)]
    assert first["frameskip.ratio"] == 0.2 and first["frameskip.remapped_index"] == a.remap_index(
        4, 0.2
    )
    second = mix[(len(a) + 9, 0.2)]
    assert second["frameskip.ratio"] == 0.5  # this dataset is pruned less
    assert second["frameskip.remapped_index"] == b.remap_index(9, 0.5)
    mix.check_ratios([0.2, 1.0])
    with pytest.raises(KeyError, match="ratio 0.3"):
        mix.check_ratios([0.3])


def test_pickles_without_copying_the_cache(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache)
    ds.remap_index(3, 0.2)
    blob = pickle.dumps(ds)
    assert len(blob) < 20_000
    again = pickle.loads(blob)
    assert again[(7, 0.2)] == ds[(7, 0.2)]


def test_bad_input(toy_cache, lerobot_v30_real, lerobot_cache, tmp_path):
    cache, toy = toy_cache
    with pytest.raises(
        KeyError, match=r"ratio 0.3 is not in the cache .* \(cached: \[0.2, 0.5, 1.0\]\)"
    ):
        FrameSkipDataset(toy, cache, schedule=RatioSchedule(pruned_ratio=0.3))
    ds = FrameSkipDataset(toy, cache)
    with pytest.raises(KeyError, match="ratio 0.3"):
        FrameSkipBatchSampler(range(len(ds)), 4, RatioSchedule(pruned_ratio=0.3), dataset=ds)
    with pytest.raises(KeyError, match="ratio 0.3"):
        ds[(0, 0.3)]
    with pytest.raises(CacheMismatchError, match="not in the cache"):
        FrameSkipDataset(open_lerobot(lerobot_v30_real), cache)
    from frameskip.sources import MemorySource

    other = frameskip.Cache.build(
        MemorySource([np.zeros((n + 1, 7)) for n in toy.lengths]), out=tmp_path / "other"
    )
    with pytest.raises(CacheMismatchError, match="frames in the dataset but"):
        FrameSkipDataset(toy, other)

    class NoEpisodes(torch.utils.data.Dataset):
        def __len__(self):
            return 10

    with pytest.raises(TypeError, match="frameskip_episodes"):
        FrameSkipDataset(NoEpisodes(), cache)
    for bad in (len(ds), -len(ds) - 1):
        with pytest.raises(IndexError, match="out of range"):
            ds[(bad, 0.2)]
    with pytest.raises(IndexError):
        toy[len(toy)]
    assert ds[(-1, 1.0)]["frameskip.index"] == len(ds) - 1
    with pytest.raises(ValueError, match="must not overlap"):
        EpisodeLayout.of(([0, 1], [0, 3], [5, 5]))


def test_fingerprint_is_verified_for_lerobot(lerobot_v30_real, copy_dataset, lerobot_cache):
    import pyarrow.parquet as pq

    root = copy_dataset(lerobot_v30_real)
    path = next((root / "data").rglob("*.parquet"))
    table = pq.read_table(path)
    actions = np.stack(table.column("action").to_numpy(zero_copy_only=False))
    actions[3, 0] += 1.0
    import pyarrow as pa

    col = pa.FixedSizeListArray.from_arrays(
        pa.array(actions.astype(np.float32).ravel()), actions.shape[1]
    )
    table = table.set_column(table.schema.get_field_index("action"), "action", col)
    pq.write_table(table, path)
    with pytest.raises(CacheMismatchError, match="action values differ"):
        FrameSkipDataset(open_lerobot(root), lerobot_cache)
    FrameSkipDataset(open_lerobot(root), lerobot_cache, verify=False)  # lengths still match
