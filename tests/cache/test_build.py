import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import frameskip
from frameskip.annotations import make_annotations
from frameskip.cache import Cache, CacheError, CacheMismatchError, default_cache_path
from frameskip.sources import MemorySource, open_source

RATIOS = (0.1, 0.2, 0.5)


def cross_check(cache: Cache, source, ratios, config=None):
    """The cache must hold exactly what the core API computes on the same arrays."""
    for traj in source.iter_trajectories():
        ep = traj.info.episode_index
        s = frameskip.score_trajectory(
            traj.actions, gripper_dims=source.gripper_dims, config=config, episode_index=ep
        )
        np.testing.assert_allclose(cache.scores(ep).combined, s.combined, rtol=0, atol=1e-12)
        for r in ratios:
            expect = frameskip.prune(
                s,
                traj.actions,
                r,
                gripper_dims=source.gripper_dims,
                config=config,
                episode_index=ep,
            )
            assert cache.retained(ep, r).tolist() == expect.tolist(), (ep, r)


@pytest.mark.parametrize(
    "fixture", ["lerobot_v30_real", "lerobot_v30", "lerobot_v21", "robomimic_hdf5"]
)
def test_build_on_real_layouts_matches_core_api(fixture, request, tmp_path):
    root = request.getfixturevalue(fixture)
    source = open_source(root)
    assert source.gripper_dims is not None
    cache = Cache.build(source, ratios=RATIOS, out=tmp_path / "c")
    assert cache.ratios == [0.1, 0.2, 0.5, 1.0]
    assert cache.episodes.tolist() == source.episode_ids().tolist()
    cross_check(cache, source, RATIOS)
    again = Cache.load(tmp_path / "c", source=open_source(root), config="full", ratios=[0.2])
    assert again.fingerprint == cache.fingerprint


def test_manifest_contents(memory_source, tmp_path):
    cache = Cache.build(memory_source, ratios=RATIOS, out=tmp_path / "c")
    m = json.loads((cache.generation_path / "manifest.json").read_text())
    assert m == cache.manifest
    assert m["format"] == "frameskip-cache/2" and m["complete"]
    assert m["config_hash"] == frameskip.FrameSkipConfig().hash()
    assert m["library_version"] == frameskip.__version__
    assert m["ratios"] == [0.1, 0.2, 0.5, 1.0]
    assert (
        m["dataset"]["episodes"] == 12
        and m["dataset"]["fingerprint"] == memory_source.fingerprint()
    )
    assert m["achieved"]["r0.2"]["kept_frames"] == int(cache.view(0.2).offsets[-1])
    assert m["failures"] == [] and m["tpi_prior"]["kind"] == "gaussian"
    assert not list((tmp_path / "c").rglob("*.pkl"))
    for npy in (tmp_path / "c").rglob("*.npy"):
        np.load(npy, allow_pickle=False)  # no object arrays anywhere


def assert_read_only(cache: Cache) -> None:
    files = sorted(p for p in cache.generation_path.rglob("*") if p.is_file())
    assert len(files) == len(cache.manifest["files"]) + 1  # the arrays and the manifest
    for file in files:
        assert file.stat().st_mode & 0o7777 == 0o444, file
        if os.geteuid() != 0:  # a superuser writes anyway
            with pytest.raises(PermissionError):
                open(file, "r+b")


@pytest.mark.parametrize("scaling", ["none", "std"])  # the streaming and whole-table builds
def test_the_files_of_a_generation_are_read_only(memory_source, tmp_path, scaling):
    from frameskip.config import ImportanceConfig

    config = frameskip.FrameSkipConfig(importance=ImportanceConfig(action_scaling=scaling))
    cache = Cache.build(memory_source, ratios=[0.2], out=tmp_path / "c", config=config)
    assert_read_only(cache)
    added = cache.with_ratios([0.3], persist=True)  # hard links plus new arrays
    assert_read_only(added)
    assert (tmp_path / "c" / "CURRENT").stat().st_mode & 0o200  # replaced by a rename
    assert Cache.load(tmp_path / "c", ratios=[0.3]).build_id == added.build_id


