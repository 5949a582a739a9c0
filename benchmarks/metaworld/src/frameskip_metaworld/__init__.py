"""Meta-World reproduction harness: does training on retained frames help a policy learn?

Pipeline (each step resumable, each exposed by ``frameskip bench``):

1. :mod:`frameskip_metaworld.collect` records scripted-expert demonstrations from Meta-World
   (MuJoCo) into a LeRobot v3.0 dataset (state, clipped action, one camera video, task
   text), with stage events read from the simulator (grasp, release, success) and stage
   annotations for a small subset (for the GMM progress prior).
2. :mod:`frameskip_metaworld.train` trains a small action-chunk policy with a flow-matching
   head (:mod:`frameskip_metaworld.policy`) through ``FrameSkipDataset`` +
   ``FrameSkipBatchSampler`` for the same number of optimiser steps in every variant.
3. :mod:`frameskip_metaworld.evaluate` measures the success rate per task on seeded episodes
   disjoint from the demonstrations'.
4. :mod:`frameskip_metaworld.runner` runs variants x seeds (one JSON file per finished run) and
   :mod:`frameskip_metaworld.tables` prints the paper-shaped tables.

Importing this package is cheap: metaworld, torch and lerobot are imported inside functions.
"""

from frameskip_metaworld.config import CONFIGS, BenchConfig, get_config

__all__ = ["CONFIGS", "BenchConfig", "get_config"]
