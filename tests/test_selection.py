import numpy as np
import pytest

import frameskip
from frameskip.config import FrameSkipConfig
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
    assert SELECTIONS.names() == ("importance", "random")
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
