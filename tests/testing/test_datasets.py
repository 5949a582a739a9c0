from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from frameskip.sources import open_source
from frameskip.testing import (
    ACTION_NAMES,
    CAMERA_KEY,
    PHASES,
    make_lerobot_demo_dataset,
    make_pick_place_trajectories,
    render_top_down,
    write_lerobot_v21_dataset,
    write_lerobot_v30_dataset,
)

h5py = pytest.importorskip("h5py", reason="needs the 'data' extra")
pq = pytest.importorskip("pyarrow.parquet", reason="needs the 'data' extra")

# --------------------------------------------------------------------------- synthesis


def test_trajectories_are_deterministic(pick_place):
    again = make_pick_place_trajectories(8, 0)
    for a, b in zip(pick_place, again, strict=True):
        np.testing.assert_array_equal(a["actions"], b["actions"])
        assert a["task"] == b["task"]
    other = make_pick_place_trajectories(8, 1)
    assert not np.array_equal(pick_place[0]["actions"], other[0]["actions"])


def test_trajectories_look_like_pick_and_place(pick_place):
    for ep in pick_place:
        a, phase = ep["actions"], ep["phase"]
        assert a.shape[1] == 7 and a.dtype == np.float32
        assert ep["state"].shape == a.shape
        assert 40 <= len(a) <= 110
        # phases appear in order, each as one contiguous block
        blocks = phase[np.r_[True, phase[1:] != phase[:-1]]]
        np.testing.assert_array_equal(blocks, np.arange(len(PHASES)))
        # the gripper command flips 0 -> 1 at the grasp and 1 -> 0 at the release
        grip = a[:, 6]
        assert set(np.unique(grip)) == {0.0, 1.0}
        flips = np.flatnonzero(np.diff(grip) != 0) + 1
        assert len(flips) == 2
        assert phase[flips[0]] == PHASES.index("grasp")
        assert phase[flips[1]] == PHASES.index("release")
        # hesitation is much slower than the reach and the transport
        speed = np.linalg.norm(a[:, :3], axis=1)
        hes = speed[phase == PHASES.index("hesitate")].mean()
        assert hes < 0.25 * speed[phase == PHASES.index("reach")].max()
        assert hes < 0.25 * speed[phase == PHASES.index("transport")].max()
        assert np.all(np.abs(a[:, :6]) <= 1.0)
    assert len({ep["task"] for ep in pick_place}) >= 2


def test_render_shows_motion(pick_place):
    frames = render_top_down(pick_place[0], image_size=32)
    assert frames.shape == (len(pick_place[0]["actions"]), 32, 32, 3)
    assert frames.dtype == np.uint8
    diffs = np.abs(np.diff(frames.astype(int), axis=0)).sum(axis=(1, 2, 3))
    assert (diffs > 0).mean() > 0.5


# --------------------------------------------------------------------------- real lerobot


def test_lerobot_demo_dataset_layout(lerobot_v30_real):
    root = lerobot_v30_real
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["features"]["action"]["names"] == list(ACTION_NAMES)
    assert info["features"][CAMERA_KEY]["dtype"] == "video"
    assert (root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").is_file()
    assert list((root / "videos" / CAMERA_KEY).glob("chunk-*/file-*.mp4"))


def _load_real(root, backend):
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    return lerobot_dataset.LeRobotDataset(
        "frameskip/demo_pick_place", root=root, video_backend=backend
    )


def _check_loaded(ds, pick_place):
    assert ds.num_episodes == 8
    assert len(ds) == sum(len(e["actions"]) for e in pick_place)
    first, later = ds[0], ds[30]
    assert first["task"] == pick_place[0]["task"]
    img0, img1 = first[CAMERA_KEY], later[CAMERA_KEY]
    assert tuple(img0.shape) == (3, 64, 64)
    assert float((img0 - img1).abs().mean()) > 0.001  # the scene moves


def test_lerobot_demo_dataset_loads_in_lerobot_pyav(lerobot_v30_real, pick_place):
    _check_loaded(_load_real(lerobot_v30_real, "pyav"), pick_place)


def test_lerobot_demo_dataset_loads_in_lerobot_default_backend(lerobot_v30_real, pick_place):
    try:
        import torchcodec.decoders  # noqa: F401  # needs the system FFmpeg libraries
    except (ImportError, OSError, RuntimeError) as exc:
        pytest.skip(f"torchcodec cannot load the system FFmpeg (apt-get install ffmpeg): {exc}")
    _check_loaded(_load_real(lerobot_v30_real, None), pick_place)


def test_lerobot_demo_dataset_images_and_errors(tmp_path):
    pytest.importorskip("lerobot")
    root = make_lerobot_demo_dataset(
        tmp_path / "img", n_episodes=2, image_size=16, use_videos=False
    )
    src = open_source(root)
    assert src.camera_keys == (CAMERA_KEY,)
    assert src.num_episodes == 2
    with pytest.raises(FileExistsError, match="already exists"):
        make_lerobot_demo_dataset(root, n_episodes=1)


def test_lerobot_missing_gives_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "lerobot.datasets.lerobot_dataset", None)
    with pytest.raises(ImportError, match=r"frameskip\[lerobot\]"):
        make_lerobot_demo_dataset(tmp_path / "x")


# --------------------------------------------------------------------------- pyarrow writers


