import math

import numpy as np
import pytest

import frameskip
from frameskip.config import FrameSkipConfig, ImportanceConfig
from frameskip.scoring import UNIFORM

ACTIONS = np.array([[0.0], [1.0], [3.0], [3.0], [5.0]])
AVI_RAW = np.array([1 + 0.8 / 9, 1 + 0.8 / 9, 2.1, 0.0, 2.0])
TPI_RAW = np.array([math.exp(-((p - 0.5) ** 2) / 0.2) for p in (0, 0.25, 0.5, 0.75, 1)])


def minmax(x):
    return (x - x.min()) / (x.max() - x.min())


def test_components_are_min_max_normalised():
    s = frameskip.score_trajectory(ACTIONS, config="avi+vac+tpi")
    np.testing.assert_allclose(s.avi, minmax(AVI_RAW))
    np.testing.assert_allclose(s.tpi, minmax(TPI_RAW))
    np.testing.assert_allclose(s.vac, UNIFORM)  # no visual features: constant -> uniform


def test_weighted_combination_known_answer():
    s = frameskip.score_trajectory(ACTIONS, config="avi+vac+tpi")
    np.testing.assert_allclose(
        s.combined, 0.6 * minmax(AVI_RAW) + 0.2 * UNIFORM + 0.2 * minmax(TPI_RAW)
    )
    only_avi = frameskip.score_trajectory(ACTIONS, config="avi")
    np.testing.assert_allclose(only_avi.combined, 0.6 * minmax(AVI_RAW))
    avi_tpi = frameskip.score_trajectory(ACTIONS, config="avi+tpi")
    np.testing.assert_allclose(avi_tpi.combined, 0.6 * minmax(AVI_RAW) + 0.2 * minmax(TPI_RAW))


def test_visual_features_enter_through_vac():
    features = np.array([[0.0], [0.0], [1.0], [1.0], [1.0]])
    s = frameskip.score_trajectory(ACTIONS, visual_features=features, config="avi+vac")
    np.testing.assert_allclose(s.vac, [0, 0, 1, 0, 0])
    np.testing.assert_allclose(s.combined, 0.6 * minmax(AVI_RAW) + 0.2 * s.vac)


def test_sampled_visual_features_with_explicit_frames():
    actions = np.cumsum(np.ones((40, 2)), axis=0)
    frames = np.array([0, 10, 20, 39])
    feats = np.array([[0.0], [0.0], [5.0], [5.0]])
    s = frameskip.score_trajectory(actions, visual_features=feats, visual_frames=frames)
    # dv = [0, 5, 0] over da = [10, 10, 19] * sqrt(2); frame 0 takes frame 10's value.
    at_samples = [0.0, 0.0, 5 / (10 * math.sqrt(2) + 1e-6), 0.0]
    raw = np.interp(np.arange(40), frames, at_samples)
    raw = np.minimum(raw, np.percentile(raw, 95))
    np.testing.assert_allclose(s.vac, minmax(raw), rtol=1e-6)
    assert s.vac.argmax() == 20


def test_gripper_factor_known_answer():
    actions = np.array([[0, 0], [1, 0], [3, 1], [3, 1], [5, 0]], dtype=float)
    s = frameskip.score_trajectory(actions, gripper_dims=[1])
    base = 0.6 * s.avi + 0.2 * s.vac + 0.2 * s.tpi
    g = np.array([0, 0, 1, 0, 1])
    np.testing.assert_allclose(s.combined, (base + 0.05) * (1 + 1.0 * g))
    assert s.transitions.tolist() == [False, False, True, False, True]


def test_without_the_gripper_factor_combined_is_the_weighted_base():
    actions = np.array([[0, 0], [1, 0], [3, 1], [3, 1], [5, 0]], dtype=float)
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"gripper_factor": False}})
    s = frameskip.score_trajectory(actions, gripper_dims=[1], config=cfg)
    np.testing.assert_array_equal(s.combined, 0.6 * s.avi + 0.2 * s.vac + 0.2 * s.tpi)
    assert s.transitions.tolist() == [False, False, True, False, True]


def test_gripper_fallback_uses_normalised_action_change():
    s = frameskip.score_trajectory(ACTIONS)  # full preset, no declared gripper
    base = 0.6 * s.avi + 0.2 * s.vac + 0.2 * s.tpi
    change = np.array([1, 1, 2, 0, 2])
    np.testing.assert_allclose(s.combined, (base + 0.05) * (1 + change / 2))
    assert not s.transitions.any()


