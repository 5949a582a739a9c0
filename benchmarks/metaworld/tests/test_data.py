"""The tensor dataset's chunks and the batched fetch through FrameSkipDataset."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from frameskip_metaworld.data import (  # noqa: E402
    ChunkDataset,
    DemoArrays,
    batched_frameskip_dataset,
    chunk_indices,
)

from frameskip import Cache, preset  # noqa: E402
from frameskip.sources import MemorySource  # noqa: E402
from frameskip.training import FrameSkipDataset, unpack_metadata  # noqa: E402


def _arrays(lengths=(23, 31, 17), seed=0):
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    actions = rng.uniform(-1, 1, size=(n, 4)).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    for s, t in zip(starts, lengths):  # a gripper that closes mid-episode
        actions[s : s + t, 3] = np.where(np.arange(t) > t // 2, 1.0, -1.0)
    return DemoArrays(
        states=rng.normal(size=(n, 6)).astype(np.float32),
        actions=actions,
        task_ids=np.repeat(np.arange(len(lengths)) % 2, lengths),
        episode_ids=np.arange(len(lengths), dtype=np.int64),
        starts=starts.astype(np.int64),
        lengths=np.asarray(lengths, dtype=np.int64),
        tasks=("a", "b"),
    )


def _cache(arrays, tmp_path, name="full"):
    eps = [arrays.actions[s : s + t] for s, t in zip(arrays.starts, arrays.lengths, strict=True)]
    return Cache.build(
        MemorySource(eps, gripper_dims=[3]),
        config=preset(name),
        ratios=[0.2, 0.5],
        out=tmp_path / name,
    )


def test_chunk_indices_pad_with_the_last_action():
    index, pad = chunk_indices(np.array([0, 3]), np.array([3, 2]), 4)
    assert index.tolist() == [[0, 1, 2, 2], [1, 2, 2, 2], [2, 2, 2, 2], [3, 4, 4, 4], [4, 4, 4, 4]]
    assert pad.sum(1).tolist() == [1, 2, 3, 2, 3]


def test_batched_fetch_equals_the_element_wise_path(tmp_path):
    arrays = _arrays()
    cache = _cache(arrays, tmp_path)
    base = ChunkDataset(arrays, chunk=5)
    fast = batched_frameskip_dataset(base, cache)
    slow = FrameSkipDataset(base, cache, metadata=True)
    assert isinstance(fast, FrameSkipDataset)
    rng = np.random.default_rng(1)
    for ratio in (0.2, 0.5, 1.0):
        idx = rng.integers(0, len(base), size=40)
        batch = fast.__getitems__([(int(i), ratio) for i in idx])
        items = [slow[(int(i), ratio)] for i in idx]
        for key in ("state", "task", "actions", "action_pad"):
            torch.testing.assert_close(batch[key], torch.stack([it[key] for it in items]))
        meta = [unpack_metadata(it["frameskip"]) for it in items]
        for key in ("frameskip.remapped_index", "frameskip.timestep", "frameskip.ratio"):
            assert batch[key].tolist() == [m[key].item() for m in meta]
    # pruned ratios load only retained frames
    batch = fast.__getitems__([(i, 0.2) for i in range(len(base))])
    kept = {int(cache.global_from[e] + t) for e in range(3) for t in cache.retained(e, 0.2)}
    assert set(batch["frameskip.remapped_index"].tolist()) == kept


def test_episode_protocol_and_items():
    arrays = _arrays()
    base = ChunkDataset(arrays, chunk=3)
    layout = base.frameskip_episodes()
    assert layout.lengths.tolist() == [23, 31, 17]
    item = base[22]
    assert item["action_pad"].tolist() == [False, True, True]
    torch.testing.assert_close(item["actions"][2], torch.from_numpy(arrays.actions[22]))
