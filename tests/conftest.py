"""Shared fixtures: offline Hugging Face environment and small datasets built once."""

from __future__ import annotations

import contextlib
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

N_EPISODES = 8
SEED = 0

# Tests using these fixtures run real external components (``pytest.mark.integration``).
INTEGRATION_FIXTURES = {
    "lerobot_v30_real",  # a LeRobot dataset with AV1 video made by the real lerobot package
    "tiny_dinov2",  # a transformers DINOv2 model
    "still_arm_moving_scene",  # a LeRobot dataset with video
    "chromium",  # a headless browser
}
# Folders and modules whose tests all do (MuJoCo, torch.distributed, training subprocesses,
# real video decoding and the torch training integration).
INTEGRATION_PATHS = (
    "tests/bench/",
    "tests/training/",
    "tests/visual/",
    "tests/test_distributed.py",
    "tests/test_examples.py",
    "tests/test_main.py",
)


def _deselects_integration(config) -> bool:
    """Whether ``-m`` leaves out tests marked only ``integration``."""
    expr = config.getoption("markexpr")
    if not expr:
        return False
    try:
        from _pytest.mark.expression import Expression
    except ImportError:  # a pytest without it: collect everything, deselect afterwards
        return False
    return not Expression.compile(expr).evaluate(lambda name, **kw: name == "integration")


def pytest_ignore_collect(collection_path, config):
    """With integration tests deselected, their folders are not even imported (they import
    torch, MuJoCo or lerobot at module level), so the fast core starts in seconds."""
    if _deselects_integration(config):
        where = Path(collection_path).resolve().relative_to(Path(config.rootpath)).as_posix()
        if any((where + "/").startswith(p) or where == p for p in INTEGRATION_PATHS):
            return True
    return None


def pytest_collection_modifyitems(config, items):
    root = Path(config.rootpath)
    for item in items:
        where = Path(item.path).relative_to(root).as_posix()
        params = getattr(getattr(item, "callspec", None), "params", {})
        named = set(item.fixturenames) | {v for v in params.values() if isinstance(v, str)}
        if INTEGRATION_FIXTURES & named or where.startswith(INTEGRATION_PATHS):
            item.add_marker(pytest.mark.integration)


@pytest.fixture(autouse=True)
def no_inherited_video_decoders():
    """Start every test with LeRobot's process-wide torchcodec decoder cache empty: a
    decoder that an earlier test opened in this process would be inherited by the
    DataLoader workers a later test forks, and two workers reading through one inherited
    file handle corrupt each other's reads ("Could not push packet to decoder")."""
    video_utils = sys.modules.get("lerobot.datasets.video_utils")
    cache = getattr(video_utils, "_default_decoder_cache", None)
    if cache is not None:
        cache.clear()
    yield


_HF_BASE = pytest.StashKey[tuple[Path, contextlib.ExitStack]]()


def pytest_configure(config):
    """Keep every Hugging Face / LeRobot cache in a temporary folder, offline, from before
    any test module is imported: ``lerobot`` and ``huggingface_hub`` read HF_LEROBOT_HOME
    and HF_HUB_OFFLINE once, when imported, and test modules import them while collected."""
    from frameskip.testing.environment import offline_hub

    base = Path(tempfile.mkdtemp(prefix="frameskip-hf-"))
    stack = contextlib.ExitStack()
    stack.callback(shutil.rmtree, base, True)
    stack.enter_context(offline_hub(base))
    config.stash[_HF_BASE] = (base, stack)


def pytest_unconfigure(config):
    if _HF_BASE in config.stash:
        config.stash[_HF_BASE][1].close()


@pytest.fixture(scope="session", autouse=True)
def hf_offline(pytestconfig):
    """The folder holding every Hugging Face / LeRobot cache of this run (offline)."""
    return pytestconfig.stash[_HF_BASE][0]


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
