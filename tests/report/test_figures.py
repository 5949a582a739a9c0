import numpy as np
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import ConnectionPatch

from frameskip.report import figures
from frameskip.report.dataset import DatasetLink, open_dataset
from frameskip.visual.frames import FrameError

RATIOS = [0.1, 0.2, 0.5]


def axes_by_gid(fig: Figure) -> dict:
    return {ax.get_gid(): ax for ax in fig.axes if ax.get_gid()}


def collections(ax, prefix: str) -> dict:
    return {c.get_gid(): c for c in ax.collections if (c.get_gid() or "").startswith(prefix)}


def test_episode_figure_shows_cues_ratio_rows_forced_keeps_and_transitions(real_full):
    episode = 2
    view = figures.episode_view(real_full, episode, RATIOS)
    fig = figures.episode_figure(view)
    axes = axes_by_gid(fig)
    assert {"scores", "contact", "retained"} <= set(axes)

    lines = {line.get_gid(): line for line in axes["scores"].get_lines()}
    scores = real_full.scores(episode)
    for cue in ("avi", "vac", "tpi"):
        np.testing.assert_allclose(lines[f"cue-{cue}"].get_ydata(), getattr(scores, cue))
    combined = np.asarray(scores.combined)
    np.testing.assert_allclose(lines["cue-combined"].get_ydata(), combined / combined.max())
    labels = [t.get_text() for t in axes["scores"].get_legend().get_texts()]
    assert labels[:4] == ["AVI", "VAC (off: uniform)", "TPI", "combined (÷ max)"]
    assert {"kept", "forced keep", "gripper transition"} <= set(labels)

    rows = axes["retained"]
    kept, forced = collections(rows, "kept-"), collections(rows, "forced-")
    assert set(kept) == {f"kept-{r:g}" for r in RATIOS}
    forced_set = set(figures.forced_frames(real_full, scores).tolist())
    assert forced_set >= {0, len(scores) - 1}
    for r in RATIOS:
        xs_kept = kept[f"kept-{r:g}"].get_offsets()[:, 0]
        xs_forced = forced[f"forced-{r:g}"].get_offsets()[:, 0]
        # every retained frame is drawn once, forced keeps in their own collection
        both = np.sort(np.concatenate([xs_kept, xs_forced])).astype(np.int64)
        np.testing.assert_array_equal(both, real_full.retained(episode, r))
        assert set(xs_forced.astype(int).tolist()) <= forced_set
        assert not set(xs_kept.astype(int).tolist()) & forced_set
        assert kept[f"kept-{r:g}"].get_facecolor()[0].tolist() != (
            forced[f"forced-{r:g}"].get_facecolor()[0].tolist()
        )
    ticks = [t.get_text() for t in rows.get_yticklabels()]
    assert ticks[0].startswith("r=0.5") and ticks[-1].startswith("r=0.1")

    transitions = np.flatnonzero(scores.transitions)
    assert transitions.size == 2  # the scripted grasp and release
    for name in ("scores", "contact", "retained"):
        xs = sorted(
            line.get_xdata()[0] for line in axes[name].get_lines() if line.get_gid() == "transition"
        )
        np.testing.assert_array_equal(xs, transitions)
    assert f"Episode {episode}" in fig._suptitle.get_text()


def test_thumbnails_come_from_the_video_and_join_the_timeline(real_full, lerobot_v30_real):
    link = open_dataset(real_full, lerobot_v30_real)
    fig = figures.inspect_figure(real_full, 1, RATIOS, link=link, max_thumbnails=6)
    axes = axes_by_gid(fig)
    thumbs = {gid: ax for gid, ax in axes.items() if gid.startswith("thumbnail-")}
    kept = real_full.retained(1, 0.1)
    assert len(thumbs) == min(6, kept.size)
    shown = sorted(int(gid.split("-")[1]) for gid in thumbs)
    assert set(shown) <= set(kept.tolist())
    transitions = set(np.flatnonzero(real_full.scores(1).transitions).tolist())
    assert transitions <= set(shown)  # gripper transitions are shown first
    for ax in thumbs.values():
        (image,) = [a for a in ax.get_children() if isinstance(a, AxesImage)]
        data = np.asarray(image.get_array())
        assert data.shape == (64, 64, 3) and data.dtype == np.uint8 and data.std() > 0
    connectors = [a for a in fig.artists if isinstance(a, ConnectionPatch)]
    assert len(connectors) == len(thumbs)
    # the task and the gripper command come from the dataset
    assert "task: " in fig._suptitle.get_text()
    strip = axes["contact"]
    (strip_image,) = strip.get_images()
    command = link.gripper_command(1)
    expected = (command - command.min()) / (command.max() - command.min())
    np.testing.assert_allclose(strip_image.get_array()[0], expected)
    assert "command" in strip.get_ylabel()
    fig.savefig(link.root.parent / "thumbs.png", dpi=60)


def test_without_a_dataset_the_figure_says_why_there_are_no_thumbnails(memory_cache):
    fig = figures.inspect_figure(memory_cache, 0, link=None)
    axes = axes_by_gid(fig)
    assert not [g for g in axes if g.startswith("thumbnail-") and g != "thumbnail-note"]
    (text,) = axes["thumbnail-note"].texts
    assert "no dataset" in text.get_text()
    # no gripper dims declared: the contact strip shows g(t), no transition is drawn
    strip = axes["contact"]
    np.testing.assert_allclose(strip.get_images()[0].get_array()[0], memory_cache.scores(0).gripper)
    assert "change" in strip.get_ylabel()
    assert not [ln for ln in axes["scores"].get_lines() if ln.get_gid() == "transition"]


