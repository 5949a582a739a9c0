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


# -- the median filter of the ``robust`` preset ---------------------------------------------------


def _jitter_trajectory() -> np.ndarray:
    """(40, 2): constant motion, a 6-frame out-and-back jitter at 10..15, a lasting change of
    direction at 25 and a gripper that closes at 30 (dim 1)."""
    a = np.zeros((40, 2))
    a[:, 0] = 0.5
    a[10:13, 0] = 0.9
    a[13:16, 0] = 0.1
    a[25:, 0] = -0.5
    a[30:, 1] = 1.0
    return a


def test_median_filter_removes_an_out_and_back_jitter_and_keeps_steps():
    from frameskip.cues.avi import median_filter

    a = _jitter_trajectory()
    seg = Segments.from_lengths([40])
    f = median_filter(a, seg, 7)
    assert f.shape == a.shape
    np.testing.assert_array_equal(f[5:20, 0], 0.5)  # the jitter is gone
    np.testing.assert_array_equal(f[:25, 0][f[:25, 0] != 0.5], [])
    np.testing.assert_array_equal(f[25:, 0], -0.5)  # the lasting change stays at frame 25
    np.testing.assert_array_equal(f[:, 1], a[:, 1])  # the gripper step stays at frame 30
    _, raw = action_change(a, seg)
    _, filt = action_change(f, seg)
    assert raw[10:17].max() > 0.3 and filt[10:17].max() == 0.0
    assert filt[25] == pytest.approx(1.0) and filt[30] == pytest.approx(1.0)


def test_median_filter_stays_inside_each_trajectory_and_width_one_is_identity():
    from frameskip.cues.avi import median_filter

    a = np.concatenate([np.zeros((5, 1)), np.ones((5, 1))])
    seg = Segments.from_lengths([5, 5])
    np.testing.assert_array_equal(median_filter(a, seg, 9), a)  # no value crosses the border
    assert median_filter(a, seg, 1) is a
    with pytest.raises(ValueError, match="odd"):
        median_filter(a, seg, 4)
    # blocks give the same values as one pass
    rng = np.random.default_rng(0)
    b = rng.normal(size=(1000, 3))
    seg = Segments.from_lengths([1, 2, 300, 697])
    np.testing.assert_array_equal(median_filter(b, seg, 5, block_rows=7), median_filter(b, seg, 5))
