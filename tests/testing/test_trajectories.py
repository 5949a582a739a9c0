import numpy as np
import pytest

from frameskip.testing import PHASES, make_pick_place_trajectories, make_set
from frameskip.testing.trajectories import gripper_events


def test_make_set_shapes_and_events():
    data = make_set(10, min_len=60, max_len=100, seed=0)
    assert data.actions.shape == (data.lengths.sum(), 7) and data.actions.dtype == np.float64
    assert ((60 <= data.lengths) & (data.lengths <= 100)).all()
    for i in range(10):
        traj = data.trajectory(i)
        grasp, release = data.events[i]
        assert traj[grasp - 1, 6] == 0 and traj[grasp, 6] == 1
        assert traj[release - 1, 6] == 1 and traj[release, 6] == 0
        assert set(np.unique(traj[:, 6]).tolist()) == {0.0, 1.0}
    again = make_set(10, min_len=60, max_len=100, seed=0)
    np.testing.assert_array_equal(again.actions, data.actions)
    assert not np.array_equal(make_set(10, min_len=60, max_len=100, seed=1).lengths, data.lengths)


def test_make_set_is_the_pick_place_generator_laid_out_flat():
    data = make_set(4, min_len=50, max_len=300, seed=3)
    episodes = make_pick_place_trajectories(4, 3, lengths=data.lengths.tolist())
    for i, ep in enumerate(episodes):
        np.testing.assert_array_equal(data.trajectory(i), ep["actions"].astype(np.float64))
        assert len(ep["phase"]) == data.lengths[i]
        assert set(ep["phase"].tolist()) == set(range(len(PHASES)))  # every phase is kept


def test_lengths_are_exact_and_the_motion_stays_smooth():
    lengths = [24, 80, 400]
    episodes = make_pick_place_trajectories(3, 0, lengths=lengths)
    assert [len(ep["actions"]) for ep in episodes] == lengths
    for ep in episodes:
        a = ep["actions"]
        assert np.abs(a[:, :6]).max() <= 1.0
        grasp, release = gripper_events(a[:, 6])
        assert 0 < grasp < release < len(a)
        assert ep["state"].shape == (len(a), 7) and ep["object_xyz"].shape == (len(a), 3)


def test_bad_lengths():
    with pytest.raises(ValueError, match="at least 24 frames"):
        make_set(3, min_len=5, max_len=30)
    with pytest.raises(ValueError, match="lengths must give 2 episode lengths of at least 24"):
        make_pick_place_trajectories(2, 0, lengths=[30])
    with pytest.raises(ValueError, match="never closes and reopens"):
        gripper_events(np.zeros(10))
