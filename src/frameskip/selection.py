"""How frames are ranked for pruning, chosen by name (``pruning.selection``).

A selection strategy turns the scores of many trajectories into a *ranking key* (N,) (higher
is kept first) and, when the strategy honours it, the *forced set* (N,) bool of frames every
view keeps. :func:`frameskip.prune.select_views` then keeps the top ``K_r`` per trajectory.

- ``importance``: the key is the final importance; with ``preserve_transitions`` the forced
  set is frame 0, frame T-1, gripper transitions and the ``ceil(fraction * T)`` frames with
  the largest non-zero ``||a_t - a_{t-1}||``.
- ``random``: the key is a uniform hash of (seed, episode, t); nothing is forced.
- ``coverage``: the importance within an even coverage of each trajectory. The forced set
  (as ``importance``'s, with the preset's ``action_change_fraction: 0``: first, last frame,
  gripper transitions) is kept first; the other ``S = K_r - |F|`` frames are one per
  equal-length stratum of the trajectory (stratum j holds frames ``t`` with
  ``floor(t * S / T) = j``), the stratum's highest-importance frame that is not forced. Every
  stratum holds a kept frame, so no gap between kept frames exceeds ``2 * ceil(T / S) - 1``
  frames, whereas the top-K of ``importance`` may leave long holes where the score is flat.
  The key depends on the ratio (:attr:`Selection.stratified`).
- ``idle``: every frame that is not near-static (:mod:`frameskip.idle`, with the
  ``pruning.idle_*`` settings), whatever the ratio; a trajectory idle throughout keeps its
  frame of largest motion (:attr:`Selection.exact`).

Add a strategy with ``@SELECTIONS.register("name")`` on a :class:`Selection`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from frameskip.cues.avi import action_change, action_scale, median_filter
from frameskip.cues.gripper import gripper_transitions
from frameskip.idle import idle_frames, motion_signal
from frameskip.registry import Registry
from frameskip.segments import Segments, check_finite
from frameskip.validation import check_actions, check_gripper_dims, check_vector

if TYPE_CHECKING:
    from frameskip.config import FrameSkipConfig

_EPS = 1e-9  # guards ceil of products like 0.1 * 110 against rounding


@dataclass(frozen=True)
class SelectionInputs:
    """What a strategy may use. ``actions`` (N, D) raw, or None when re-pruning stored
    scores, in which case ``change`` (raw action change) and ``transitions`` are given."""

    combined: np.ndarray
    actions: np.ndarray | None
    segments: Segments
    config: FrameSkipConfig
    gripper_dims: tuple[int, ...] | list[int] | None = None
    scale: np.ndarray | None = None
    change: np.ndarray | None = None
    transitions: np.ndarray | None = None


@dataclass(frozen=True)
class Selection:
    """A named strategy: ``rank(inputs) -> (key (N,), forced (N,) bool or None)``.

    ``forces`` says whether it honours ``preserve_transitions`` (so that a caller drawing the
    forced frames knows whether there are any).  The returned mask is the set every view
    keeps, whatever ``forces`` says (``idle``'s moving frames).
    """

    name: str
    rank: Callable[[SelectionInputs], tuple[np.ndarray, np.ndarray | None]]
    forces: bool
    stratified: bool = False
    """Per ratio, the non-forced frames are chosen one per stratum (``coverage``)."""
    exact: bool = False
    """Views keep the forced set alone whatever the ratio (at least one frame each)."""


SELECTIONS: Registry[Selection] = Registry("pruning.selection")


def has_forced_set(config: FrameSkipConfig) -> bool:
    """Whether views pruned with ``config`` keep a forced set."""
    return SELECTIONS[config.pruning.selection].forces and config.pruning.preserve_transitions


def forced_mask(
    actions: np.ndarray | None,
    segments: Segments,
    *,
    gripper_dims: tuple[int, ...] | None,
    fraction: float,
    transition_tol: float,
    change: np.ndarray | None = None,
    transitions: np.ndarray | None = None,
) -> np.ndarray:
    """Boolean (N,): frames that every view keeps (first, last, transitions, top action change).

    ``actions`` are scaled as for scoring; ``change`` (raw, 0 at frame 0) and ``transitions``
    may be passed when already computed (then ``actions`` may be None).
    """
    if change is None:
        if actions is None:
            raise ValueError("the forced set needs the actions or their stored change")
        _, change = action_change(actions, segments)
    forced = np.zeros(segments.n_frames, dtype=bool)
    forced[segments.starts] = True
    forced[segments.offsets[1:] - 1] = True
    if transitions is None and gripper_dims is not None and actions is not None:
        transitions = gripper_transitions(actions, segments, gripper_dims, transition_tol)
    if transitions is not None:
        forced |= transitions
    if fraction > 0:
        n_top = np.ceil(fraction * segments.lengths - _EPS).astype(np.int64)
        rank = segments.rank_within(change)
        forced |= (rank < segments.per_frame(n_top.astype(rank.dtype))) & (change > 0)
    return forced


def random_keys(segments: Segments, seed: int) -> np.ndarray:
    """Uniform [0, 1) keys from a counter hash of (seed, episode, t): (N,).

    Reproducible per seed and episode, independent of how trajectories are batched.
    """
    ep = segments.per_frame(segments.episode_indices).astype(np.uint64)
    with np.errstate(over="ignore"):  # the hash relies on uint64 wraparound
        return _splitmix(ep, segments.t.astype(np.uint64), seed)


def _splitmix(ep: np.ndarray, t: np.ndarray, seed: int) -> np.ndarray:
    x = (
        np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15)
        ^ ep * np.uint64(0xBF58476D1CE4E5B9)
        ^ t * np.uint64(0x94D049BB133111EB)
    )
    for shift, mult in ((30, 0xBF58476D1CE4E5B9), (27, 0x94D049BB133111EB)):
        x = (x ^ (x >> np.uint64(shift))) * np.uint64(mult)
    x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _importance_rank(inp: SelectionInputs) -> tuple[np.ndarray, np.ndarray | None]:
    segments = inp.segments
    key = check_vector(inp.combined, segments.n_frames, "scores")
    check_finite(key, segments, "importance score")
    if not inp.config.pruning.preserve_transitions:
        return key, None
    return key, _forced_for_config(inp)


def _forced_for_config(inp: SelectionInputs) -> np.ndarray:
    """The forced set from actions, or from the stored signals when ``actions`` is None."""
    segments, cfg = inp.segments, inp.config
    change, dims = inp.change, None
    actions = inp.actions
    if actions is None:  # re-pruning stored scores
        if change is None or inp.transitions is None:
            raise ValueError("pruning without actions needs the stored change and transitions")
    else:
        actions = check_actions(actions)
        if actions.shape[0] != segments.n_frames:
            raise ValueError(
                f"actions have {actions.shape[0]} rows but the scores cover "
                f"{segments.n_frames} frames"
            )
        dims = check_gripper_dims(inp.gripper_dims, actions.shape[1])
        if change is None:
            check_finite(actions, segments, "action")
            scale = inp.scale
            if scale is None:
                scale = action_scale(actions, cfg.importance.action_scaling)
            scaled = actions if scale is None else actions / scale
            scaled = median_filter(scaled, segments, cfg.importance.action_filter)
            _, change = action_change(scaled, segments)
    return forced_mask(
        actions,
        segments,
        gripper_dims=dims,
        fraction=cfg.pruning.action_change_fraction,
        transition_tol=cfg.importance.gripper_transition_tol,
        change=change,
        transitions=inp.transitions,
    )


def _random_rank(inp: SelectionInputs) -> tuple[np.ndarray, np.ndarray | None]:
    return random_keys(inp.segments, inp.config.pruning.seed), None


def _idle_rank(inp: SelectionInputs) -> tuple[np.ndarray, np.ndarray | None]:
    """Key: the motion (a trajectory idle throughout keeps its largest); kept: moving frames."""
    segments, pcfg = inp.segments, inp.config.pruning
    actions = inp.actions
    dims = None
    if actions is not None:
        actions = check_actions(actions)
        check_finite(actions, segments, "action")
        dims = check_gripper_dims(inp.gripper_dims, actions.shape[1])
        scale = inp.scale
        if scale is None:
            scale = action_scale(actions, inp.config.importance.action_scaling)
        if scale is not None:
            actions = actions / scale
    motion = motion_signal(
        actions,
        segments,
        signal=pcfg.idle_signal,
        gripper_dims=dims,
        change=inp.change if actions is None else None,
        transitions=inp.transitions,
        transition_tol=inp.config.importance.gripper_transition_tol,
    )
    idle = idle_frames(motion, segments, threshold=pcfg.idle_threshold, min_run=pcfg.idle_min_run)
    return np.where(np.isfinite(motion), motion, np.finfo(np.float64).max), ~idle.mask


SELECTIONS.register("importance")(Selection("importance", _importance_rank, forces=True))
SELECTIONS.register("random")(Selection("random", _random_rank, forces=False))
SELECTIONS.register("coverage")(
    Selection("coverage", _importance_rank, forces=True, stratified=True)
)
SELECTIONS.register("idle")(Selection("idle", _idle_rank, forces=False, exact=True))
