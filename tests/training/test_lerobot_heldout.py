"""Held-out scoring of a LeRobot checkpoint (run end to end by tests/test_ab_cli.py)."""

import numpy as np
import pytest

pytest.importorskip("torch")

from frameskip.training.lerobot_heldout import frame_positions  # noqa: E402


def test_frame_positions_spread_over_each_episode_back_to_back():
    got = frame_positions([10, 3], 4)
    assert [g.tolist() for g in got] == [[0, 3, 6, 9], [10, 11, 12]]
    assert all(np.all(np.diff(g) > 0) for g in got)
    with pytest.raises(ValueError, match="must be >= 1, got 0"):
        frame_positions([5], 0)
