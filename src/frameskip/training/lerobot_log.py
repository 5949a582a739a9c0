"""What ``frameskip-lerobot-train`` tells the user: the start summary and the periodic fields.

* :func:`start_lines`: at start, the cache, preset, pruned ratio, retained frames, warmup and
  schedule (and the batch the schedule counts).
* :class:`TrainingProgress`: the frames FrameSkip has fed the run, batch by batch (in the
  sampler, so on the main process it covers every rank's batches: accelerate hands each rank
  its share of one stream); :meth:`TrainingProgress.fields` at a step gives the view of the
  last trained step and the share of the training dataset's distinct frames loaded so far.
  On ``--resume`` :meth:`TrainingProgress.replay` re-derives the frames of the steps already
  trained from the sampler's order (a pure function of seed and epoch), so the share
  continues where it stopped.
* :func:`tracker_class`: LeRobot's ``MetricsTracker`` with those fields appended to its log
  line (``fs_view:0.20 fs_seen:41.3%``) and to its dictionary (hence to W&B, as
  ``train/frameskip_view`` and ``train/frameskip_seen``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from frameskip.training.schedule import RatioSchedule

logger = logging.getLogger(__name__)

VIEW_KEY = "frameskip_view"
SEEN_KEY = "frameskip_seen"


def schedule_text(schedule: RatioSchedule) -> str:
    """One line: warmup steps at full frames, then the repeating pattern."""
    warmup = f"{schedule.warmup_steps} warmup steps at the full view, then "
    if schedule.pruned_ratio == 1.0:
        return "every step at the full view (full-frame baseline)"
    pattern = f"{schedule.pruned_batches} pruned : {schedule.full_batches} full-frame steps"
    if schedule.full_batches == 0:
        pattern = "every step pruned"
    return warmup + pattern


def start_lines(
    cache: Any, dataset: Any, schedule: RatioSchedule, batch_size: int, processes: int
) -> list[str]:
    """The start summary: cache path and generation, preset, pruned ratio with the frames
    the view retains of this training dataset (``dataset.remap_index``), warmup, schedule."""
    ratio = float(schedule.pruned_ratio)
    n = len(dataset)
    kept = n if ratio == 1.0 else int(np.unique(dataset.remap_index(np.arange(n), ratio)).size)
    return [
        f"FrameSkip: cache {cache.path} (generation {cache.generation}), "
        f"preset {cache.config.preset}",
        f"FrameSkip: pruned ratio {ratio:g}: {kept:,} of {n:,} training frames retained "
        f"({kept / max(1, n):.1%})",
        f"FrameSkip: schedule {schedule_text(schedule)}; a step is {batch_size} x "
        f"{processes} process(es) samples",
    ]


def announcing(
    make: Callable, settings: dict, schedule: RatioSchedule, processes: int, is_main: Callable
) -> Callable:
    """``make`` (``cfg -> (FrameSkipDataset, eval dataset)``) that also keeps the training
    dataset in ``settings["dataset"]`` and logs :func:`start_lines` on the main process."""

    def make_train_eval_datasets(cfg):
        dataset, eval_dataset = make(cfg)
        settings["dataset"] = dataset
        if is_main():
            for line in start_lines(dataset.cache, dataset, schedule, cfg.batch_size, processes):
                logger.info(line)
        return dataset, eval_dataset

    return make_train_eval_datasets


def progress_for(dataset: Any, schedule: RatioSchedule, processes: int) -> TrainingProgress:
    """The :class:`TrainingProgress` of a ``FrameSkipDataset`` trained on by ``processes``
    ranks sharing one sampler stream."""
    return TrainingProgress(schedule, len(dataset), dataset.remap_index, processes)


class TrainingProgress:
    """Distinct training frames loaded so far, and the view per step.

    ``record(n, batch)`` takes the n-th batch of the sampler stream (0-based, counted across
    epochs, ``batches_per_step`` of them per step) as ``(position, ratio)`` elements; the
    frame actually loaded is ``remap(positions, ratio)`` (dataset positions). Batches are
    folded into the seen set only when their step has been trained (:meth:`fields` at
    ``step``), so a DataLoader that prefetches does not run the share ahead.
    """

    def __init__(
        self,
        schedule: RatioSchedule,
        num_frames: int,
        remap: Callable[[np.ndarray, float], np.ndarray],
        batches_per_step: int = 1,
    ) -> None:
        if num_frames < 1 or batches_per_step < 1:
            raise ValueError(
                f"num_frames and batches_per_step must be >= 1, got {num_frames}, "
                f"{batches_per_step}"
            )
        self.schedule = schedule
        self.remap = remap
        self.batches_per_step = batches_per_step
        self.seen = np.zeros(num_frames, dtype=bool)
        self._pending: list[tuple[int, np.ndarray, float]] = []

    def record(self, n: int, batch: Sequence[tuple[int, float]]) -> None:
        positions = np.fromiter((int(i) for i, _ in batch), dtype=np.int64, count=len(batch))
        ratio = float(batch[0][1]) if batch else 1.0
        self._pending.append((int(n), positions, ratio))

    def _fold(self, step: int) -> None:
        limit = step * self.batches_per_step
        keep = []
        for n, positions, ratio in self._pending:
            if n < limit:
                self.seen[self.remap(positions, ratio)] = True
            else:
                keep.append((n, positions, ratio))
        self._pending = keep

    def seen_share(self, step: int) -> float:
        """Share of the training frames loaded by the first ``step`` steps (those recorded)."""
        self._fold(step)
        return float(np.count_nonzero(self.seen) / self.seen.size)

    def view(self, step: int) -> float:
        """Ratio of the last trained step (step ``step - 1``); 1.0 before any."""
        return float(self.schedule.ratio(step - 1)) if step > 0 else 1.0

    def fields(self, step: int) -> dict[str, float]:
        return {VIEW_KEY: self.view(step), SEEN_KEY: self.seen_share(step)}

    def replay(self, sampler: Any, batch_size: int, batches: int) -> None:
        """Record the first ``batches`` batches of ``sampler``'s stream again, epoch by epoch
        from epoch 0 (LeRobot's ``EpisodeAwareSampler``: ``state_dict`` / ``load_state_dict``
        with ``{"epoch", "start_index"}``, one epoch per ``iter``); the sampler's own state
        is restored afterwards."""
        saved = sampler.state_dict()
        per_epoch = math.ceil(len(sampler) / batch_size)
        try:
            n, epoch = 0, 0
            while n < batches:
                sampler.load_state_dict({"epoch": epoch, "start_index": 0})
                order = np.fromiter(iter(sampler), dtype=np.int64)
                for k in range(min(per_epoch, batches - n)):
                    chunk = order[k * batch_size : (k + 1) * batch_size]
                    ratio = float(self.schedule.ratio_for_batch((n + k) // self.batches_per_step))
                    self._pending.append((n + k, chunk, ratio))
                n += min(per_epoch, batches - n)
                epoch += 1
        finally:
            sampler.load_state_dict(saved)


def progress_text(fields: dict[str, float]) -> str:
    """``fs_view:0.20 fs_seen:41.3%`` (``full`` for the full view)."""
    view = fields[VIEW_KEY]
    shown = "full" if view == 1.0 else f"{view:.2f}"
    return f"fs_view:{shown} fs_seen:{fields[SEEN_KEY]:.1%}"


def tracker_class(base: type, progress: Callable[[], TrainingProgress | None]) -> type:
    """A subclass of LeRobot's ``MetricsTracker`` (``base``) whose training tracker (the one
    with LeRobot's ``update_s`` meter) appends :meth:`TrainingProgress.fields` at its step to
    ``str()`` and ``to_dict()``; ``progress()`` returns the run's progress, or None before
    the sampler exists (then nothing is added). Other trackers (evaluation) are unchanged."""

    class FrameSkipMetricsTracker(base):
        def _frameskip(self) -> dict[str, float] | None:
            current = progress()
            if current is None or "update_s" not in self.metrics:
                return None
            return current.fields(int(self.steps))

        def __str__(self) -> str:
            fields = self._frameskip()
            text = super().__str__()
            return text if fields is None else f"{text} {progress_text(fields)}"

        def to_dict(self, use_avg: bool = True) -> dict:
            out = super().to_dict(use_avg)
            fields = self._frameskip()
            return out if fields is None else {**out, **fields}

    return FrameSkipMetricsTracker
