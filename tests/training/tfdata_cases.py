"""The tf.data integration end to end on RLDS datasets written by TFDS's own builder.

Run by ``test_tfdata.py`` in a fresh interpreter (``pytest tests/training/tfdata_cases.py``
runs them directly): TensorFlow and a Mesa EGL context cannot live in one process (either
order segfaults), and other test modules render MuJoCo through EGL.

The main dataset has 40 episodes in 2 shards of 20 records: more than the 16 records per
file that TFDS interleaves in a block, so the order ``as_dataset`` yields differs from the
record order. Its trajectories are also read the way dlimp's ``DLataset.from_rlds`` reads
them (reproduced from dlimp's documented layout: dlimp is not on PyPI) and transformed the
way Octo's loader does (observation windows, action chunks) before FrameSkip.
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
    EpisodeIdentity,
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
WINDOW = 2
SIZE = 8
EPISODES = 40


def level(e: int, t: int) -> int:
    return (5 + 37 * e + 3 * t) % 250


def file_path(e: int) -> str:
    return f"/data/raw/run_{e:03d}/out.npy"


def make_trajectories(n: int, seed: int, lengths):
    from frameskip.testing import make_pick_place_trajectories

    out = []
    for e, traj in enumerate(make_pick_place_trajectories(n, seed, lengths=lengths)):
        steps = len(traj["actions"])
        levels = np.array([level(e, t) for t in range(steps)], dtype=np.uint8)
        image = np.broadcast_to(levels[:, None, None, None], (steps, SIZE, SIZE, 3)).copy()
        out.append({**traj, "images": {"image": image}})
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """(source, trajectories): 40 episodes (several of equal length) in 2 shards of 20, a
    4-episode val split, 8x8 PNG frames whose grey level encodes (episode, step)."""
    from frameskip.testing.rlds import write_rlds_dataset

    rng = np.random.default_rng(5)
    lengths = [int(x) for x in rng.integers(24, 34, EPISODES)]
    lengths[7] = lengths[21] = lengths[33] = 30  # equal lengths across the shards
    trajs = make_trajectories(EPISODES, 2, lengths)
    val = make_trajectories(4, 3, [25, 26, 27, 28])
    root = write_rlds_dataset(
        tmp_path_factory.mktemp("rlds"),
        trajs,
        num_shards=2,
        file_paths=[file_path(e) for e in range(EPISODES)],
        other_splits={"val": val},
    )
    return open_source(root), trajs


@pytest.fixture(scope="module")
def rlds(data, tmp_path_factory):
    """(source, cache): the default identity (TFDS ids)."""
    source, _ = data
    cache = Cache.build(source, ratios=(0.2, 0.5), out=tmp_path_factory.mktemp("cache") / "c")
    return source, cache


@pytest.fixture(scope="module")
def keyed(data, tmp_path_factory):
    """(source, cache) identified by episode_metadata/file_path (what dlimp keeps)."""
    source = open_source(data[0].root, episode_key="episode_metadata/file_path")
    cache = Cache.build(source, ratios=(0.2,), out=tmp_path_factory.mktemp("cache") / "k")
    return source, cache


def input_index(source) -> dict[int, int]:
    """Source episode id -> the writer's input index (from the file path)."""
    out = {}
    for traj in load_trajectories(source).as_numpy_iterator():
        path = traj["episode_metadata"]["file_path"].decode()
        out[int(traj["frameskip_episode"])] = int(path.split("_")[1].split("/")[0])
    return out


def chunk_actions(traj):
    """Octo-style trajectory chunking: each step holds its next CHUNK actions (padded)."""
    actions = traj["action"]
    n = tf.shape(actions)[0]
    index = tf.minimum(tf.range(n)[:, None] + tf.range(CHUNK)[None, :], n - 1)
    return {**traj, "action_chunk": tf.gather(actions, index)}


def per_step(traj):
    """Drop the episode-level entries before flattening into frames."""
    drop = ("episode_metadata", "frameskip_episode", "tfds_id")
    return {k: v for k, v in traj.items() if k not in drop}


