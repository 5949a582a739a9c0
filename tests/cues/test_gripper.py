import numpy as np
import pytest

from frameskip.cues.gripper import gripper_change, gripper_transitions
from frameskip.segments import Segments


def actions_with(gripper):
    gripper = np.asarray(gripper, dtype=float)
    return np.stack([np.linspace(0, 1, gripper.size), gripper], axis=1)


@pytest.mark.parametrize("closed, opened", [(0.0, 1.0), (-1.0, 1.0), (0.0, 255.0)])
def test_binary_grippers_are_scale_free(closed, opened):
    a = actions_with([closed, closed, opened, opened, closed])
    seg = Segments.from_lengths([5])
    np.testing.assert_allclose(gripper_change(a, seg, (1,)), [0, 0, 1, 0, 1])
    assert gripper_transitions(a, seg, (1,), tol=0.05).tolist() == [0, 0, 1, 0, 1]


def test_continuous_gripper_and_tolerance():
    a = actions_with([0.0, 0.01, 0.5, 1.0, 1.0])
    seg = Segments.from_lengths([5])
    np.testing.assert_allclose(gripper_change(a, seg, (1,)), [0, 0.01, 0.49, 0.5, 0])
    assert gripper_transitions(a, seg, (1,), tol=0.05).tolist() == [0, 0, 1, 1, 0]


def test_several_grippers_take_the_largest_change():
    a = np.array([[0, 0], [1, 0], [1, 0.5], [1, 1.0]], dtype=float)
    seg = Segments.from_lengths([4])
    np.testing.assert_allclose(gripper_change(a, seg, (0, 1)), [0, 1, 0.5, 0.5])


def test_constant_gripper_and_trajectory_boundaries():
    a = actions_with([1, 1, 1, 0, 0, 1])
    seg = Segments.from_lengths([3, 3])  # first: constant; second: flips at its frame 2
    np.testing.assert_allclose(gripper_change(a, seg, (1,)), [0, 0, 0, 0, 0, 1])
