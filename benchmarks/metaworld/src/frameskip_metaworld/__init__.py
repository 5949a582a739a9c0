"""Meta-World reproduction harness: does training on retained frames help a policy learn?

Pipeline (each step resumable, each exposed by ``frameskip bench``):

1. :mod:`frameskip_metaworld.collect` records scripted-expert demonstrations from Meta-World
   (MuJoCo), optionally teleoperation-like (pauses, slow segments, jitters), into a LeRobot
   v3.0 dataset (state, clipped action, a camera video when an arm needs it, task text),
   in parallel worker processes, with stage events read from the simulator (grasp,
   release, success) and stage annotations for a small subset (for the GMM progress prior).
2. :mod:`frameskip_metaworld.train` trains a small action-chunk policy with a flow-matching
   head (:mod:`frameskip_metaworld.policy`) through ``FrameSkipDataset`` +
   ``FrameSkipBatchSampler`` for the same number of optimiser steps in every variant.
3. :mod:`frameskip_metaworld.evaluate` measures the success rate per task on seeded episodes
   disjoint from the demonstrations', at every checkpoint of a run.
4. :mod:`frameskip_metaworld.runner` runs variants x seeds (one JSON file per finished run) and
   :mod:`frameskip_metaworld.tables` builds the tables, curves and paired statistics (JSON,
   markdown, a PNG plot).

Importing this package is cheap: metaworld, torch and lerobot are imported inside functions.
"""

from frameskip_metaworld.config import CONFIGS, BenchConfig, get_config

__all__ = ["CONFIGS", "BenchConfig", "get_config"]
