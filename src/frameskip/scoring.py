"""Per-frame importance: the normalised cues, their weighted sum and the gripper factor.

``combined = base`` without the factor, else ``(base + floor) * (1 + boost * g)``, where
``base = alpha*AVI^ + beta*VAC^ + gamma*TPI^`` over the enabled cues and ``g`` is
:func:`frameskip.cues.gripper_change` over the declared gripper dims or, when none are
declared, the fallback ``g = min-max normalised ||a_t - a_{t-1}||`` (AVI's first term).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from frameskip.config import FrameSkipConfig, ImportanceConfig, resolve_config
from frameskip.cues.avi import action_change, action_scale, avi, median_filter
from frameskip.cues.gripper import gripper_signal
from frameskip.cues.tpi import ProgressPrior, prior_from_config, tpi_normalised
from frameskip.cues.vac import sample_frames, vac_from_features
from frameskip.segments import Segments, check_finite
from frameskip.validation import check_actions, check_gripper_dims, check_vector

UNIFORM = 1.0
"""Value of a normalised component that is constant within a trajectory."""


@dataclass(frozen=True)
class FrameScores:
    """Scores of one or many trajectories, frames concatenated (see ``segments``).

    ``avi``, ``vac``, ``tpi`` are the min-max normalised components in [0, 1] (each is
    computed even when the config leaves it out of ``combined``); ``combined`` is the final
    importance; ``action_change`` is ``||a_t - a_{t-1}||`` (0 at frame 0; of the median-filtered
    actions when ``importance.action_filter`` > 1); ``gripper`` is g(t);
    ``transitions`` marks gripper-transition frames (all false without declared dims).
    All arrays are (N,); for a single trajectory N = T.
    """

    segments: Segments
    avi: np.ndarray
    vac: np.ndarray
    tpi: np.ndarray
    combined: np.ndarray
    action_change: np.ndarray
    gripper: np.ndarray
    transitions: np.ndarray

    def __len__(self) -> int:
        return self.segments.n_frames

    def trajectory(self, i: int) -> FrameScores:
        """The scores of the i-th trajectory (by position) as a one-trajectory FrameScores."""
        lo, hi = int(self.segments.offsets[i]), int(self.segments.offsets[i + 1])
        one = Segments.from_lengths([hi - lo], [int(self.segments.episode_indices[i])])
        cut = {name: getattr(self, name)[lo:hi] for name in SCORE_FIELDS}
        return FrameScores(segments=one, **cut)


SCORE_FIELDS = ("avi", "vac", "tpi", "combined", "action_change", "gripper", "transitions")
"""The per-frame arrays of :class:`FrameScores`, in order."""


def score_dtype(field: str) -> np.dtype:
    """The dtype of a score field's array: bool for ``transitions``, else float64."""
    return np.dtype(bool if field == "transitions" else np.float64)


def empty_scores(n: int) -> dict[str, np.ndarray]:
    """Uninitialised (n,) arrays for every score field (see :func:`score_dtype`)."""
    return {f: np.empty(n, dtype=score_dtype(f)) for f in SCORE_FIELDS}


def score_batch(
    actions: np.ndarray,
    segments: Segments,
    *,
    vac_raw: np.ndarray | None = None,
    gripper_dims: Sequence[int] | None = None,
    tpi_prior: ProgressPrior | None = None,
    config: FrameSkipConfig | str | None = None,
    action_scale_: np.ndarray | None = None,
    out: dict[str, np.ndarray] | None = None,
) -> FrameScores:
    """Score many trajectories at once (no Python loop over frames or trajectories).

    Args:
        actions: (N, D) actions of all trajectories, concatenated in ``segments`` order.
        vac_raw: optional (N,) raw VAC per frame (e.g. from :func:`vac_for_trajectory`);
            None means no visual features, so VAC is uniform.
        gripper_dims: action dimensions of the gripper(s); negative counts from the end.
        tpi_prior: the progress prior; None uses the config's Gaussian prior.
        action_scale_: per-dimension divisor (D,); None derives it from the config's
            ``action_scaling`` over the given actions.
        out: (N,) arrays, one per :class:`FrameScores` field, to write the scores into
            (a batch split across threads writes each part in place); None allocates.
    """
    buffers = out if out is not None else empty_scores(segments.n_frames)
    cfg = resolve_config(config).importance
    actions = check_actions(actions)
    if actions.shape[0] != segments.n_frames:
        raise ValueError(
            f"actions have {actions.shape[0]} rows but the lengths sum to {segments.n_frames}"
        )
    check_finite(actions, segments, "action")
    dims = check_gripper_dims(gripper_dims, actions.shape[1])
    raw_actions = actions
    scale = (
        action_scale_ if action_scale_ is not None else action_scale(actions, cfg.action_scaling)
    )
    if scale is not None:
        actions = actions / scale

    actions = median_filter(actions, segments, cfg.action_filter)
    change, raw_change = action_change(actions, segments, out=buffers["action_change"])
    avi_raw = avi(
        actions, segments, k=cfg.avi_window, lam=cfg.avi_lambda, changes=(change, raw_change)
    )
    avi_n = segments.minmax(avi_raw, UNIFORM, out=buffers["avi"])

    if vac_raw is None:
        vac_n = buffers["vac"]
        vac_n.fill(UNIFORM)
    else:
        vac_raw = check_vector(vac_raw, segments.n_frames, "vac_raw")
        check_finite(vac_raw, segments, "VAC value")
        vac_n = segments.minmax(vac_raw, UNIFORM, out=buffers["vac"])

    prior = resolve_prior(tpi_prior, cfg)
    tpi_n = tpi_normalised(segments, prior, UNIFORM, out=buffers["tpi"])

    base = np.zeros(segments.n_frames)
    for used, weight, comp in (
        (cfg.use_avi, cfg.alpha, avi_n),
        (cfg.use_vac, cfg.beta, vac_n),
        (cfg.use_tpi, cfg.gamma, tpi_n),
    ):
        if used:
            base += weight * comp

    g, transitions = buffers["gripper"], buffers["transitions"]
    if dims is not None:
        gripper_signal(
            raw_actions, segments, dims, cfg.gripper_transition_tol, out=(g, transitions)
        )
    else:
        segments.minmax(change, 0.0, out=g)
        transitions.fill(False)
    combined = buffers["combined"]
    if cfg.gripper_factor:
        np.multiply(base + cfg.gripper_floor, 1.0 + cfg.gripper_boost * g, out=combined)
    else:
        combined[:] = base
    return FrameScores(
        segments=segments,
        avi=avi_n,
        vac=vac_n,
        tpi=tpi_n,
        combined=combined,
        action_change=raw_change,
        gripper=g,
        transitions=transitions,
    )


