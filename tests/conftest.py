"""Shared fixtures: offline Hugging Face environment and small datasets built once."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

N_EPISODES = 8
SEED = 0


@pytest.fixture(scope="session", autouse=True)
def hf_offline(tmp_path_factory):
    """Keep every Hugging Face / LeRobot cache inside the test tmp dir, offline."""
    base = tmp_path_factory.mktemp("hf")
    mp = pytest.MonkeyPatch()
    mp.setenv("HF_HUB_OFFLINE", "1")
    mp.setenv("HF_DATASETS_OFFLINE", "1")
    mp.setenv("HF_HOME", str(base / "home"))
    mp.setenv("HF_DATASETS_CACHE", str(base / "datasets"))
    mp.setenv("HF_LEROBOT_HOME", str(base / "lerobot"))
    yield base
    mp.undo()


@pytest.fixture(scope="session")
def pick_place():
    """The synthetic pick-and-place episodes every on-disk fixture is written from."""
    from frameskip.testing import make_pick_place_trajectories

    return make_pick_place_trajectories(N_EPISODES, SEED)


@pytest.fixture(scope="session")
def lerobot_v30_real(tmp_path_factory, hf_offline):
    """A LeRobot v3.0 dataset made by the real ``lerobot`` package (with video)."""
    pytest.importorskip("lerobot")
    from frameskip.testing import make_lerobot_demo_dataset

    root = tmp_path_factory.mktemp("real") / "pick_place"
    return make_lerobot_demo_dataset(root, n_episodes=N_EPISODES, seed=SEED)


@pytest.fixture(scope="session")
def lerobot_v30(tmp_path_factory, pick_place):
    """A LeRobot v3.0 layout written with pyarrow, 3 episodes per data file."""
    from frameskip.testing import write_lerobot_v30_dataset

    root = tmp_path_factory.mktemp("v30") / "ds"
    return write_lerobot_v30_dataset(root, pick_place, episodes_per_file=3)


@pytest.fixture(scope="session")
def lerobot_v21(tmp_path_factory, pick_place):
    """A LeRobot v2.1 layout (fixed-size list columns) written with pyarrow."""
    from frameskip.testing import write_lerobot_v21_dataset

    root = tmp_path_factory.mktemp("v21") / "ds"
    return write_lerobot_v21_dataset(root, pick_place)


@pytest.fixture(scope="session")
def robomimic_hdf5(tmp_path_factory, pick_place):
    """A robomimic-layout HDF5 file with demo ids 0..7."""
    from frameskip.testing import write_robomimic_hdf5

    return write_robomimic_hdf5(tmp_path_factory.mktemp("hdf5") / "demo.hdf5", pick_place)


@pytest.fixture
def copy_dataset(tmp_path):
    """Copy a session dataset into this test's tmp dir so the test may damage it."""

    def _copy(src: Path) -> Path:
        dst = tmp_path / Path(src).name
        if Path(src).is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy2(src, dst)
        return dst

    return _copy