def test_load_is_memory_mapped(memory_source, tmp_path):
    Cache.build(memory_source, out=tmp_path / "c")
    cache = Cache.load(tmp_path / "c")
    assert isinstance(cache.all_scores()["combined"], np.memmap)
    assert isinstance(cache.retained_global(0.2)[0], np.memmap)


def test_remap_global_vectorised_and_scalar(memory_source, tmp_path):
    cache = Cache.build(memory_source, ratios=RATIOS, out=tmp_path / "c")
    g = np.arange(cache.num_frames)
    for r in (0.2, 1.0):
        mapped = cache.remap_global(g, r)
        for i, ep in enumerate(cache.episodes):
            lo = int(cache.global_from[i])
            t = np.arange(cache.lengths[i])
            expect = lo + frameskip.remap(cache.retained(int(ep), r), t)
            np.testing.assert_array_equal(mapped[lo : lo + len(t)], expect)
    mapped = cache.remap_global(g, 0.2)
    g3 = int(cache.global_from[3]) + 2
    assert cache.remap_global(g3, 0.2) == int(mapped[g3])
    assert isinstance(cache.remap_global(5, 0.2), int)
    with pytest.raises(IndexError, match="global index .* not in any episode"):
        cache.remap_global(cache.num_frames, 0.2)
    with pytest.raises(IndexError):
        cache.remap_global(-1, 0.2)


def test_missing_ratio_errors_and_can_be_pruned_from_stored_scores(
    memory_source, tmp_path, monkeypatch
):
    cache = Cache.build(memory_source, ratios=RATIOS, out=tmp_path / "c")
    with pytest.raises(
        KeyError, match=r"ratio 0.3 is not in the cache .* cached ratios: \[0.1, 0.2, 0.5, 1.0\]"
    ):
        cache.retained(100, 0.3)
    with pytest.raises(KeyError, match="ratio 0.3"):
        Cache.load(tmp_path / "c", ratios=[0.3])
    # Re-pruning must not recompute any cue.
    import frameskip.scoring as scoring

    def boom(*a, **k):
        raise AssertionError("cues were recomputed")

    monkeypatch.setattr(scoring, "score_batch", boom)
    monkeypatch.setattr("frameskip.api.score_batch", boom)
    extended = Cache.load(tmp_path / "c").with_ratios([0.3])
    persisted = Cache.load(tmp_path / "c").with_ratios([0.3, 0.4], persist=True)
    assert 0.3 in Cache.load(tmp_path / "c").ratios and persisted.ratios == [
        0.1,
        0.2,
        0.3,
        0.4,
        0.5,
        1.0,
    ]
    rebuilt = Cache.build(
        memory_source, ratios=[0.35], out=tmp_path / "c"
    )  # also from stored scores
    assert 0.35 in rebuilt.ratios
    monkeypatch.undo()
    cross_check(extended, memory_source, [0.3])
    cross_check(rebuilt, memory_source, [0.35, 0.4])


def test_changed_dataset_or_config_is_refused_with_what_differs(
    memory_source, tmp_path, pick_place
):
    Cache.build(memory_source, out=tmp_path / "c")
    arrays = [t.actions.copy() for t in memory_source.iter_trajectories()]
    arrays[2][5, 0] += 0.5
    changed = MemorySource(arrays, episode_indices=list(range(100, 112)), gripper_dims=[6])
    with pytest.raises(CacheMismatchError, match="action values differ"):
        Cache.build(changed, out=tmp_path / "c")
    with pytest.raises(CacheMismatchError, match="action values differ"):
        Cache.load(tmp_path / "c", source=changed)
    shorter = MemorySource(
        [a[:-1] for a in arrays], episode_indices=list(range(100, 112)), gripper_dims=[6]
    )
    with pytest.raises(CacheMismatchError, match="episode ids or lengths differ"):
        Cache.build(shorter, out=tmp_path / "c")
    cfg = frameskip.FrameSkipConfig.from_dict({"pruning": {"k_min": 3}})
    with pytest.raises(CacheMismatchError, match=r"pruning.k_min: cache has 5, asked 3"):
        Cache.build(memory_source, config=cfg, out=tmp_path / "c")
    with pytest.raises(CacheMismatchError, match="k_min"):
        Cache.load(tmp_path / "c", config=cfg)
    forced = Cache.build(changed, out=tmp_path / "c", force=True)
    assert forced.fingerprint == changed.fingerprint()


