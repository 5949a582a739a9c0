import pickle

import numpy as np
import pytest
import torch

import frameskip
from frameskip import CacheMismatchError
from frameskip.testing import assert_same_item
from frameskip.testing.files import rewrite_array_in_place
from frameskip.training import (
    EpisodeLayout,
    FrameSkipBatchSampler,
    FrameSkipConcatDataset,
    FrameSkipDataset,
    RatioSchedule,
    unpack_metadata,
)
from frameskip.training.dataset import METADATA_KEY

lerobot = pytest.importorskip("lerobot")
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def open_lerobot(root, **kw):
    return LeRobotDataset("demo/pick_place", root=root, **kw)


def meta(item):
    """The named metadata of one item (python numbers)."""
    return {k: v.item() for k, v in unpack_metadata(item[METADATA_KEY]).items()}


def expected_position(cache, layout, index, ratio):
    e = int(np.searchsorted(layout.starts, index, side="right") - 1)
    t = index - int(layout.starts[e])
    kept = cache.retained(int(layout.episode_indices[e]), ratio)
    return int(layout.starts[e]) + frameskip.remap(kept, t)


def test_real_lerobot_dataset_with_delta_timestamps(lerobot_v30_real, lerobot_cache):
    base = open_lerobot(lerobot_v30_real, delta_timestamps={"action": [0.0, 0.1, 0.2, 0.3]})
    ds = FrameSkipDataset(
        base, lerobot_cache, schedule=RatioSchedule(warmup_steps=10), metadata=True
    )
    assert len(ds) == len(base)
    moved = 0
    for index in (0, 5, 37, len(base) - 1):
        for ratio in (0.2, 0.5, 1.0):
            item = ds[(index, ratio)]
            pos = expected_position(lerobot_cache, ds.layout, index, ratio)
            moved += pos != index
            reference = base[pos]
            info = meta(item)
            assert info["frameskip.remapped_index"] == pos and info["frameskip.index"] == index
            assert info["frameskip.ratio"] == ratio
            assert info["frameskip.remapped_timestep"] == int(reference["frame_index"])
            episode = int(np.searchsorted(ds.layout.starts, index, side="right") - 1)
            assert info["frameskip.timestep"] == index - int(ds.layout.starts[episode])
            assert_same_item({k: v for k, v in item.items() if k != METADATA_KEY}, reference)
    assert moved > 0  # some requested frames were pruned and replaced
    # A plain integer index is the base's item, plus the metadata.
    plain = ds[12]
    assert_same_item({k: v for k, v in plain.items() if k != METADATA_KEY}, base[12])
    assert meta(plain)["frameskip.ratio"] == 1.0 and meta(plain)["frameskip.remapped_index"] == 12
    # Forwarded attributes LeRobot's trainer relies on.
    assert ds.meta is base.meta and ds.num_frames == base.num_frames and ds.fps == base.fps


def test_episode_subset_positions_differ_from_global_index(lerobot_v30_real, lerobot_cache):
    sub = open_lerobot(lerobot_v30_real, episodes=[2, 5, 6])
    ds = FrameSkipDataset(sub, lerobot_cache, metadata=True)
    assert ds.layout.episode_indices.tolist() == [2, 5, 6] and ds.layout.starts[0] == 0
    kept5 = lerobot_cache.retained(5, 0.2)
    first5 = int(ds.layout.starts[1])
    for t in (0, 3, 20, int(ds.layout.lengths[1]) - 1):
        item = ds[(first5 + t, 0.2)]
        assert int(item["episode_index"]) == 5
        assert (
            int(item["frame_index"])
            == frameskip.remap(kept5, t)
            == meta(item)["frameskip.remapped_timestep"]
        )
    global_index = int(sub[first5]["index"])
    assert global_index != first5  # positions are not global indices here


def test_a_cache_of_the_selected_episodes_is_checked_against_those(
    lerobot_v30_real, lerobot_cache, tmp_path
):
    from frameskip.sources import open_source

    sub = open_lerobot(lerobot_v30_real, episodes=[2, 5, 6])
    part = frameskip.Cache.build(
        open_source(lerobot_v30_real, episodes=[2, 5, 6]), ratios=[0.2], out=tmp_path / "c"
    )
    ds = FrameSkipDataset(sub, part)  # verify: the fingerprint of episodes 2, 5, 6 alone
    assert ds.layout.episode_indices.tolist() == [2, 5, 6]
    whole_items = FrameSkipDataset(sub, lerobot_cache)  # a cache of every episode serves too
    assert int(ds[(40, 0.2)]["index"]) == int(whole_items[(40, 0.2)]["index"])
    with pytest.raises(CacheMismatchError, match="episode 1 of the dataset is not in the cache"):
        FrameSkipDataset(open_lerobot(lerobot_v30_real, episodes=[1, 2]), part)


