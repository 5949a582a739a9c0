import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

from frameskip.training import (
    FrameSkipBatchSampler,
    FrameSkipDataset,
    RatioSchedule,
    unpack_metadata,
)
from frameskip.training.dataset import METADATA_KEY

SCHEDULE = RatioSchedule(warmup_steps=3, pruned_ratio=0.2, pruned_batches=2, full_batches=1)


def loaded(batch):
    """Positions a batch was loaded from (its metadata)."""
    return unpack_metadata(batch[METADATA_KEY])["frameskip.remapped_index"].tolist()


def test_batches_carry_the_schedule_ratio():
    bs = FrameSkipBatchSampler(range(23), 5, SCHEDULE)
    assert len(bs) == 5
    epochs = [list(bs) for _ in range(3)]
    flat = [b for e in epochs for b in e]
    for n, batch in enumerate(flat):
        assert {r for _, r in batch} == {SCHEDULE.ratio(n)}
    assert [i for i, _ in epochs[0][-1]] == [20, 21, 22]  # last batch incomplete
    assert len(list(FrameSkipBatchSampler(range(23), 5, SCHEDULE, drop_last=True))) == 4


def test_accumulation_and_batches_per_step():
    acc = RatioSchedule(warmup_steps=1, pruned_batches=1, full_batches=1, accumulation_steps=2)
    ratios = [b[0][1] for b in FrameSkipBatchSampler(range(16), 2, acc)]
    assert ratios == [1.0, 1.0, 0.2, 0.2, 1.0, 1.0, 0.2, 0.2]
    shared = FrameSkipBatchSampler(
        range(16),
        2,
        RatioSchedule(warmup_steps=1, full_batches=1, pruned_batches=1),
        batches_per_step=2,
    )
    assert [b[0][1] for b in shared] == [1.0, 1.0, 0.2, 0.2, 1.0, 1.0, 0.2, 0.2]
    later = FrameSkipBatchSampler(range(4), 2, SCHEDULE, start_step=3)
    assert later.step == 3 and [b[0][1] for b in later] == [0.2, 0.2]


def test_workers_prefetching_and_persistent_workers_apply_the_right_ratio(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache, metadata=True)
    bs = FrameSkipBatchSampler(RandomSampler(ds), 7, SCHEDULE, dataset=ds)
    loader = DataLoader(
        ds, batch_sampler=bs, num_workers=2, persistent_workers=True, prefetch_factor=4
    )
    n = 0
    for _ in range(3):
        for batch in loader:
            expected = SCHEDULE.ratio(n)
            info = unpack_metadata(batch[METADATA_KEY])
            assert torch.all(info["frameskip.ratio"] == expected), n
            # What was loaded, from the base's own item, against the cache's own remap.
            episodes = batch["episode"].numpy()
            frames = cache.global_from[episodes] + batch["t"].numpy()
            requested = info["frameskip.index"].numpy()
            want = requested if expected == 1.0 else cache.remap_global(requested, expected)
            assert frames.tolist() == list(want), n
            n += 1
    assert n == 3 * len(bs)


def test_element_sampler_reforms_the_same_batches(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache, metadata=True)
    a = FrameSkipBatchSampler(
        RandomSampler(ds, generator=torch.Generator().manual_seed(3)), 6, SCHEDULE
    )
    b = FrameSkipBatchSampler(
        RandomSampler(ds, generator=torch.Generator().manual_seed(3)), 6, SCHEDULE
    )
    by_batch = [loaded(x) for x in DataLoader(ds, batch_sampler=a)]
    by_element = [loaded(x) for x in DataLoader(ds, batch_size=6, sampler=b.elements())]
    assert by_batch == by_element and len(b.elements()) == len(ds)


def make_inner(kind, n):
    if kind == "list":
        return list(range(n))
    if kind == "random":
        return RandomSampler(range(n))  # the global torch RNG
    if kind == "random-generator":
        return RandomSampler(range(n), generator=torch.Generator().manual_seed(5))
    if kind == "distributed":
        return DistributedSampler(range(n), num_replicas=2, rank=1, shuffle=True, seed=4)
    pytest.importorskip("lerobot")
    from lerobot.datasets.sampler import EpisodeAwareSampler

    return EpisodeAwareSampler([0, 20, 45], [20, 45, n], shuffle=True, seed=9)


