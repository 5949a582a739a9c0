import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import frameskip
from frameskip.config import FrameSkipConfig
from frameskip.cues.avi import action_change, median_filter
from frameskip.idle import idle_frames, motion_signal
from frameskip.prune import fill_gaps, forced_mask, target_counts
from frameskip.segments import Segments

SCORES = np.array([0.1, 0.9, 0.3, 0.8, 0.2, 0.7, 0.4, 0.6, 0.5, 0.0])


def cfg(preset="avi", **pruning):
    return FrameSkipConfig.from_dict({"preset": preset, "pruning": pruning})


def test_target_counts():
    lengths = np.array([100, 10, 3, 29, 1000])
    np.testing.assert_array_equal(target_counts(lengths, 0.2, 5), [20, 5, 3, 5, 200])
    np.testing.assert_array_equal(target_counts(lengths, 0.29, 1), [29, 2, 1, 8, 290])
    np.testing.assert_array_equal(target_counts(lengths, 1.0, 5), lengths)


def test_quantile_selection_known_answers():
    actions = np.zeros((10, 1))
    assert frameskip.prune(SCORES, actions, 0.3, config=cfg(k_min=1)).tolist() == [1, 3, 5]
    assert frameskip.prune(SCORES, actions, 0.5, config=cfg(k_min=1)).tolist() == [1, 3, 5, 7, 8]
    # K_min raises the count: floor(0.3 * 10) = 3 < 5.
    assert frameskip.prune(SCORES, actions, 0.3, config=cfg()).tolist() == [1, 3, 5, 7, 8]
    assert frameskip.prune(SCORES, actions, 1.0, config=cfg()).tolist() == list(range(10))


def test_ties_go_to_the_earlier_frame():
    flat = np.zeros(10)
    assert frameskip.prune(flat, np.zeros((10, 1)), 0.3, config=cfg(k_min=1)).tolist() == [0, 1, 2]
    two = np.array([0, 1, 0, 1, 0, 1, 0, 0, 0, 0.0])
    assert frameskip.prune(two, np.zeros((10, 1)), 0.2, config=cfg(k_min=1)).tolist() == [1, 3]


def test_forced_frames_survive_count_repair():
    # Ten frames; gripper flips at 4; largest action change at 7 (top decile = 1 frame).
    actions = np.zeros((10, 2))
    actions[4:, 1] = 1.0
    actions[7:, 0] = 3.0
    scores = np.array([0, 0.1, 0.9, 0.95, 0, 0.2, 0.3, 0, 0.85, 0.0])
    kept = frameskip.prune(scores, actions, 0.5, gripper_dims=[1], config=cfg("full"))
    # F = {0, 9, 4, 7}; K = 5 -> one more: the best other frame, 3.
    assert kept.tolist() == [0, 3, 4, 7, 9]
    # The ablation variants keep nothing by force.
    plain = frameskip.prune(scores, actions, 0.5, gripper_dims=[1], config=cfg("avi"))
    assert plain.tolist() == [2, 3, 5, 6, 8]


def test_forced_set_larger_than_target_is_kept_whole():
    actions = np.zeros((10, 1))
    actions[1::2, 0] = 1.0  # every frame is a gripper transition
    kept = frameskip.prune(
        np.zeros(10), actions, 0.1, gripper_dims=[0], config=cfg("full", k_min=1)
    )
    assert kept.tolist() == list(range(10))


def test_gap_filling_known_answer():
    pos, seg = fill_gaps(np.array([0, 10, 11, 30]), np.zeros(4, dtype=np.int64), max_gap=4)
    # 0..10: ceil(10/4) - 1 = 2 frames at 0 + 10j//3; 11..30: 4 frames at 11 + 19j//5.
    assert pos.tolist() == [0, 3, 6, 10, 11, 14, 18, 22, 26, 30]
    assert np.diff(pos).max() <= 4
    # Gaps between trajectories are not filled.
    pos, seg = fill_gaps(np.array([0, 3, 10, 20]), np.array([0, 0, 1, 1]), max_gap=5)
    assert pos.tolist() == [0, 3, 10, 15, 20] and seg.tolist() == [0, 0, 1, 1, 1]