def test_transition_outranks_equal_base_even_at_zero():
    # Constant arm, one gripper flip at frame 3. With the only cue weighted 0 the base score
    # is 0 on every frame, so the ranking comes from the floor and the gripper factor alone.
    actions = np.zeros((6, 2))
    actions[3:, 1] = 1.0
    zero_base = FrameSkipConfig(
        importance=ImportanceConfig(use_vac=False, use_tpi=False, alpha=0.0, gripper_floor=0.05)
    )
    s = frameskip.score_trajectory(actions, gripper_dims=[1], config=zero_base)
    np.testing.assert_allclose(s.combined, [0.05, 0.05, 0.05, 0.1, 0.05, 0.05])
    assert int(np.argmax(s.combined)) == 3
    # Without the floor a zero base stays zero: the factor has nothing to multiply.
    no_floor = FrameSkipConfig(
        importance=ImportanceConfig(use_vac=False, use_tpi=False, alpha=0.0, gripper_floor=0.0)
    )
    flat = frameskip.score_trajectory(actions, gripper_dims=[1], config=no_floor)
    np.testing.assert_allclose(flat.combined, 0.0)
    # Equal non-zero base (TPI is symmetric: frames 2 and 3 of 6): the flip at 2 doubles.
    tpi_only = FrameSkipConfig(importance=ImportanceConfig(use_avi=False, use_vac=False))
    flip = np.zeros((6, 2))
    flip[2:, 1] = 1.0
    s = frameskip.score_trajectory(flip, gripper_dims=[1], config=tpi_only)
    base = 0.2 * s.tpi
    assert base[2] == pytest.approx(base[3]) and base[2] > 0
    assert s.combined[2] == pytest.approx(2 * s.combined[3])
    np.testing.assert_allclose(np.delete(s.combined, 2), np.delete(base, 2) + 0.05)


def test_action_scaling_changes_what_dominates():
    # Gripper flips (+-1) dwarf centimetre motions unless dimensions are scaled.
    rng = np.random.default_rng(0)
    actions = np.concatenate([rng.normal(0, 0.01, (50, 3)), np.zeros((50, 1))], axis=1)
    actions[25:, 3] = 1
    raw = frameskip.score_trajectory(actions, config="avi")
    assert raw.avi.argmax() in (24, 25)
    cfg = FrameSkipConfig.from_dict({"preset": "avi", "importance": {"action_scaling": "std"}})
    scaled = frameskip.score_trajectory(actions, config=cfg)
    assert scaled.avi[25] < raw.avi[25]


def test_one_and_two_frame_and_constant_trajectories_are_valid():
    one = frameskip.score_trajectory(np.array([[1.0, 2.0]]))
    assert one.combined.shape == (1,) and np.isfinite(one.combined).all()
    np.testing.assert_allclose([one.avi, one.tpi], UNIFORM)
    two = frameskip.score_trajectory(np.array([[0.0], [1.0]]))
    np.testing.assert_allclose(two.avi, UNIFORM)
    const = frameskip.score_trajectory(np.ones((10, 3)))
    np.testing.assert_allclose(const.avi, UNIFORM)
    assert np.isfinite(const.combined).all()


def test_gmm_tpi_needs_a_prior_and_uses_it():
    cfg = FrameSkipConfig.from_dict({"importance": {"tpi_prior": "gmm"}})
    with pytest.raises(ValueError, match="no fitted prior"):
        frameskip.score_trajectory(ACTIONS, config=cfg)
    prior = frameskip.GMMPrior(weights=(1.0,), means=(0.9,), variances=(0.01,))
    s = frameskip.score_trajectory(np.zeros((11, 2)), tpi_prior=prior, config=cfg)
    assert s.tpi.argmax() == 9


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_name_trajectory_and_frame(bad):
    actions = np.zeros((6, 2))
    actions[4, 1] = bad
    with pytest.raises(ValueError, match="trajectory 17: non-finite action at frame 4"):
        frameskip.score_trajectory(actions, episode_index=17)


def test_non_finite_features_name_the_frame():
    feats = np.zeros((5, 3))
    feats[2, 0] = np.nan
    with pytest.raises(ValueError, match="trajectory 0: non-finite visual feature at frame 2"):
        frameskip.score_trajectory(ACTIONS, visual_features=feats)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"T = 0"):
        frameskip.score_trajectory(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="visual feature rows"):
        frameskip.score_trajectory(ACTIONS, visual_features=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="strictly increasing"):
        frameskip.score_trajectory(
            ACTIONS, visual_features=np.zeros((2, 2)), visual_frames=np.array([3, 1])
        )
    with pytest.raises(ValueError, match=r"shape \(T, D\)"):
        frameskip.score_trajectory(np.zeros((2, 2, 2)))


def test_robust_preset_discounts_an_out_and_back_jitter_but_keeps_the_grasp():
    """A smooth reach with two 6-frame jitters and a grasp: ``full`` spends retained frames
    on the jitters (their out-and-back command reads as action change), ``robust`` (median
    filtered action change) keeps fewer of them, and both keep the gripper transition."""
    t_len = 120
    a = np.zeros((t_len, 4))
    a[:, 0] = np.linspace(0.6, 0.2, t_len)  # a slowing approach
    a[:, 2] = 0.1 * np.sin(np.linspace(0, 3, t_len))
    jitters = []
    for start in (20, 70):
        a[start : start + 3, 1] += 0.4
        a[start + 3 : start + 6, 1] -= 0.4
        jitters += range(start, start + 6)
    a[:, 3] = np.where(np.arange(t_len) >= 90, 1.0, -1.0)  # the grasp at 90
    kept = {}
    for name in ("full", "robust"):
        scores = frameskip.score_trajectory(a, gripper_dims=[-1], config=name)
        kept[name] = set(frameskip.prune(scores, a, 0.2, gripper_dims=[-1], config=name).tolist())
    in_jitter = {name: len(k & set(jitters)) for name, k in kept.items()}
    assert in_jitter["robust"] < in_jitter["full"]
    assert {89, 90} & kept["robust"] and {89, 90} & kept["full"]
