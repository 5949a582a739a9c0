"""RLDS datasets written by the real TFDS writer: reading, identity, fingerprint, VAC frames
and bad input."""

from __future__ import annotations

import io
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from frameskip.sources import (
    DatasetNotFoundError,
    RLDSSource,
    SourceError,
    SourceKeyError,
    open_source,
)

tfds = pytest.importorskip("tensorflow_datasets")  # imports no TensorFlow

SIZE = 24


def wrist_level(episode: int, t: int) -> int:
    return (10 + 30 * episode + 2 * t) % 250


def trajectories(pick_place, n=None):
    from frameskip.testing import render_top_down

    out = []
    for e, traj in enumerate(pick_place[:n]):
        length = len(traj["actions"])
        levels = np.array([wrist_level(e, t) for t in range(length)], dtype=np.uint8)
        wrist = np.broadcast_to(levels[:, None, None, None], (length, SIZE, SIZE, 3)).copy()
        out.append(
            {
                "actions": traj["actions"],
                "state": traj["state"],
                "task": traj["task"],
                "images": {"image": render_top_down(traj, SIZE), "wrist_image": wrist},
            }
        )
    return out


def png(frame):
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return buf.getvalue()


def no_images(trajs):
    return [{k: v for k, v in t.items() if k != "images"} for t in trajs]


def variants(trajs):
    """Every dataset the tests read: name -> (trajectories, writer options)."""
    out = {"main": (trajs, {"num_shards": 3})}
    changed = [dict(t) for t in trajs]
    changed[3] = {**changed[3], "actions": np.array(changed[3]["actions"], copy=True)}
    changed[3]["actions"][10, 2] += 0.5
    out["changed"] = (changed, {})
    for encoding in ("zlib", "bytes"):
        out[encoding] = (no_images(trajs[:3]), {"num_shards": 1, "action_encoding": encoding})
    vac = []
    for k, traj in enumerate(trajs[:4]):
        frames = [png(f) for f in traj["images"]["wrist_image"]]
        if k == 2:
            frames[0] = b"not an image at all"
        vac.append({**traj, "images": {"wrist_image": frames}})
    out["vac"] = (vac, {"image_formats": {"wrist_image": "png"}})
    nan = no_images(trajs[:3])
    nan[1] = {**nan[1], "actions": np.array(nan[1]["actions"], copy=True)}
    nan[1]["actions"][17, 4] = np.nan
    out["nan"] = (nan, {"num_shards": 2})
    for flag, values in FLAG_CASES.items():
        bad = no_images(trajs[:2])
        bad[0] = {**bad[0], flag: values(len(bad[0]["actions"]))}
        out[f"flag-{flag}"] = (bad, {"num_shards": 1})
    open_end = no_images(trajs[:2])
    open_end[1] = {**open_end[1], "is_terminal": np.zeros(len(open_end[1]["actions"]), bool)}
    out["not-terminal"] = (open_end, {"num_shards": 1})
    return out


FLAG_CASES = {
    "is_first": lambda n: np.arange(n) == 3,
    "is_last": lambda n: (np.arange(n) == n - 1) | (np.arange(n) == 5),
    "is_terminal": lambda n: np.arange(n) == 2,
}


def levels(e: int, n: int, offset: int = 0) -> np.ndarray:
    """(n, SIZE, SIZE, 3) uint8 frames whose grey level encodes (episode, step)."""
    values = np.array([(offset + 40 * e + 3 * t) % 250 for t in range(n)], dtype=np.uint8)
    return np.broadcast_to(values[:, None, None, None], (n, SIZE, SIZE, 3)).copy()


