from __future__ import annotations

import numpy as np
import pytest

from frameskip.sources import MemorySource, SourceKeyError, open_source


def _arrays(lengths=(3, 5, 4), dim=7, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(n, dim)).astype(np.float32) for n in lengths]


def test_episodes_and_read_actions():
    arrays = _arrays()
    src = MemorySource(arrays, tasks=["a", None, "c"], fps=15)
    assert src.format == "memory" and src.root is None and src.fps == 15.0
    eps = src.episodes()
    assert [(e.episode_index, e.length, e.global_from, e.task) for e in eps] == [
        (0, 3, 0, "a"),
        (1, 5, 3, None),
        (2, 4, 8, "c"),
    ]
    table = src.read_actions()
    assert table.actions.dtype == np.float64 and table.actions.shape == (12, 7)
    np.testing.assert_array_equal(table.actions, np.concatenate(arrays).astype(np.float64))
    assert table.lengths.dtype == np.int64
    np.testing.assert_array_equal(table.episode_indices, [0, 1, 2])
    np.testing.assert_array_equal(table.global_from, [0, 3, 8])


def test_subset_is_sorted_and_keeps_global_from():
    src = MemorySource(_arrays())
    table = src.read_actions([2, 0])
    np.testing.assert_array_equal(table.episode_indices, [0, 2])
    np.testing.assert_array_equal(table.lengths, [3, 4])
    np.testing.assert_array_equal(table.global_from, [0, 8])


def test_custom_episode_indices_are_sorted():
    arrays = _arrays((2, 3))
    src = MemorySource(arrays, episode_indices=[9, 4], tasks=["nine", "four"])
    eps = src.episodes()
    assert [e.episode_index for e in eps] == [4, 9]
    assert [e.task for e in eps] == ["four", "nine"]
    assert [e.global_from for e in eps] == [0, 3]
    np.testing.assert_array_equal(src.read_actions([9]).actions, arrays[0])


def test_iter_trajectories_with_states():
    arrays = _arrays((2, 3))
    states = [{"s": np.ones((2, 4))}, {"s": np.zeros((3, 4))}]
    src = MemorySource(arrays, states=states, state_keys=("s",))
    trajs = list(src.iter_trajectories())
    assert [t.info.episode_index for t in trajs] == [0, 1]
    assert trajs[1].states["s"].shape == (3, 4)
    assert list(src.iter_trajectories(state_keys=()))[0].states.keys() == {"s"}
    with pytest.raises(SourceKeyError, match="no state 'nope'"):
        next(src.iter_trajectories(state_keys=["nope"]))


def test_gripper_dims_from_action_names_and_override():
    names = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
    assert MemorySource(_arrays(), action_names=names).gripper_dims == (6,)
    assert MemorySource(_arrays()).gripper_dims is None
    assert MemorySource(_arrays(), gripper_dims=[-1, 0]).gripper_dims == (0, 6)
    with pytest.raises(ValueError, match="D=7"):
        MemorySource(_arrays(), gripper_dims=[7])


def test_one_dimensional_episodes_become_columns():
    src = MemorySource([np.arange(3.0), np.arange(2.0)])
    assert src.read_actions().actions.shape == (5, 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"actions": []}, "zero episodes"),
        ({"actions": [np.zeros((0, 2))]}, "episode 0: zero frames"),
        ({"actions": [np.zeros((2, 2)), np.zeros((2, 3))]}, "episode 1: D=3"),
        ({"actions": np.zeros((4, 2))}, "list of per-episode"),
        ({"actions": [np.zeros((2, 2))], "tasks": ["a", "b"]}, "2 tasks for 1 episodes"),
        ({"actions": [np.zeros((2, 2))] * 2, "episode_indices": [1, 1]}, "unique"),
        ({"actions": [np.zeros((2, 2))], "states": [{"s": np.zeros((3, 1))}]}, "3 rows"),
        (
            {"actions": [np.zeros((2, 2, 2))]},
            r"MemorySource episode 0: actions must have shape \(T, D\), got \(2, 2, 2\)",
        ),
    ],
)
def test_bad_input(kwargs, match):
    actions = kwargs.pop("actions")
    with pytest.raises(ValueError, match=match):
        MemorySource(actions, **kwargs)


def test_nan_actions_pass_through():
    a = np.zeros((3, 2))
    a[1, 1] = np.nan
    src = MemorySource([a])
    table = src.read_actions()
    assert np.isnan(table.actions[1, 1])
    assert len(src.fingerprint()) == 40


def test_open_source_wraps_lists_and_passes_sources_through():
    src = open_source(_arrays(), fps=10)
    assert isinstance(src, MemorySource) and src.fps == 10.0
    assert open_source(src) is src
    with pytest.raises(TypeError, match="already opened"):
        open_source(src, fps=3)
    with pytest.raises(ValueError, match="cannot open an object of type int"):
        open_source(5)


def test_returned_arrays_do_not_alias_internal_state():
    src = MemorySource(_arrays((2,)))
    traj = next(src.iter_trajectories())
    traj.actions[:] = 99
    assert not np.any(src.read_actions().actions == 99)
