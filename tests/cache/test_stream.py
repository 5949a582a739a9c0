import tracemalloc

import numpy as np
import pytest

from frameskip.api import score_and_prune_batch
from frameskip.cache import Cache
from frameskip.cache.build import BuildRequest, ScoringInputs, write_from_scores
from frameskip.cache.store import BuildTimings
from frameskip.fileio import locked
from frameskip.sources import MemorySource, open_source
from frameskip.testing import make_set, write_lerobot_v30_dataset


def in_memory_build(source, out, ratios, config="full"):
    """The whole-table build path (what VAC and dataset-wide scaling use)."""
    req = BuildRequest.resolve(source, config=config, ratios=ratios, out=out)
    inputs = ScoringInputs.prepare(req.source, req.config, req.table)
    result = score_and_prune_batch(
        req.table.actions, req.table.lengths, req.ratios, **inputs.kwargs(req.table)
    )
    with locked(req.path):
        return write_from_scores(req, inputs, result.scores, None, BuildTimings(), result.views)


@pytest.mark.parametrize("config", ["full", "random", "avi+tpi"])
def test_streaming_in_small_chunks_is_byte_identical_to_one_pass(lerobot_v30, tmp_path, config):
    ratios = [0.1, 0.2, 0.5]
    whole = in_memory_build(open_source(lerobot_v30), tmp_path / "whole", ratios, config)
    chunked = Cache.build(
        open_source(lerobot_v30),
        config=config,
        ratios=ratios,
        out=tmp_path / "s",
        chunk_frames=50,
    )
    assert chunked.manifest["files"] == whole.manifest["files"]  # sizes and checksums
    assert chunked.manifest["dataset"] == whole.manifest["dataset"]
    assert chunked.manifest["achieved"] == whole.manifest["achieved"]
    assert chunked.fingerprint == open_source(lerobot_v30).fingerprint()


@pytest.mark.parametrize("episodes_per_file", [3, None])
def test_streaming_from_tiny_record_batches_is_byte_identical_to_one_pass(
    pick_place, tmp_path, episodes_per_file
):
    """Row groups of 37 rows, record batches of 7 and chunks of about 150 frames: episodes
    are split across row groups, batches and reads, and every array is the same."""
    import pyarrow.parquet as pq

    root = write_lerobot_v30_dataset(
        tmp_path / "ds", pick_place, episodes_per_file=episodes_per_file
    )
    for path in (root / "data").glob("*/*.parquet"):
        pq.write_table(pq.read_table(path), path, row_group_size=37)
    ratios = [0.1, 0.2, 0.5]
    whole = in_memory_build(open_source(root), tmp_path / "whole", ratios)
    source = open_source(root)
    source.read_batch_rows = 7
    chunked = Cache.build(source, ratios=ratios, out=tmp_path / "s", chunk_frames=150)
    assert chunked.manifest["files"] == whole.manifest["files"]  # sizes and checksums
    assert chunked.manifest["dataset"] == whole.manifest["dataset"]
    assert chunked.manifest["achieved"] == whole.manifest["achieved"]


def test_a_bad_episode_in_a_later_chunk_is_named_and_nothing_is_written(tmp_path):
    arrays = [np.random.default_rng(i).normal(size=(30, 3)) for i in range(8)]
    arrays[6][11, 2] = np.inf
    source = MemorySource(arrays, episode_indices=list(range(20, 28)))
    with pytest.raises(ValueError, match="trajectory 26: non-finite action at frame 11"):
        Cache.build(source, out=tmp_path / "c", chunk_frames=60)
    assert not (tmp_path / "c").exists() and list(tmp_path.iterdir()) == [tmp_path / "c.lock"]


def peak_traced_bytes(root, out, chunk_frames):
    tracemalloc.start()
    try:
        Cache.build(open_source(root), ratios=[0.1, 0.2, 0.5], out=out, chunk_frames=chunk_frames)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("episodes_per_file", [50, None], ids=["files", "one-file"])
def test_peak_memory_follows_the_chunk_not_the_dataset(tmp_path, episodes_per_file):
    """Four times the frames, the same chunk: the peak of numpy/Python allocations stays
    flat (an in-memory build grows with the dataset), also when one data file holds every
    episode."""
    peaks = {}
    for n in (100, 400):
        data = make_set(n, min_len=200, max_len=400, seed=n)
        root = write_lerobot_v30_dataset(
            tmp_path / f"ds{n}",
            [data.trajectory(i) for i in range(n)],
            episodes_per_file=episodes_per_file,
        )
        peaks[n] = peak_traced_bytes(root, tmp_path / f"c{n}", chunk_frames=10_000)
    whole = peak_traced_bytes(root, tmp_path / "whole", chunk_frames=10**9)
    assert peaks[400] < 1.3 * peaks[100], peaks
    assert whole > 3 * peaks[400], (whole, peaks)