def test_schedule_settings_never_invalidate(memory_source, tmp_path):
    first = Cache.build(memory_source, ratios=[0.2], out=tmp_path / "c")
    # Another run asking for a subset of ratios / a differently named preset reuses the cache.
    second = Cache.build(
        memory_source,
        ratios=[0.2, 1.0],
        out=tmp_path / "c",
        config=frameskip.FrameSkipConfig(preset="x"),
    )
    assert second.manifest["build_id"] == first.manifest["build_id"]


def test_default_location_leaves_the_dataset_untouched(
    lerobot_v21, copy_dataset, tmp_path, monkeypatch
):
    # The default cache lives in the user cache dir, so a read-only dataset works unchanged.
    root = copy_dataset(lerobot_v21)
    before = sorted((p.relative_to(root), p.stat().st_mtime_ns) for p in root.rglob("*"))
    monkeypatch.setenv("FRAMESKIP_CACHE_DIR", str(tmp_path / "user-cache"))
    cache = Cache.build(root)
    assert Path(cache.path).is_relative_to(tmp_path / "user-cache")
    assert cache.path == default_cache_path(open_source(root), frameskip.FrameSkipConfig())
    assert sorted((p.relative_to(root), p.stat().st_mtime_ns) for p in root.rglob("*")) == before
    monkeypatch.delenv("FRAMESKIP_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert str(default_cache_path(open_source(root), frameskip.FrameSkipConfig())).startswith(
        str(tmp_path / "xdg" / "frameskip")
    )


def test_default_location_is_one_per_episode_selection_and_names_hub_snapshots(
    lerobot_v30, pick_place, tmp_path, monkeypatch
):
    from frameskip.testing import write_lerobot_v30_dataset

    monkeypatch.setenv("FRAMESKIP_CACHE_DIR", str(tmp_path / "user-cache"))
    cfg = frameskip.FrameSkipConfig()
    whole = default_cache_path(open_source(lerobot_v30), cfg)
    part = default_cache_path(open_source(lerobot_v30, episodes=[1, 3]), cfg)
    other = default_cache_path(open_source(lerobot_v30, episodes=[1, 4]), cfg)
    assert part.parent == whole.parent and part.name.startswith(whole.name + "-episodes-")
    assert len({whole, part, other}) == 3
    cache = Cache.build(open_source(lerobot_v30, episodes=[1, 3]), ratios=[0.2])
    assert cache.path == part and cache.episodes.tolist() == [1, 3]
    assert cache.manifest["dataset"]["subset"] is True
    snapshot = tmp_path / "hub" / "datasets--lerobot--pusht" / "snapshots" / ("ab12cd34" * 5)
    write_lerobot_v30_dataset(snapshot, pick_place[:2])
    label = default_cache_path(open_source(snapshot), cfg).parent.name
    assert label.startswith("lerobot--pusht@ab12cd34-")


def test_gmm_tpi_from_annotations_is_stored(memory_source, tmp_path):
    lengths = {e.episode_index: e.length for e in memory_source.episodes()}
    ann = make_annotations(
        [
            (ep, n, [(int(n * 0.3), "grasp"), (int(n * 0.7), "release"), (n - 1, "end")])
            for ep, n in list(lengths.items())[:4]
        ]
    )
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"tpi_prior": "gmm"}})
    with pytest.raises(ValueError, match="no stage annotations"):
        Cache.build(memory_source, config=cfg, out=tmp_path / "g")
    cache = Cache.build(memory_source, config=cfg, annotations=ann, out=tmp_path / "g")
    prior = cache.manifest["tpi_prior"]
    assert prior["kind"] == "gmm" and len(prior["means"]) == 3
    refit = ann.fit_prior(3, seed=0)
    np.testing.assert_allclose(prior["means"], refit.means)
    bad = make_annotations([(100, 5, [(1, None)])])
    with pytest.raises(ValueError, match="episode 100 has length 5"):
        Cache.build(memory_source, config=cfg, annotations=bad, out=tmp_path / "g2")


