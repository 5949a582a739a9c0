import numpy as np
import pytest

from frameskip.training import RatioSchedule


def test_default_is_the_papers_main_setting():
    s = RatioSchedule()
    assert (s.warmup_steps, s.pruned_ratio, s.pruned_batches, s.full_batches) == (5000, 0.2, 5, 1)
    assert s.ratios == (0.2, 1.0)
    assert s.ratio(4999) == 1.0
    assert [s.ratio(5000 + k) for k in range(12)] == [0.2] * 5 + [1.0] + [0.2] * 5 + [1.0]


def test_vectorised_and_custom_counts():
    s = RatioSchedule(warmup_steps=2, pruned_ratio=0.3, pruned_batches=2, full_batches=2)
    np.testing.assert_array_equal(s.ratio(np.arange(10)), [1, 1, 0.3, 0.3, 1, 1, 0.3, 0.3, 1, 1])
    assert RatioSchedule(warmup_steps=0, full_batches=0).ratio(np.arange(4)).tolist() == [0.2] * 4


def test_gradient_accumulation_follows_optimiser_steps():
    s = RatioSchedule(warmup_steps=1, pruned_batches=1, full_batches=1, accumulation_steps=3)
    micro = [s.ratio_for_batch(b) for b in range(12)]
    assert micro == [1.0] * 3 + [0.2] * 3 + [1.0] * 3 + [0.2] * 3


def test_full_frame_baseline_and_round_trip():
    assert RatioSchedule.full_frame().ratio(np.arange(100)).tolist() == [1.0] * 100
    s = RatioSchedule(warmup_steps=7)
    assert RatioSchedule.from_dict(s.to_dict()) == s


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"pruned_ratio": 0}, "pruned_ratio must be in"),
        ({"pruned_ratio": 1.5}, "pruned_ratio must be in"),
        ({"warmup_steps": -1}, "warmup_steps must be an integer >= 0"),
        ({"pruned_batches": 0}, "pruned_batches must be an integer >= 1"),
        ({"accumulation_steps": 0}, "accumulation_steps must be an integer >= 1"),
    ],
)
def test_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RatioSchedule(**kwargs)
    with pytest.raises(ValueError, match="unknown schedule key"):
        RatioSchedule.from_dict({"warmup": 3})
    with pytest.raises(ValueError, match="steps must be >= 0"):
        RatioSchedule().ratio(-1)
