from __future__ import annotations

import numpy as np
import pytest

from frameskip.sources import HDF5Source, open_source
from frameskip.testing import write_robomimic_hdf5

h5py = pytest.importorskip("h5py", reason="needs the 'data' extra")
pytest.importorskip("pyarrow", reason="needs the 'data' extra")


def test_read(robomimic_hdf5, pick_place):
    src = open_source(robomimic_hdf5)
    assert isinstance(src, HDF5Source)
    assert src.format == "hdf5-robomimic" and src.action_key == "actions"
    assert src.gripper_dims == (6,)  # the documented default: last action dim
    assert src.fps == 20.0 and src.camera_keys == () and src.action_names is None
    eps = src.episodes()
    lengths = [len(e["actions"]) for e in pick_place]
    assert [e.length for e in eps] == lengths
    assert [e.global_from for e in eps] == list(np.cumsum([0, *lengths[:-1]]))
    assert all(e.task is None for e in eps)
    table = src.read_actions()
    np.testing.assert_array_equal(
        table.actions, np.concatenate([e["actions"] for e in pick_place]).astype(np.float64)
    )


def test_demos_sorted_by_integer(tmp_path, pick_place):
    path = write_robomimic_hdf5(tmp_path / "x.hdf5", pick_place[:4], demo_ids=[10, 2, 1, 100])
    src = open_source(path)
    assert [e.episode_index for e in src.episodes()] == [1, 2, 10, 100]
    table = src.read_actions([10, 2])
    np.testing.assert_array_equal(table.episode_indices, [2, 10])
    np.testing.assert_array_equal(
        table.actions, np.concatenate([pick_place[1]["actions"], pick_place[0]["actions"]])
    )
    np.testing.assert_array_equal(
        table.global_from,
        [
            len(pick_place[2]["actions"]),
            len(pick_place[2]["actions"]) + len(pick_place[1]["actions"]),
        ],
    )


def test_states_cameras_task(tmp_path, pick_place):
    path = write_robomimic_hdf5(
        tmp_path / "libero.h5",
        pick_place[:2],
        language_instruction="put the cube in the bin",
        image_size=8,
        control_freq=15,
    )
    src = open_source(path, state_keys=["robot0_eef_pos"])
    assert src.camera_keys == ("agentview_image",)
    assert src.fps == 15.0
    assert {e.task for e in src.episodes()} == {"put the cube in the bin"}
    trajs = list(src.iter_trajectories())
    np.testing.assert_array_equal(trajs[1].states["robot0_eef_pos"], pick_place[1]["state"][:, :3])
    trajs = list(src.iter_trajectories(state_keys=["robot0_gripper_qpos", "rewards"]))
    assert trajs[0].states["robot0_gripper_qpos"].shape == (len(pick_place[0]["actions"]), 2)
    assert trajs[0].states["rewards"].shape == (len(pick_place[0]["actions"]), 1)


def test_gripper_override_and_range(robomimic_hdf5):
    assert HDF5Source(robomimic_hdf5, gripper_dims=[0, -1]).gripper_dims == (0, 6)
    with pytest.raises(ValueError, match=rf"{robomimic_hdf5}.*D=7"):
        HDF5Source(robomimic_hdf5, gripper_dims=[-8])


def test_missing_action_key_lists_keys(robomimic_hdf5):
    with pytest.raises(KeyError, match=r"no dataset 'action'; available keys: actions, dones, obs"):
        HDF5Source(robomimic_hdf5, action_key="action")


def test_missing_state_key(robomimic_hdf5):
    with pytest.raises(KeyError, match=r"no state key 'joint_pos'.*obs keys: robot0_eef_pos"):
        HDF5Source(robomimic_hdf5, state_keys=["joint_pos"])


def test_num_samples_mismatch_names_episode(copy_dataset, robomimic_hdf5):
    path = copy_dataset(robomimic_hdf5)
    with h5py.File(path, "a") as fh:
        fh["data/demo_5"].attrs["num_samples"] = 3
    with pytest.raises(ValueError, match=r"episode 5 .*demo_5.*num_samples=3 disagrees"):
        open_source(path)


def test_no_demos(tmp_path):
    path = tmp_path / "empty.hdf5"
    with h5py.File(path, "w") as fh:
        fh.create_group("data").create_group("mask_like")
    with pytest.raises(ValueError, match="zero episodes"):
        open_source(path)
    with h5py.File(path, "w") as fh:
        fh.create_group("other")
    with pytest.raises(ValueError, match="no 'data' group"):
        open_source(path)


def test_corrupt_file(copy_dataset, robomimic_hdf5):
    path = copy_dataset(robomimic_hdf5)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=rf"cannot open HDF5 file {path}"):
        open_source(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        HDF5Source(tmp_path / "none.hdf5")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        open_source(tmp_path / "none.hdf5")


def test_unrecognised_file(tmp_path):
    path = tmp_path / "data.csv"
    path.write_text("a,b\n")
    with pytest.raises(ValueError, match=r"not a recognised dataset file; expected one of"):
        open_source(path)


def test_nan_and_mismatched_dims(tmp_path):
    a = np.zeros((4, 3))
    a[2, 0] = np.nan
    src = open_source(write_robomimic_hdf5(tmp_path / "nan.hdf5", [a]))
    assert np.isnan(src.read_actions().actions[2, 0])
    with pytest.raises(ValueError, match="different action dims"):
        write_robomimic_hdf5(tmp_path / "bad.hdf5", [np.zeros((2, 3)), np.zeros((2, 4))])
    path = tmp_path / "bad2.hdf5"
    with h5py.File(path, "w") as fh:
        fh.create_dataset("data/demo_0/actions", data=np.zeros((2, 3)))
        fh.create_dataset("data/demo_1/actions", data=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"demo_1/actions has D=4"):
        open_source(path)
