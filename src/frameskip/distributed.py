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
from pathlib import Path

import numpy as np

from frameskip.cache import (
    SCORE_FIELDS,
    Cache,
    ScoringInputs,
    _locked,
    default_cache_path,
    find_matching,
    vac_key,
    vac_settings,
)
from frameskip.config import resolve_config
from frameskip.prune import check_ratio
from frameskip.scoring import FrameScores, score_batch
from frameskip.segments import Segments

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Group:
    """The process group a build runs in (``pg`` None means the default group)."""

    rank: int
    world_size: int
    pg: object | None = None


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
    """:meth:`frameskip.Cache.build` across the ranks of ``group``; same arguments.

    Every rank returns the same cache; a digest mismatch raises RuntimeError.
    """
    import torch
    import torch.distributed as dist

    from frameskip.sources import open_source

    source = open_source(source)
    cfg = resolve_config(kwargs.get("config"))
    ratios = sorted({check_ratio(r) for r in kwargs.get("ratios", (0.2,))} | {1.0})
    vac = vac_settings(kwargs.get("vac"))
    out = kwargs.get("out")
    path = Path(out) if out is not None else default_cache_path(source, cfg, vac)
    table = source.read_actions()
    details = source.fingerprint_details(table)

    # Rank 0 decides whether a matching cache already exists; everyone follows.
    reuse = torch.zeros(1, dtype=torch.int64)
    if group.rank == 0 and not kwargs.get("force"):
        with _locked(path):
            reuse[0] = int(find_matching(path, cfg, details, ratios, vac_key(vac)) is not None)
    dist.broadcast(reuse, src=0, group=group.pg)

    if not reuse.item():
        inputs = ScoringInputs.prepare(
            source, cfg, table, kwargs.get("annotations"), kwargs.get("gripper_dims")
        )
        bounds = shard_bounds(table.lengths, group.world_size)
        offsets = table.offsets
        lo, hi = int(bounds[group.rank]), int(bounds[group.rank + 1])
        vac_part = None
        if vac is not None:  # each rank decodes and encodes the frames of its own share
            from frameskip.visual.frames import FrameError
            from frameskip.visual.pipeline import compute_vac

            error = None
            try:
                vac_part = compute_vac(
                    source, table, vac, cfg, action_scale=inputs.action_scale, lo=lo, hi=hi
                )
            except (ValueError, FrameError) as err:  # e.g. strict mode: stop every rank
                error = str(err)
            failed = torch.tensor([int(error is not None)])
            dist.all_reduce(failed, op=dist.ReduceOp.MAX, group=group.pg)
            if failed.item():
                raise ValueError(error or "VAC failed on another rank (see its log)")
        local = _score_share(table, inputs, lo, hi, None if vac_part is None else vac_part.vac)
        # Shares have known sizes on every rank: pad to the largest and gather on rank 0.
        sizes = offsets[bounds[1:]] - offsets[bounds[:-1]]
        width = max(int(sizes.max()), 1)
        mine = torch.zeros((len(SCORE_FIELDS), width), dtype=torch.float64)
        mine[:, : local.shape[1]] = torch.from_numpy(local)
        gathered = (
            [torch.zeros_like(mine) for _ in range(group.world_size)] if group.rank == 0 else None
        )
        dist.gather(mine, gathered, dst=0, group=group.pg)
        shares = [None] * group.world_size if group.rank == 0 else None
        if vac is not None:
            summary = {k: getattr(vac_part, k) for k in ("failures", "frames_encoded", "seconds")}
            dist.gather_object(summary, shares, dst=0, group=group.pg)
        if group.rank == 0:
            merged = np.concatenate(
                [g[:, : int(n)].numpy() for g, n in zip(gathered, sizes)], axis=1
            )
            scores = _scores_from_rows(merged, table)
            Cache.build(
                source, **{**kwargs, "out": path, "force": True}, table=table, scores=scores
            )
    dist.barrier(group=group.pg)
    cache = Cache.load(path)
    _check_identical(cache, group)
    return cache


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
