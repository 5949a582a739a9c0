"""Training integration (needs torch): remapping dataset, ratio schedule, batch sampler."""

from frameskip.training.dataset import (
    EpisodeLayout,
    FrameSkipConcatDataset,
    FrameSkipDataset,
    layout_of,
    unpack_metadata,
)
from frameskip.training.sampler import ElementSampler, FrameSkipBatchSampler
from frameskip.training.schedule import RatioSchedule

__all__ = [
    "ElementSampler",
    "EpisodeLayout",
    "FrameSkipBatchSampler",
    "FrameSkipConcatDataset",
    "FrameSkipDataset",
    "RatioSchedule",
    "layout_of",
    "unpack_metadata",
]