def pipeline(source, remap, batch=16, shuffle=None, **read):
    ds = load_trajectories(source, **read).map(chunk_actions).map(remap).map(per_step)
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


# ---------------------------------------------------------------- the remap rule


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
    counts: dict = {}
    for (ep, _, r, _), *_ in served:
        counts[(int(ep), int(r))] = counts.get((int(ep), int(r)), 0) + 1
    ep = int(cache.episodes[0])
    ret = cache.retained(ep, 0.2)
    gaps = np.diff(np.concatenate([[-1], ret]))
    gaps[-1] += int(cache.lengths[0]) - 1 - int(ret[-1])
    assert [counts[(ep, int(k))] for k in ret] == gaps.tolist()


def test_images_follow_the_remapped_step(rlds):
    source, cache = rlds
    inputs = input_index(source)
    for (ep, _, r, _), _, _, image in frames_served(pipeline(source, TrajectoryRemap(cache, 0.5))):
        assert np.all(image == level(inputs[int(ep)], int(r)))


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


# ---------------------------------------------------------------- episode identity


def test_default_ids_are_tfds_records_not_the_reading_order(rlds):
    """With more than 16 records per shard TFDS interleaves the files, so the order
    ``as_dataset(shuffle_files=False)`` yields is not the record order; the ids name the
    records (tfds_id) and the cache says so."""
    import tensorflow_datasets as tfds

    source, cache = rlds
    assert source.shard_lengths == (20, 20)
    builder = tfds.builder_from_directory(str(source.root))
    ds = builder.as_dataset(
        split="train", shuffle_files=False, read_config=tfds.ReadConfig(add_tfds_id=True)
    )
    ids = source.tfds_ids()
    actions = source.read_actions().split()
    order = []
    for ep in tfds.as_numpy(ds):
        position = ids[ep["tfds_id"].decode()]
        order.append(position)
        theirs = np.stack([step["action"] for step in ep["steps"]])
        np.testing.assert_array_equal(actions[position], theirs)
    assert sorted(order) == list(range(EPISODES))
    assert sum(p != k for k, p in enumerate(order)) > 10  # reading order != record order
    identity = EpisodeIdentity.of(cache)
    assert identity.kind == "tfds_id" and identity.split == "train"
    assert identity.values[3] == f"{source.shards[0].name}__3".encode()
    assert cache.manifest["dataset"]["split"] == "train"
    assert cache.manifest["dataset"]["root"] == str(source.root.resolve())


def test_episode_ids_survive_shuffled_files(rlds):
    source, cache = rlds
    actions = {t.info.episode_index: t.actions for t in source.iter_trajectories()}
    seen = []
    remap = TrajectoryRemap(cache, 1.0)
    for traj in load_trajectories(source, shuffle_files=True).map(remap).as_numpy_iterator():
        ep = int(traj[FRAMESKIP_KEY]["episode"][0])
        assert ep == int(traj["frameskip_episode"])
        np.testing.assert_array_equal(traj["action"], actions[ep].astype(np.float32))
        seen.append(ep)
    assert sorted(seen) == sorted(actions)


def dlimp_from_rlds(root, split="train", seed=0):
    """dlimp's ``DLataset.from_rlds`` layout, reproduced: files shuffled, the steps not
    decoded (``SkipDecoding``: images stay encoded), no ``tfds_id``; per trajectory the
    steps at the top level, every other episode field repeated per step under
    ``traj_metadata``, plus ``_len``, ``_traj_index`` (the reading position) and
    ``_frame_index``."""
    import tensorflow_datasets as tfds

    builder = tfds.builder_from_directory(str(root))
    ds = builder.as_dataset(
        split=split,
        shuffle_files=True,
        decoders={"steps": tfds.decode.SkipDecoding()},
        read_config=tfds.ReadConfig(shuffle_seed=seed),
    )

    def broadcast(i, episode):
        steps = dict(episode["steps"])
        n = tf.shape(tf.nest.flatten(steps)[0])[0]
        meta = {k: v for k, v in episode.items() if k != "steps"}
        meta = tf.nest.map_structure(lambda x: tf.repeat(x[None], n, axis=0), meta)
        return {
            **steps,
            "traj_metadata": meta,
            "_len": tf.fill([n], n),
            "_traj_index": tf.fill([n], i),
            "_frame_index": tf.range(n),
        }

    return ds.enumerate().map(broadcast)


