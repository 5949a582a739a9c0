"""FrameSkip: importance-based frame selection for robot-policy (VLA) training."""

__version__ = "0.1.0"  # defined first: submodules read it

# ruff: noqa: E402

from frameskip.api import BatchResult, prune, score_and_prune_batch
from frameskip.cache import Cache, CacheError, CacheMismatchError
from frameskip.config import (
    PRESETS,
    FrameSkipConfig,
    ImportanceConfig,
    PruningConfig,
    preset,
)
from frameskip.cues.tpi import GaussianPrior, GMMPrior, fit_gmm_prior
from frameskip.prune import RetainedView, remap
from frameskip.scoring import FrameScores, score_trajectory, vac_for_trajectory

_TRAINING = (
    "EpisodeLayout",
    "FrameSkipBatchSampler",
    "FrameSkipConcatDataset",
    "FrameSkipDataset",
    "RatioSchedule",
)


def __getattr__(name: str):
    # The training integration needs torch; import it only when asked for.
    if name in _TRAINING:
        from frameskip import training

        return getattr(training, name)
    raise AttributeError(f"module 'frameskip' has no attribute {name!r}")


__all__ = [
    *_TRAINING,
    "PRESETS",
    "BatchResult",
    "Cache",
    "CacheError",
    "CacheMismatchError",
    "FrameScores",
    "FrameSkipConfig",
    "GMMPrior",
    "GaussianPrior",
    "ImportanceConfig",
    "PruningConfig",
    "RetainedView",
    "__version__",
    "fit_gmm_prior",
    "preset",
    "prune",
    "remap",
    "score_and_prune_batch",
    "score_trajectory",
    "vac_for_trajectory",
]
