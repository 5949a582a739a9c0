"""Building a cache across the ranks of a ``torch.distributed`` job.

Under ``torchrun --nproc-per-node N``, each rank scores a contiguous share of the
episodes (balanced by frames), the shares are gathered on rank 0 through the process
group, rank 0 prunes every ratio and writes the cache, the ranks meet at a barrier, all of
them load it, and a digest of the loaded arrays is compared across ranks. The cache
directory must be visible to every rank (a shared filesystem, or one node).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from frameskip.cache.build import (
    BuildRequest,
    ScoringInputs,
    find_matching,
    remove_debris,
    vac_key,
    write_from_scores,
)
from frameskip.cache.format import SCORE_FIELDS
from frameskip.cache.store import BuildTimings, Cache
from frameskip.fileio import locked
from frameskip.scoring import FrameScores, score_batch
from frameskip.segments import Segments

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Group:
    """The process group a build runs in (``pg`` None means the default group)."""

    rank: int
    world_size: int
    pg: Any = None


@contextlib.contextmanager
def world() -> Iterator[Group | None]:
    """The current distributed group, initialising one from torchrun's environment.

    Yields None for a single process. A group this function creates (gloo: scoring runs
    on CPUs) is destroyed on exit; an already initialised one is used as is.
    """
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        yield None
        return
    import torch.distributed as dist

    created = False
    if not dist.is_initialized():
        dist.init_process_group(backend="gloo")
        created = True
    try:
        yield Group(rank=dist.get_rank(), world_size=dist.get_world_size())
    finally:
        if created:
            dist.destroy_process_group()


def shard_bounds(lengths: np.ndarray, world_size: int) -> np.ndarray:
    """Episode boundaries (world_size + 1,) splitting episodes into contiguous, frame-balanced
    shares; a share may be empty when there are fewer episodes than ranks."""
    cum = np.concatenate([[0], np.cumsum(lengths)])
    targets = cum[-1] * np.arange(world_size + 1) / world_size
    upper = np.minimum(np.searchsorted(cum, targets, side="left"), lengths.size)
    lower = np.maximum(upper - 1, 0)
    nearer_lower = (targets - cum[lower]) < (cum[upper] - targets)
    bounds = np.where(nearer_lower, lower, upper)  # the episode boundary nearest each target
    bounds[0], bounds[-1] = 0, lengths.size
    return np.maximum.accumulate(bounds)


def build_cache(source, *, group: Group, **kwargs) -> Cache:
    """:func:`frameskip.cache.build_cache` across the ranks of ``group``; same arguments.

    Every rank returns the same cache, whose manifest equals a single-process build's
    (VAC encoder, failures, frames encoded); a digest mismatch raises RuntimeError.
    """
    import torch
    import torch.distributed as dist

    req = BuildRequest.resolve(
        source,
        config=kwargs.get("config"),
        ratios=kwargs.get("ratios", (0.2,)),
        vac=kwargs.get("vac"),
        out=kwargs.get("out"),
    )
    table = req.table

    # Rank 0 decides whether a matching cache already exists; everyone follows.
    reuse = torch.zeros(1, dtype=torch.int64)
    if group.rank == 0 and not kwargs.get("force"):
        with locked(req.path):
            remove_debris(req.path)
            found = find_matching(req.path, req.config, req.details, req.ratios, vac_key(req.vac))
            reuse[0] = int(found is not None)
    dist.broadcast(reuse, src=0, group=group.pg)

    if not reuse.item():
        inputs = ScoringInputs.prepare(
            req.source, req.config, table, kwargs.get("annotations"), kwargs.get("gripper_dims")
        )
        bounds = shard_bounds(table.lengths, group.world_size)
        lo, hi = int(bounds[group.rank]), int(bounds[group.rank + 1])
        vac_part = _vac_share(req, inputs, lo, hi, group) if req.vac is not None else None
        local = _score_share(table, inputs, lo, hi, None if vac_part is None else vac_part.vac)
        merged = _gather_rows(local, table, bounds, group)
        shares = _gather_vac(vac_part, group) if req.vac is not None else None
        if group.rank == 0:
            scores = _scores_from_rows(merged, table)
            with locked(req.path):
                write_from_scores(req, inputs, scores, merge_vac_shares(shares), BuildTimings())
    dist.barrier(group=group.pg)
    cache = Cache.load(req.path)
    _check_identical(cache, group)
    return cache


def _vac_share(req: BuildRequest, inputs: ScoringInputs, lo: int, hi: int, group: Group):
    """This rank decodes and encodes the frames of episodes [lo, hi); a failure on any rank
    (e.g. strict mode) stops every rank with its message."""
    import torch
    import torch.distributed as dist

    from frameskip.visual.frames import FrameError
    from frameskip.visual.pipeline import compute_vac

    error, part = None, None
    try:
        part = compute_vac(
            req.source,
            req.table,
            req.vac,
            req.config,
            action_scale=inputs.action_scale,
            lo=lo,
            hi=hi,
        )
    except (ValueError, FrameError) as err:
        error = str(err)
    failed = torch.tensor([int(error is not None)])
    dist.all_reduce(failed, op=dist.ReduceOp.MAX, group=group.pg)
    if failed.item():
        raise ValueError(error or "VAC failed on another rank (see its log)")
    return part


def _gather_rows(local: np.ndarray, table, bounds: np.ndarray, group: Group):
    """Gather every rank's (fields, frames) score rows on rank 0, in episode order."""
    import torch
    import torch.distributed as dist

    offsets = table.offsets
    sizes = offsets[bounds[1:]] - offsets[bounds[:-1]]
    width = max(int(sizes.max()), 1)  # shares have known sizes: pad to the largest
    mine = torch.zeros((len(SCORE_FIELDS), width), dtype=torch.float64)
    mine[:, : local.shape[1]] = torch.from_numpy(local)
    gathered = (
        [torch.zeros_like(mine) for _ in range(group.world_size)] if group.rank == 0 else None
    )
    dist.gather(mine, gathered, dst=0, group=group.pg)
    if gathered is None:  # not rank 0
        return None
    return np.concatenate([g[:, : int(n)].numpy() for g, n in zip(gathered, sizes)], axis=1)