def octo_transforms(traj):
    """Octo-style restructuring (the key kept through it), observation windows of WINDOW
    steps (the first ones padded by repeating step 0, with a pad mask) and action chunks of
    CHUNK steps (the last action repeated)."""
    n = tf.shape(traj["action"])[0]
    steps = tf.range(n)[:, None]
    history = steps + tf.range(-WINDOW + 1, 1)[None, :]
    future = tf.minimum(steps + tf.range(CHUNK)[None, :], n - 1)
    observation = {"image_primary": traj["observation"]["image"]}
    return {
        "observation": {
            **{k: tf.gather(v, tf.maximum(history, 0)) for k, v in observation.items()},
            "pad_mask": history >= 0,
        },
        "action": tf.gather(traj["action"], future),
        "task": {"language_instruction": traj["language_instruction"]},
        "traj_metadata": traj["traj_metadata"],
        "_frame_index": traj["_frame_index"],
    }


def dlimp_octo_frames(root, remap, split="train", seed=0):
    ds = dlimp_from_rlds(root, split, seed).map(octo_transforms).map(remap)
    return ds.flat_map(tf.data.Dataset.from_tensor_slices).shuffle(256, seed=seed).batch(32)


def misaligned(batch, trajs, actions_of_input, ratio, cache):
    """Frames of a batch whose images, window padding or action chunk are not those of
    their remapped step, or whose step is not the cache's rule."""
    bad = 0
    fs = batch[FRAMESKIP_KEY]
    paths = batch["traj_metadata"]["episode_metadata"]["file_path"]
    for k in range(len(paths)):
        e = int(paths[k].decode().split("_")[1].split("/")[0])
        ep, t, r = (int(fs[name][k]) for name in ("episode", "timestep", "remapped_timestep"))
        n = len(trajs[e]["actions"])
        retained = cache.retained(ep, ratio) if ratio != 1.0 else np.arange(n)
        later = retained[retained >= t]
        want_r = int(later[0] if later.size else retained[-1])
        window = [max(r - WINDOW + 1 + j, 0) for j in range(WINDOW)]
        images = batch["observation"]["image_primary"][k]
        chunk = actions_of_input[e][np.minimum(np.arange(r, r + CHUNK), n - 1)]
        ok = (
            r == want_r
            and int(batch["_frame_index"][k]) == r
            and images.shape == (WINDOW, SIZE, SIZE, 3)
            and all(np.all(images[j] == level(e, s)) for j, s in enumerate(window))
            and list(batch["observation"]["pad_mask"][k])
            == [r - WINDOW + 1 + j >= 0 for j in range(WINDOW)]
            and np.array_equal(batch["action"][k], chunk)
        )
        bad += not ok
    return bad, len(paths)


def test_dlimp_octo_pipeline_keyed_by_file_path_serves_no_misaligned_frame(keyed, data):
    source, cache = keyed
    _, trajs = data
    assert EpisodeIdentity.of(cache).kind == "string"
    actions = [np.asarray(t["actions"], np.float32) for t in trajs]
    for ratio in (0.2, 1.0):
        remap = TrajectoryRemap(cache, ratio, decode=["observation/image_primary"])
        bad = total = 0
        for batch in dlimp_octo_frames(source.root, remap, seed=4).as_numpy_iterator():
            b, n = misaligned(batch, trajs, actions, ratio, cache)
            bad, total = bad + b, total + n
        assert total == cache.num_frames and bad == 0


