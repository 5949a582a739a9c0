import numpy as np
import pytest

from frameskip.cues.vac import sample_frames, vac_from_features


def test_sample_frames_even_with_first_and_last():
    np.testing.assert_array_equal(sample_frames(31, 16), np.arange(0, 31, 2))
    assert sample_frames(100, 16)[[0, -1]].tolist() == [0, 99]
    assert len(sample_frames(100, 16)) == 16
    np.testing.assert_array_equal(sample_frames(5, 16), np.arange(5))
    np.testing.assert_array_equal(sample_frames(1, 16), [0])
    with pytest.raises(ValueError):
        sample_frames(0)


def test_vac_known_answer_with_percentile_clipping():
    # dv = [0, 1, 0, 0], da = [1, 2, 0, 2] -> VAC at samples [0 (pad), 0, 0.5, 0, 0];
    # the 95th percentile of that is 0.4.
    actions = np.array([[0.0], [1.0], [3.0], [3.0], [5.0]])
    features = np.array([[0.0], [0.0], [1.0], [1.0], [1.0]])
    vac = vac_from_features(features, np.arange(5), actions, eps=1e-6, clip_percentile=95)
    np.testing.assert_allclose(vac, [0, 0, 0.4, 0, 0], rtol=1e-5)


def test_zero_action_change_divides_by_eps():
    actions = np.zeros((4, 2))
    features = np.array([[0.0], [0.0], [2.0], [2.0]])
    vac = vac_from_features(features, np.arange(4), actions, eps=0.5, clip_percentile=100)
    np.testing.assert_allclose(vac, [0, 0, 4.0, 0])


def test_sparse_samples_are_interpolated_back():
    actions = np.arange(9, dtype=float)[:, None]  # da = 4 between samples 0, 4, 8
    features = np.array([[0.0], [4.0], [12.0]])
    vac = vac_from_features(features, np.array([0, 4, 8]), actions, clip_percentile=100)
    np.testing.assert_allclose(vac, [1, 1, 1, 1, 1, 1.25, 1.5, 1.75, 2], rtol=1e-5)


def test_single_sample_gives_zeros_and_row_mismatch_raises():
    np.testing.assert_array_equal(
        vac_from_features(np.zeros((1, 3)), np.array([0]), np.zeros((1, 2))), [0]
    )
    with pytest.raises(ValueError, match="feature rows"):
        vac_from_features(np.zeros((2, 3)), np.array([0, 1, 2]), np.zeros((3, 2)))
