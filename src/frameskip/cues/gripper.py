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


def _dim_change(
    column: np.ndarray, segments: Segments, out: np.ndarray | None = None
) -> np.ndarray:
    """``g_j(t)`` of one action column (N,): |change| over the trajectory's range, 0 at t = 0
    and on a constant column (into ``out`` if given)."""
    column = np.ascontiguousarray(column)
    lo = np.minimum.reduceat(column, segments.starts)
    span = np.maximum.reduceat(column, segments.starts)
    span -= lo
    span[span <= 0] = np.inf  # a constant column: every change divides to 0
    change = np.empty(column.size) if out is None else out
    change[0] = 0.0
    np.subtract(column[1:], column[:-1], out=change[1:])
    np.abs(change, out=change)
    change[segments.starts] = 0.0
    change /= segments.per_frame(span)
    return change


def gripper_change(actions: np.ndarray, segments: Segments, dims: tuple[int, ...]) -> np.ndarray:
    """``g(t)`` in [0, 1] per frame: (N,). ``dims`` must be normalised (non-empty)."""
    return gripper_signal(actions, segments, dims, tol=1.0)[0]


def gripper_transitions(
    actions: np.ndarray, segments: Segments, dims: tuple[int, ...], tol: float
) -> np.ndarray:
    """Boolean (N,): frames where a declared gripper dimension changes by more than tol."""
    return gripper_signal(actions, segments, dims, tol)[1]


def gripper_signal(
    actions: np.ndarray,
    segments: Segments,
    dims: tuple[int, ...],
    tol: float,
    out: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(g, transitions)`` in one pass; see :func:`gripper_change`, :func:`gripper_transitions`.

    ``out``: an (N,) float64 and an (N,) bool array to hold them, if given.
    """
    g = _dim_change(actions[:, dims[0]], segments, out=None if out is None else out[0])
    for j in dims[1:]:
        np.maximum(g, _dim_change(actions[:, j], segments), out=g)
    return g, np.greater(g, tol, out=None if out is None else out[1])