def test_composite_and_per_step_keys(data, tmp_path):
    """file_path + episode_id (a key of two fields, as in bridge) found per step in dlimp's
    layout; the served frames stay aligned."""
    root, trajs = data[0].root, data[1]
    source = open_source(root, episode_key="episode_metadata/file_path,episode_metadata/episode_id")
    cache = Cache.build(source, ratios=(0.2,), out=tmp_path / "c")
    identity = EpisodeIdentity.of(cache)
    assert identity.fields == ("episode_metadata/file_path", "episode_metadata/episode_id")
    assert identity.values[0] == f"{file_path(0)}|0".encode()
    actions = [np.asarray(t["actions"], np.float32) for t in trajs]
    remap = TrajectoryRemap(cache, 0.2, decode={"observation/image_primary": None})
    bad = total = 0
    for batch in dlimp_octo_frames(root, remap, seed=1).as_numpy_iterator():
        b, n = misaligned(batch, trajs, actions, 0.2, cache)
        bad, total = bad + b, total + n
    assert total == cache.num_frames and bad == 0


def test_keying_by_reading_position_is_refused(rlds, keyed, tmp_path):
    """dlimp's ``_traj_index`` is the reading position: it is refused as the key of any
    cache (another field), as an integer for a key of TFDS ids or text; a trajectory
    without the key says how to get it."""
    source, cache = rlds
    traj = next(iter(dlimp_from_rlds(source.root)))
    by_id = open_source(source.root, episode_key="episode_metadata/episode_id")
    id_cache = Cache.build(by_id, ratios=(0.2,), out=tmp_path / "ids")
    for c, key in (
        (cache, "tfds_id"),
        (keyed[1], "episode_metadata/file_path"),
        (id_cache, "episode_metadata/episode_id"),
    ):
        with pytest.raises(ValueError, match=rf"'_traj_index' is not the field .*\({key} \(split"):
            TrajectoryRemap(c, 0.2, episode_key="_traj_index")
    with pytest.raises(TypeError, match=r"is int64; the cache identifies episodes by tfds_id"):
        TrajectoryRemap(cache, 0.2, episode_key=lambda t: t["_traj_index"])(traj)
    with pytest.raises(KeyError, match=r"holds no 'tfds_id'.*add_tfds_id=True.*file_path"):
        TrajectoryRemap(cache, 0.2)(traj)
    renamed = TrajectoryRemap(
        id_cache, 0.2, episode_key="traj_metadata/episode_metadata/episode_id"
    )
    assert int(renamed(traj)[FRAMESKIP_KEY]["episode"][0]) == int(
        traj["traj_metadata"]["episode_metadata"]["episode_id"][0]
    )


def test_a_key_outside_the_cache_names_the_key_and_split(keyed):
    source, cache = keyed
    remap = TrajectoryRemap(cache, 0.2, decode=["observation/image_primary"])
    val = dlimp_octo_frames(source.root, remap, split="val")
    with pytest.raises(
        tf.errors.InvalidArgumentError,
        match=r"FrameSkip: no episode of the cache .* has episode_metadata/file_path \(split "
        r"train\) =\] \[val_0",
    ):
        list(val.take(1))


def test_a_per_step_key_must_be_constant(keyed):
    _, cache = keyed
    remap = TrajectoryRemap(cache, 0.2, episode_key="meta/file_path")
    paths = tf.constant([file_path(0), file_path(0), file_path(1)])
    with pytest.raises(
        tf.errors.InvalidArgumentError,
        match="^FrameSkip: episode key 'meta/file_path' is a per-step vector",
    ):
        remap({"meta": {"file_path": paths}, "action": tf.zeros([3, 7])})
    with pytest.raises(tf.errors.InvalidArgumentError, match=r"^FrameSkip: .* \(or empty\)"):
        remap({"meta": {"file_path": paths[:0]}, "action": tf.zeros([0, 7])})
    with pytest.raises(ValueError, match="episode key 'meta/file_path' has shape"):
        remap({"meta": {"file_path": tf.reshape(paths, [3, 1])}, "action": tf.zeros([3, 7])})