def layouts(trajs):
    """The layouts of real datasets, written by TFDS's rlds_base machinery:
    name -> (writer, trajectories, options)."""
    rt1 = [{"actions": t["actions"], "task": t["task"]} for t in trajs[:4]]
    base = [
        {
            "actions": np.asarray(t["actions"], np.float64) * 1.001,
            "front": levels(e, len(t["actions"])),
            "wrist": levels(e, len(t["actions"]), 100),
        }
        for e, t in enumerate(trajs[:4])
    ]
    changing = [dict(t) for t in base[:2]]
    changing[1]["episode_index"] = (np.arange(len(changing[1]["actions"])) >= 9).astype(int)
    rng = np.random.default_rng(0)
    short = [{"actions": rng.normal(size=(n, 7)).astype(np.float32)} for n in (1, 2, 5, 1, 2, 7)]
    val = [{"actions": rng.normal(size=(n, 7)).astype(np.float32)} for n in (2, 1, 3)]
    dup = no_images(trajs[:3])
    return {
        "rt1": ("write_rt1_style_dataset", rt1, {}),
        "rlds-base": ("write_rlds_base_dataset", base, {}),
        "changing-key": ("write_rlds_base_dataset", changing, {"num_shards": 1}),
        "splits": (
            "write_rlds_dataset",
            short,
            {"num_shards": 2, "other_splits": {"val": val}, "name": "short_splits"},
        ),
        "dup-paths": (
            "write_rlds_dataset",
            dup,
            {"num_shards": 1, "file_paths": ["/raw/a.npy", "/raw/b.npy", "/raw/a.npy"]},
        ),
        "config": (
            "write_rlds_dataset",
            no_images(trajs[:2]),
            {"num_shards": 1, "config": "small"},
        ),
    }


WRITER = """
import pickle, sys
from frameskip.testing import rlds
jobs = pickle.load(open(sys.argv[1], "rb"))
for writer, root, trajs, options in jobs:
    print(getattr(rlds, writer)(root, trajs, **options))
"""


@pytest.fixture(scope="module")
def rlds_trajs(pick_place):
    return trajectories(pick_place)


