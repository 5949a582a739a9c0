import numpy as np
import pytest

from frameskip.testing import make_set, make_trajectory


def test_make_set_shapes_and_events():
    data = make_set(10, min_len=60, max_len=100, seed=0)
    assert data.actions.shape == (data.lengths.sum(), 7)
    assert ((60 <= data.lengths) & (data.lengths <= 100)).all()
    for i in range(10):
        traj = data.trajectory(i)
        grasp, release = data.events[i]
        assert traj[grasp - 1, 6] == 0 and traj[grasp, 6] == 1
        assert traj[release - 1, 6] == 1 and traj[release, 6] == 0
    again = make_set(10, min_len=60, max_len=100, seed=0)
    np.testing.assert_array_equal(again.actions, data.actions)


def test_too_short():
    with pytest.raises(ValueError, match="at least 12 frames"):
        make_trajectory(5, np.random.default_rng(0))