def test_decode_after_the_gather_decodes_each_distinct_step_once(rlds):
    source, cache = rlds
    count = tf.Variable(0, dtype=tf.int64)

    def counting(encoded):
        count.assign_add(1)
        return tf.io.decode_png(encoded, channels=3)

    inputs = input_index(source)
    for ratio in (0.2, 1.0):
        count.assign(0)
        remap = TrajectoryRemap(cache, ratio, decode={"observation/image": counting})
        frames = list(frames_served(pipeline(source, remap, decode_images=False)))
        for (ep, _, r, _), _, _, image in frames:
            assert np.all(image == level(inputs[int(ep)], int(r)))
        distinct = sum(len(set(x.tolist())) for x in remapped_timesteps(cache, ratio))
        assert int(count.numpy()) == distinct and len(frames) == cache.num_frames
    assert distinct == cache.num_frames  # r = 1.0 decodes every step


# ---------------------------------------------------------------- the batch schedule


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


@pytest.mark.parametrize("one_reader", [True, False])
def test_scheduled_batches_follow_the_schedule_end_to_end(rlds, one_reader):
    source, cache = rlds
    schedule = RatioSchedule(warmup_steps=4, pruned_ratio=0.2)
    inputs = input_index(source)

    def build(remap):
        read = load_trajectories(source, decode_images=False).repeat()
        ds = read.map(chunk_actions).map(remap).map(per_step)
        ds = ds.flat_map(tf.data.Dataset.from_tensor_slices).shuffle(256, seed=0)
        return ds.batch(8)

    stream = frameskip_batches(
        build, cache, schedule, one_reader=one_reader, decode=["observation/image"]
    )
    ratios = []
    for batch in stream.take(22).as_numpy_iterator():
        fs = batch[FRAMESKIP_KEY]
        batch_ratios = set(fs["ratio"].tolist())
        assert len(batch_ratios) == 1  # one ratio per batch
        ratios.append(batch_ratios.pop())
        for ep, r, image in zip(
            fs["episode"], fs["remapped_timestep"], batch["observation"]["image"], strict=True
        ):
            assert np.all(image == level(inputs[int(ep)], int(r)))  # decoded, aligned
            if ratios[-1] != 1.0:
                assert r in cache.retained(int(ep), 0.2)
    want = [schedule.ratio(n) for n in range(22)]
    assert ratios == pytest.approx(want)
    assert ratios[:4] == [1.0] * 4 and ratios[4:10] == pytest.approx([0.2] * 5 + [1.0])


@pytest.mark.parametrize("one_reader", [True, False])
def test_two_hosts_agree_on_every_batchs_ratio(rlds, one_reader):
    source, cache = rlds
    schedule = RatioSchedule(warmup_steps=2, pruned_ratio=0.5)

    def host(seed, start_step):
        def build(remap):
            return pipeline(source, remap, batch=4, shuffle=seed).repeat()

        stream = frameskip_batches(
            build, cache, schedule, start_step=start_step, one_reader=one_reader
        )
        return [float(b[FRAMESKIP_KEY]["ratio"][0]) for b in stream.take(12).as_numpy_iterator()]

    assert host(1, 5) == host(2, 5) == [schedule.ratio(n) for n in range(5, 17)]
    assert host(1, 1) == [schedule.ratio(n) for n in range(1, 13)]  # resumed in the warmup


