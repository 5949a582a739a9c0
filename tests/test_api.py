import numpy as np
import pytest

import frameskip
from frameskip import api
from frameskip.segments import Segments
from frameskip.testing import make_set


def test_batch_result_layout():
    data = make_set(5, seed=1)
    result = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2, 1.0], gripper_dims=[6]
    )
    assert result.ratios == [0.2, 1.0]
    view = result[0.2]
    assert view.offsets.shape == (6,) and view.offsets[-1] == view.indices.size
    np.testing.assert_allclose(view.achieved, np.diff(view.offsets) / data.lengths)
    np.testing.assert_array_equal(
        result[1.0].indices, np.concatenate([np.arange(n) for n in data.lengths])
    )
    assert len(result.scores) == data.lengths.sum()
    with pytest.raises(KeyError, match="ratio 0.3 was not computed"):
        result[0.3]


@pytest.mark.parametrize("gripper_dims", [[6], None])
@pytest.mark.parametrize("with_vac", [False, True])
def test_chunked_and_threaded_paths_agree(monkeypatch, gripper_dims, with_vac):
    data = make_set(40, seed=2)
    vac = np.random.default_rng(0).random(data.actions.shape[0]) if with_vac else None
    kwargs = dict(gripper_dims=gripper_dims, vac=vac)
    whole = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.1, 0.3, 1.0], threads=1, **kwargs
    )
    monkeypatch.setattr(api, "CHUNK_FRAMES", 500)
    for threads in (1, 3):
        parts = frameskip.score_and_prune_batch(
            data.actions, data.lengths, [0.1, 0.3, 1.0], threads=threads, **kwargs
        )
        for r in (0.1, 0.3, 1.0):
            np.testing.assert_array_equal(parts[r].indices, whole[r].indices)
            np.testing.assert_array_equal(parts[r].offsets, whole[r].offsets)
        for field in ("avi", "vac", "tpi", "combined", "action_change", "gripper", "transitions"):
            got, expect = getattr(parts.scores, field), getattr(whole.scores, field)
            assert got.dtype == expect.dtype, field
            np.testing.assert_array_equal(got, expect, err_msg=field)


def test_dataset_wide_action_scale_matches_per_trajectory_with_the_same_scale():
    data = make_set(6, seed=3)
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"action_scaling": "std"}})
    scale = data.actions.std(axis=0)
    batch = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2], gripper_dims=[6], config=cfg
    )
    one = data.trajectory(2)
    s = frameskip.score_trajectory(
        one, gripper_dims=[6], config=cfg, action_scale=scale, episode_index=2
    )
    kept = frameskip.prune(
        s, one, 0.2, gripper_dims=[6], config=cfg, action_scale=scale, episode_index=2
    )
    assert batch[0.2].trajectory(2).tolist() == kept.tolist()


def test_precomputed_vac_column():
    data = make_set(3, seed=4)
    vac = np.zeros(data.lengths.sum())
    vac[5] = 10.0
    res = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2], vac=vac, config="avi+vac"
    )
    assert res.scores.vac[5] == 1.0 and res.scores.vac[: data.lengths[0]].sum() == 1.0


