"""Which retention ratio each mini-batch uses: a pure function of the step.

Default (the paper's main setting): ``warmup_steps`` optimiser steps at r = 1.0, then
cycles of ``pruned_batches`` steps at ``pruned_ratio`` followed by ``full_batches`` steps
at 1.0. Because the ratio depends on the step alone, every rank and every DataLoader worker
agrees on it, prefetching cannot shift it, and a resumed run continues the same sequence.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RatioSchedule:
    """Ratio per optimiser step.

    Attributes:
        warmup_steps: optimiser steps at the full view before pruning starts.
        pruned_ratio: retention ratio of the pruned mini-batches (in (0, 1)).
        pruned_batches, full_batches: the repeating pattern after warmup (5:1).
        accumulation_steps: micro-batches per optimiser step; with it, :meth:`ratio_for_batch`
            gives every micro-batch of one optimiser step the same ratio.
    """

    warmup_steps: int = 5000
    pruned_ratio: float = 0.2
    pruned_batches: int = 5
    full_batches: int = 1
    accumulation_steps: int = 1

    def __post_init__(self) -> None:
        for name in ("warmup_steps", "full_batches"):
            _check_int(name, getattr(self, name), 0)
        for name in ("pruned_batches", "accumulation_steps"):
            _check_int(name, getattr(self, name), 1)
        r = self.pruned_ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 < r <= 1:
            raise ValueError(f"pruned_ratio must be in (0, 1], got {r!r}")

    @property
    def ratios(self) -> tuple[float, ...]:
        """Every ratio the schedule can return (what the cache must hold)."""
        return tuple(sorted({float(self.pruned_ratio), 1.0}))

    def ratio(self, step):
        """Ratio at optimiser ``step`` (0-based); vectorised over an integer array."""
        steps = np.asarray(step)
        if np.any(steps < 0):
            raise ValueError(f"steps must be >= 0, got {step!r}")
        cycle = self.pruned_batches + self.full_batches
        after = steps - self.warmup_steps
        pruned = (after >= 0) & (np.mod(np.maximum(after, 0), cycle) < self.pruned_batches)
        out = np.where(pruned, float(self.pruned_ratio), 1.0)
        return float(out) if out.ndim == 0 else out

    def ratio_for_batch(self, batch_index):
        """Ratio of the ``batch_index``-th micro-batch: that of its optimiser step."""
        return self.ratio(np.asarray(batch_index) // self.accumulation_steps)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RatioSchedule:
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            valid = ", ".join(cls.__dataclass_fields__)
            raise ValueError(f"unknown schedule key(s) {unknown}; valid: {valid}")
        return cls(**data)

    @classmethod
    def full_frame(cls) -> RatioSchedule:
        """The baseline: every step at r = 1.0 (same code path, no pruning)."""
        return cls(warmup_steps=0, pruned_ratio=1.0)


def _check_int(name: str, value, lo: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
