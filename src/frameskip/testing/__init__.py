"""Synthetic trajectories and writers of real on-disk dataset layouts, for tests, demos and
benchmarks. Not part of the method: nothing in ``frameskip`` outside this package imports it,
except the ``frameskip demo`` command.

* :mod:`frameskip.testing.trajectories` — the same episodes laid out flat (``make_set``).
* :mod:`frameskip.testing.datasets` — LeRobot v3.0 / v2.1 and robomimic HDF5 writers, a
  LeRobot dataset with a camera made by the real ``lerobot`` package, and ``SMALL_ACT``:
  the ``lerobot-train`` flags of a small ACT that trains on it offline;
  ``make_metaworld_env_dataset``: one with the features of LeRobot's Meta-World environment.
* :mod:`frameskip.testing.environment` — ``offline_hub_env``: the Hugging Face / LeRobot
  cache variables of an offline run; ``without_modules_env``: a subprocess in which chosen
  packages look uninstalled.
* :mod:`frameskip.testing.files` — ``rewrite_array_in_place``: an array file changed in place
  (same inode and size), as a foreign tool would.
* :mod:`frameskip.testing.items` — ``assert_same_item``: two dataset items equal key for
  key and tensor for tensor.
* :mod:`frameskip.testing.policies` — ``SMALL_ACT_FLAGS``: the lerobot-train flags of the
  smallest ACT the tests train.
* :mod:`frameskip.testing.rlds` — an RLDS dataset written by the real TFDS writer (import it
  from there: it needs the ``rlds`` extra).
"""

from frameskip.testing.datasets import (
    ACTION_NAMES,
    ACTION_SCALE,
    CAMERA_KEY,
    PHASES,
    ROTATION_SCALE,
    SMALL_ACT,
    STATE_NAMES,
    TASKS,
    make_lerobot_demo_dataset,
    make_metaworld_env_dataset,
    make_pick_place_trajectories,
    render_top_down,
    write_lerobot_v21_dataset,
    write_lerobot_v30_dataset,
    write_robomimic_hdf5,
)
from frameskip.testing.items import assert_same_item
from frameskip.testing.trajectories import SyntheticSet, make_set

__all__ = [
    "ACTION_NAMES",
    "ACTION_SCALE",
    "CAMERA_KEY",
    "PHASES",
    "ROTATION_SCALE",
    "SMALL_ACT",
    "STATE_NAMES",
    "TASKS",
    "SyntheticSet",
    "assert_same_item",
    "make_lerobot_demo_dataset",
    "make_metaworld_env_dataset",
    "make_pick_place_trajectories",
    "make_set",
    "render_top_down",
    "write_lerobot_v21_dataset",
    "write_lerobot_v30_dataset",
    "write_robomimic_hdf5",
]
