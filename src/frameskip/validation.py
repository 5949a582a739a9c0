"""Input checks shared by the library, its sources and its commands (pure numpy).

Each ``check_*`` function returns the value in canonical form (an array of the right dtype
and shape, a plain ``int``/``float``, a sorted tuple) or raises ``ValueError`` naming the
value, what was expected and what was given. ``where`` (a dataset path, ``"trajectory 3"``)
prefixes the message when given.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, TypeGuard

import numpy as np

__all__ = [
    "check_actions",
    "check_choice",
    "check_gripper_dims",
    "check_int",
    "check_number",
    "check_ratio",
    "check_ratios",
    "check_vector",
    "is_int",
]


def _prefix(where: str | None) -> str:
    return f"{where}: " if where else ""


def is_int(value: Any) -> TypeGuard[int]:
    """A Python or numpy integer, but not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_int(name: str, value: Any, lo: int | None = None, *, where: str | None = None) -> int:
    """``value`` as an ``int``; it must be an integer (not a bool) and ``>= lo`` when given."""
    if not is_int(value) or (lo is not None and value < lo):
        bound = "" if lo is None else f" >= {lo}"
        raise ValueError(f"{_prefix(where)}{name} must be an integer{bound}, got {value!r}")
    return int(value)


def check_number(
    name: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    where: str | None = None,
) -> float:
    """``value`` as a finite ``float`` in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )
    ok = ok and math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bound = f"> {lo}" if lo_open else f">= {lo}"
        if hi != math.inf:
            bound += f" and <= {hi}"
        raise ValueError(f"{_prefix(where)}{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """``value`` if it is one of ``choices``, else an error listing them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(choices)}")
    return value


def check_ratio(ratio: Any) -> float:
    """A retention ratio in (0, 1] as a ``float`` (numpy floats accepted, bools and strings
    refused)."""
    ok = isinstance(ratio, (int, float, np.integer, np.floating)) and not isinstance(
        ratio, (bool, np.bool_)
    )
    if not ok or not math.isfinite(ratio) or not 0.0 < ratio <= 1.0:
        raise ValueError(f"retention ratio must be in (0, 1], got {ratio!r}")
    return float(ratio)


def check_ratios(ratios: Iterable[Any]) -> list[float]:
    """A non-empty list of retention ratios, in the order given."""
    out = [check_ratio(r) for r in ratios]
    if not out:
        raise ValueError("give at least one retention ratio")
    return out


def check_actions(
    actions: Any, what: str = "actions", *, rows: int | None = None, where: str | None = None
) -> np.ndarray:
    """Actions as a C-contiguous (T, D) float64 array; 1-D input is taken as D = 1.

    ``rows``, when given, is the number of rows expected (e.g. the frames the scores cover).
    """
    arr = np.asarray(actions, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{_prefix(where)}{what} must have shape (T, D), got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{_prefix(where)}{what} have {arr.shape[0]} rows, expected {rows}")
    return np.ascontiguousarray(arr)


def check_vector(values: Any, size: int, what: str, dtype: Any = np.float64) -> np.ndarray:
    """A 1-D array of exactly ``size`` entries, as ``dtype``."""
    arr = np.asarray(values, dtype=dtype)
    if arr.shape != (size,):
        raise ValueError(f"{what} must have shape ({size},), got {arr.shape}")
    return arr


def check_gripper_dims(
    dims: int | Sequence[int] | None, n_dims: int, *, where: str | None = None
) -> tuple[int, ...] | None:
    """Gripper action dims against the action width D: negative dims count from the end.

    A single integer is one dim. Returns sorted unique non-negative dims, or None for None
    or an empty sequence.
    """
    if dims is None:
        return None
    if is_int(dims):
        dims = (int(dims),)
    out: set[int] = set()
    for dim in dims:  # type: ignore[union-attr]
        if not is_int(dim):
            raise ValueError(f"{_prefix(where)}gripper dim {dim!r} is not an integer")
        if not -n_dims <= dim < n_dims:
            raise ValueError(
                f"{_prefix(where)}gripper dim {dim} is out of range for {n_dims}-D actions "
                f"(D={n_dims}; valid: {-n_dims}..{n_dims - 1})"
            )
        out.add(int(dim) % n_dims)
    return tuple(sorted(out)) or None