def test_batch_bad_input():
    actions = np.zeros((10, 2))
    with pytest.raises(ValueError, match="lengths sum to 9"):
        frameskip.score_and_prune_batch(actions, [4, 5], [0.2])
    with pytest.raises(ValueError, match="trajectory 1: length 0"):
        frameskip.score_and_prune_batch(actions, [10, 0], [0.2])
    with pytest.raises(ValueError, match="no trajectories"):
        frameskip.score_and_prune_batch(np.zeros((0, 2)), [], [0.2])
    with pytest.raises(ValueError, match="at least one retention ratio"):
        frameskip.score_and_prune_batch(actions, [10], [])
    with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
        frameskip.score_and_prune_batch(actions, [10], [0.2, 0.0])
    bad = actions.copy()
    bad[7, 0] = np.nan
    with pytest.raises(ValueError, match="trajectory 12: non-finite action at frame 3"):
        frameskip.score_and_prune_batch(bad, [4, 6], [0.2], episode_indices=[11, 12])
    with pytest.raises(ValueError, match=r"vac must have shape \(10,\)"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], vac=np.zeros(9))
    with pytest.raises(ValueError, match="out of range for 2-D actions"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], gripper_dims=[5])
    with pytest.raises(ValueError, match="unknown preset"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], config="fancy")


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_chunks_cover_every_trajectory_once_in_a_multiple_of_the_threads(threads):
    seg = Segments.from_lengths(np.full(1000, 10))  # 10,000 frames
    bounds = api._chunk_bounds(seg, 1200, threads)
    assert bounds[0][0] == 0 and bounds[-1][1] == 1000
    assert all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))
    assert len(bounds) % threads == 0
    sizes = [int(seg.offsets[hi] - seg.offsets[lo]) for lo, hi in bounds]
    assert max(sizes) <= 1200 and max(sizes) - min(sizes) <= 20  # cuts fall between trajectories
    assert api._chunk_bounds(seg, 20_000, threads) == [(0, 1000)]


def test_scores_out_buffers_receive_the_scores(monkeypatch):
    data = make_set(30, seed=5)
    n = int(data.lengths.sum())
    fresh = frameskip.score_and_prune_batch(data.actions, data.lengths, [0.2], gripper_dims=[6])
    fields = ("avi", "vac", "tpi", "combined", "action_change", "gripper", "transitions")
    buffers = {f: np.full(n + 7, 5, dtype=bool if f == "transitions" else float) for f in fields}
    monkeypatch.setattr(api, "CHUNK_FRAMES", 400)  # the threaded path writes parts in place
    got = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2], gripper_dims=[6], scores_out=buffers, threads=2
    )
    np.testing.assert_array_equal(got[0.2].indices, fresh[0.2].indices)
    for f in fields:
        assert np.shares_memory(getattr(got.scores, f), buffers[f])
        np.testing.assert_array_equal(getattr(got.scores, f), getattr(fresh.scores, f))
    with pytest.raises(ValueError, match=r"scores_out\['avi'\] must be a 1-D float64 array"):
        frameskip.score_and_prune_batch(
            data.actions, data.lengths, [0.2], scores_out={"avi": np.zeros(3)}
        )


def test_default_threads_need_enough_frames_each(monkeypatch):
    monkeypatch.setattr(api, "default_threads", lambda: 4)
    per = api.THREAD_MIN_FRAMES
    assert api.thread_count(None, per - 1) == 1
    assert api.thread_count(None, 2 * per) == 2
    assert api.thread_count(None, 100 * per) == 4
    assert api.thread_count(3, 10) == 3  # a count asked for is kept
    assert api.thread_count(0, 10) == 1


def test_the_default_thread_count_gives_the_one_thread_result(monkeypatch):
    data = make_set(40, seed=2)
    ratios = [0.1, 0.3, 1.0]
    one = frameskip.score_and_prune_batch(
        data.actions, data.lengths, ratios, gripper_dims=[6], threads=1
    )
    pools = []

    class RecordingPool(api.ThreadPoolExecutor):
        def __init__(self, workers):
            pools.append(workers)
            super().__init__(workers)

    monkeypatch.setattr(api, "ThreadPoolExecutor", RecordingPool)
    monkeypatch.setattr(api, "CHUNK_FRAMES", 500)
    monkeypatch.setattr(api, "THREAD_MIN_FRAMES", 1000)
    monkeypatch.setattr(api, "default_threads", lambda: 3)
    default = frameskip.score_and_prune_batch(data.actions, data.lengths, ratios, gripper_dims=[6])
    assert pools == [3]  # the default used every thread: the batch has enough frames
    for r in ratios:
        np.testing.assert_array_equal(default[r].indices, one[r].indices)
        np.testing.assert_array_equal(default[r].offsets, one[r].offsets)
    for field in frameskip.scoring.SCORE_FIELDS:
        np.testing.assert_array_equal(getattr(default.scores, field), getattr(one.scores, field))