@pytest.mark.parametrize(
    "kind", ["list", "random", "random-generator", "distributed", "episode-aware"]
)
@pytest.mark.parametrize("stop", [0, 3, 9, 14])
def test_resume_mid_epoch_reproduces_batches_and_ratios(kind, stop):
    n, batch = 61, 4
    torch.manual_seed(0)
    original = FrameSkipBatchSampler(make_inner(kind, n), batch, SCHEDULE)
    full = [b for _ in range(3) for b in original]
    torch.manual_seed(0)
    first = FrameSkipBatchSampler(make_inner(kind, n), batch, SCHEDULE)
    seen, it = [], iter(first)
    while len(seen) < stop:
        try:
            seen.append(next(it))
        except StopIteration:
            it = iter(first)
    state = first.state_dict()
    torch.manual_seed(1234)  # the resumed process has another RNG state
    resumed = FrameSkipBatchSampler(make_inner(kind, n), batch, SCHEDULE)
    resumed.load_state_dict(state)
    rest = list(resumed)  # the remainder of the interrupted epoch
    assert rest, "the interrupted epoch must have batches left"
    # The resumed epoch ends where the original one did, with nothing lost or repeated.
    per_epoch = len(original)
    assert per_epoch in (8, 16)  # 61 indices (31 on one of 2 ranks) in batches of 4
    assert len(seen) + len(rest) == per_epoch * max(1, -(-stop // per_epoch))
    assert seen + rest == full[: len(seen) + len(rest)]


def test_resume_from_the_trained_step_under_prefetching(toy_cache):
    cache, toy = toy_cache
    ds = FrameSkipDataset(toy, cache, metadata=True)
    torch.manual_seed(7)
    reference = [
        loaded(x)
        for x in DataLoader(ds, batch_sampler=FrameSkipBatchSampler(RandomSampler(ds), 5, SCHEDULE))
    ]
    torch.manual_seed(7)
    bs = FrameSkipBatchSampler(RandomSampler(ds), 5, SCHEDULE)
    loader = DataLoader(ds, batch_sampler=bs, num_workers=2, prefetch_factor=3)
    trained = []
    for batch in loader:
        trained.append(loaded(batch))
        if len(trained) == 10:
            break
    assert bs.step > 10  # the loader fetched ahead
    state = bs.state_dict(step=10)
    torch.manual_seed(99)
    again = FrameSkipBatchSampler(RandomSampler(ds), 5, SCHEDULE)
    again.load_state_dict(state)
    rest = [loaded(x) for x in DataLoader(ds, batch_sampler=again)]
    assert trained + rest == reference


def test_state_mismatch_is_refused():
    bs = FrameSkipBatchSampler(range(10), 2, SCHEDULE)
    list(bs)
    with pytest.raises(ValueError, match="batch_size 2"):
        FrameSkipBatchSampler(range(10), 3, SCHEDULE).load_state_dict(bs.state_dict())
    with pytest.raises(ValueError, match="schedule"):
        FrameSkipBatchSampler(range(10), 2, RatioSchedule()).load_state_dict(bs.state_dict())
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        FrameSkipBatchSampler(range(10), 0, SCHEDULE)
    with pytest.raises(TypeError, match="RatioSchedule"):
        FrameSkipBatchSampler(range(10), 2, {"warmup_steps": 1})


RANK_SCRIPT = textwrap.dedent(
    """
    import json, os, sys
    import torch, torch.distributed as dist
    from torch.utils.data import DistributedSampler
    from frameskip.training import FrameSkipBatchSampler, RatioSchedule

    dist.init_process_group("gloo")
    rank = dist.get_rank()
    schedule = RatioSchedule(warmup_steps=2, pruned_batches=3, full_batches=1)
    sampler = DistributedSampler(range(103), shuffle=True, seed=1)
    batches = FrameSkipBatchSampler(sampler, 6, schedule)
    out = []
    for epoch in range(2):
        batches.set_epoch(epoch)
        for b in batches:
            ratios = sorted({r for _, r in b})
            out.append({"ratio": b[0][1], "ratios": ratios, "indices": [i for i, _ in b]})
    # Cross-check through the process group as well: the ratio sequence must agree.
    mine = torch.tensor([x["ratio"] for x in out])
    other = [torch.zeros_like(mine) for _ in range(dist.get_world_size())]
    dist.all_gather(other, mine)
    assert all(torch.equal(o, mine) for o in other)
    json.dump(out, open(os.path.join(sys.argv[1], f"rank{rank}.json"), "w"))
    dist.destroy_process_group()
    """
)


def test_two_gloo_ranks_agree_on_ratios_and_split_indices(tmp_path):
    script = tmp_path / "rank.py"
    script.write_text(RANK_SCRIPT)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=2",
        f"--master-port={port}",
        str(script),
        str(tmp_path),
    ]
    run = subprocess.run(
        cmd, capture_output=True, text=True, timeout=180, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert run.returncode == 0, run.stderr
    r0, r1 = (json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1))
    assert len(r0) == len(r1) == 2 * 9
    schedule = RatioSchedule(warmup_steps=2, pruned_batches=3, full_batches=1)
    for step, (a, b) in enumerate(zip(r0, r1)):
        assert a["ratios"] == b["ratios"] == [schedule.ratio(step)]
        assert not set(a["indices"]) & set(b["indices"])
    epoch0 = {i for x in r0[:9] + r1[:9] for i in x["indices"]}
    assert epoch0 == set(range(103))