def test_nan_episode_is_named_and_nothing_is_written(tmp_path):
    arrays = [np.random.default_rng(i).normal(size=(30, 3)) for i in range(4)]
    arrays[2][7, 1] = np.nan
    src = MemorySource(arrays, episode_indices=[10, 11, 12, 13])
    with pytest.raises(ValueError, match="trajectory 12: non-finite action at frame 7"):
        Cache.build(src, out=tmp_path / "c")
    assert not (tmp_path / "c").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".c.tmp")]


def test_empty_dataset_and_corrupt_or_missing_cache(tmp_path, memory_source):
    with pytest.raises(CacheError, match="no cache at"):
        Cache.load(tmp_path / "nothing")
    (tmp_path / "half").mkdir()
    with pytest.raises(CacheError, match="not a complete FrameSkip cache: CURRENT is missing"):
        Cache.load(tmp_path / "half")
    cache = Cache.build(memory_source, out=tmp_path / "c")
    os.chmod(cache.generation_path / "scores" / "combined.npy", 0o644)  # written read-only
    (cache.generation_path / "scores" / "combined.npy").write_bytes(b"garbage")
    with pytest.raises(CacheError, match=r"corrupt: gen-\w+/scores/combined.npy has 7 bytes"):
        Cache.load(tmp_path / "c")
    rebuilt = Cache.build(memory_source, out=tmp_path / "c")  # an unreadable cache is rebuilt
    assert rebuilt.scores(100).combined.size == memory_source.episodes()[0].length


def test_two_concurrent_builds_produce_one_valid_cache(tmp_path, lerobot_v30):
    script = textwrap.dedent(
        f"""
        import sys
        from frameskip.cache import Cache
        c = Cache.build({str(lerobot_v30)!r}, out={str(tmp_path / "c")!r})
        print(c.manifest["build_id"])
        """
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    ids = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert ids[0] == ids[1]  # the second builder waited and loaded the first one's cache
    cross_check(Cache.load(tmp_path / "c"), open_source(lerobot_v30), [0.2])


def test_kill_during_build_leaves_nothing_loadable_and_next_run_completes(tmp_path, lerobot_v30):
    marker = tmp_path / "writing"
    script = textwrap.dedent(
        f"""
        import time, pathlib
        import frameskip.cache.build as build
        real_save = build.save_npy
        def slow_save(path, array):
            real_save(path, array)
            pathlib.Path({str(marker)!r}).touch()
            time.sleep(60)
        build.save_npy = slow_save
        build.build_cache({str(lerobot_v30)!r}, out={str(tmp_path / "c")!r})
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.time() + 60
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert marker.exists()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with pytest.raises(CacheError, match="not a complete FrameSkip cache: CURRENT is missing"):
        Cache.load(tmp_path / "c")
    debris = [p.name for p in (tmp_path / "c").iterdir()]
    assert len(debris) == 1 and debris[0].startswith(".gen-") and ".tmp-" in debris[0]
    cache = Cache.build(lerobot_v30, out=tmp_path / "c")
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["CURRENT", cache.generation]
    cross_check(cache, open_source(lerobot_v30), [0.2])


def test_a_cache_that_fails_verification_is_rebuilt_not_reused(memory_source, tmp_path):
    from frameskip.cache.format import read_pointer

    first = Cache.build(memory_source, ratios=RATIOS, out=tmp_path / "c")
    expect = first.retained(104, 0.2).tolist()
    file = tmp_path / "c" / read_pointer(tmp_path / "c") / "ratios" / "r0.2" / "frames.npy"
    frames = np.load(file)
    os.chmod(file, 0o644)  # written read-only
    np.save(file, np.roll(frames, 1))  # same size and dtype: only verification can tell
    again = Cache.build(memory_source, ratios=RATIOS, out=tmp_path / "c")
    assert again.build_id != first.build_id  # rebuilt, not reused
    assert again.retained(104, 0.2).tolist() == expect
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["CURRENT", again.generation]


def test_an_existing_folder_that_is_not_a_cache_is_refused(memory_source, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(CacheError, match="exists and is not a FrameSkip cache"):
        Cache.build(memory_source, out=tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"