def test_remap_index_vectorised_matches_items(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache, metadata=True)
    idx = np.arange(len(ds))
    mapped = ds.remap_index(idx, 0.2)
    assert [meta(ds[(int(i), 0.2)])["frameskip.remapped_index"] for i in idx] == mapped.tolist()
    batch = ds.__getitems__([(int(i), 0.2) for i in idx[::-1]])
    assert [meta(b)["frameskip.remapped_index"] for b in batch] == mapped[::-1].tolist()
    assert [(b["episode"], b["t"]) for b in batch] == [
        (toy[int(j)]["episode"], toy[int(j)]["t"]) for j in mapped[::-1]
    ]
    for i in idx:
        assert mapped[i] == expected_position(cache, ds.layout, int(i), 0.2)
    assert np.array_equal(ds.remap_index(idx, 1.0), idx)
    # The toy's positions are the cache's global indices: the same sequence, in order.
    assert mapped.tolist() == cache.remap_global(idx, 0.2).tolist()
    assert len(set(mapped.tolist())) < len(idx)  # pruning maps several indices to one frame


def test_protocol_dataset_and_non_dict_items(toy_cache):
    cache, toy = toy_cache

    class Pairs(torch.utils.data.Dataset):
        def __len__(self):
            return len(toy)

        def __getitem__(self, i):
            return (i, i * 2)

    ds = FrameSkipDataset(Pairs(), cache, episodes=toy.frameskip_episodes(), metadata=True)
    item, info = ds[(3, 0.5)]
    info = {k: v.item() for k, v in unpack_metadata(info).items()}
    assert item[0] == info["frameskip.remapped_index"] and info["frameskip.ratio"] == 0.5
    assert FrameSkipDataset(Pairs(), cache, episodes=toy.frameskip_episodes())[3] == (3, 6)


def test_mixture_with_own_caches_and_ratios(toy_cache, lerobot_v30_real, lerobot_cache):
    cache, toy = toy_cache
    a = FrameSkipDataset(toy, cache, metadata=True)
    b = FrameSkipDataset(
        open_lerobot(lerobot_v30_real), lerobot_cache, ratio_map={0.2: 0.5}, metadata=True
    )
    mix = FrameSkipConcatDataset([a, b])
    assert len(mix) == len(a) + len(b)
    first = meta(mix[(4, 0.2)])
    assert first["frameskip.ratio"] == 0.2
    assert first["frameskip.remapped_index"] == a.remap_index(4, 0.2)
    second = meta(mix[(len(a) + 9, 0.2)])
    assert second["frameskip.ratio"] == 0.5  # this dataset is pruned less
    assert second["frameskip.remapped_index"] == b.remap_index(9, 0.5)
    assert [x["t"] for x in mix[2:5]] == [toy[i]["t"] for i in range(2, 5)]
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
    moved = [i for i in range(len(ds)) if ds.remap_index(i, 0.2) != i]
    assert moved and again[(moved[0], 0.2)] == ds[(moved[0], 0.2)] != ds[moved[0]]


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
        with pytest.raises(IndexError, match=f"^{bad}$"):  # the toy base's own error
            ds[(bad, 0.2)]
        with pytest.raises(IndexError, match="out of range"):
            ds.remap_index([0, bad], 0.2)
    with pytest.raises(TypeError, match="index or \\(index, ratio\\)"):
        ds[(1, 0.2, 3)]
    assert ds[(-1, 1.0)] == toy[len(ds) - 1]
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


CAMERA = "observation.images.front"


def flip_and_scale(image):
    """A deterministic image transform (LeRobot applies it to every camera frame)."""
    return image.flip(-1) * 0.5


IDENTITY_CASES = {
    "video": {},
    "video+delta": {"delta_timestamps": {"action": [0.0, 0.1, 0.2], CAMERA: [-0.1, 0.0]}},
    "video+subset": {"episodes": [1, 4, 6]},
    "video+transforms": {"image_transforms": flip_and_scale},
    "images+delta+subset": {"delta_timestamps": {"action": [-0.1, 0.0, 0.1]}, "episodes": [0, 2]},
    "images+transforms": {"image_transforms": flip_and_scale},
}