@pytest.fixture(scope="module")
def written(tmp_path_factory, rlds_trajs):
    """Every variant written by the TFDS writer, in one child process: TensorFlow (which
    the writer needs and the reader does not) then never loads into the test process,
    where it would break MuJoCo's EGL rendering of other tests."""
    base = tmp_path_factory.mktemp("rlds")
    jobs, names = [], []
    for name, (trajs, options) in variants(rlds_trajs).items():
        names.append(name)
        options = {"image_formats": {"image": "jpeg", "wrist_image": "png"}, **options}
        jobs.append(("write_rlds_dataset", str(base / name), trajs, options))
    for name, (writer, trajs, options) in layouts(rlds_trajs).items():
        names.append(name)
        jobs.append((writer, str(base / name), trajs, options))
    (base / "jobs.pkl").write_bytes(pickle.dumps(jobs))
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    done = subprocess.run(
        [sys.executable, "-c", WRITER, str(base / "jobs.pkl")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    paths = [Path(line) for line in done.stdout.splitlines() if line.startswith(str(base))]
    return dict(zip(names, paths, strict=True))


@pytest.fixture(scope="module")
def rlds_dir(written):
    return written["main"]


@pytest.fixture(scope="module")
def source(rlds_dir):
    return open_source(rlds_dir)


def by_input(src):
    """Storage position -> index of the input trajectory (from the episode metadata)."""
    keyed = RLDSSource(src.root, episode_key="episode_metadata/episode_id")
    positions = src.episode_ids()
    return dict(zip(positions.tolist(), [keyed_id_of(keyed, src, p) for p in positions]))


def keyed_id_of(keyed, src, position):
    shard, pos, _ = src.locate(int(position))
    for ep in keyed.episode_ids():
        if keyed.locate(int(ep))[:2] == (shard, pos):
            return int(ep)
    raise AssertionError(position)


# ---------------------------------------------------------------- layout and reading


def test_the_writer_makes_a_real_tfds_builder_dir_with_several_shards(rlds_dir):
    names = sorted(p.name for p in rlds_dir.iterdir())
    assert "dataset_info.json" in names and "features.json" in names
    assert [n for n in names if ".tfrecord-" in n] == [
        f"frameskip_rlds-train.tfrecord-0000{i}-of-00003" for i in range(3)
    ]
    builder = tfds.builder_from_directory(str(rlds_dir))
    assert builder.info.splits["train"].num_examples == 8


def test_open_source_dispatches_and_reads_the_spec(source, rlds_dir):
    assert isinstance(source, RLDSSource)
    assert source.format == "rlds" and source.split == "train"
    assert source.action_key == "steps/action" and source.action_dim == 7
    assert source.gripper_dims == (6,)  # Open X-Embodiment: the last action dim
    assert set(source.camera_keys) == {"steps/observation/image", "steps/observation/wrist_image"}
    assert source.fps is None and len(source.shards) == 3


def test_actions_tasks_and_lengths_match_what_was_written(source, rlds_trajs):
    table = source.read_actions()
    mapping = by_input(source)
    assert table.num_episodes == len(rlds_trajs)
    np.testing.assert_array_equal(table.episode_indices, np.arange(len(rlds_trajs)))
    np.testing.assert_array_equal(table.global_from, np.cumsum([0, *table.lengths[:-1]]))
    for info, actions in zip(source.episodes(), table.split(), strict=True):
        want = rlds_trajs[mapping[info.episode_index]]
        np.testing.assert_array_equal(actions, np.asarray(want["actions"], np.float32))
        assert info.length == len(want["actions"]) and info.task == want["task"]
    assert table.actions.dtype == np.float64


def test_episode_identity_and_fingerprint_are_stable_across_opens(source, rlds_dir):
    again = open_source(rlds_dir)
    np.testing.assert_array_equal(again.episode_ids(), source.episode_ids())
    assert again.fingerprint() == source.fingerprint()
    details = source.fingerprint_details()
    assert details["format"] == "rlds" and details["action_key"] == "steps/action"
    assert details["episodes"] == 8 and details["frames"] == source.num_frames


def test_episode_key_gives_metadata_ids(source, rlds_trajs, rlds_dir):
    keyed = open_source(rlds_dir, episode_key="episode_metadata/episode_id")
    np.testing.assert_array_equal(keyed.episode_ids(), np.arange(8))
    for traj in keyed.iter_trajectories([2, 5]):
        want = rlds_trajs[traj.info.episode_index]["actions"]
        np.testing.assert_array_equal(traj.actions, np.asarray(want, np.float32))
    with pytest.raises(SourceError, match="must be a scalar integer or text field"):
        open_source(rlds_dir, episode_key="steps/reward")
    assert keyed.identity() == {
        "key": "episode_metadata/episode_id",
        "kind": "integer",
        "fields": ["episode_metadata/episode_id"],
    }
    assert keyed.fingerprint() != source.fingerprint()  # the key is part of it
    assert source.identity()["kind"] == "tfds_id"
    assert source.identity()["shards"] == [
        [p.name, n] for p, n in zip(source.shards, source.shard_lengths)
    ]


def test_fingerprint_sees_one_changed_action(written, source):
    other = open_source(written["changed"])
    a, b = source.fingerprint_details(), other.fingerprint_details()
    assert a["lengths_sha"] == b["lengths_sha"] and a["actions_sha"] != b["actions_sha"]


def test_source_contract(source):
    """What every TrajectorySource promises: sorted ids, both paths agree, selection."""
    ids = source.episode_ids()
    assert np.all(np.diff(ids) > 0)
    table = source.read_actions()
    trajs = list(source.iter_trajectories(state_keys=["steps/observation/state"]))
    assert [t.info.episode_index for t in trajs] == ids.tolist()
    for traj, actions in zip(trajs, table.split(), strict=True):
        np.testing.assert_array_equal(traj.actions, actions)
        assert traj.states["steps/observation/state"].shape == (len(traj), 7)
    sub = source.read_actions([5, 1, 5])
    np.testing.assert_array_equal(sub.episode_indices, [1, 5])
    np.testing.assert_array_equal(sub.actions, np.concatenate([table.split()[1], table.split()[5]]))
    np.testing.assert_array_equal(sub.global_from, table.global_from[[1, 5]])
    with pytest.raises(SourceKeyError, match="unknown episode"):
        source.read_actions([99])


def test_nested_and_concatenated_keys_and_gripper_override(rlds_dir, source):
    joined = open_source(rlds_dir, action_key="steps/action,steps/observation/state,steps/reward")
    assert joined.action_dim == 15 and joined.gripper_dims == (6,)  # steps/action's last dim
    other = open_source(rlds_dir, action_key="steps/observation/state,steps/reward")
    assert other.gripper_dims is None  # several keys, none a gripper or steps/action
    full = joined.read_actions()
    base = source.read_actions()
    np.testing.assert_array_equal(full.actions[:, :7], base.actions)
    assert np.all(full.actions[np.cumsum(base.lengths) - 1, 14] == 1.0)  # reward at the end
    assert open_source(rlds_dir, gripper_dims=[-1, 3]).gripper_dims == (3, 6)


@pytest.mark.parametrize("encoding", ["zlib", "bytes"])
def test_actions_stored_as_encoded_bytes(written, rlds_trajs, encoding):
    src = open_source(written[encoding], episode_key="episode_metadata/episode_id")
    for traj, want in zip(src.iter_trajectories(), rlds_trajs[:3], strict=True):
        np.testing.assert_array_equal(traj.actions, np.asarray(want["actions"], np.float32))


def test_split_selection(rlds_dir):
    with pytest.raises(SourceKeyError, match=r"no split 'val'; the dataset has train"):
        open_source(rlds_dir, split="val")


def test_each_split_has_its_own_default_cache(rlds_dir):
    import copy

    from frameskip.cache import default_cache_path
    from frameskip.config import resolve_config

    train = open_source(rlds_dir)
    other = copy.copy(train)
    other.split = "test"  # the path depends on the split name alone
    cfg = resolve_config("full")
    assert default_cache_path(train, cfg) != default_cache_path(other, cfg)
    # named by the dataset (not its version folder 1.0.0) and the split
    assert default_cache_path(train, cfg).parent.name.startswith("frameskip_rlds-train-")


# ---------------------------------------------------------------- VAC from RLDS images


def test_frames_decode_png_exactly_and_jpeg_closely(source, rlds_trajs):
    from frameskip.visual.frames import open_frames

    mapping = by_input(source)
    wrist = open_frames(source, "wrist_image")  # a short camera name is accepted
    assert wrist.camera == "steps/observation/wrist_image"
    front = open_frames(source, "steps/observation/image")
    for ep in (0, 4, 7):
        e = mapping[ep]
        frames = [0, 9, len(rlds_trajs[e]["actions"]) - 1]
        images = wrist.read(ep, frames)
        assert images.shape == (3, SIZE, SIZE, 3) and images.dtype == np.uint8
        assert np.all(images == np.array([wrist_level(e, t) for t in frames])[:, None, None, None])
        jpeg = front.read(ep, frames).astype(np.float64)
        want = rlds_trajs[e]["images"]["image"][frames].astype(np.float64)
        assert np.abs(jpeg - want).mean() < 12


def test_vac_through_the_cache_with_pixels_and_a_failure_record(tmp_path, written):
    from frameskip import Cache
    from frameskip.visual.pipeline import VACSettings

    root = written["vac"]
    src = open_source(root, episode_key="episode_metadata/episode_id")
    cache = Cache.build(src, vac=VACSettings(spec="pixels", decode_workers=2), out=tmp_path / "c")
    failures = cache.failures
    assert [f["episode"] for f in failures] == [2]
    assert failures[0]["camera"] == "steps/observation/wrist_image"
    assert "step 0" in failures[0]["reason"] and "cannot decode" in failures[0]["reason"]
    assert cache.manifest["vac"]["encoder"] == "pixels"
    assert cache.manifest["dataset"]["format"] == "rlds"
    with pytest.raises(ValueError, match="episode 2: frames could not be read"):
        Cache.build(
            src, vac=VACSettings(spec="pixels", strict=True), out=tmp_path / "c2", force=True
        )


def test_cli_score_an_rlds_dataset(rlds_dir, tmp_path):
    from click.testing import CliRunner

    from frameskip.cli import main

    out = tmp_path / "cache"
    args = ["score", str(rlds_dir), "--out", str(out), "--ratios", "0.2,0.5"]
    result = CliRunner().invoke(main, [*args, "--vac", "pixels", "--vac-camera", "wrist_image"])
    assert result.exit_code == 0, result.output
    assert "8 episodes" in result.output and "failures: 0" in result.output
    from frameskip import Cache

    cache = Cache.load(out)
    assert cache.manifest["dataset"]["format"] == "rlds" and cache.ratios == [0.2, 0.5, 1.0]
    keyed = CliRunner().invoke(
        main,
        [
            "score",
            str(rlds_dir),
            "--out",
            str(tmp_path / "k"),
            "--episode-key",
            "episode_metadata/episode_id",
            "--gripper-dims",
            "-1",
        ],
    )
    assert keyed.exit_code == 0, keyed.output
    missing = CliRunner().invoke(main, ["score", str(rlds_dir), "--action-key", "steps/act"])
    assert missing.exit_code != 0 and "'steps/act' is not in features.json" in missing.output
    assert "steps/action" in missing.output


def test_cli_rlds_options_refuse_other_formats(tmp_path, pick_place):
    from click.testing import CliRunner

    from frameskip.cli import main
    from frameskip.testing import write_robomimic_hdf5

    path = write_robomimic_hdf5(tmp_path / "d.hdf5", pick_place[:2])
    result = CliRunner().invoke(main, ["score", str(path), "--split", "train"])
    assert result.exit_code != 0 and "--split applies to RLDS datasets only" in result.output


# ---------------------------------------------------------------- bad input


def test_missing_key_names_the_key_and_the_available_ones(rlds_dir):
    with pytest.raises(SourceKeyError) as err:
        open_source(rlds_dir, action_key="steps/observation/joints")
    text = str(err.value)
    assert "'steps/observation/joints' is not in features.json" in text
    for key in ("steps/action", "steps/observation/state", "episode_metadata/episode_id"):
        assert key in text
    with pytest.raises(SourceKeyError, match="state key 'steps/qpos'"):
        open_source(rlds_dir, state_keys=["steps/qpos"])
    with pytest.raises(SourceError, match="is a Image"):
        open_source(rlds_dir, action_key="steps/observation/image")
    with pytest.raises(SourceError, match="not a per-step key"):
        open_source(rlds_dir, action_key="episode_metadata/episode_id")


def test_corrupt_shard_names_the_file(rlds_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(rlds_dir, bad)
    shard = bad / "frameskip_rlds-train.tfrecord-00001-of-00003"
    data = bytearray(shard.read_bytes())
    middle = len(data) // 2  # every bit flipped, so the bytes change whatever they held
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    shard.write_bytes(bytes(data))
    src = open_source(bad)  # metadata alone is fine
    with pytest.raises(SourceError, match=rf"cannot read RLDS shard {shard}"):
        src.read_actions()


def test_truncated_and_missing_shards_name_the_file(rlds_dir, tmp_path):
    cut = tmp_path / "cut"
    shutil.copytree(rlds_dir, cut)
    shard = cut / "frameskip_rlds-train.tfrecord-00002-of-00003"
    shard.write_bytes(shard.read_bytes()[:-100])
    with pytest.raises(SourceError, match=rf"RLDS shard {shard}"):
        open_source(cut).read_actions()
    shard.unlink()
    with pytest.raises(DatasetNotFoundError, match="shard frameskip_rlds-train.tfrecord-00002"):
        open_source(cut)


def test_nan_action_names_the_episode_and_step(written):
    src = open_source(written["nan"], episode_key="episode_metadata/episode_id")
    with pytest.raises(
        SourceError,
        match=r"episode 1 \(frameskip_rlds-train\.tfrecord-0000\d-of-00002, record \d\): "
        "non-finite action at step 17",
    ):
        src.read_actions()


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        ("is_first", "is_first is not set on step 0"),
        ("is_last", "is_last is set on step 5"),
        ("is_terminal", "is_terminal is set on step 2 before"),
    ],
)
def test_step_flags_are_checked(written, flag, message):
    src = open_source(written[f"flag-{flag}"], episode_key="episode_metadata/episode_id")
    with pytest.raises(SourceError, match=rf"episode 0 \(.*\): {message}"):
        src.read_actions()


def test_truncated_episode_is_not_terminal(written):
    src = open_source(written["not-terminal"], episode_key="episode_metadata/episode_id")
    assert src.is_terminal(0) and not src.is_terminal(1)


def test_the_reader_loads_no_tensorflow(rlds_dir):
    code = (
        "import sys; from frameskip.sources import open_source;"
        f"open_source({str(rlds_dir)!r}).read_actions();"
        "print('tensorflow' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_builder_dirs_are_found_below_a_data_dir(tmp_path, rlds_dir, written):
    """A TFDS data_dir holding one builder, its name folder and a <name>/<config>/<version>
    layout all open the builder directory; several builders are listed; URLs are refused."""
    for path in (rlds_dir.parent.parent, rlds_dir.parent):
        assert open_source(path).root == rlds_dir
    config = written["config"]
    assert config.parts[-3:] == ("frameskip_rlds", "small", "1.0.0")
    assert open_source(config.parent.parent.parent).root == config
    both = tmp_path / "data_dir"
    both.mkdir()
    for name in ("main", "vac"):
        shutil.copytree(written[name].parent, both / name / "frameskip_rlds")
    with pytest.raises(SourceError, match=r"holds 2 RLDS builder directories \(main/"):
        open_source(both)
    mixed = tmp_path / "mixed"  # <name>/<version> beside <name>/<config>/<version>
    shutil.copytree(written["main"].parent, mixed / "frameskip_rlds")
    shutil.copytree(config.parent.parent, mixed / "other_rlds")
    with pytest.raises(
        SourceError,
        match=r"holds 2 RLDS builder directories \(frameskip_rlds/1.0.0, "
        r"other_rlds/small/1.0.0\); pass one of them",
    ):
        open_source(mixed)
    assert open_source(mixed / "other_rlds" / "small" / "1.0.0").root.parts[-2] == "small"
    with pytest.raises(SourceError, match=r"^gs://bucket/bridge/0.1.0: gs:// paths are not read"):
        open_source("gs://bucket/bridge/0.1.0")


# ---------------------------------------------------------------- episode keys


def test_a_text_key_gives_ids_by_rank_and_stores_the_keys(rlds_dir, source):
    from frameskip.sources.rlds import decode_keys

    keyed = open_source(rlds_dir, episode_key="episode_metadata/file_path")
    keys = keyed.episode_keys()
    assert keys.tolist() == sorted(f"episode_{i}".encode() for i in range(8))
    np.testing.assert_array_equal(keyed.episode_ids(), np.arange(8))
    identity = keyed.identity()
    assert identity["kind"] == "string" and identity["fields"] == ["episode_metadata/file_path"]
    digest = keyed.fingerprint_details()["episode_keys_sha"]
    assert decode_keys(identity["values_zlib"], 8, digest, "here") == keys.tolist()
    with pytest.raises(ValueError, match="do not match the fingerprint"):
        decode_keys(identity["values_zlib"], 8, "0" * 40, "here")
    mapping = by_input(source)
    for info, traj in zip(keyed.episodes(), keyed.iter_trajectories(), strict=True):
        e = int(keys[info.episode_index].decode().split("_")[1])  # episode_<input index>
        shard, pos, _ = keyed.locate(info.episode_index)
        mine = [p for p in source.episode_ids() if source.locate(int(p))[:2] == (shard, pos)]
        assert mapping[int(mine[0])] == e
        np.testing.assert_array_equal(traj.actions, source.read_actions(mine).actions)


def test_a_key_naming_two_episodes_is_refused(written):
    root = written["dup-paths"]
    with pytest.raises(
        SourceError,
        match=r"episode key 'episode_metadata/file_path' is not unique in split 'train': "
        r"'/raw/a.npy' names 2 episodes \(frameskip_rlds-train.tfrecord-00000-of-00001 record "
        r"\d and frameskip_rlds-train.tfrecord-00000-of-00001 record \d\).*--episode-key "
        r"episode_metadata/file_path,episode_metadata/episode_id",
    ):
        open_source(root, episode_key="episode_metadata/file_path").read_actions()
    both = open_source(root, episode_key="episode_metadata/file_path,episode_metadata/episode_id")
    assert both.episode_keys().tolist() == [b"/raw/a.npy|0", b"/raw/a.npy|2", b"/raw/b.npy|1"]


def test_a_per_step_key_must_be_constant_over_the_episode(written):
    keyed = open_source(written["rlds-base"], episode_key="steps/episode_index")
    np.testing.assert_array_equal(keyed.episode_ids(), np.arange(4))
    assert keyed.identity()["kind"] == "integer"
    with pytest.raises(
        SourceError,
        match=r"episode key 'steps/episode_index' changes within the episode \(step 0 has "
        r".*0.*, step 9 .*1.*\); a per-step episode key must be constant",
    ):
        open_source(written["changing-key"], episode_key="steps/episode_index").read_actions()
    with pytest.raises(SourceKeyError, match="episode key 'episode_metadata/missing' is not in"):
        open_source(written["rlds-base"], episode_key="episode_metadata/missing")
    for empty in (",", " , ,"):
        with pytest.raises(ValueError, match=f"episode key {empty!r} names no field; expected"):
            open_source(written["rlds-base"], episode_key=empty)


# ---------------------------------------------------------------- other layouts


def test_rt1_style_dict_actions(written, rlds_trajs):
    root = written["rt1"]
    with pytest.raises(SourceKeyError) as err:
        open_source(root)
    text = str(err.value)
    assert (
        "action key 'steps/action' is a dict of 4 fields (steps/action/gripper_closedness_action "
        "float32 (1,), steps/action/rotation_delta float32 (3,)" in text
    )
    assert "steps/action/terminate_episode int32 (3,)" in text
    assert (
        "e.g. --action-key steps/action/world_vector,steps/action/rotation_delta,"
        "steps/action/gripper_closedness_action" in text
    )
    keys = (
        "steps/action/world_vector,steps/action/rotation_delta,"
        "steps/action/gripper_closedness_action"
    )
    src = open_source(root, action_key=keys + ",steps/action/terminate_episode")
    assert src.action_dim == 10 and src.gripper_dims == (6,)  # named, not the one-hot's last
    assert src.action_names[6] == "action/gripper_closedness_action"
    plain = open_source(root, action_key=keys)
    tasks = sorted(e.task for e in plain.episodes())
    assert tasks == sorted(t["task"] for t in rlds_trajs[:4])  # natural_language_instruction
    table = plain.read_actions()
    got = sorted(a.astype(np.float32).tobytes() for a in table.split())
    want = sorted(np.asarray(t["actions"], np.float32).tobytes() for t in rlds_trajs[:4])
    assert got == want  # every action of every episode, in the keys' order
    nameless = open_source(root, action_key="steps/action/world_vector,steps/action/rotation_delta")
    assert nameless.gripper_dims is None  # several keys, none a gripper: no guess
    assert open_source(root, action_key=keys, gripper_dims=()).gripper_dims is None


def test_rlds_base_float64_actions_and_png_and_jpeg_cameras(written, rlds_trajs):
    from frameskip.visual.frames import open_frames

    src = open_source(written["rlds-base"], episode_key="episode_metadata/episode_id")
    assert set(src.camera_keys) == {"steps/observation/front", "steps/observation/wrist"}
    for traj in src.iter_trajectories():
        e = traj.info.episode_index
        want = np.asarray(rlds_trajs[e]["actions"], np.float64) * 1.001
        # TFDS stores a float64 Tensor in a tf.train.Example float_list (float32): what is
        # read is exactly what is stored, as TFDS's own parser returns it
        np.testing.assert_array_equal(traj.actions, want.astype(np.float32).astype(np.float64))
    front, wrist = open_frames(src, "front"), open_frames(src, "wrist")
    for e in range(4):
        steps = [0, 5, len(rlds_trajs[e]["actions"]) - 1]
        want = levels(e, len(rlds_trajs[e]["actions"]))[steps]
        np.testing.assert_array_equal(front.read(e, steps), want)  # PNG: exact
        jpeg = wrist.read(e, steps).astype(float)
        assert np.abs(jpeg - levels(e, len(rlds_trajs[e]["actions"]), 100)[steps]).max() <= 3


def test_splits_with_one_and_two_step_episodes(written):
    train = open_source(written["splits"])
    val = open_source(written["splits"], split="val")
    assert sorted(e.length for e in train.episodes()) == [1, 1, 2, 2, 5, 7]
    assert sorted(e.length for e in val.episodes()) == [1, 2, 3]
    assert train.fingerprint() != val.fingerprint()
    assert val.identity_details()["split"] == "val"


# ---------------------------------------------------------------- the commands


def test_cli_episode_key_gripper_summary_and_reuse(rlds_dir, tmp_path):
    from click.testing import CliRunner

    from frameskip import Cache
    from frameskip.cli import main

    out = tmp_path / "keyed"
    args = ["score", str(rlds_dir), "--out", str(out), "--ratios", "0.2"]
    first = CliRunner().invoke(main, [*args, "--episode-key", "episode_metadata/file_path"])
    assert first.exit_code == 0, first.output
    assert "gripper dims: 6 (action[6])" in first.output
    assert "split train  episodes identified by episode_metadata/file_path" in first.output
    assert "reused" not in first.output
    cache = Cache.load(out)
    recorded = cache.manifest["dataset"]
    assert recorded["split"] == "train" and recorded["root"] == str(rlds_dir.resolve())
    assert recorded["episode_key"]["kind"] == "string"
    again = CliRunner().invoke(main, [*args, "--episode-key", "episode_metadata/file_path"])
    assert again.exit_code == 0 and "the cache was reused; its build read" in again.output
    other_key = CliRunner().invoke(main, args)  # TFDS ids: another identity, refused
    assert other_key.exit_code != 0
    assert "episode keys differ: 'episode_metadata/file_path' != 'tfds_id'" in other_key.output
    other_key = CliRunner().invoke(main, [*args, "--force"])
    assert other_key.exit_code == 0 and "reused" not in other_key.output
    assert "episodes identified by tfds_id" in other_key.output
    none = CliRunner().invoke(
        main, ["score", str(rlds_dir), "--out", str(tmp_path / "n"), "--gripper-dims", "none"]
    )
    assert none.exit_code == 0 and "gripper: none" in none.output, none.output
    assert Cache.load(tmp_path / "n").manifest["gripper_dims"] is None
    url = CliRunner().invoke(main, ["score", "gs://bucket/bridge/0.1.0"])
    assert url.exit_code != 0 and "gs:// paths are not read" in url.output
    empty = CliRunner().invoke(main, [*args, "--episode-key", ","])
    assert empty.exit_code == 1 and empty.output.count("\n") == 1, empty.output
    assert "episode key ',' names no field" in empty.output


def test_report_and_inspect_reopen_split_and_keyed_caches(written, rlds_dir, tmp_path):
    pytest.importorskip("matplotlib")
    from click.testing import CliRunner

    from frameskip.cli import main

    val = tmp_path / "val"
    scored = CliRunner().invoke(
        main, ["score", str(written["splits"]), "--split", "val", "--out", str(val)]
    )
    assert scored.exit_code == 0, scored.output
    drawn = CliRunner().invoke(
        main,
        [
            "inspect",
            str(val),
            "--episode",
            "1",
            "--thumbnails",
            "0",
            "--out",
            str(tmp_path / "v.png"),
        ],
    )
    assert drawn.exit_code == 0 and "does not match" not in drawn.output, drawn.output
    wrong = CliRunner().invoke(
        main,
        [
            "inspect",
            str(val),
            "--episode",
            "1",
            "--split",
            "train",
            "--out",
            str(tmp_path / "w.png"),
        ],
    )
    assert wrong.exit_code != 0 and "scored on split 'val', not 'train'" in wrong.output
    report = CliRunner().invoke(
        main,
        [
            "report",
            str(val),
            "--out",
            str(tmp_path / "r"),
            "--episodes",
            "1",
            "--split",
            "val",
            "--thumbnails",
            "0",
        ],
    )
    assert report.exit_code == 0 and "no longer matches" not in report.output, report.output
    keyed = tmp_path / "keyed"
    args = ["score", str(rlds_dir), "--episode-key", "episode_metadata/file_path"]
    assert CliRunner().invoke(main, [*args, "--out", str(keyed)]).exit_code == 0
    pictured = CliRunner().invoke(
        main,
        [
            "inspect",
            str(keyed),
            "--episode",
            "3",
            "--thumbnails",
            "3",
            "--out",
            str(tmp_path / "k.png"),
        ],
    )
    assert pictured.exit_code == 0, pictured.output
    assert "no dataset available" not in pictured.output and "match" not in pictured.output
