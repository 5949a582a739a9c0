import numpy as np
import pytest

import frameskip
from frameskip import api
from frameskip.testing import make_set


def test_batch_result_layout():
    data = make_set(5, seed=1)
    result = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2, 1.0], gripper_dims=[6]
    )
    assert result.ratios == [0.2, 1.0]
    view = result[0.2]
    assert view.offsets.shape == (6,) and view.offsets[-1] == view.indices.size
    np.testing.assert_allclose(view.achieved, np.diff(view.offsets) / data.lengths)
    np.testing.assert_array_equal(
        result[1.0].indices, np.concatenate([np.arange(n) for n in data.lengths])
    )
    assert len(result.scores) == data.lengths.sum()
    with pytest.raises(KeyError, match="ratio 0.3 was not computed"):
        result[0.3]


def test_chunked_and_threaded_paths_agree(monkeypatch):
    data = make_set(40, seed=2)
    whole = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.1, 0.3, 1.0], gripper_dims=[6], threads=1
    )
    monkeypatch.setattr(api, "CHUNK_FRAMES", 500)
    for threads in (1, 3):
        parts = frameskip.score_and_prune_batch(
            data.actions, data.lengths, [0.1, 0.3, 1.0], gripper_dims=[6], threads=threads
        )
        for r in (0.1, 0.3, 1.0):
            np.testing.assert_array_equal(parts[r].indices, whole[r].indices)
            np.testing.assert_array_equal(parts[r].offsets, whole[r].offsets)
        np.testing.assert_array_equal(parts.scores.combined, whole.scores.combined)
        np.testing.assert_array_equal(parts.scores.transitions, whole.scores.transitions)


def test_dataset_wide_action_scale_matches_per_trajectory_with_the_same_scale():
    data = make_set(6, seed=3)
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"action_scaling": "std"}})
    scale = data.actions.std(axis=0)
    batch = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2], gripper_dims=[6], config=cfg
    )
    one = data.trajectory(2)
    s = frameskip.score_trajectory(
        one, gripper_dims=[6], config=cfg, action_scale=scale, episode_index=2
    )
    kept = frameskip.prune(
        s, one, 0.2, gripper_dims=[6], config=cfg, action_scale=scale, episode_index=2
    )
    assert batch[0.2].trajectory(2).tolist() == kept.tolist()


def test_precomputed_vac_column():
    data = make_set(3, seed=4)
    vac = np.zeros(data.lengths.sum())
    vac[5] = 10.0
    res = frameskip.score_and_prune_batch(
        data.actions, data.lengths, [0.2], vac=vac, config="avi+vac"
    )
    assert res.scores.vac[5] == 1.0 and res.scores.vac[: data.lengths[0]].sum() == 1.0


def test_batch_bad_input():
    actions = np.zeros((10, 2))
    with pytest.raises(ValueError, match="lengths sum to 9"):
        frameskip.score_and_prune_batch(actions, [4, 5], [0.2])
    with pytest.raises(ValueError, match="trajectory 1: length 0"):
        frameskip.score_and_prune_batch(actions, [10, 0], [0.2])
    with pytest.raises(ValueError, match="no trajectories"):
        frameskip.score_and_prune_batch(np.zeros((0, 2)), [], [0.2])
    with pytest.raises(ValueError, match="at least one retention ratio"):
        frameskip.score_and_prune_batch(actions, [10], [])
    with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
        frameskip.score_and_prune_batch(actions, [10], [0.2, 0.0])
    bad = actions.copy()
    bad[7, 0] = np.nan
    with pytest.raises(ValueError, match="trajectory 12: non-finite action at frame 3"):
        frameskip.score_and_prune_batch(bad, [4, 6], [0.2], episode_indices=[11, 12])
    with pytest.raises(ValueError, match=r"vac must have shape \(10,\)"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], vac=np.zeros(9))
    with pytest.raises(ValueError, match="out of range for 2-D actions"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], gripper_dims=[5])
    with pytest.raises(ValueError, match="unknown preset"):
        frameskip.score_and_prune_batch(actions, [10], [0.2], config="fancy")