def test_gap_filling_through_prune_raises_achieved_ratio():
    scores = np.zeros(100)
    scores[[10, 90]] = 1
    kept = frameskip.prune(scores, np.zeros((100, 1)), 0.02, config=cfg(k_min=1, max_gap=20))
    assert kept[0] == 10 and kept[-1] == 90 and np.diff(kept).max() <= 20
    assert len(kept) == len(set(kept.tolist())) > 2


def test_random_ignores_scores():
    actions = np.zeros((50, 1))
    a = frameskip.prune(np.arange(50.0), actions, 0.2, config="random")
    b = frameskip.prune(np.zeros(50), actions, 0.2, config="random")
    assert a.tolist() == b.tolist()


def test_remap():
    kept = np.array([0, 4, 9])
    assert [frameskip.remap(kept, t) for t in range(12)] == [0, 4, 4, 4, 4, 9, 9, 9, 9, 9, 9, 9]
    np.testing.assert_array_equal(frameskip.remap(kept, np.array([1, 9, 10])), [4, 9, 9])
    with pytest.raises(ValueError):
        frameskip.remap(np.array([], dtype=np.int64), 3)


@pytest.mark.parametrize("ratio", [0, -0.1, 1.01, math.nan, math.inf, "0.2", True])
def test_bad_ratio(ratio):
    with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
        frameskip.prune(np.zeros(5), np.zeros((5, 1)), ratio)


def test_bad_scores_and_shapes():
    with pytest.raises(ValueError, match="trajectory 2: non-finite importance score at frame 1"):
        frameskip.prune(np.array([0, np.nan, 1.0]), np.zeros((3, 1)), 0.5, episode_index=2)
    with pytest.raises(ValueError, match="3 scores but 4 actions"):
        frameskip.prune(np.zeros(3), np.zeros((4, 1)), 0.5)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        frameskip.prune(np.zeros(0), np.zeros((0, 1)), 0.5)


def test_small_trajectories_and_k_min_above_t():
    for t_len in (1, 2, 3):
        kept = frameskip.prune(np.zeros(t_len), np.zeros((t_len, 1)), 0.1)
        assert kept.tolist() == list(range(t_len))  # K_min = 5 > T keeps all
    assert frameskip.prune(np.zeros(1), np.zeros((1, 1)), 0.5).dtype == np.int64


# -- properties ---------------------------------------------------------------------------------

RATIOS = st.sampled_from([0.05, 0.1, 0.2, 0.25, 0.3, 0.5, 0.6, 0.9, 1.0]) | st.floats(0.01, 1.0)


