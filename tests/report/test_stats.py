import numpy as np
import pytest

from frameskip.report import stats
from frameskip.report.dataset import DatasetLink
from frameskip.testing import TASKS

from .conftest import RATIOS


def test_sampling_is_seeded():
    ids = np.arange(1000)
    a = stats.sample_episodes(ids, 10, seed=3)
    assert np.array_equal(a, stats.sample_episodes(ids, 10, seed=3))
    assert not np.array_equal(a, stats.sample_episodes(ids, 10, seed=4))
    assert np.all(np.diff(a) > 0) and a.size == 10
    np.testing.assert_array_equal(stats.sample_episodes([5, 2], 10), [2, 5])


def test_stats_definitions():
    gaps = stats.gap_lengths(np.array([0, 3, 4, 0, 10, 5]), np.array([0, 3, 5, 5, 6]))
    np.testing.assert_array_equal(gaps, [3, 1, 10])  # never across episodes
    assert stats.gap_summary(gaps)["max"] == 10
    assert stats.gap_summary(np.array([]))["median"] is None
    names, corr, used = stats.cue_correlation(
        {"avi": np.arange(10.0), "vac": np.ones(10), "tpi": -np.arange(10.0)}, max_frames=5
    )
    assert names == ["avi", "vac", "tpi"] and used == 5
    assert corr[0, 2] == pytest.approx(-1.0) and np.isnan(corr[1]).all()


@pytest.fixture(scope="module")
def v30_cache(lerobot_v30, tmp_path_factory):
    from frameskip import Cache

    return Cache.build(lerobot_v30, ratios=RATIOS, out=tmp_path_factory.mktemp("stats") / "c")


def test_default_ratios_leave_out_the_identity(v30_cache):
    assert stats.default_ratios(v30_cache) == RATIOS


def test_ratio_summaries_count_what_the_views_keep(v30_cache):
    rows = stats.ratio_summaries(v30_cache, RATIOS)
    assert [r.ratio for r in rows] == RATIOS
    lengths = np.asarray(v30_cache.lengths)
    for row in rows:
        view = v30_cache.view(row.ratio)
        counts = np.diff(view.offsets)
        assert row.kept_frames == int(view.offsets[-1]) and row.frames == int(lengths.sum())
        assert row.frame_weighted == pytest.approx(row.kept_frames / row.frames)
        assert row.min <= row.mean <= row.max
        k_r = np.minimum(lengths, np.maximum(5, np.floor(row.ratio * lengths + 1e-9)))
        assert row.above_target == int(np.count_nonzero(counts > k_r))
    assert rows[0].kept_frames < rows[1].kept_frames < rows[2].kept_frames


def test_retention_by_task_partitions_the_episodes(v30_cache, lerobot_v30):
    tasks = DatasetLink(v30_cache, lerobot_v30).tasks()
    rows = stats.retention_by_task(v30_cache, tasks, RATIOS)
    assert {r.task for r in rows} <= set(TASKS)
    assert sum(r.episodes for r in rows) == v30_cache.episodes.size
    assert [r.frames for r in rows] == sorted((r.frames for r in rows), reverse=True)
    for ratio in RATIOS:
        assert sum(r.kept[ratio] for r in rows) == int(v30_cache.view(ratio).offsets[-1])
    unknown = stats.retention_by_task(v30_cache, {}, RATIOS)
    assert len(unknown) == 1 and unknown[0].task is None
    assert unknown[0].achieved(0.5) == pytest.approx(
        v30_cache.view(0.5).offsets[-1] / np.sum(v30_cache.lengths)
    )
