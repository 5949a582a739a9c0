"""Near-static frames (frameskip.idle): the motion signals, the threshold rule, runs, classes."""

import numpy as np
import pytest

from frameskip.idle import idle_frames, idle_table, motion_signal, segment_percentile
from frameskip.segments import Segments


def _delta_actions(length: int, still: list[tuple[int, int]], seed: int = 0) -> np.ndarray:
    """(T, 4) delta commands: unit-ish xyz, zero inside ``still`` [lo, hi) runs, gripper -1."""
    rng = np.random.default_rng(seed)
    a = np.zeros((length, 4))
    a[:, :3] = rng.uniform(0.5, 1.0, size=(length, 3))
    for lo, hi in still:
        a[lo:hi, :3] = 0.0
    a[:, 3] = -1.0
    return a


def test_magnitude_finds_head_tail_and_internal_runs():
    a = _delta_actions(100, [(0, 20), (40, 50), (85, 100)])
    seg = Segments.from_lengths([100])
    idle = idle_frames(motion_signal(a, seg, signal="magnitude", gripper_dims=[-1]), seg)
    expected = np.zeros(100, dtype=bool)
    expected[0:20] = expected[40:50] = expected[85:100] = True
    np.testing.assert_array_equal(idle.mask, expected)
    assert (idle.head[0], idle.tail[0], idle.internal[0], idle.internal_runs[0]) == (20, 15, 10, 1)
    assert idle.share == pytest.approx(45 / 100)
    row = idle_table(idle, seg)[0]
    assert row == {
        "episode_index": 0,
        "frames": 100,
        "head": 20,
        "tail": 15,
        "internal": 10,
        "internal_runs": 1,
        "share": pytest.approx(0.45),
    }


def test_short_stops_are_not_idle_and_runs_do_not_cross_trajectories():
    # a 4-frame stop inside motion is below min_run 5; the tail of trajectory 0 (3 frames)
    # and the head of trajectory 1 (3 frames) touch in the flat layout but are separate runs
    a0 = _delta_actions(50, [(20, 24), (47, 50)])
    a1 = _delta_actions(50, [(0, 3)], seed=1)
    seg = Segments.from_lengths([50, 50])
    idle = idle_frames(
        motion_signal(np.concatenate([a0, a1]), seg, signal="magnitude", gripper_dims=[3]), seg
    )
    assert not idle.mask.any()
    relaxed = idle_frames(idle.motion, seg, min_run=3)
    assert relaxed.tail.tolist() == [3, 0] and relaxed.head.tolist() == [0, 3]
    assert relaxed.internal.tolist() == [4, 0]  # the 4-frame stop counts from min_run 4 down
    assert idle_frames(idle.motion, seg, min_run=4).internal.tolist() == [4, 0]


def test_change_signal_reads_absolute_targets_and_gripper_moves_are_motion():
    # absolute joint targets: moving while the target changes, still while it is held
    t = np.arange(60, dtype=np.float64)
    target = np.where(t < 10, 0.0, np.where(t < 40, (t - 10) * 0.1, 3.0))
    a = np.stack([target, 2 * target, np.zeros(60)], axis=1)
    seg = Segments.from_lengths([60])
    idle = idle_frames(motion_signal(a, seg, signal="change"), seg)
    # targets 0 up to frame 10 (its change is 0), frame 40's change is the last move
    assert idle.head[0] == 11 and idle.tail[0] == 19
    # with the change-based signal a gripper that closes while the arm holds is motion too
    a[50:, 2] = 1.0
    idle2 = idle_frames(motion_signal(a, seg, signal="change"), seg)
    assert not idle2.mask[50]


def test_a_gripper_transition_breaks_an_idle_run_in_magnitude():
    a = _delta_actions(40, [(10, 30)])
    a[20:, 3] = 1.0  # the gripper closes at frame 20 while the arm is still
    seg = Segments.from_lengths([40])
    idle = idle_frames(motion_signal(a, seg, signal="magnitude", gripper_dims=[-1]), seg)
    assert not idle.mask[20] and idle.mask[10:20].all() and idle.mask[21:30].all()