@pytest.mark.parametrize("case", list(IDENTITY_CASES))
def test_identity_view_equals_the_base(
    case, lerobot_v30_real, lerobot_cache, lerobot_images_real, lerobot_images_cache
):
    """At r = 1.0 without metadata every indexing form gives exactly the base's answer."""
    video = case.startswith("video")
    root, cache = (
        (lerobot_v30_real, lerobot_cache) if video else (lerobot_images_real, lerobot_images_cache)
    )
    base = open_lerobot(root, **IDENTITY_CASES[case])
    ds = FrameSkipDataset(base, cache)
    n = len(base)
    assert len(ds) == n and base.meta.video_keys == ([CAMERA] if video else [])
    for index in (0, 7, n - 1, -1, -n, np.int64(3), np.int32(-2)):
        assert_same_item(ds[index], base[index])
    assert_same_item(ds[torch.tensor(5)], base[5])  # lerobot itself rejects 0-d tensors
    for part in (
        slice(0, 3),
        slice(-2, None),
        slice(n - 3, n + 5, 2),
        slice(4, 1),
        slice(None, 4, 3),
    ):
        got, expected = ds[part], base[part]
        assert isinstance(got, list) and len(got) == len(expected)
        for a, b in zip(got, expected):
            assert_same_item(a, b)
    batch = ds.__getitems__([3, 0, 3, n - 1])
    for got, i in zip(batch, [3, 0, 3, n - 1]):
        assert_same_item(got, base[i])
    for bad in (n, -n - 1, 2.0, True, "x", [1, 2], np.array(3), torch.tensor(1.0)):
        with pytest.raises(Exception) as expected:
            base[bad]
        with pytest.raises(type(expected.value)) as got:
            ds[bad]
        assert str(got.value) == str(expected.value), bad


def test_identity_through_a_dataloader_with_workers(lerobot_v30_real, lerobot_cache):
    base = open_lerobot(lerobot_v30_real, delta_timestamps={"action": [0.0, 0.1]})
    ds = FrameSkipDataset(base, lerobot_cache)
    order = [5, 77, 0, 31, 140, 9]
    loader = torch.utils.data.DataLoader
    ours = list(loader(ds, batch_size=3, sampler=order, num_workers=2))
    theirs = list(loader(base, batch_size=3, sampler=order, num_workers=2))
    assert len(ours) == len(theirs) == 2
    for a, b in zip(ours, theirs):
        assert_same_item(a, b)


# -- a worker serves only the files that were verified --------------------------------------


def remapped_tensors(tmp_path, ratio=0.5):
    """A fresh cache of in-memory trajectories and a FrameSkipDataset over a plain torch
    TensorDataset of the global indices (importable in a spawned worker)."""
    from frameskip.sources import MemorySource
    from frameskip.testing import make_set

    data = make_set(6, min_len=30, max_len=60, seed=4)
    source = MemorySource([data.trajectory(i) for i in range(6)], gripper_dims=[6])
    cache = frameskip.Cache.build(source, ratios=[ratio], out=tmp_path / "c")
    base = torch.utils.data.TensorDataset(torch.arange(cache.num_frames))
    layout = EpisodeLayout.of((cache.episodes, cache.global_from, cache.lengths))
    ds = FrameSkipDataset(base, cache, episodes=layout, default_ratio=ratio)
    return source, cache, ds


def first_batch(ds, context):
    loader = torch.utils.data.DataLoader(
        ds, batch_size=4, num_workers=1, multiprocessing_context=context
    )
    return next(iter(loader))


@pytest.mark.parametrize("context", ["spawn", "fork"])
def test_a_worker_refuses_a_cache_changed_since_it_was_verified_and_the_main_process_says_why(
    tmp_path, context
):
    _, cache, ds = remapped_tensors(tmp_path)
    rewrite_array_in_place(
        cache.generation_path / "ratios" / "r0.5" / "frames.npy", lambda v: v[::-1]
    )
    with pytest.raises(frameskip.CacheError) as err:
        first_batch(ds, context)
    text = str(err.value)
    assert "in DataLoader worker process 0" in text  # raised by the worker, re-raised here
    assert f"{cache.path} changed since it was verified" in text
    assert f"{cache.generation}/ratios/r0.5/frames.npy: it was modified (modification time" in text
    assert "exited unexpectedly" not in text
    with pytest.raises(frameskip.CacheError, match="r0.5/frames.npy: it was modified"):
        ds[0]  # the main process refuses too