def test_a_dataset_without_camera_or_with_broken_frames_is_noted(
    lerobot_v30, real_full, lerobot_v30_real, tmp_path, monkeypatch
):
    from frameskip import Cache

    cache = Cache.build(lerobot_v30, ratios=RATIOS, out=tmp_path / "c")
    fig = figures.inspect_figure(cache, 0, link=DatasetLink(cache, lerobot_v30))
    note = axes_by_gid(fig)["thumbnail-note"].texts[0].get_text()
    assert "has no camera" in note

    link = DatasetLink(real_full, lerobot_v30_real)

    def broken(*args, **kwargs):
        raise FrameError(0, "file-000.mp4: cannot decode")

    monkeypatch.setattr(link, "frames", broken)
    fig = figures.inspect_figure(real_full, 0, link=link)
    note = axes_by_gid(fig)["thumbnail-note"].texts[0].get_text()
    assert "thumbnails unavailable" in note and "cannot decode" in note


def test_presets_without_forced_keeps_or_cues_are_labelled(real_avi, real_random):
    view = figures.episode_view(real_avi, 0, RATIOS)
    assert view.forced.size == 0
    fig = figures.episode_figure(view)
    rows = axes_by_gid(fig)["retained"]
    assert all(c.get_offsets().shape[0] == 0 for c in collections(rows, "forced-").values())
    labels = [t.get_text() for t in axes_by_gid(fig)["scores"].get_legend().get_texts()]
    assert "VAC (not in combined)" in labels and "TPI (not in combined)" in labels
    assert figures.episode_view(real_random, 0, RATIOS).forced.size == 0


def test_a_ratio_the_cache_lacks_is_pruned_from_its_scores(real_full, tmp_path):
    from frameskip import Cache

    cache = Cache.load(real_full.path)
    view = figures.episode_view(cache, 3, [0.3])
    assert list(view.retained) == [0.3]
    np.testing.assert_array_equal(view.retained[0.3], cache.with_ratios([0.3]).retained(3, 0.3))
    assert 0.3 not in cache.ratios  # the cache handed in is not changed
    assert 0.3 not in Cache.load(real_full.path).ratios  # nothing was written


def test_thumbnail_selection_keeps_transitions_and_spreads_the_rest():
    view = figures.EpisodeView(
        episode=0,
        length=100,
        scores=None,
        retained={0.5: np.arange(0, 100, 2)},
        forced=np.array([0, 98]),
        transitions=np.array([40, 62]),
    )
    ratio, frames = figures.thumbnail_frames(view, max_count=5)
    assert ratio == 0.5 and frames.size == 5
    assert {40, 62} <= set(frames.tolist()) and frames[0] == 0 and frames[-1] == 98
    assert figures.thumbnail_frames(view, max_count=0)[1].size == 0
    small = figures.EpisodeView(0, 10, None, {0.1: np.array([0, 9])}, np.array([]), np.array([]))
    np.testing.assert_array_equal(figures.thumbnail_frames(small)[1], [0, 9])


def test_summary_figures(real_full):
    from frameskip.report import stats

    achieved = {r: np.asarray(real_full.view(r).achieved) for r in RATIOS}
    fig = figures.achieved_figure(achieved)
    ax = fig.axes[0]
    assert ax.get_gid() == "achieved"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["r=0.1", "r=0.2", "r=0.5"]
    targets = sorted(line.get_xdata()[0] for line in ax.get_lines())
    assert targets == RATIOS
    heights = sum(p.get_path().vertices[:, 1].max() for p in ax.patches)
    assert heights > 0

    gaps = {
        r: stats.gap_lengths(real_full.view(r).indices, real_full.view(r).offsets) for r in RATIOS
    }
    ax = figures.gap_figure(gaps).axes[0]
    assert ax.get_gid() == "gaps" and len(ax.patches) == 3

    names, matrix, _ = stats.cue_correlation(real_full.all_scores())
    fig = figures.correlation_figure(names, matrix)
    ax = axes_by_gid(fig)["correlation"]
    texts = [t.get_text() for t in ax.texts]
    assert len(texts) == len(names) ** 2
    assert "n/a" in texts  # VAC is off: constant, no correlation
    assert "1.00" in texts  # the diagonal of a varying cue


def test_comparison_figure_marks_the_overall_overlap(real_full, real_avi):
    from frameskip.report.compare import compare_caches

    result = compare_caches(real_full, real_avi)
    ax = figures.comparison_figure(result).axes[0]
    (overall,) = [c for c in ax.collections if c.get_gid() == "overall"]
    np.testing.assert_allclose(
        overall.get_offsets()[:, 1], [result.agreements[r].overall for r in result.ratios]
    )
    assert isinstance(overall, PathCollection)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["r=0.1", "r=0.2", "r=0.5"]


def test_thumbnails_from_an_hdf5_image_array(pick_place, tmp_path):
    from frameskip import Cache
    from frameskip.testing import write_robomimic_hdf5

    path = write_robomimic_hdf5(tmp_path / "img.hdf5", pick_place, image_size=32)
    cache = Cache.build(path, ratios=RATIOS, out=tmp_path / "c")
    link = open_dataset(cache)  # the root recorded in the manifest
    assert link is not None and link.camera_keys
    fig = figures.inspect_figure(cache, 4, link=link, max_thumbnails=4)
    thumbs = [ax for ax in fig.axes if (ax.get_gid() or "").startswith("thumbnail-")]
    assert len(thumbs) == 4
    assert all(ax.get_images()[0].get_array().shape == (32, 32, 3) for ax in thumbs)
