"""Train the flow-matching policy for a fixed number of optimiser steps through FrameSkip.

Every variant — the full-frame baseline included — goes through the same code path:
``BatchedFrameSkipDataset`` (a ``FrameSkipDataset``) over the tensor dataset, a
``FrameSkipBatchSampler`` around a seeded ``RandomSampler`` and a ``RatioSchedule``
(``RatioSchedule.full_frame()`` for the baseline). Only the cache's retained frames and the
schedule differ between variants; the batch size, optimiser, learning-rate schedule,
initialisation (``seed``) and step budget are the same.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from frameskip_metaworld.config import TrainSpec
from frameskip_metaworld.data import (
    ChunkDataset,
    DemoArrays,
    batched_frameskip_dataset,
    passthrough,
)

logger = logging.getLogger(__name__)

LOSS_EVERY = 50


@dataclass
class TrainLog:
    """What a training run did.

    Attributes:
        steps: optimiser steps taken.  seconds: wall time of the loop.
        loss: mean loss of each block of ``LOSS_EVERY`` steps.
        ratio_steps: optimiser steps per retention ratio (``"0.2"``: n).
        distinct_frames: distinct dataset positions loaded, per ratio.
        frames_total: frames in the dataset.
    """

    steps: int = 0
    seconds: float = 0.0
    loss: list[float] = field(default_factory=list)
    ratio_steps: dict[str, int] = field(default_factory=dict)
    distinct_frames: dict[str, int] = field(default_factory=dict)
    frames_total: int = 0

    def to_dict(self) -> dict:
        return {
            "steps": self.steps,
            "seconds": self.seconds,
            "loss_every": LOSS_EVERY,
            "loss": self.loss,
            "final_loss": float(np.mean(self.loss[-4:])) if self.loss else None,
            "ratio_steps": self.ratio_steps,
            "distinct_frames": self.distinct_frames,
            "frames_total": self.frames_total,
        }


def build_policy(arrays: DemoArrays, spec: TrainSpec, seed: int):
    """A freshly initialised :class:`~frameskip_metaworld.policy.FlowPolicy` (seeded)."""
    import torch

    from frameskip_metaworld.policy import FlowPolicy

    torch.manual_seed(int(seed))
    if spec.policy == "image" and arrays.images is None:
        raise ValueError("the image policy needs the dataset's camera frames (none loaded)")
    return FlowPolicy(
        arrays.states.shape[1],
        arrays.actions.shape[1],
        len(arrays.tasks),
        chunk=spec.chunk,
        hidden=spec.hidden,
        layers=spec.layers,
        task_dim=spec.task_dim,
        state_stats=(arrays.states.mean(0), arrays.states.std(0)),
        action_stats=(arrays.actions.mean(0), arrays.actions.std(0)),
        image_size=arrays.images.shape[1] if spec.policy == "image" else 0,
    )


def lr_factor(step: int, steps: int, spec: TrainSpec) -> float:
    """Learning-rate multiplier at ``step`` of a ``steps`` run: ``cosine`` decays from 1 to
    0.1 over the run; ``constant`` ramps linearly over ``lr_warmup`` steps, then stays 1 (so
    a checkpoint does not depend on the budget)."""
    if spec.lr_schedule == "constant":
        return min(1.0, (step + 1) / spec.lr_warmup) if spec.lr_warmup > 0 else 1.0
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(step, steps) / max(steps, 1)))


def train_policy(
    arrays: DemoArrays,
    cache,
    schedule,
    spec: TrainSpec,
    *,
    steps: int,
    seed: int,
    base: ChunkDataset | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoints: Sequence[int] = (),
    on_checkpoint: Callable[[int, object], None] | None = None,
):
    """Train for exactly ``steps`` optimiser steps; returns ``(policy, TrainLog)``.

    ``on_checkpoint(step, policy)`` is called (policy in eval mode) after each step listed
    in ``checkpoints``; it must not touch the training generators (evaluation does not), so
    the run continues exactly as without it.

    Args:
        arrays: the dataset's frames.  cache: the variant's ``frameskip.Cache``.
        schedule: a ``RatioSchedule`` (its ratios must be in the cache).
        spec: optimiser and architecture settings.  seed: initialisation, sampler order and
            flow noise.  base: a prebuilt :class:`ChunkDataset` to reuse.
    """
    import torch
    from torch.utils.data import DataLoader, RandomSampler

    from frameskip.training import FrameSkipBatchSampler
    from frameskip.training.dataset import RATIO_KEY, REMAPPED_INDEX_KEY

    base = base if base is not None else ChunkDataset(arrays, spec.chunk)
    dataset = batched_frameskip_dataset(base, cache, schedule=schedule)
    sampler_gen = torch.Generator().manual_seed(int(seed))
    sampler = FrameSkipBatchSampler(
        RandomSampler(dataset, generator=sampler_gen),
        min(spec.batch_size, len(dataset)),
        schedule,
        dataset=dataset,
        drop_last=True,
    )
    loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=passthrough, num_workers=0)
    policy = build_policy(arrays, spec, seed)
    try:  # the fused CPU kernel is ~2x faster for a network this small
        opt = torch.optim.AdamW(
            policy.parameters(), lr=spec.lr, weight_decay=spec.weight_decay, fused=True
        )
    except (RuntimeError, TypeError):
        opt = torch.optim.AdamW(policy.parameters(), lr=spec.lr, weight_decay=spec.weight_decay)

    lr_sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: lr_factor(k, steps, spec))
    marks = {int(c) for c in checkpoints}
    noise_gen = torch.Generator().manual_seed(int(seed) + 7919)
    log = TrainLog(frames_total=len(dataset))
    seen: dict[float, set] = {}
    block: list[float] = []
    start = time.perf_counter()
    step = 0
    policy.train()
    for _epoch in itertools.count():
        for batch in loader:
            ratio = float(batch[RATIO_KEY][0])
            expected = float(schedule.ratio(step))
            if ratio != expected:
                raise RuntimeError(f"step {step}: batch ratio {ratio} != schedule {expected}")
            loss = policy.loss(
                batch["state"],
                batch["task"],
                batch["actions"],
                batch["action_pad"],
                noise_gen,
                image=batch.get("image"),
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if spec.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), spec.grad_clip)
            opt.step()
            lr_sched.step()
            key = f"{ratio:g}"
            log.ratio_steps[key] = log.ratio_steps.get(key, 0) + 1
            seen.setdefault(ratio, set()).update(batch[REMAPPED_INDEX_KEY].tolist())
            block.append(float(loss.detach()))
            if len(block) == LOSS_EVERY:
                log.loss.append(float(np.mean(block)))
                block = []
            step += 1
            if progress:
                progress(step, steps)
            if on_checkpoint and step in marks:
                policy.eval()
                on_checkpoint(step, policy)
                policy.train()
            if step >= steps:
                break
        if step >= steps:
            break
    if block:
        log.loss.append(float(np.mean(block)))
    log.steps = step
    log.seconds = time.perf_counter() - start
    log.distinct_frames = {f"{r:g}": len(s) for r, s in sorted(seen.items())}
    policy.eval()
    logger.debug("trained %d steps in %.1fs, final loss %.4f", step, log.seconds, log.loss[-1])
    return policy, log