def test_a_spawned_worker_refuses_a_cache_rebuilt_since_it_was_pickled(tmp_path):
    source, cache, ds = remapped_tensors(tmp_path)
    (batch,) = first_batch(ds, "spawn")  # an unchanged cache serves as in this process
    assert batch.tolist() == [ds[i][0].item() for i in range(4)]
    frameskip.Cache.build(source, ratios=[0.5], out=cache.path, force=True)
    with pytest.raises(frameskip.CacheError) as err:
        first_batch(ds, "spawn")
    text = str(err.value)
    assert "in DataLoader worker process 0" in text and "exited unexpectedly" not in text
    assert f"cache {cache.path} was rebuilt since this object was pickled" in text
    assert ds[0][0].item() == batch[0].item()  # this process still serves what it verified


def test_metadata_is_one_tensor_and_unpacks(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache, metadata=True)
    sampler = FrameSkipBatchSampler(
        list(range(len(ds))), 8, RatioSchedule(warmup_steps=0, pruned_batches=1, full_batches=1)
    )
    batches = list(torch.utils.data.DataLoader(ds, batch_sampler=sampler))
    for n, batch in enumerate(batches[:4]):
        assert set(batch) == {"episode", "t", METADATA_KEY}
        tensor = batch[METADATA_KEY]
        assert tensor.dtype == torch.float64 and tensor.shape == (8, 5)
        info = unpack_metadata(tensor)
        ratio = 0.2 if n % 2 == 0 else 1.0
        index = np.arange(n * 8, n * 8 + 8)
        assert info["frameskip.ratio"].tolist() == [ratio] * 8
        assert info["frameskip.index"].tolist() == index.tolist()
        assert info["frameskip.remapped_index"].tolist() == ds.remap_index(index, ratio).tolist()
        assert info["frameskip.remapped_timestep"].tolist() == batch["t"].tolist()
        starts = ds.layout.starts[np.searchsorted(ds.layout.starts, index, side="right") - 1]
        assert info["frameskip.timestep"].tolist() == (index - starts).tolist()
        assert info["frameskip.remapped_index"].dtype == torch.int64
    with pytest.raises(ValueError, match="5 columns"):
        unpack_metadata(torch.zeros(3, 4))


def test_getitems_uses_the_base_batch_path_once_for_mixed_ratios(toy_cache):
    cache, toy = toy_cache
    calls = []

    class Batched(type(toy)):
        def __getitems__(self, positions):
            calls.append(list(positions))
            return [self[p] for p in positions]

    base = Batched(toy.lengths)
    ds = FrameSkipDataset(base, cache)
    pairs = [(4, 0.2), (-1, 1.0), (np.int64(9), 0.5), (4, 1.0)]
    items = ds.__getitems__(pairs)
    expected = [ds.remap_index(4, 0.2), len(ds) - 1, ds.remap_index(9, 0.5), 4]
    assert [(x["episode"], x["t"]) for x in items] == [
        (toy[p]["episode"], toy[p]["t"]) for p in expected
    ]
    assert calls == [expected]  # one base call for the whole batch, whatever its ratios
    calls.clear()
    ds.__getitems__([(i, 0.2) for i in range(6)])
    assert calls == [ds.remap_index(np.arange(6), 0.2).tolist()]
    with pytest.raises(IndexError, match=f"^{len(ds)}$"):
        ds.__getitems__([(0, 0.2), (len(ds), 0.2)])


def test_a_ratio_read_back_from_float32_is_the_cached_ratio(tmp_path):
    import torch

    from frameskip.cache import Cache
    from frameskip.sources import MemorySource
    from frameskip.testing import make_set
    from frameskip.training import FrameSkipDataset

    data = make_set(6, min_len=40, max_len=80, seed=2)
    source = MemorySource([data.trajectory(i) for i in range(6)], gripper_dims=[6])
    cache = Cache.build(source, ratios=[0.2], out=tmp_path / "c")

    class Frames(torch.utils.data.Dataset):
        def __len__(self):
            return source.num_frames

        def __getitem__(self, i):
            return {"index": torch.tensor(i)}

        def frameskip_episodes(self):
            from frameskip.training import EpisodeLayout

            infos = source.episodes()
            return EpisodeLayout(
                np.array([e.episode_index for e in infos]),
                np.array([e.global_from for e in infos]),
                np.array([e.length for e in infos]),
            )

    ds = FrameSkipDataset(Frames(), cache)
    r32 = float(torch.tensor(0.2, dtype=torch.float32))
    assert r32 != 0.2
    picked = [int(ds[(i, r32)]["index"]) for i in range(len(ds))]
    assert picked == [int(ds[(i, 0.2)]["index"]) for i in range(len(ds))]
    assert set(picked) <= set(cache.retained_global(0.2)[0].tolist())
