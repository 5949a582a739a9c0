"""frameskip-lerobot-train's start summary and periodic fields (view, distinct frames seen)."""

import numpy as np
import pytest

from frameskip.training import FrameSkipBatchSampler, FrameSkipDataset, RatioSchedule
from frameskip.training.lerobot_log import (
    SEEN_KEY,
    VIEW_KEY,
    TrainingProgress,
    progress_for,
    progress_text,
    schedule_text,
    start_lines,
    tracker_class,
)

SCHEDULE = RatioSchedule(warmup_steps=2, pruned_ratio=0.2, pruned_batches=2, full_batches=1)


@pytest.fixture
def wrapped(toy_cache):
    cache, toy = toy_cache
    return FrameSkipDataset(toy, cache, schedule=SCHEDULE)


def test_schedule_text():
    assert schedule_text(SCHEDULE) == (
        "2 warmup steps at the full view, then 2 pruned : 1 full-frame steps"
    )
    assert "full-frame baseline" in schedule_text(RatioSchedule.full_frame())
    always = RatioSchedule(warmup_steps=0, full_batches=0)
    assert schedule_text(always).endswith("every step pruned")


def test_start_lines_name_cache_preset_ratio_and_retained_frames(wrapped):
    lines = start_lines(wrapped.cache, wrapped, SCHEDULE, batch_size=8, processes=2)
    text = "\n".join(lines)
    n = len(wrapped)
    kept = np.unique(wrapped.remap_index(np.arange(n), 0.2)).size
    assert 0 < kept < n
    assert str(wrapped.cache.path) in text and f"preset {wrapped.cache.config.preset}" in text
    assert f"pruned ratio 0.2: {kept:,} of {n:,} training frames retained" in text
    assert "2 warmup steps" in text and "8 x 2 process(es)" in text


def test_seen_share_counts_loaded_frames_of_trained_steps_only(wrapped):
    progress = progress_for(wrapped, SCHEDULE, 1)
    n = len(wrapped)
    progress.record(0, [(0, 1.0), (1, 1.0)])
    progress.record(1, [(2, 0.2), (3, 0.2)])  # prefetched: step 1 is not trained yet
    assert progress.fields(1) == {VIEW_KEY: 1.0, SEEN_KEY: 2 / n}
    loaded = set(wrapped.remap_index(np.array([2, 3]), 0.2).tolist()) | {0, 1}
    assert progress.seen_share(2) == pytest.approx(len(loaded) / n)
    assert progress.view(3) == 0.2 and progress.view(0) == 1.0  # step 2 is pruned
    assert progress_text({VIEW_KEY: 0.2, SEEN_KEY: 0.4131}) == "fs_view:0.20 fs_seen:41.3%"
    assert progress_text({VIEW_KEY: 1.0, SEEN_KEY: 1.0}) == "fs_view:full fs_seen:100.0%"
    with pytest.raises(ValueError, match="num_frames and batches_per_step must be >= 1, got 0"):
        TrainingProgress(SCHEDULE, 0, wrapped.remap_index)


def _episode_sampler(toy):
    from lerobot.datasets.sampler import EpisodeAwareSampler

    ends = (toy.starts + toy.lengths).tolist()
    return EpisodeAwareSampler(toy.starts.tolist(), ends, shuffle=True, seed=3)


def test_replay_rebuilds_what_a_live_run_recorded(toy_cache, wrapped):
    pytest.importorskip("lerobot")
    _, toy = toy_cache
    batch_size, steps = 16, 40  # several epochs of the toy data (a partial last batch each)
    live = progress_for(wrapped, SCHEDULE, 1)
    batches = FrameSkipBatchSampler(_episode_sampler(toy), batch_size, SCHEDULE)
    n = 0
    while n < steps:
        for batch in batches:
            live.record(n, batch)
            n += 1
            if n == steps:
                break
    replayed = progress_for(wrapped, SCHEDULE, 1)
    inner = _episode_sampler(toy)
    inner.load_state_dict({"epoch": 5, "start_index": 32})
    replayed.replay(inner, batch_size, steps)
    assert inner.state_dict() == {"epoch": 5, "start_index": 32}  # restored
    for step in (1, 7, 23, steps):
        assert replayed.seen_share(step) == live.seen_share(step)
    assert np.array_equal(replayed.seen, live.seen) and 0 < live.seen.mean() < 1


def test_tracker_adds_the_fields_to_the_training_tracker_only(wrapped):
    pytest.importorskip("lerobot")
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    progress = progress_for(wrapped, SCHEDULE, 1)
    progress.record(0, [(5, 1.0)])
    current = {"progress": None}
    cls = tracker_class(MetricsTracker, lambda: current["progress"])
    train = cls(8, len(wrapped), 6, {"update_s": AverageMeter("updt_s", ":.3f")}, initial_step=1)
    assert "fs_" not in str(train) and VIEW_KEY not in train.to_dict()  # before the sampler
    current["progress"] = progress
    assert str(train).endswith(f"fs_view:full fs_seen:{1 / len(wrapped):.1%}")
    assert train.to_dict()[SEEN_KEY] == 1 / len(wrapped) and train.to_dict()[VIEW_KEY] == 1.0
    evaluation = cls(8, len(wrapped), 6, {"pc_success": AverageMeter("success", ":.1f")})
    assert "fs_" not in str(evaluation) and SEEN_KEY not in evaluation.to_dict()
