from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from frameskip.sources import (
    ActionTable,
    DatasetNotFoundError,
    EpisodeInfo,
    MemorySource,
    SourceError,
    SourceKeyError,
    Trajectory,
    TrajectorySource,
    diff_fingerprint_details,
    gripper_dims_from_names,
    normalize_gripper_dims,
)
from frameskip.sources.base import plan_chunks, select_episode_ids


def test_records_are_frozen():
    info = EpisodeInfo(episode_index=3, length=5, global_from=10, task="t")
    with pytest.raises(dataclasses.FrozenInstanceError):
        info.length = 6  # type: ignore[misc]
    traj = Trajectory(info=info, actions=np.zeros((5, 2)), states={})
    assert len(traj) == 5


def test_action_table_offsets_and_split():
    actions = np.arange(12, dtype=np.float64).reshape(6, 2)
    table = ActionTable(
        actions=actions,
        lengths=np.array([1, 2, 3]),
        episode_indices=np.array([4, 7, 9]),
        global_from=np.array([0, 1, 3]),
    )
    assert table.num_episodes == 3 and table.num_frames == 6
    np.testing.assert_array_equal(table.offsets, [0, 1, 3, 6])
    parts = table.split()
    assert [p.shape[0] for p in parts] == [1, 2, 3]
    np.testing.assert_array_equal(parts[2], actions[3:])


def test_abstract_source_cannot_be_instantiated():
    with pytest.raises(TypeError):
        TrajectorySource()  # type: ignore[abstract]


def test_error_classes_are_catchable_as_builtin_types():
    assert issubclass(SourceError, ValueError)
    assert issubclass(SourceKeyError, KeyError) and issubclass(SourceKeyError, ValueError)
    assert issubclass(DatasetNotFoundError, FileNotFoundError)
    assert issubclass(DatasetNotFoundError, ValueError)
    assert str(SourceKeyError("plain message")) == "plain message"


@pytest.mark.parametrize(
    ("dims", "expected"),
    [(None, None), (-1, (6,)), ([6], (6,)), ((-1, 6, 0), (0, 6)), ([-7], (0,)), ((), None)],
)
def test_normalize_gripper_dims(dims, expected):
    assert normalize_gripper_dims(dims, 7, "ds") == expected


@pytest.mark.parametrize("dims", [7, -8, [0, 9]])
def test_normalize_gripper_dims_out_of_range_names_dataset_and_dim(dims):
    with pytest.raises(ValueError, match=r"my_dataset.*D=7"):
        normalize_gripper_dims(dims, 7, "my_dataset")


@pytest.mark.parametrize("dims", [[1.5], [True], ["6"]])
def test_normalize_gripper_dims_rejects_non_integers(dims):
    with pytest.raises(ValueError, match="not an integer"):
        normalize_gripper_dims(dims, 7, "ds")


def test_gripper_dims_from_names():
    assert gripper_dims_from_names(["x", "y", "Gripper_Cmd"]) == (2,)
    assert gripper_dims_from_names(["left_gripper", "j1", "right_GRIPPER"]) == (0, 2)
    assert gripper_dims_from_names(["x", "y"]) is None
    assert gripper_dims_from_names(None) is None
    assert gripper_dims_from_names([]) is None


def test_select_episode_ids():
    avail = np.array([0, 2, 5], dtype=np.int64)
    np.testing.assert_array_equal(select_episode_ids(avail, None, "ds"), avail)
    np.testing.assert_array_equal(select_episode_ids(avail, [5, 0, 5], "ds"), [0, 5])
    with pytest.raises(SourceKeyError, match=r"ds: unknown episode id\(s\) 3"):
        select_episode_ids(avail, [3], "ds")
    with pytest.raises(ValueError, match="empty episode selection"):
        select_episode_ids(avail, [], "ds")


def _memory(arrays, **kw):
    return MemorySource([np.asarray(a, dtype=np.float64) for a in arrays], **kw)