def _gather_vac(part, group: Group) -> list[dict] | None:
    """Every rank's VAC record (encoder, failures, frames encoded, seconds) on rank 0."""
    import torch.distributed as dist

    summary = {k: getattr(part, k) for k in ("encoder", "failures", "frames_encoded", "seconds")}
    shares: list[Any] | None = [None] * group.world_size if group.rank == 0 else None
    dist.gather_object(summary, shares, dst=0, group=group.pg)
    return shares


def merge_vac_shares(shares: list[dict] | None):
    """One VAC record from the ranks' shares, as a single process would have written it:
    failures in episode order, frames encoded and seconds summed, the encoder of the first
    rank that encoded anything."""
    if shares is None:
        return None
    from frameskip.visual.pipeline import VACResult

    seconds: dict = {}
    for share in shares:
        for key, value in share["seconds"].items():
            seconds[key] = seconds.get(key, 0.0) + value
    encoder: dict = next((s["encoder"] for s in shares if s["encoder"]), {})
    return VACResult(
        vac=np.zeros(0),
        failures=[f for s in shares for f in s["failures"]],
        encoder=dict(encoder),
        frames_encoded=sum(s["frames_encoded"] for s in shares),
        seconds=seconds,
    )


def _score_share(table, inputs: ScoringInputs, lo: int, hi: int, vac=None) -> np.ndarray:
    """Scores of episodes [lo, hi) as a (fields, frames) float64 array."""
    offsets = table.offsets
    a, b = int(offsets[lo]), int(offsets[hi])
    if hi <= lo:
        return np.zeros((len(SCORE_FIELDS), 0))
    segments = Segments.from_lengths(table.lengths[lo:hi], table.episode_indices[lo:hi])
    kw = inputs.kwargs(table)
    scores = score_batch(
        table.actions[a:b],
        segments,
        vac_raw=vac,
        gripper_dims=kw["gripper_dims"],
        tpi_prior=kw["tpi_prior"],
        config=kw["config"],
        action_scale_=kw["action_scale"],
    )
    return np.stack([np.asarray(getattr(scores, f), dtype=np.float64) for f in SCORE_FIELDS])


def _scores_from_rows(rows: np.ndarray, table) -> FrameScores:
    segments = Segments.from_lengths(table.lengths, table.episode_indices)
    fields = {f: rows[i].copy() for i, f in enumerate(SCORE_FIELDS)}
    fields["transitions"] = fields["transitions"].astype(bool)
    return FrameScores(segments=segments, **fields)


def cache_digest(cache: Cache) -> bytes:
    """blake2b over every array of a loaded cache, in a fixed order."""
    h = hashlib.blake2b(digest_size=32)
    for arr in (cache.episodes, cache.lengths, cache.global_from):
        h.update(np.ascontiguousarray(arr).tobytes())
    for name in SCORE_FIELDS:
        h.update(np.ascontiguousarray(cache.all_scores()[name]).tobytes())
    for ratio in cache.ratios:
        view = cache.view(ratio)
        h.update(repr(ratio).encode())
        h.update(np.ascontiguousarray(view.indices).tobytes())
        h.update(np.ascontiguousarray(view.offsets).tobytes())
    return h.digest()


def _check_identical(cache: Cache, group: Group) -> None:
    import torch
    import torch.distributed as dist

    digest = torch.tensor(list(cache_digest(cache)), dtype=torch.uint8)
    everyone = [torch.zeros_like(digest) for _ in range(group.world_size)]
    dist.all_gather(everyone, digest, group=group.pg)
    if any(not torch.equal(d, everyone[0]) for d in everyone):
        differing = [r for r, d in enumerate(everyone) if not torch.equal(d, everyone[0])]
        raise RuntimeError(
            f"cache {cache.path} differs between ranks (ranks {differing} disagree with rank 0); "
            "is the cache directory on a filesystem every rank sees?"
        )