def test_errors_name_what_is_wrong(rlds, tmp_path):
    from frameskip.testing import make_pick_place_trajectories

    source, cache = rlds
    with pytest.raises(KeyError, match=r"ratio 0.3 is not in the cache .*cached ratios"):
        TrajectoryRemap(cache, 0.3)
    short = [np.asarray(t["actions"])[:-3] for t in make_pick_place_trajectories(6, 0)]
    other = Cache.build(open_source(short), ratios=(0.2,), out=tmp_path / "other")
    with pytest.raises(ValueError, match="not an RLDS cache: pass episode_key="):
        TrajectoryRemap(other, 0.2)
    with pytest.raises(tf.errors.InvalidArgumentError, match="FrameSkip: action has a different"):
        list(pipeline(source, TrajectoryRemap(other, 0.2, episode_key="frameskip_episode")).take(1))
    from frameskip import CacheMismatchError

    with pytest.raises(CacheMismatchError):
        TrajectoryRemap(other, 0.2, episode_key="frameskip_episode", source=source)
    remap = TrajectoryRemap(cache, 0.2)
    with pytest.raises(tf.errors.InvalidArgumentError) as refused:  # eager: ours comes first
        remap({"action": tf.zeros([5, 7]), "tfds_id": tf.constant("elsewhere__3")})
    assert refused.value.message.startswith("FrameSkip: no episode of the cache "), refused.value
    assert "= elsewhere__3 (a trajectory of another split" in refused.value.message
    with pytest.raises(KeyError, match="decode= names 'observation/depth'"):
        TrajectoryRemap(cache, 0.2, decode=["observation/depth"])(
            {"action": tf.zeros([5, 7]), "tfds_id": tf.constant("x__0"), "observation": {}}
        )


def test_episode_ids_from_metadata_key(rlds):
    source, cache = rlds
    keyed = open_source(source.root, episode_key="episode_metadata/episode_id")
    keyed_cache = Cache.build(keyed, ratios=(0.2,), out=cache.path.parent / "keyed")
    assert EpisodeIdentity.of(keyed_cache).kind == "integer"
    remap = TrajectoryRemap(keyed_cache, 0.2)
    for traj in load_trajectories(keyed).map(remap).as_numpy_iterator():
        ep = int(traj["frameskip_episode"])
        assert (
            ep == int(traj["episode_metadata"]["episode_id"]) == traj[FRAMESKIP_KEY]["episode"][0]
        )
        assert len(traj["action"]) == int(keyed_cache.lengths[keyed_cache.position(ep)])


def test_top_level_episode_fields_of_an_rlds_base_layout_are_kept(tmp_path):
    """``rlds_base`` keeps each entry of ``episode_metadata_info`` as an episode field of
    its own (beside ``steps``); a cache keyed by one serves FrameSkip's own loader."""
    from frameskip.testing.rlds import write_rlds_base_dataset

    rng = np.random.default_rng(3)
    trajs = [
        {
            "actions": rng.normal(size=(n, 4)),
            "front": rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8),
            "wrist": rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8),
        }
        for n in (12, 15, 11, 14)
    ]
    root = write_rlds_base_dataset(tmp_path / "base", trajs, top_level_metadata=True)
    source = open_source(root, episode_key="episode_id")
    cache = Cache.build(source, ratios=(0.2,), out=tmp_path / "cache")
    remap = TrajectoryRemap(cache, 0.2)
    remapped = dict(zip(cache.episodes.tolist(), remapped_timesteps(cache, 0.2), strict=True))
    seen = []
    for traj in load_trajectories(source).map(remap).as_numpy_iterator():
        episode = int(traj["episode_id"])
        assert traj["file_path"].decode() == f"/data/raw/run_{episode:03d}.npy"
        assert (traj[FRAMESKIP_KEY]["episode"] == episode).all()
        steps = remapped[episode]
        np.testing.assert_array_equal(traj[FRAMESKIP_KEY]["remapped_timestep"], steps)
        want = trajs[episode]["actions"][steps]  # the loader's float32 of the stored float64
        np.testing.assert_allclose(traj["action"], want, rtol=1e-6, atol=1e-7)
        seen.append(episode)
    assert sorted(seen) == [0, 1, 2, 3]


def test_import_frameskip_pulls_in_no_tensorflow():
    code = (
        "import sys, frameskip, frameskip.sources, frameskip.cli, frameskip.training.tfdata;"
        "print(sorted(m for m in ('tensorflow', 'tensorflow_datasets', 'torch') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
