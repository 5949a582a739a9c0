import numpy as np
import pytest

import frameskip
from frameskip.config import FrameSkipConfig
from frameskip.prune import prune_batch
from frameskip.scoring import score_batch
from frameskip.segments import Segments
from frameskip.selection import (
    SELECTIONS,
    Selection,
    SelectionInputs,
    forced_mask,
    has_forced_set,
    random_keys,
)


def test_forced_top_decile_ignores_constant_actions():
    seg = Segments.from_lengths([20])
    actions = np.ones((20, 3))
    forced = forced_mask(actions, seg, gripper_dims=None, fraction=0.1, transition_tol=0.05)
    assert np.flatnonzero(forced).tolist() == [0, 19]


def test_top_decile_is_ceil_and_ties_go_earlier():
    seg = Segments.from_lengths([21])
    actions = np.zeros((21, 1))
    actions[5:, 0] = 1  # change 1 at frame 5
    actions[9:, 0] = 2  # change 1 at frame 9
    actions[15:, 0] = 3  # change 1 at frame 15; ceil(2.1) = 3 -> all three; tie order irrelevant
    forced = forced_mask(actions, seg, gripper_dims=None, fraction=0.1, transition_tol=0.05)
    assert np.flatnonzero(forced).tolist() == [0, 5, 9, 15, 20]
    seg = Segments.from_lengths([11])
    forced = forced_mask(actions[:11], seg, gripper_dims=None, fraction=0.1, transition_tol=0.05)
    assert np.flatnonzero(forced).tolist() == [0, 5, 9, 10]  # ceil(1.1) = 2 frames: 5 and 9


def test_random_is_reproducible_per_seed_and_differs_across_episodes():
    keys0 = random_keys(Segments.from_lengths([50], [0]), seed=0)
    assert np.array_equal(keys0, random_keys(Segments.from_lengths([50], [0]), seed=0))
    assert not np.array_equal(keys0, random_keys(Segments.from_lengths([50], [1]), seed=0))
    assert not np.array_equal(keys0, random_keys(Segments.from_lengths([50], [0]), seed=1))
    assert 0 <= keys0.min() and keys0.max() < 1


def test_random_selection_through_prune_is_seeded_per_episode():
    actions = np.zeros((200, 2))
    a = frameskip.prune(np.zeros(200), actions, 0.2, config="random", episode_index=3)
    b = frameskip.prune(np.zeros(200), actions, 0.2, config="random", episode_index=3)
    c = frameskip.prune(np.zeros(200), actions, 0.2, config="random", episode_index=4)
    assert a.tolist() == b.tolist() != c.tolist()
    assert len(a) == 40


def test_strategies_are_looked_up_by_name():
    assert SELECTIONS.names() == ("importance", "random", "coverage", "idle")
    with pytest.raises(
        ValueError, match="unknown pruning.selection 'topk'; valid: importance, random"
    ):
        SELECTIONS["topk"]
    assert has_forced_set(FrameSkipConfig())
    assert not has_forced_set(frameskip.preset("random"))
    assert not has_forced_set(frameskip.preset("avi"))  # importance without preserve_transitions


def test_a_registered_strategy_is_used_by_prune(monkeypatch):
    def lowest_first(inp: SelectionInputs):
        return -np.asarray(inp.combined, dtype=np.float64), None

    monkeypatch.setitem(SELECTIONS._items, "lowest", Selection("lowest", lowest_first, False))
    cfg = FrameSkipConfig.from_dict({"preset": "avi", "pruning": {"selection": "lowest"}})
    scores = np.array([0.1, 0.9, 0.3, 0.8, 0.2, 0.7, 0.4, 0.6, 0.5, 0.0])
    kept = frameskip.prune(scores, np.zeros((10, 1)), 0.5, config=cfg)
    assert kept.tolist() == [0, 2, 4, 6, 9]  # the five lowest scores


def test_forced_set_from_stored_signals_needs_both():
    seg = Segments.from_lengths([4])
    inputs = SelectionInputs(
        combined=np.zeros(4), actions=None, segments=seg, config=FrameSkipConfig()
    )
    with pytest.raises(ValueError, match="needs the stored change and transitions"):
        SELECTIONS["importance"].rank(inputs)
    stored = SelectionInputs(
        combined=np.zeros(4),
        actions=None,
        segments=seg,
        config=FrameSkipConfig(),
        change=np.array([0, 0, 1.0, 0]),
        transitions=np.array([False, True, False, False]),
    )
    key, forced = SELECTIONS["importance"].rank(stored)
    assert forced.tolist() == [True, True, True, True]
    assert forced_mask(
        None, seg, gripper_dims=None, fraction=0.0, transition_tol=0.05, change=np.zeros(4)
    ).tolist() == [True, False, False, True]


