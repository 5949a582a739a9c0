"""A batch sampler that attaches the schedule's ratio to every batch it yields.

The ratio travels *with the indices* (each element is ``(index, ratio)``), never through
mutable dataset state, so DataLoader workers, prefetching and persistent workers always
apply the ratio of the batch they are loading.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sized
from typing import Any

import torch

from frameskip.training.schedule import RatioSchedule


class FrameSkipBatchSampler:
    """Batches of ``(index, ratio)`` pairs from any index sampler.

    Args:
        sampler: yields dataset positions (RandomSampler, DistributedSampler, LeRobot's
            EpisodeAwareSampler, a list...).
        batch_size: elements per batch.
        schedule: gives the ratio of the n-th batch (n counts batches across epochs,
            from ``start_step``; with gradient accumulation, see ``RatioSchedule``).
        drop_last: drop a final incomplete batch of each epoch.
        dataset: if given, every schedule ratio must be cached for it (checked now).
        batches_per_step: sampler batches that make one schedule step (default 1). Use the
            number of processes when one sampler stream is split across ranks batch by batch
            (e.g. by ``accelerate``), so ranks agree on the ratio.
        start_step: step of the first batch (e.g. when continuing from a step count).

    Resume: ``state_dict()`` / ``load_state_dict()`` reproduce the exact remaining batches
    and ratios mid-epoch. The epoch's order is restored from the inner sampler's own
    ``state_dict`` when it has one, else its ``epoch`` (DistributedSampler) or generator
    and the global torch RNG as they were when the epoch started (RandomSampler).
    """

    def __init__(
        self,
        sampler: Iterable[int],
        batch_size: int,
        schedule: RatioSchedule,
        *,
        drop_last: bool = False,
        dataset: Any = None,
        batches_per_step: int = 1,
        start_step: int = 0,
    ) -> None:
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        if not isinstance(schedule, RatioSchedule):
            raise TypeError(f"schedule must be a RatioSchedule, got {type(schedule).__name__}")
        if batches_per_step < 1 or start_step < 0:
            raise ValueError("batches_per_step must be >= 1 and start_step >= 0")
        if dataset is not None:
            dataset.check_ratios(schedule.ratios)
        self.sampler = sampler
        self.batch_size = batch_size
        self.schedule = schedule
        self.drop_last = drop_last
        self.batches_per_step = batches_per_step
        self._batches = start_step * batches_per_step  # batches yielded so far, all epochs
        self._epoch = 0  # epochs started
        self._in_epoch = 0  # batches yielded in the current epoch
        self._epoch_start: dict | None = None
        self._history: list[tuple[int, int, dict]] = []  # (epoch, first batch, start state)
        self._resume = False

    # -- schedule -----------------------------------------------------------------------------
    def ratio_of_batch(self, n: int) -> float:
        """Ratio of the n-th batch (0-based, counted across epochs)."""
        return float(self.schedule.ratio_for_batch(n // self.batches_per_step))

    @property
    def step(self) -> int:
        """Schedule step of the next batch."""
        return self._batches // self.batches_per_step

    # -- iteration ----------------------------------------------------------------------------
    def __len__(self) -> int:
        n = len(self.sampler)  # type: ignore[arg-type]
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def __iter__(self) -> Iterator[list[tuple[int, float]]]:
        if self._resume:
            self._resume = False
            indices = self._restart_epoch()
            skip = self._in_epoch * self.batch_size
            indices = itertools.islice(indices, skip, None)
        else:
            self._epoch_start = self._capture()
            self._history = [*self._history[-1:], (self._epoch, self._batches, self._epoch_start)]
            self._epoch += 1
            self._in_epoch = 0
            indices = iter(self.sampler)
        return self._batches_from(indices)

    def _batches_from(self, indices: Iterator[int]) -> Iterator[list[tuple[int, float]]]:
        while True:
            chunk = list(itertools.islice(indices, self.batch_size))
            if not chunk or (self.drop_last and len(chunk) < self.batch_size):
                return
            ratio = self.ratio_of_batch(self._batches)
            self._batches += 1
            self._in_epoch += 1
            yield [(int(i), ratio) for i in chunk]

    def set_epoch(self, epoch: int) -> None:
        """Forwarded to the inner sampler (DistributedSampler and LeRobot's need it)."""
        if hasattr(self.sampler, "set_epoch"):
            self.sampler.set_epoch(epoch)

    # -- resume -------------------------------------------------------------------------------
    def _capture(self) -> dict:
        """What is needed to regenerate this epoch's order later."""
        inner: Any = self.sampler  # any index sampler; its optional hooks are duck-typed
        if hasattr(inner, "state_dict") and hasattr(inner, "load_state_dict"):
            return {"kind": "state_dict", "state": inner.state_dict()}
        state: dict = {"kind": "rng", "torch": torch.random.get_rng_state()}
        if getattr(inner, "generator", None) is not None:
            state["generator"] = inner.generator.get_state()
        if hasattr(inner, "epoch"):
            state["epoch"] = inner.epoch
        return state

    def _restart_epoch(self) -> Iterator[int]:
        inner: Any = self.sampler
        saved = self._epoch_start
        if saved is None:
            return iter(inner)
        if saved["kind"] == "state_dict":
            inner.load_state_dict(saved["state"])
            return iter(inner)
        if "epoch" in saved:
            inner.set_epoch(saved["epoch"])
        if "generator" in saved:
            inner.generator.set_state(saved["generator"])
        current = torch.random.get_rng_state()
        torch.random.set_rng_state(saved["torch"])
        try:  # samplers draw their seed on the first element; take it under the saved state
            it = iter(inner)
            first = next(it, None)
        finally:
            torch.random.set_rng_state(current)
        return it if first is None else itertools.chain([first], it)

    def state_dict(self, step: int | None = None) -> dict:
        """The position to resume from (torch.save-able).

        Without ``step`` it is the batch after the last one *yielded*. A DataLoader
        prefetches batches, so pass the number of schedule steps the training loop has
        completed (``step``) to resume after the last batch actually *trained*.
        """
        batches, epoch, in_epoch = self._batches, self._epoch, self._in_epoch
        start = self._epoch_start
        if step is not None:
            batches = step * self.batches_per_step
            if batches > self._batches:
                raise ValueError(f"step {step} has not been sampled yet (at {self.step})")
            for number, first, captured in reversed(self._history):
                if first <= batches:
                    epoch, in_epoch, start = number + 1, batches - first, captured
                    break
            else:
                raise ValueError(f"step {step} is older than the last two epochs")
        if start is not None and in_epoch >= len(self):
            start, in_epoch = None, 0  # that epoch is finished: the next one starts fresh
        return {
            "batches": batches,
            "epoch": epoch,
            "in_epoch": in_epoch,
            "epoch_start": start,
            "batch_size": self.batch_size,
            "schedule": self.schedule.to_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue exactly where ``state`` was taken: the next ``iter()`` resumes mid-epoch."""
        if state.get("batch_size") != self.batch_size:
            raise ValueError(
                f"state was saved with batch_size {state.get('batch_size')}, "
                f"this sampler has {self.batch_size}"
            )
        if state.get("schedule") != self.schedule.to_dict():
            raise ValueError(
                f"state was saved with schedule {state.get('schedule')}, "
                f"this sampler has {self.schedule.to_dict()}"
            )
        self._batches = int(state["batches"])
        self._epoch = int(state["epoch"])
        self._in_epoch = int(state["in_epoch"])
        self._epoch_start = state["epoch_start"]
        self._resume = self._epoch_start is not None
        if self._resume:
            self._history = [(self._epoch - 1, self._batches - self._in_epoch, self._epoch_start)]

    def elements(self) -> ElementSampler:
        """A sampler yielding the same ``(index, ratio)`` pairs one by one, for loaders that
        batch themselves (``DataLoader(batch_size=..., sampler=...)``)."""
        return ElementSampler(self)


class ElementSampler(Sized):
    """The elements of a :class:`FrameSkipBatchSampler`'s batches, one by one."""

    def __init__(self, batches: FrameSkipBatchSampler) -> None:
        self.batches = batches

    def __iter__(self) -> Iterator[tuple[int, float]]:
        for batch in self.batches:
            yield from batch

    def __len__(self) -> int:
        n = len(self.batches.sampler)  # type: ignore[arg-type]
        size = self.batches.batch_size
        return (n // size) * size if self.batches.drop_last else n

    def set_epoch(self, epoch: int) -> None:
        self.batches.set_epoch(epoch)

    def state_dict(self) -> dict:
        return self.batches.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.batches.load_state_dict(state)
