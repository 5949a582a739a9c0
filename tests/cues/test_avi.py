import numpy as np
import pytest

from frameskip.cues.avi import (
    BLOCK_ROWS,
    action_change,
    action_scale,
    avi,
    lag_square_norms,
    lookahead_mean_variance,
)
from frameskip.segments import Segments

# a = [0, 1, 3, 3, 5]: differences 1, 2, 0, 2; look-ahead windows (k = 3):
# t=0: [1,3,3] var 8/9 | t=1: [3,3,5] var 8/9 | t=2: [3,5] var 1 | t=3: [5] -> 0 | t=4: [] -> 0
ONE_D = np.array([[0.0], [1.0], [3.0], [3.0], [5.0]])


def seg(*lengths):
    return Segments.from_lengths(list(lengths))


def test_action_change_pads_frame_zero_with_frame_one():
    padded, raw = action_change(ONE_D, seg(5))
    np.testing.assert_allclose(raw, [0, 1, 2, 0, 2])
    np.testing.assert_allclose(padded, [1, 1, 2, 0, 2])


def test_lookahead_variance_known_answer_with_truncation():
    var = lookahead_mean_variance(ONE_D, seg(5), k=3)
    np.testing.assert_allclose(var, [8 / 9, 8 / 9, 1.0, 0.0, 0.0])


def test_lookahead_variance_is_averaged_over_dimensions():
    two_d = np.concatenate([ONE_D, np.zeros_like(ONE_D)], axis=1)
    var = lookahead_mean_variance(two_d, seg(5), k=3)
    np.testing.assert_allclose(var, [4 / 9, 4 / 9, 0.5, 0.0, 0.0])


def test_avi_known_answer():
    np.testing.assert_allclose(
        avi(ONE_D, seg(5), k=3, lam=0.1), [1 + 0.8 / 9, 1 + 0.8 / 9, 2.1, 0.0, 2.0]
    )


def test_other_window_lengths_match_a_direct_computation():
    rng = np.random.default_rng(1)
    actions = rng.normal(size=(23, 3))
    for k in (1, 2, 4, 6):
        var = lookahead_mean_variance(actions, seg(23), k=k)
        expected = [
            actions[t + 1 : t + 1 + k].var(axis=0).mean()
            if len(actions[t + 1 : t + 1 + k]) > 1
            else 0.0
            for t in range(23)
        ]
        np.testing.assert_allclose(var, expected, atol=1e-12)


def test_segments_do_not_leak_into_each_other():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 2)), rng.normal(size=(4, 2))
    both = avi(np.concatenate([a, b]), seg(7, 4))
    np.testing.assert_allclose(both[:7], avi(a, seg(7)))
    np.testing.assert_allclose(both[7:], avi(b, seg(4)))


def test_one_and_two_frame_trajectories():
    np.testing.assert_allclose(avi(np.array([[2.0, 1.0]]), seg(1)), [0.0])
    np.testing.assert_allclose(avi(np.array([[0.0], [3.0]]), seg(2)), [3.0, 3.0])


def test_action_scale_options():
    actions = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]])
    assert action_scale(actions, "none") is None
    np.testing.assert_allclose(action_scale(actions, "range"), [4.0, 1.0])
    np.testing.assert_allclose(action_scale(actions, "std"), [np.std([0, 2, 4]), 1.0])
    with pytest.raises(ValueError, match="none, std, range"):
        action_scale(actions, "minmax")


@pytest.mark.parametrize("n", [5, BLOCK_ROWS, BLOCK_ROWS + 3, 40_001])
@pytest.mark.parametrize("lag", [1, 2, 4])
def test_lag_square_norms_equal_the_one_shot_difference_exactly(n, lag):
    actions = np.random.default_rng(n + lag).normal(size=(n, 7)) * 10.0
    diff = actions[lag:] - actions[:-lag]
    expect = np.einsum("ij,ij->i", diff, diff)
    np.testing.assert_array_equal(lag_square_norms(actions, lag), expect)
