import math

import numpy as np
import pytest

from frameskip.validation import (
    check_actions,
    check_choice,
    check_gripper_dims,
    check_int,
    check_number,
    check_ratio,
    check_ratios,
    check_vector,
    is_int,
)


def test_is_int_and_check_int():
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(3.0)
    assert check_int("k", np.int32(4), lo=1) == 4 and type(check_int("k", np.int32(4))) is int
    with pytest.raises(ValueError, match="k must be an integer >= 1, got 0"):
        check_int("k", 0, lo=1)
    with pytest.raises(ValueError, match="ds: k must be an integer, got True"):
        check_int("k", True, where="ds")
    with pytest.raises(ValueError, match="got 2.5"):
        check_int("k", 2.5)


@pytest.mark.parametrize("value", [math.nan, math.inf, -1.0, True, "1", None])
def test_check_number_refuses(value):
    with pytest.raises(ValueError, match=r"x must be a finite number >= 0.0"):
        check_number("x", value, lo=0.0)


def test_check_number_bounds():
    assert check_number("x", 1, 0.0, 1.0) == 1.0
    assert check_number("x", np.float32(0.5), lo=0.0, lo_open=True) == 0.5
    with pytest.raises(ValueError, match=r"x must be a finite number > 0.0, got 0"):
        check_number("x", 0, lo=0.0, lo_open=True)
    with pytest.raises(ValueError, match=r">= 0.0 and <= 1.0, got 2"):
        check_number("x", 2, 0.0, 1.0)


def test_check_choice():
    assert check_choice("mode", "a", ("a", "b")) == "a"
    with pytest.raises(ValueError, match="unknown mode 'c'; valid: a, b"):
        check_choice("mode", "c", ("a", "b"))


def test_ratios():
    assert check_ratio(np.float32(0.2)) == pytest.approx(0.2) and check_ratio(1) == 1.0
    for bad in (0, 1.5, math.nan, "0.2", True, None):
        with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
            check_ratio(bad)
    assert check_ratios((0.5, 0.1)) == [0.5, 0.1]
    with pytest.raises(ValueError, match="at least one retention ratio"):
        check_ratios([])


def test_check_actions():
    out = check_actions([1, 2, 3])
    assert out.shape == (3, 1) and out.dtype == np.float64 and out.flags.c_contiguous
    strided = np.zeros((4, 6))[:, ::2]
    assert check_actions(strided).flags.c_contiguous
    with pytest.raises(ValueError, match=r"episode 3: actions must have shape \(T, D\)"):
        check_actions(np.zeros((2, 2, 2)), where="episode 3")
    with pytest.raises(ValueError, match="actions have 2 rows, expected 3"):
        check_actions(np.zeros((2, 1)), rows=3)


def test_check_vector():
    assert check_vector([1, 2], 2, "v").dtype == np.float64
    with pytest.raises(ValueError, match=r"v must have shape \(3,\), got \(2,\)"):
        check_vector([1, 2], 3, "v")


def test_check_gripper_dims():
    assert check_gripper_dims([-1], 7) == (6,)
    assert check_gripper_dims([6, -1, 2], 7) == (2, 6)
    assert check_gripper_dims(-1, 7) == (6,)
    assert check_gripper_dims(None, 7) is None
    assert check_gripper_dims([], 7) is None
    with pytest.raises(ValueError, match=r"ds: gripper dim 7 is out of range for 7-D actions"):
        check_gripper_dims([7], 7, where="ds")
    with pytest.raises(ValueError, match="not an integer"):
        check_gripper_dims([1.5], 7)
    with pytest.raises(ValueError, match="not an integer"):
        check_gripper_dims([True], 7)
