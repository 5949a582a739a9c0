"""The tf.data integration end to end on a small RLDS dataset written by the TFDS writer.

Run by ``test_tfdata.py`` in a fresh interpreter (``pytest tests/training/tfdata_cases.py``
runs them directly): TensorFlow and a Mesa EGL context cannot live in one process (either
order segfaults), and other test modules render MuJoCo through EGL.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from frameskip import Cache
from frameskip.sources import open_source
from frameskip.training.schedule import RatioSchedule
from frameskip.training.tfdata import (
    FRAMESKIP_KEY,
    TrajectoryRemap,
    frameskip_batches,
    load_trajectories,
    remapped_timesteps,
    schedule_choices,
)

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("tensorflow") is None
    or importlib.util.find_spec("tensorflow_datasets") is None,
    reason="needs the 'rlds' extra",
)


class _LazyTensorFlow:
    """``tf.X`` imports TensorFlow on first use (collection's attribute probes do not)."""

    def __getattr__(self, name):
        if name.startswith("_") or name.startswith("pytest"):
            raise AttributeError(name)
        import tensorflow

        return getattr(tensorflow, name)


tf = _LazyTensorFlow()

CHUNK = 4
SIZE = 8


def level(e: int, t: int) -> int:
    return (5 + 37 * e + 3 * t) % 250


@pytest.fixture(scope="module")
def rlds(tmp_path_factory, pick_place):
    from frameskip.testing.rlds import write_rlds_dataset

    trajs = []
    for e, traj in enumerate(pick_place[:6]):
        n = len(traj["actions"])
        levels = np.array([level(e, t) for t in range(n)], dtype=np.uint8)
        image = np.broadcast_to(levels[:, None, None, None], (n, SIZE, SIZE, 3)).copy()
        trajs.append({**traj, "images": {"image": image}})
    root = write_rlds_dataset(tmp_path_factory.mktemp("rlds"), trajs, num_shards=2)
    source = open_source(root)
    cache = Cache.build(source, ratios=(0.2, 0.5), out=tmp_path_factory.mktemp("cache") / "c")
    return source, cache


def chunk_actions(traj):
    """Octo-style trajectory chunking: each step holds its next CHUNK actions (padded)."""
    actions = traj["action"]
    n = tf.shape(actions)[0]
    index = tf.minimum(tf.range(n)[:, None] + tf.range(CHUNK)[None, :], n - 1)
    return {**traj, "action_chunk": tf.gather(actions, index)}


def per_step(traj):
    """Drop the episode-level entries before flattening into frames."""
    return {k: v for k, v in traj.items() if k not in ("episode_metadata", "frameskip_episode")}


def pipeline(source, remap, batch=16, shuffle=None):
    ds = load_trajectories(source).map(chunk_actions).map(remap).map(per_step)
    ds = ds.flat_map(tf.data.Dataset.from_tensor_slices)
    if shuffle is not None:
        ds = ds.shuffle(512, seed=shuffle)
    return ds.batch(batch)


def frames_served(dataset):
    """Per served frame: ((episode, timestep, remapped timestep, ratio), action, chunk, image)."""
    for batch in dataset.as_numpy_iterator():
        fs = batch[FRAMESKIP_KEY]
        keys = zip(fs["episode"], fs["timestep"], fs["remapped_timestep"], fs["ratio"])
        data = (batch["action"], batch["action_chunk"], batch["observation"]["image"])
        yield from zip(keys, *data)


def test_pruned_frames_are_exactly_the_caches_retained_frames(rlds):
    source, cache = rlds
    actions = {t.info.episode_index: t.actions for t in source.iter_trajectories()}
    served = list(frames_served(pipeline(source, TrajectoryRemap(cache, 0.2), shuffle=3)))
    assert len(served) == cache.num_frames  # every step of every trajectory, once
    kept: dict[int, set] = {}
    for (ep, t, r, ratio), action, chunk, image in served:
        retained = cache.retained(int(ep), 0.2)
        later = retained[retained >= t]
        assert r == (later[0] if later.size else retained[-1])
        assert ratio == pytest.approx(0.2)
        want = actions[int(ep)]
        np.testing.assert_array_equal(action, want[r].astype(np.float32))
        end = np.minimum(np.arange(r, r + CHUNK), len(want) - 1)
        np.testing.assert_array_equal(chunk, want[end].astype(np.float32))  # its true chunk
        kept.setdefault(int(ep), set()).add(int(r))
        assert image.shape == (SIZE, SIZE, 3)
    for ep in cache.episodes.tolist():
        assert kept[ep] == set(cache.retained(ep, 0.2).tolist())
    # a retained frame is served as often as the gap before it
    counts = {}
    for (ep, _, r, _), *_ in served:
        counts[(int(ep), int(r))] = counts.get((int(ep), int(r)), 0) + 1
    ep = int(cache.episodes[0])
    ret = cache.retained(ep, 0.2)
    gaps = np.diff(np.concatenate([[-1], ret]))
    gaps[-1] += int(cache.lengths[0]) - 1 - int(ret[-1])
    assert [counts[(ep, int(k))] for k in ret] == gaps.tolist()


def test_images_follow_the_remapped_step(rlds):
    source, cache = rlds
    ids = RLDSIds(source)
    for (ep, _, r, _), _, _, image in frames_served(pipeline(source, TrajectoryRemap(cache, 0.5))):
        assert np.all(image == level(ids[int(ep)], int(r)))


class RLDSIds(dict):
    """Source episode id (storage position) -> the writer's input index."""

    def __init__(self, source):
        keyed = open_source(source.root, episode_key="episode_metadata/episode_id")
        for ep in keyed.episode_ids().tolist():
            shard, pos, _ = keyed.locate(ep)
            for mine in source.episode_ids().tolist():
                if source.locate(mine)[:2] == (shard, pos):
                    self[mine] = ep


def test_full_ratio_serves_every_frame_in_place(rlds):
    source, cache = rlds
    for (_, t, r, ratio), *_ in frames_served(pipeline(source, TrajectoryRemap(cache, 1.0))):
        assert t == r and ratio == 1.0


def test_remapped_timesteps_rule(rlds):
    _, cache = rlds
    for ep, remap in zip(cache.episodes.tolist(), remapped_timesteps(cache, 0.2), strict=True):
        retained = cache.retained(ep, 0.2)
        assert set(remap.tolist()) == set(retained.tolist())
        assert np.all(np.diff(remap) >= 0) and remap[-1] == retained[-1]
        assert np.all((remap >= np.arange(remap.size)) | (remap == retained[-1]))


@pytest.mark.parametrize(
    "schedule",
    [
        RatioSchedule(warmup_steps=3, pruned_ratio=0.2),
        RatioSchedule(warmup_steps=2, pruned_ratio=0.5, pruned_batches=3, full_batches=2),
        RatioSchedule(warmup_steps=1, pruned_ratio=0.2, accumulation_steps=2),
        RatioSchedule.full_frame(),
    ],
)
@pytest.mark.parametrize("start_step", [0, 7])
def test_schedule_choices_are_exact(schedule, start_step):
    got = list(schedule_choices(schedule, start_step=start_step).take(60).as_numpy_iterator())
    first = start_step * schedule.accumulation_steps
    want = [int(schedule.ratio_for_batch(n) != 1.0) for n in range(first, first + 60)]
    assert got == want


def test_scheduled_batches_follow_the_schedule_end_to_end(rlds):
    source, cache = rlds
    schedule = RatioSchedule(warmup_steps=4, pruned_ratio=0.2)

    def build(remap):
        return pipeline(source, remap, batch=8, shuffle=0).repeat()

    stream = frameskip_batches(build, cache, schedule)
    ratios = []
    for batch in stream.take(22).as_numpy_iterator():
        batch_ratios = set(batch[FRAMESKIP_KEY]["ratio"].tolist())
        assert len(batch_ratios) == 1  # one ratio per batch
        ratios.append(batch_ratios.pop())
        if ratios[-1] != 1.0:
            fs = batch[FRAMESKIP_KEY]
            for ep, r in zip(fs["episode"], fs["remapped_timestep"], strict=True):
                assert r in cache.retained(int(ep), 0.2)
    want = [schedule.ratio(n) for n in range(22)]
    assert ratios == pytest.approx(want)
    assert ratios[:4] == [1.0] * 4 and ratios[4:10] == pytest.approx([0.2] * 5 + [1.0])


def test_two_hosts_agree_on_every_batchs_ratio(rlds):
    source, cache = rlds
    schedule = RatioSchedule(warmup_steps=2, pruned_ratio=0.5)

    def host(seed):
        def build(remap):
            return pipeline(source, remap, batch=4, shuffle=seed).repeat()

        stream = frameskip_batches(build, cache, schedule, start_step=5)
        return [float(b[FRAMESKIP_KEY]["ratio"][0]) for b in stream.take(12).as_numpy_iterator()]

    assert host(1) == host(2) == [schedule.ratio(n) for n in range(5, 17)]


def test_errors_name_what_is_wrong(rlds, tmp_path, pick_place):
    source, cache = rlds
    with pytest.raises(KeyError, match=r"ratio 0.3 is not in the cache .*cached ratios"):
        TrajectoryRemap(cache, 0.3)
    other = Cache.build(
        open_source([np.asarray(t["actions"])[:-3] for t in pick_place[:6]]),
        ratios=(0.2,),
        out=tmp_path / "other",
    )
    with pytest.raises(tf.errors.InvalidArgumentError, match="FrameSkip: action has a different"):
        list(pipeline(source, TrajectoryRemap(other, 0.2)).take(1))
    from frameskip import CacheMismatchError

    with pytest.raises(CacheMismatchError):
        TrajectoryRemap(other, 0.2, source=source)
    remap = TrajectoryRemap(cache, 0.2)
    with pytest.raises(tf.errors.InvalidArgumentError, match="FrameSkip: episode not in"):
        remap({"action": tf.zeros([5, 7]), "frameskip_episode": tf.constant(99, tf.int64)})


def test_episode_ids_from_metadata_key(rlds):
    source, cache = rlds
    keyed = open_source(source.root, episode_key="episode_metadata/episode_id")
    keyed_cache = Cache.build(keyed, ratios=(0.2,), out=cache.path.parent / "keyed")
    for traj in load_trajectories(keyed).as_numpy_iterator():
        ep = int(traj["frameskip_episode"])
        assert ep == int(traj["episode_metadata"]["episode_id"])
        assert len(traj["action"]) == int(keyed_cache.lengths[keyed_cache.position(ep)])


def test_import_frameskip_pulls_in_no_tensorflow():
    code = (
        "import sys, frameskip, frameskip.sources, frameskip.cli, frameskip.training.tfdata;"
        "print(sorted(m for m in ('tensorflow', 'tensorflow_datasets', 'torch') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_position_ids_are_tfds_reading_order_and_tfds_id(rlds):
    """The source's default ids are TFDS's reading order, and tfds_id names them."""
    import tensorflow_datasets as tfds

    source, _ = rlds
    builder = tfds.builder_from_directory(str(source.root))
    ds = builder.as_dataset(
        split="train", shuffle_files=False, read_config=tfds.ReadConfig(add_tfds_id=True)
    )
    ids = source.tfds_ids()
    actions = source.read_actions().split()
    for position, ep in enumerate(tfds.as_numpy(ds)):
        assert ids[ep["tfds_id"].decode()] == position
        theirs = np.stack([step["action"] for step in ep["steps"]])
        np.testing.assert_array_equal(actions[position], theirs)


def test_episode_ids_survive_shuffled_files(rlds):
    source, _ = rlds
    actions = {t.info.episode_index: t.actions for t in source.iter_trajectories()}
    seen = []
    for traj in load_trajectories(source, shuffle_files=True).as_numpy_iterator():
        ep = int(traj["frameskip_episode"])
        np.testing.assert_array_equal(traj["action"], actions[ep].astype(np.float32))
        seen.append(ep)
    assert sorted(seen) == sorted(actions)
