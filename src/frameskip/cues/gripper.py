"""Gripper-transition signal for the gripper-aware factor and the forced keeps.

For each declared gripper (or end-effector) dimension j and frame t >= 1 of a trajectory,
the scale-free change is ``g_j(t) = |a_t[j] - a_{t-1}[j]| / range_j``, where ``range_j`` is
the max minus min of dimension j within that trajectory (a constant dimension gives 0).
``g(t) = max_j g_j(t)``, ``g(0) = 0``. Binary grippers coded 0/1 or -1/+1 therefore both give
``g = 1`` at a flip. A frame is a *transition* when ``g_j(t) > tol`` for some j.
"""

from __future__ import annotations

import numpy as np

from frameskip.segments import Segments


def _per_dim_change(actions: np.ndarray, segments: Segments, dims: tuple[int, ...]) -> np.ndarray:
    cols = actions[:, list(dims)]
    lo = np.minimum.reduceat(cols, segments.starts, axis=0)
    hi = np.maximum.reduceat(cols, segments.starts, axis=0)
    span = (hi - lo)[segments.seg]
    change = np.zeros_like(cols)
    change[1:] = np.abs(cols[1:] - cols[:-1])
    change[segments.starts] = 0.0
    return np.divide(change, span, out=np.zeros_like(change), where=span > 0)


def gripper_change(actions: np.ndarray, segments: Segments, dims: tuple[int, ...]) -> np.ndarray:
    """``g(t)`` in [0, 1] per frame: (N,). ``dims`` must be normalised (non-empty)."""
    return gripper_signal(actions, segments, dims, tol=1.0)[0]


def gripper_transitions(
    actions: np.ndarray, segments: Segments, dims: tuple[int, ...], tol: float
) -> np.ndarray:
    """Boolean (N,): frames where a declared gripper dimension changes by more than tol."""
    return gripper_signal(actions, segments, dims, tol)[1]


def gripper_signal(
    actions: np.ndarray, segments: Segments, dims: tuple[int, ...], tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(g, transitions)`` in one pass; see :func:`gripper_change`, :func:`gripper_transitions`."""
    per_dim = _per_dim_change(actions, segments, dims)
    if per_dim.shape[1] == 1:
        g = per_dim[:, 0]
    else:
        g = per_dim.max(axis=1)
    return g, g > tol