def test_v30_writer_matches_real_layout(lerobot_v30, lerobot_v30_real):
    def data_schema(root):
        return pq.read_schema(next((root / "data").glob("chunk-*/file-*.parquet")))

    mine, real = data_schema(lerobot_v30), data_schema(lerobot_v30_real)
    assert sorted(mine.names) == sorted(real.names)
    for name in real.names:
        assert mine.field(name).type == real.field(name).type, name
    meta = "meta/episodes/chunk-000/file-000.parquet"
    real_cols = [
        c for c in pq.read_schema(lerobot_v30_real / meta).names if not c.startswith("videos/")
    ]
    mine_cols = pq.read_schema(lerobot_v30 / meta).names
    assert [c for c in real_cols if not c.startswith("stats/")] == [
        c for c in mine_cols if not c.startswith("stats/")
    ]
    for c in mine_cols:
        assert c in real_cols or c.startswith("stats/"), c
    info_mine = json.loads((lerobot_v30 / "meta" / "info.json").read_text())
    info_real = json.loads((lerobot_v30_real / "meta" / "info.json").read_text())
    assert set(info_mine) == set(info_real)
    assert info_mine["data_path"] == info_real["data_path"]


def test_v30_writer_output_loads_in_lerobot(lerobot_v30, pick_place):
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    ds = lerobot_dataset.LeRobotDataset("frameskip/pyarrow_v30", root=lerobot_v30)
    assert ds.num_episodes == 8
    k = sum(len(e["actions"]) for e in pick_place[:5]) + 7
    item = ds[k]
    assert int(item["episode_index"]) == 5 and int(item["frame_index"]) == 7
    np.testing.assert_array_equal(item["action"].numpy(), pick_place[5]["actions"][7])
    assert item["task"] == pick_place[5]["task"]


def test_v21_writer_layout(lerobot_v21, pick_place):
    root = lerobot_v21
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v2.1"
    assert info["data_path"] == "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    assert info["total_episodes"] == 8 and info["total_videos"] == 0
    files = sorted((root / "data" / "chunk-000").glob("episode_*.parquet"))
    assert [f.name for f in files] == [f"episode_{i:06d}.parquet" for i in range(8)]
    episodes = [json.loads(x) for x in (root / "meta" / "episodes.jsonl").read_text().splitlines()]
    assert episodes[3] == {
        "episode_index": 3,
        "tasks": [pick_place[3]["task"]],
        "length": len(pick_place[3]["actions"]),
    }
    tasks = [json.loads(x) for x in (root / "meta" / "tasks.jsonl").read_text().splitlines()]
    assert [t["task_index"] for t in tasks] == list(range(len(tasks)))
    stats = [
        json.loads(x) for x in (root / "meta" / "episodes_stats.jsonl").read_text().splitlines()
    ]
    assert stats[2]["stats"]["action"]["count"] == [len(pick_place[2]["actions"])]
    table = pq.read_table(files[1])
    assert table["index"][0].as_py() == len(pick_place[0]["actions"])


def test_v21_writer_output_converts_with_lerobot(copy_dataset, lerobot_v21, lerobot_v30):
    convert = pytest.importorskip("lerobot.scripts.convert_dataset_v21_to_v30")
    root = copy_dataset(lerobot_v21)
    before = open_source(root).fingerprint_details()
    convert.convert_dataset("frameskip/converted", root=root, push_to_hub=False)
    after = open_source(root)
    assert after.format == "lerobot-v3.0"
    details = after.fingerprint_details()
    assert details["actions_sha"] == before["actions_sha"]
    assert details["lengths_sha"] == before["lengths_sha"]
    assert after.fingerprint() == open_source(lerobot_v30).fingerprint()
    assert [e.task for e in after.episodes()] == [
        e.task for e in open_source(lerobot_v30).episodes()
    ]


def test_writers_accept_trajectory_objects_and_arrays(tmp_path, lerobot_v30):
    trajs = list(open_source(lerobot_v30).iter_trajectories(state_keys=["observation.state"]))
    root = write_lerobot_v21_dataset(tmp_path / "from_traj", trajs)
    assert (
        open_source(root).fingerprint_details()["actions_sha"]
        == (open_source(lerobot_v30).fingerprint_details()["actions_sha"])
    )
    root = write_lerobot_v30_dataset(tmp_path / "from_arrays", [np.zeros((3, 2)), np.ones((2, 2))])
    src = open_source(root)
    assert src.action_names is None and src.gripper_dims is None
    assert [e.task for e in src.episodes()] == ["demo task", "demo task"]
    with pytest.raises(ValueError, match="different action dims"):
        write_lerobot_v30_dataset(tmp_path / "bad", [np.zeros((3, 2)), np.zeros((3, 3))])


def test_robomimic_writer_layout(robomimic_hdf5, pick_place):
    with h5py.File(robomimic_hdf5, "r") as fh:
        data = fh["data"]
        assert int(data.attrs["total"]) == sum(len(e["actions"]) for e in pick_place)
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["type"] == 1 and "env_name" in env_args
        assert env_args["env_kwargs"]["control_freq"] == 20
        demo = data["demo_3"]
        assert int(demo.attrs["num_samples"]) == len(pick_place[3]["actions"])
        assert demo["actions"].shape == pick_place[3]["actions"].shape
        assert demo["obs/robot0_eef_pos"].shape == (len(pick_place[3]["actions"]), 3)
        assert [x.decode() for x in fh["mask/train"][()]] == [f"demo_{i}" for i in range(8)]