def _scored(preset_name: str, actions: np.ndarray, lengths, ratios, **pruning):
    config = FrameSkipConfig.from_dict({"preset": preset_name, "pruning": pruning})
    return frameskip.score_and_prune_batch(
        actions, lengths, ratios, gripper_dims=[-1], config=config
    ), config


def _flat_score_actions(length: int) -> np.ndarray:
    """Actions whose importance is concentrated early: a burst of motion in the first 20
    frames, then a constant command (flat scores), the gripper closing once at frame 10."""
    rng = np.random.default_rng(0)
    a = np.zeros((length, 4))
    a[:20, :3] = rng.normal(size=(20, 3))
    a[20:, :3] = 0.3
    a[:, 3] = np.where(np.arange(length) < 10, -1.0, 1.0)
    return a


def test_coverage_bounds_every_gap_where_importance_clusters():
    length = 200
    actions = _flat_score_actions(length)
    for ratio in (0.05, 0.1, 0.2):
        full, _ = _scored("full", actions, [length], [ratio])
        cover, config = _scored("coverage", actions, [length], [ratio])
        kept = cover[ratio].trajectory(0)
        k_r = int(np.floor(ratio * length))
        assert kept.size == k_r  # first, last and the transition forced, the rest stratified
        strata = k_r - 3
        bound = 2 * int(np.ceil(length / strata)) - 1
        assert np.diff(kept).max() <= bound
        assert np.diff(full[ratio].trajectory(0)).max() > bound  # the top-K leaves a hole
        assert {0, 10, length - 1} <= set(kept.tolist())


def test_coverage_picks_the_best_free_frame_of_each_stratum():
    length = 40
    actions = _flat_score_actions(length)
    result, config = _scored("coverage", actions, [length], [0.2], k_min=1)
    scores = frameskip.score_trajectory(actions, gripper_dims=[-1], config=config)
    kept = result[0.2].trajectory(0)
    forced = {0, 10, length - 1}
    strata = 8 - len(forced)
    stratum = (np.arange(length) * strata) // length
    for j in range(strata):
        members = [t for t in np.flatnonzero(stratum == j) if t not in forced]
        best = members[int(np.argmax(scores.combined[members]))]
        assert best in kept


def test_idle_keeps_the_moving_frames_at_every_ratio_and_reports_its_ratio():
    length = 100
    a = np.zeros((length, 4))
    a[30:60, :3] = 0.8
    a[:, 3] = -1.0
    result, _ = _scored("idle-trim", a, [length], [0.05, 0.2, 0.5, 1.0], idle_signal="magnitude")
    for ratio in (0.05, 0.2, 0.5):
        np.testing.assert_array_equal(result[ratio].trajectory(0), np.arange(30, 60))
        assert result[ratio].achieved[0] == pytest.approx(0.3)
    np.testing.assert_array_equal(result[1.0].trajectory(0), np.arange(length))
    # a trajectory idle throughout keeps one frame (its largest motion, the earliest on ties)
    still = np.zeros((20, 4))
    result, _ = _scored("idle-trim", still, [20], [0.2], idle_signal="magnitude")
    np.testing.assert_array_equal(result[0.2].trajectory(0), [0])


def test_coverage_and_idle_prune_the_same_from_stored_scores():
    # re-pruning a cache's stored scores (no actions) gives the views built from the actions
    lengths = [60, 90]
    actions = np.concatenate([_flat_score_actions(60), _flat_score_actions(90)])
    for preset_name in ("coverage", "idle-trim"):
        config = FrameSkipConfig.from_dict({"preset": preset_name})
        segments = Segments.from_lengths(lengths)
        scores = score_batch(actions, segments, gripper_dims=[-1], config=config)
        direct = prune_batch(
            scores.combined, actions, scores.segments, [0.1, 0.3], gripper_dims=[-1], config=config
        )
        stored = prune_batch(
            scores.combined,
            None,
            scores.segments,
            [0.1, 0.3],
            config=config,
            change=scores.action_change,
            transitions=scores.transitions,
        )
        for ratio in (0.1, 0.3):
            np.testing.assert_array_equal(direct[ratio].indices, stored[ratio].indices)