@st.composite
def trajectories(draw):
    t_len = draw(st.integers(1, 80))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    actions = np.round(rng.normal(size=(t_len, 3)), draw(st.integers(0, 3)))
    flips = rng.random(t_len) < draw(st.floats(0, 0.3))
    actions[:, 2] = np.cumsum(flips) % 2
    if draw(st.booleans()):
        actions[: t_len // 2] = actions[0]  # a still segment
    return actions


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    actions=trajectories(),
    ratio=RATIOS,
    k_min=st.integers(1, 8),
    preset=st.sampled_from(frameskip.PRESETS),
)
def test_pruning_invariants(actions, ratio, k_min, preset):
    t_len = len(actions)
    config = cfg(preset, k_min=k_min)
    scores = frameskip.score_trajectory(actions, gripper_dims=[2], config=config)
    kept = frameskip.prune(scores, actions, ratio, gripper_dims=[2], config=config)
    assert kept.dtype == np.int64
    assert np.all(np.diff(kept) > 0)  # sorted and unique
    assert kept.min() >= 0 and kept.max() < t_len
    k_r = t_len if ratio == 1.0 else min(t_len, max(k_min, math.floor(ratio * t_len + 1e-9)))
    seg = Segments.from_lengths([t_len])
    if preset in ("full", "robust", "coverage"):  # the presets with a forced set
        width = config.importance.action_filter
        _, change = action_change(median_filter(actions, seg, width), seg)
        fraction = config.pruning.action_change_fraction
        forced = np.flatnonzero(
            forced_mask(
                actions,
                seg,
                gripper_dims=(2,),
                fraction=fraction,
                transition_tol=0.05,
                change=change,
            )
        )
        assert set(forced.tolist()) <= set(kept.tolist())
        assert {0, t_len - 1} <= set(kept.tolist())
        assert len(kept) == max(k_r, len(forced))
        strata = k_r - len(forced)
        if preset == "coverage" and ratio < 1.0 and strata > 0:  # every stratum keeps a frame
            stratum = (np.arange(t_len) * strata) // t_len
            assert set(stratum[kept].tolist()) == set(range(strata))
    elif preset == "idle-trim":  # the frames that are not near-static, whatever the ratio
        motion = motion_signal(actions, seg, signal="change")
        idle = idle_frames(motion, seg).mask
        expected = np.flatnonzero(~idle) if (~idle).any() else np.array([np.argmax(motion)])
        assert np.array_equal(kept, np.arange(t_len) if ratio == 1.0 else expected)
        assert kept.size >= 1
    else:
        assert len(kept) == k_r
    again = frameskip.prune(scores, actions, ratio, gripper_dims=[2], config=config)
    assert np.array_equal(kept, again)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(
    actions=trajectories(),
    ratio=RATIOS,
    max_gap=st.integers(1, 15),
    preset=st.sampled_from(frameskip.PRESETS),
)
def test_gap_filling_invariants(actions, ratio, max_gap, preset):
    plain_cfg, gap_cfg = cfg(preset), cfg(preset, max_gap=max_gap)
    scores = frameskip.score_trajectory(actions, gripper_dims=[2], config=plain_cfg)
    plain = frameskip.prune(scores, actions, ratio, gripper_dims=[2], config=plain_cfg)
    filled = frameskip.prune(scores, actions, ratio, gripper_dims=[2], config=gap_cfg)
    assert np.all(np.diff(filled) > 0)
    assert set(plain.tolist()) <= set(filled.tolist())
    if len(filled) > 1:
        assert np.diff(filled).max() <= max_gap
    assert filled[0] == plain[0] and filled[-1] == plain[-1]


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 60), min_size=1, max_size=12),
    seed=st.integers(0, 1000),
    preset=st.sampled_from(frameskip.PRESETS),
    max_gap=st.none() | st.integers(1, 10),
)
def test_batch_equals_per_trajectory(lengths, seed, preset, max_gap):
    rng = np.random.default_rng(seed)
    actions = np.round(rng.normal(size=(sum(lengths), 4)), 1)
    actions[:, 3] = rng.random(sum(lengths)) < 0.1
    episodes = rng.permutation(1000)[: len(lengths)]
    config = cfg(preset, max_gap=max_gap)
    ratios = [0.1, 0.2, 0.5, 1.0]
    result = frameskip.score_and_prune_batch(
        actions,
        lengths,
        ratios,
        gripper_dims=[-1],
        config=config,
        episode_indices=episodes,
        threads=2,
    )
    start = 0
    for i, t_len in enumerate(lengths):
        part = actions[start : start + t_len]
        one = frameskip.score_trajectory(
            part, gripper_dims=[-1], config=config, episode_index=int(episodes[i])
        )
        np.testing.assert_array_equal(result.scores.trajectory(i).combined, one.combined)
        for r in ratios:
            expect = frameskip.prune(
                one, part, r, gripper_dims=[-1], config=config, episode_index=int(episodes[i])
            )
            assert result[r].trajectory(i).tolist() == expect.tolist()
            assert result[r].achieved[i] == pytest.approx(len(expect) / t_len)
        start += t_len
