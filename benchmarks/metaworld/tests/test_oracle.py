"""The oracle ranks the frames around each episode's events first and keeps exactly K_r."""

import numpy as np
import pytest
from frameskip_metaworld.oracle import event_records, oracle_key

from frameskip.prune import select_views, target_counts
from frameskip.segments import Segments


def test_event_windows_rank_first_closest_first_and_the_budget_is_k_r():
    lengths = np.array([100, 60, 30])
    seg = Segments.from_lengths(lengths, [0, 1, 2])
    events = [{"grasp": 40, "release": 80, "success": 75}, {"grasp": 10}, {}]
    key = oracle_key(seg, events, window=2, seed=0)
    views = select_views(key, None, seg, [0.2, 1.0], k_min=5, max_gap=None)
    view = views[0.2]
    np.testing.assert_array_equal(np.diff(view.offsets), target_counts(lengths, 0.2, 5))
    first = view.indices[view.offsets[0] : view.offsets[1]]
    windows = {t for e in (40, 75, 80) for t in range(e - 2, e + 3)}
    assert windows <= set(first.tolist())  # 15 window frames within K_r = 20
    second = view.indices[view.offsets[1] : view.offsets[2]]
    assert set(range(8, 13)) <= set(second.tolist())  # K_r = 12 >= 5 window frames
    # closest first: with a budget smaller than the windows, the events themselves stay
    small = select_views(key, None, seg, [0.05], k_min=3, max_gap=None)[0.05]
    kept = small.indices[small.offsets[0] : small.offsets[1]]
    assert len(kept) == 5 and {40, 75, 80} <= set(kept.tolist())  # K_r = max(3, 5)
    assert all(min(abs(t - e) for e in (40, 75, 80)) <= 1 for t in kept)
    # the fill is uniform random, seeded: another seed keeps other fill frames
    other = select_views(
        oracle_key(seg, events, 2, seed=1), None, seg, [0.2], k_min=5, max_gap=None
    )
    assert not np.array_equal(other[0.2].indices, view.indices)


def test_event_records_follow_the_dataset_order_and_refuse_unknown_episodes():
    class Collection:
        root = "coll"
        episodes = [
            {"episode_index": 0, "events": {"grasp": 3}},
            {"episode_index": 1, "events": {"grasp": 5, "release": 9}},
        ]

    assert event_records(Collection, [1, 0]) == [{"grasp": 5, "release": 9}, {"grasp": 3}]
    with pytest.raises(ValueError, match="episode 7 is not in coll/collection.json"):
        event_records(Collection, [7])
    with pytest.raises(ValueError, match="2 event records for 1 trajectories"):
        oracle_key(Segments.from_lengths([5]), [{}, {}], 2, 0)


def test_a_changed_oracle_definition_is_not_mistaken_for_finished_runs(monkeypatch):
    import frameskip_metaworld.oracle as oracle
    import frameskip_metaworld.runner as runner
    from frameskip_metaworld.config import ORACLE, RunSpec, get_config

    class FakeCache:
        manifest: dict = {}
        config_hash = "h"

    cfg = get_config("converged")
    spec = RunSpec.make(ORACLE, 0.2, 600, 12_000, 0)
    first = runner.digest_of_run(spec, cfg, "fp", FakeCache)
    monkeypatch.setattr(runner, "ORACLE_WINDOW", 6)
    assert runner.digest_of_run(spec, cfg, "fp", FakeCache) != first
    monkeypatch.setattr(runner, "ORACLE_WINDOW", 4)
    monkeypatch.setattr(oracle, "EVENTS", ("close", "grasp", "release", "success"))
    assert runner.digest_of_run(spec, cfg, "fp", FakeCache) != first
    monkeypatch.setattr(oracle, "EVENTS", ("grasp", "release", "success"))
    assert runner.digest_of_run(spec, cfg, "fp", FakeCache) == first
