import numpy as np
import pytest

from frameskip.segments import Segments, check_finite


def test_layout():
    seg = Segments.from_lengths([3, 1, 2], episode_indices=[7, 8, 9])
    assert seg.offsets.tolist() == [0, 3, 4, 6]
    assert seg.seg.tolist() == [0, 0, 0, 1, 2, 2]
    assert seg.t.tolist() == [0, 1, 2, 0, 0, 1]
    assert seg.locate(5) == (9, 1)
    assert (seg.n_frames, seg.n_trajectories) == (6, 3)


def test_bad_lengths():
    with pytest.raises(ValueError, match="trajectory 4: length 0"):
        Segments.from_lengths([2, 0], episode_indices=[3, 4])
    with pytest.raises(ValueError, match="1-D array of integers"):
        Segments.from_lengths([1.5, 2])
    with pytest.raises(ValueError, match="episode_indices has 1 entries"):
        Segments.from_lengths([1, 2], episode_indices=[0])


def test_minmax_per_trajectory_and_constant_is_uniform():
    seg = Segments.from_lengths([3, 2])
    out = seg.minmax(np.array([1.0, 3.0, 2.0, 5.0, 5.0]), uniform=1.0)
    np.testing.assert_allclose(out, [0, 1, 0.5, 1, 1])


def test_rank_within_descending_ties_earlier_and_inf_first():
    seg = Segments.from_lengths([5, 4])
    key = np.array([0.5, 0.9, 0.5, np.inf, 0.1, 2.0, 2.0, 1.0, 2.0])
    rank = seg.rank_within(key)
    assert rank[:5].tolist() == [2, 1, 3, 0, 4]
    assert rank[5:].tolist() == [0, 1, 3, 2]


def test_rank_within_matches_lexsort_on_random_ties():
    rng = np.random.default_rng(0)
    lengths = rng.integers(1, 30, size=50)
    seg = Segments.from_lengths(lengths)
    key = rng.integers(0, 5, size=seg.n_frames).astype(float)
    order = np.lexsort((np.arange(seg.n_frames), -key, seg.seg))
    expect = np.empty(seg.n_frames, dtype=np.int64)
    expect[order] = np.arange(seg.n_frames) - seg.offsets[seg.seg[order]]
    np.testing.assert_array_equal(seg.rank_within(key), expect)


def test_check_finite_names_trajectory_and_frame():
    seg = Segments.from_lengths([2, 3], episode_indices=[10, 11])
    values = np.zeros((5, 2))
    check_finite(values, seg, "thing")
    values[3, 1] = np.inf
    with pytest.raises(ValueError, match="trajectory 11: non-finite thing at frame 1"):
        check_finite(values, seg, "thing")


def test_rank_within_matches_a_per_trajectory_sort_for_ties_tiny_and_negative_keys():
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 60, 300)
    seg = Segments.from_lengths(lengths)
    n = seg.n_frames
    for key in (
        rng.random(n),
        np.round(rng.random(n), 1),  # many exact ties: earlier frame first
        rng.random(n) * 1e-300,  # denormals: the truncated bit patterns collide
        -rng.random(n),
        np.zeros(n),
        1.0 + rng.integers(0, 3, n) * 2.0**-50,  # differ only in the lowest mantissa bits
        np.where(rng.random(n) < 0.5, -0.0, 0.0),  # -0.0 and 0.0 are a tie
        np.where(rng.random(n) < 0.3, -1.0, 1.0) * rng.integers(0, 4, n),
    ):
        rank = seg.rank_within(key)
        for e in range(seg.n_trajectories):
            lo, hi = seg.offsets[e], seg.offsets[e + 1]
            expect = np.empty(hi - lo, dtype=np.int64)
            expect[np.lexsort((np.arange(hi - lo), -key[lo:hi]))] = np.arange(hi - lo)
            np.testing.assert_array_equal(rank[lo:hi], expect)


def test_rank_within_lexsort_fallback_agrees_with_the_packed_sort():
    rng = np.random.default_rng(9)
    seg = Segments.from_lengths(rng.integers(1, 80, 200))
    for key in (rng.random(seg.n_frames), np.round(rng.normal(size=seg.n_frames), 1)):
        np.testing.assert_array_equal(seg._rank_by_lexsort(key), seg.rank_within(key))


def test_slice_equals_a_layout_built_from_the_slices_lengths():
    seg = Segments.from_lengths([3, 1, 4, 2, 5], episode_indices=[7, 8, 9, 10, 11])
    part = seg.slice(1, 4)
    built = Segments.from_lengths([1, 4, 2], episode_indices=[8, 9, 10])
    for field in ("lengths", "offsets", "seg", "t", "episode_indices"):
        np.testing.assert_array_equal(getattr(part, field), getattr(built, field))
