"""Importance cues (pure numpy): AVI, VAC, TPI and the gripper-aware factor.

Each function works on trajectories laid out flat (see :class:`frameskip.segments.Segments`).
"""

from frameskip.cues.avi import action_change, action_scale, avi, lookahead_mean_variance
from frameskip.cues.gripper import gripper_change, gripper_transitions
from frameskip.cues.tpi import GaussianPrior, GMMPrior, ProgressPrior, fit_gmm_prior, progress
from frameskip.cues.vac import sample_frames, vac_from_features

__all__ = [
    "GMMPrior",
    "GaussianPrior",
    "ProgressPrior",
    "action_change",
    "action_scale",
    "avi",
    "fit_gmm_prior",
    "gripper_change",
    "gripper_transitions",
    "lookahead_mean_variance",
    "progress",
    "sample_frames",
    "vac_from_features",
]
