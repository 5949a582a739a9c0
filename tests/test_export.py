"""FrameSkip's columns written into a LeRobot dataset (frameskip.export), read back with
pyarrow alone, and the plain sampler of examples/sampler_from_columns.py built from them."""

import importlib.util
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from frameskip import Cache
from frameskip.export import (
    EXPORT_FILE,
    export_columns,
    keep_column,
    read_columns,
    retained_from_columns,
    write_export,
)
from frameskip.training import FrameSkipBatchSampler, RatioSchedule

EXAMPLE = Path(__file__).parents[1] / "examples" / "sampler_from_columns.py"
RATIOS = [0.1, 0.2, 0.5, 1.0]


def _example():
    spec = importlib.util.spec_from_file_location("sampler_from_columns", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def exported(lerobot_v30_real, tmp_path_factory):
    work = tmp_path_factory.mktemp("export")
    cache = Cache.build(lerobot_v30_real, ratios=RATIOS, out=work / "cache")
    return cache, write_export(lerobot_v30_real, cache, work / "with-columns")


@pytest.mark.integration
def test_exported_columns_round_trip_to_the_caches_views(exported):
    cache, out = exported
    columns = read_columns(out)
    n = cache.num_frames
    assert np.array_equal(columns["index"], np.arange(n))
    for ratio in RATIOS[:-1]:
        frames, offsets = cache.retained_global(ratio)
        frames, offsets = np.asarray(frames), np.asarray(offsets)
        got = retained_from_columns(columns, ratio)
        for k, episode in enumerate(np.asarray(cache.episodes)):
            assert np.array_equal(got[int(episode)], frames[offsets[k] : offsets[k + 1]])
    scores = cache.all_scores()
    assert np.array_equal(
        columns["frameskip.importance"], np.asarray(scores["combined"], np.float32)
    )
    assert np.array_equal(columns["frameskip.tpi"], np.asarray(scores["tpi"], np.float32))
    import json

    record = json.loads((out / EXPORT_FILE).read_text())
    assert record["config_hash"] == cache.config_hash and record["ratios"] == RATIOS[:-1]


@pytest.mark.integration
def test_lerobot_reads_the_exported_dataset_with_its_new_features(exported, lerobot_v30_real):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cache, out = exported
    ds = LeRobotDataset("frameskip/with-columns", root=out)
    src = LeRobotDataset("frameskip/pick_place", root=lerobot_v30_real)
    assert {keep_column(0.2), "frameskip.importance"} <= set(ds.meta.features)
    item, original = ds[7], src[7]
    assert np.array_equal(item["action"].numpy(), original["action"].numpy())
    kept = set(np.asarray(cache.retained_global(0.2)[0]).tolist())
    assert bool(item[keep_column(0.2)].item()) == (7 in kept)


@pytest.mark.integration
def test_the_plain_sampler_draws_what_frameskip_draws(exported):
    cache, out = exported
    example = _example()
    n = cache.num_frames
    schedule = RatioSchedule(warmup_steps=3, pruned_ratio=0.2, pruned_batches=5, full_batches=1)

    def inner():
        return torch.utils.data.RandomSampler(range(n), generator=torch.Generator().manual_seed(7))

    ours = FrameSkipBatchSampler(inner(), 16, schedule)
    expected = []
    for _ in range(2):  # two epochs: batches are counted across them
        for batch in ours:
            ratio = batch[0][1]
            positions = np.array([i for i, _ in batch])
            expected.append(
                (positions if ratio == 1.0 else cache.remap_global(positions, ratio)).tolist()
            )
    episodes, keep = example.read_keep(out, 0.2)
    plain = example.ColumnBatchSampler(
        inner(), 16, example.remap_table(episodes, keep), warmup_steps=3
    )
    drawn = [b for _ in range(2) for b in plain]
    assert drawn == expected
    assert sum(plain.is_pruned(k) for k in range(len(drawn))) > 0


def test_a_cache_of_other_frames_is_refused():
    class Partial:
        path = "c"
        num_episodes = 1
        global_from = np.array([0])
        lengths = np.array([10])

    with pytest.raises(ValueError, match="needs a cache of every episode"):
        export_columns(Partial(), 12)


KILLED = textwrap.dedent(
    """
    import sys, time
    import lerobot.datasets.dataset_tools as tools
    from frameskip import Cache
    from frameskip.export import write_export

    real = tools.add_features

    def slow(*args, **kwargs):
        out = real(*args, **kwargs)
        print("columns added", flush=True)
        time.sleep(60)
        return out

    tools.add_features = slow
    write_export(sys.argv[1], Cache.load(sys.argv[2]), sys.argv[3])
    """
)


@pytest.mark.integration
def test_a_killed_export_leaves_nothing_and_the_next_one_finishes(
    exported, lerobot_v30_real, tmp_path
):
    cache, _ = exported
    out = tmp_path / "again"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED, str(lerobot_v30_real), str(cache.path), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "columns added"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not out.exists()
    write_export(lerobot_v30_real, cache, out)
    assert (out / EXPORT_FILE).is_file()
    assert not list(tmp_path.glob(".frameskip-export-*"))