def resolve_prior(prior: ProgressPrior | None, cfg: ImportanceConfig) -> ProgressPrior:
    """The prior to use: the one given, else the one the config names (a ``gmm`` prior needs
    fitting, so it must be given)."""
    return prior if prior is not None else prior_from_config(cfg)


def vac_for_trajectory(
    features: np.ndarray,
    actions: np.ndarray,
    *,
    frames: np.ndarray | None = None,
    config: FrameSkipConfig | str | None = None,
    action_scale_: np.ndarray | None = None,
    episode_index: int = 0,
) -> np.ndarray:
    """Raw VAC (T,) of one trajectory from its visual features.

    ``features`` is (T, F) for every frame (the sampled rows are used), or (S, F) for the
    frames listed in ``frames``. Actions are scaled as the config says before differencing.
    """
    cfg = resolve_config(config).importance
    actions = check_actions(actions)
    t_len = actions.shape[0]
    one = Segments.from_lengths([t_len], [episode_index])
    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim != 2:
        raise ValueError(
            f"trajectory {episode_index}: visual features must be 2-D, got {feats.shape}"
        )
    if frames is None:
        if feats.shape[0] != t_len:
            raise ValueError(
                f"trajectory {episode_index}: {feats.shape[0]} visual feature rows for "
                f"{t_len} frames; pass frames= when features cover sampled frames only"
            )
        frames = sample_frames(t_len, cfg.vac_max_frames)
        feats = feats[frames]
        check_rows = frames
    else:
        frames = np.asarray(frames, dtype=np.int64)
        if frames.ndim != 1 or np.any(np.diff(frames) <= 0) or frames[0] < 0 or frames[-1] >= t_len:
            raise ValueError(
                f"trajectory {episode_index}: frames must be strictly increasing indices in "
                f"[0, {t_len}), got {frames.tolist()}"
            )
        check_rows = frames
    bad = ~np.isfinite(feats).all(axis=1)
    if bad.any():
        raise ValueError(
            f"trajectory {episode_index}: non-finite visual feature at frame "
            f"{int(check_rows[np.argmax(bad)])}; expected finite numbers"
        )
    check_finite(actions, one, "action")
    scale = (
        action_scale_ if action_scale_ is not None else action_scale(actions, cfg.action_scaling)
    )
    if scale is not None:
        actions = actions / scale
    return vac_from_features(
        feats, frames, actions, eps=cfg.vac_eps, clip_percentile=cfg.vac_clip_percentile
    )


def score_trajectory(
    actions: np.ndarray,
    *,
    visual_features: np.ndarray | None = None,
    visual_frames: np.ndarray | None = None,
    gripper_dims: Sequence[int] | None = None,
    tpi_prior: ProgressPrior | None = None,
    config: FrameSkipConfig | str | None = None,
    action_scale: np.ndarray | None = None,
    episode_index: int = 0,
) -> FrameScores:
    """Score one trajectory. ``actions`` (T, D); ``visual_features`` (T, F) or (S, F) with
    ``visual_frames`` (S,). Returns :class:`FrameScores` whose arrays have length T.

    T = 0 raises; T = 1 gives uniform components. Errors name ``episode_index``.
    """
    actions = check_actions(actions)
    if actions.shape[0] == 0:
        raise ValueError(f"trajectory {episode_index}: no frames (T = 0)")
    segments = Segments.from_lengths([actions.shape[0]], [episode_index])
    vac_raw = None
    if visual_features is not None:
        vac_raw = vac_for_trajectory(
            visual_features,
            actions,
            frames=visual_frames,
            config=config,
            action_scale_=action_scale,
            episode_index=episode_index,
        )
    return score_batch(
        actions,
        segments,
        vac_raw=vac_raw,
        gripper_dims=gripper_dims,
        tpi_prior=tpi_prior,
        config=config,
        action_scale_=action_scale,
    )
