"""Training integration: remapping dataset, ratio schedule, batch sampler (PyTorch), and the
tf.data trajectory transform (:mod:`frameskip.training.tfdata`, TensorFlow).

The PyTorch names are imported on first use, so ``frameskip.training.tfdata`` works without
torch and ``frameskip.training.schedule`` needs neither framework.
"""

from __future__ import annotations

import importlib

from frameskip.extras import missing_extra

_EXPORTS = {
    "EpisodeLayout": "frameskip.training.dataset",
    "FrameSkipConcatDataset": "frameskip.training.dataset",
    "FrameSkipDataset": "frameskip.training.dataset",
    "layout_of": "frameskip.training.dataset",
    "unpack_metadata": "frameskip.training.dataset",
    "ElementSampler": "frameskip.training.sampler",
    "FrameSkipBatchSampler": "frameskip.training.sampler",
    "RatioSchedule": "frameskip.training.schedule",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        try:
            module = importlib.import_module(_EXPORTS[name])
        except ImportError as err:  # torch missing: say which extra brings it
            missing = missing_extra(err, f"frameskip.training.{name}")
            if missing is None:
                raise
            raise missing from err
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
