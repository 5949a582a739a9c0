import numpy as np
import pytest

from frameskip.report.compare import compare_caches, jaccard, per_episode_overlap
from frameskip.scoring import FrameScores
from frameskip.segments import Segments


def test_jaccard_on_sets():
    assert jaccard([1, 2, 3], [3, 2, 1]) == 1.0
    assert jaccard([0, 1, 2], [3, 4]) == 0.0
    assert jaccard([0, 1, 2], [2, 3]) == 0.25
    assert jaccard([], [4]) == 0.0
    assert jaccard([], []) == 1.0  # two empty selections agree completely (documented)
    assert jaccard(np.array([5, 5, 6]), [5]) == 0.5  # sets: duplicates count once


def test_per_episode_overlap_is_vectorised_and_exact():
    # three episodes: identical, disjoint, half overlapping; plus one where both are empty
    a_idx = np.array([0, 4, 9, 0, 1, 2, 0, 1])
    a_off = np.array([0, 3, 6, 8, 8])
    b_idx = np.array([0, 4, 9, 5, 6, 7, 1, 2])
    b_off = np.array([0, 3, 6, 8, 8])
    inter, union, values = per_episode_overlap(a_idx, a_off, b_idx, b_off)
    np.testing.assert_array_equal(inter, [3, 0, 1, 0])
    np.testing.assert_array_equal(union, [3, 6, 3, 0])
    np.testing.assert_allclose(values, [1.0, 0.0, 1 / 3, 1.0])
    # the same episode ids in other episodes never match: (episode, t) is the key
    _, _, values = per_episode_overlap([3], [0, 1, 1], [3], [0, 0, 1])
    np.testing.assert_array_equal(values, [0.0, 0.0])
    with pytest.raises(ValueError, match="episodes"):
        per_episode_overlap([1], [0, 1], [1], [0, 1, 1])


def test_identical_caches_agree_completely(real_full):
    from frameskip import Cache

    result = compare_caches(real_full, Cache.load(real_full.path))
    assert result.ratios == [0.1, 0.2, 0.5]
    for r in result.ratios:
        a = result.agreements[r]
        assert a.overall == 1.0 and a.mean == 1.0 and a.min == 1.0
        assert a.identical == real_full.episodes.size
        assert a.kept_a == a.kept_b == a.intersection == a.union
    assert result.notes == []
    rows = result.table()
    assert [row[4] for row in rows] == ["1.000"] * 3
    assert "1.000" in result.to_text()


def test_full_and_avi_partly_agree_and_the_numbers_match_per_episode_sets(real_full, real_avi):
    result = compare_caches(real_full, real_avi)
    for r in result.ratios:
        agreement = result.agreements[r]
        inter = union = 0
        for i, episode in enumerate(real_full.episodes.tolist()):
            a, b = real_full.retained(episode, r), real_avi.retained(episode, r)
            assert agreement.per_episode[i] == pytest.approx(jaccard(a, b))
            inter += np.intersect1d(a, b).size
            union += np.union1d(a, b).size
        assert agreement.overall == pytest.approx(inter / union)
        assert 0.0 < agreement.overall < 1.0
    columns, rows = result.episode_table()
    assert columns == ["episode", "frames", "J @ 0.1", "J @ 0.2", "J @ 0.5"]
    assert len(rows) == real_full.episodes.size


def _cache_with_importance(source, out, key):
    """A cache of ``source`` whose importance is ``key(T)`` per episode (preset avi: no forced
    keeps), so the selection is exactly the top frames of that ranking."""
    from frameskip.cache.build import BuildRequest, ScoringInputs, write_from_scores
    from frameskip.cache.store import BuildTimings
    from frameskip.fileio import locked
    from frameskip.sources import open_source

    source = open_source(source)
    table = source.read_actions()
    segments = Segments.from_lengths(table.lengths, table.episode_indices)
    combined = np.concatenate([key(int(t)) for t in table.lengths]).astype(np.float64)
    zeros = np.zeros(segments.n_frames)
    scores = FrameScores(
        segments=segments,
        avi=zeros,
        vac=zeros + 1,
        tpi=zeros,
        combined=combined,
        action_change=zeros,
        gripper=zeros,
        transitions=np.zeros(segments.n_frames, dtype=bool),
    )
    req = BuildRequest.resolve(source, config="avi", ratios=[0.2, 0.4], out=out)
    inputs = ScoringInputs.prepare(req.source, req.config, req.table)
    with locked(req.path):  # the build's own write path, with these scores
        return write_from_scores(req, inputs, scores, None, BuildTimings())


def test_caches_with_disjoint_selections_agree_zero(lerobot_v30, tmp_path):
    early = _cache_with_importance(lerobot_v30, tmp_path / "early", lambda t: -np.arange(t))
    late = _cache_with_importance(lerobot_v30, tmp_path / "late", lambda t: np.arange(t))
    np.testing.assert_array_equal(early.retained(0, 0.2), np.arange(early.retained(0, 0.2).size))
    result = compare_caches(early, late)
    assert result.ratios == [0.2, 0.4]
    for r in result.ratios:
        assert result.agreements[r].overall == 0.0
        assert result.agreements[r].intersection == 0
        np.testing.assert_array_equal(result.agreements[r].per_episode, 0.0)
    assert compare_caches(early, early).agreements[0.4].overall == 1.0


def test_random_preset_agrees_less_than_avi(real_full, real_avi, real_random):
    avi = compare_caches(real_full, real_avi).agreements[0.2].overall
    rand = compare_caches(real_full, real_random).agreements[0.2].overall
    assert rand < avi


def test_common_episodes_missing_ratios_and_mismatches(lerobot_v30, pick_place, tmp_path):
    from frameskip import Cache

    full = Cache.build(lerobot_v30, ratios=[0.2], out=tmp_path / "full")
    subset = Cache.build(
        [ep["actions"] for ep in pick_place[:5]], ratios=[0.2, 0.3], out=tmp_path / "subset"
    )
    result = compare_caches(full, subset, ratios=[0.2, 0.3])  # 0.3 pruned from full's scores
    assert result.episodes.tolist() == [0, 1, 2, 3, 4]
    assert any("5 common episodes" in note for note in result.notes)
    assert result.agreements[0.3].per_episode.size == 5
    assert 0.3 not in Cache.load(full.path).ratios

    only_full = Cache.build(lerobot_v30, ratios=[1.0], out=tmp_path / "one")
    with pytest.raises(ValueError, match="share no ratio"):
        compare_caches(only_full, only_full)

    from frameskip.testing import make_pick_place_trajectories

    other = Cache.build(
        [ep["actions"] for ep in make_pick_place_trajectories(8, seed=7)],
        ratios=[0.2],
        out=tmp_path / "other",
    )
    with pytest.raises(ValueError, match="different data"):
        compare_caches(full, other)