def test_fingerprint_is_stable_and_cached():
    rng = np.random.default_rng(0)
    arrays = [rng.normal(size=(n, 3)) for n in (4, 6, 5)]
    a, b = _memory(arrays), _memory([x.copy() for x in arrays])
    assert a.fingerprint() == b.fingerprint()
    assert a.fingerprint() == a.fingerprint()
    details = a.fingerprint_details()
    assert details["episodes"] == 3 and details["frames"] == 15
    assert details["action_dim"] == 3
    assert set(details) >= {"episodes", "frames", "lengths_sha", "actions_sha"}


def test_fingerprint_sees_one_changed_value():
    rng = np.random.default_rng(1)
    arrays = [rng.normal(size=(n, 3)) for n in (4, 6)]
    changed = [x.copy() for x in arrays]
    changed[1][5, 2] = np.nextafter(changed[1][5, 2], np.inf)
    a, b = _memory(arrays), _memory(changed)
    assert a.fingerprint() != b.fingerprint()
    da, db = a.fingerprint_details(), b.fingerprint_details()
    assert da["lengths_sha"] == db["lengths_sha"]
    assert da["actions_sha"] != db["actions_sha"]
    assert diff_fingerprint_details(da, db) == [
        f"action values differ: {da['actions_sha']!r} != {db['actions_sha']!r}"
    ]


def test_fingerprint_sees_moved_episode_boundary_with_same_bytes():
    flat = np.arange(30, dtype=np.float64).reshape(10, 3)
    a = _memory([flat[:4], flat[4:]])
    b = _memory([flat[:5], flat[5:]])
    da, db = a.fingerprint_details(), b.fingerprint_details()
    assert da["actions_sha"] == db["actions_sha"]
    assert da["lengths_sha"] != db["lengths_sha"]
    assert a.fingerprint() != b.fingerprint()
    assert any("lengths" in line for line in diff_fingerprint_details(da, db))


def test_fingerprint_sees_reshaped_actions_and_key_and_ids():
    flat = np.arange(12, dtype=np.float64)
    a = _memory([flat.reshape(6, 2)])
    b = _memory([flat.reshape(4, 3)])
    assert a.fingerprint_details()["actions_sha"] != b.fingerprint_details()["actions_sha"]
    c = _memory([flat.reshape(6, 2)], action_key="other")
    assert a.fingerprint() != c.fingerprint()
    d = _memory([flat.reshape(6, 2)], episode_indices=[5])
    assert a.fingerprint() != d.fingerprint()


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 6), min_size=1, max_size=5),
    dim=st.integers(1, 4),
    seed=st.integers(0, 2**16),
    data=st.data(),
)
def test_property_roundtrip_and_single_value_sensitivity(lengths, dim, seed, data):
    rng = np.random.default_rng(seed)
    arrays = [rng.normal(size=(n, dim)) for n in lengths]
    src = _memory(arrays)
    table = src.read_actions()
    for got, want in zip(table.split(), arrays, strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(table.global_from, np.cumsum([0, *lengths[:-1]]))
    e = data.draw(st.integers(0, len(arrays) - 1))
    t = data.draw(st.integers(0, lengths[e] - 1))
    d = data.draw(st.integers(0, dim - 1))
    changed = [x.copy() for x in arrays]
    changed[e][t, d] += 1.0
    assert _memory(changed).fingerprint() != src.fingerprint()


def test_plan_chunks_packs_consecutive_episodes_under_the_budget():
    assert plan_chunks(np.array([5, 5, 20, 1, 0, 1]), 10) == [(0, 2), (2, 3), (3, 6)]
    assert plan_chunks(np.array([3]), 1) == [(0, 1)]  # a longer episode is a chunk alone
    assert plan_chunks(np.array([], dtype=np.int64), 10) == []
    with pytest.raises(ValueError, match="max_frames must be a positive"):
        plan_chunks(np.array([1]), 0)