def test_threshold_is_relative_to_each_trajectorys_own_motion():
    # the same shape at two scales is idle at the same frames
    a = _delta_actions(80, [(30, 45)])
    seg = Segments.from_lengths([80, 80])
    both = np.concatenate([a, a * np.array([100.0, 100.0, 100.0, 1.0])])
    idle = idle_frames(motion_signal(both, seg, signal="magnitude", gripper_dims=[-1]), seg)
    np.testing.assert_array_equal(idle.mask[:80], idle.mask[80:])
    assert idle.thresholds[1] == pytest.approx(100 * idle.thresholds[0])


def test_a_trajectory_without_motion_is_idle_throughout():
    seg = Segments.from_lengths([7, 1])
    idle = idle_frames(np.zeros(8), seg)
    assert idle.mask.all()
    assert idle.head.tolist() == [7, 1] and idle.tail.tolist() == [0, 0]


def test_segment_percentile_matches_numpy_per_trajectory():
    rng = np.random.default_rng(3)
    lengths = [1, 2, 17, 100]
    seg = Segments.from_lengths(lengths)
    values = rng.normal(size=seg.n_frames)
    values[5] = np.inf  # non-finite values are left out
    got = segment_percentile(values, seg, 95.0)
    for i in range(len(lengths)):
        chunk = values[seg.offsets[i] : seg.offsets[i + 1]]
        assert got[i] == pytest.approx(np.percentile(chunk[np.isfinite(chunk)], 95.0))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"threshold": 1.0}, "threshold must be in"),
        ({"threshold": -0.1}, "threshold must be in"),
        ({"min_run": 0}, "min_run must be"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    seg = Segments.from_lengths([5])
    with pytest.raises(ValueError, match=message):
        idle_frames(np.zeros(5), seg, **kwargs)


def test_signals_need_what_they_read():
    seg = Segments.from_lengths([5])
    with pytest.raises(ValueError, match="idle signal must be one of"):
        motion_signal(np.zeros((5, 2)), seg, signal="speed")
    with pytest.raises(ValueError, match="needs the actions"):
        motion_signal(None, seg, signal="magnitude")
    change = np.array([0.0, 1.0, 0.0, 0.0, 2.0])
    np.testing.assert_array_equal(
        motion_signal(None, seg, signal="change", change=change), [1.0, 1.0, 0.0, 0.0, 2.0]
    )


def test_the_stored_change_gives_the_same_frames_and_a_summary_ranks_episodes():
    from frameskip.cues.avi import action_change
    from frameskip.idle import idle_of_change, idle_summary

    t = np.arange(50, dtype=np.float64)
    moving = np.stack([t, 2 * t], axis=1)
    a = np.concatenate([np.repeat(moving[:1], 10, 0), moving, np.repeat(moving[-1:], 5, 0)])
    b = moving.copy()
    seg = Segments.from_lengths([65, 50], [3, 8])
    actions = np.concatenate([a, b])
    _, change = action_change(actions, seg)
    stored = idle_of_change(change, seg)
    direct = idle_frames(motion_signal(actions, seg, signal="change"), seg)
    np.testing.assert_array_equal(stored.mask, direct.mask)
    s = idle_summary(stored, seg, top=1)
    assert s["share"] == pytest.approx(16 / 115)  # 11 head (t=10 repeats t=9) + 5 tail
    assert s["head"] == pytest.approx(11 / 115) and s["tail"] == pytest.approx(5 / 115)
    assert [e["episode_index"] for e in s["episodes"]] == [3]


def test_mask_runs_break_at_trajectory_borders():
    from frameskip.idle import mask_runs

    seg = Segments.from_lengths([4, 3])
    mask = np.array([True, False, True, True, True, True, False])  # 2 | 3 touch in the layout
    starts, run_id, length = mask_runs(mask, seg)
    assert starts.tolist() == [0, 2, 4] and length.tolist() == [1, 2, 2]
    assert run_id[mask].tolist() == [0, 1, 1, 2, 2]
