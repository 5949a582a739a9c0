"""FrameSkip's selection in a plain PyTorch training loop, from exported columns alone.

`frameskip export DATASET --cache CACHE --out NEW` writes one keep flag per cached ratio into
the dataset (`frameskip.keep_r0.2`, ...). This file needs only numpy, pyarrow and torch: it
reads those flags and yields batches of dataset positions the way FrameSkip's sampler and
dataset would, with no FrameSkip code:

- the schedule: `warmup_steps` full-frame batches, then cycles of `pruned_batches` batches at
  the pruned ratio and `full_batches` full-frame ones (5:1 by default);
- in a pruned batch, every position drawn by the inner sampler is replaced by the first
  retained frame at or after it in the same episode (the last retained one past the end).

    python examples/sampler_from_columns.py NEW --ratio 0.2 --batch-size 8 --steps 12
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch


def read_keep(root: str | Path, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """``(episode_index, keep)`` per frame, (N,) each, in global index order 0..N-1."""
    column = f"frameskip.keep_r{ratio:g}"
    files = sorted(Path(root, "data").glob("*/*.parquet"))
    table = pa.concat_tables(
        pq.read_table(f, columns=["index", "episode_index", column]) for f in files
    )
    table = table.take(pc.sort_indices(table, [("index", "ascending")]))
    index = table.column("index").to_numpy()
    if not np.array_equal(index, np.arange(index.size)):
        raise ValueError(f"{root}: the index column is not 0..N-1")
    keep = table.column(column)
    if pa.types.is_list(keep.type) or pa.types.is_fixed_size_list(keep.type):
        keep = pc.list_flatten(keep)
    return table.column("episode_index").to_numpy(), keep.to_numpy(zero_copy_only=False)


def remap_table(episodes: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(N,) the frame each position trains on: the first kept frame >= it in its episode,
    else the episode's last kept frame."""
    n = keep.size
    out = np.empty(n, dtype=np.int64)
    bounds = np.flatnonzero(np.r_[True, episodes[1:] != episodes[:-1], True])
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        kept = lo + np.flatnonzero(keep[lo:hi])
        if kept.size == 0:
            raise ValueError(f"episode {episodes[lo]} keeps no frame")
        pos = np.minimum(np.searchsorted(kept, np.arange(lo, hi)), kept.size - 1)
        out[lo:hi] = kept[pos]
    return out


class ColumnBatchSampler:
    """Batches of dataset positions with FrameSkip's schedule and remap (see the module
    docstring). ``sampler`` yields positions (RandomSampler, DistributedSampler, ...);
    batches are counted across epochs."""

    def __init__(
        self,
        sampler: Iterable[int],
        batch_size: int,
        remap: np.ndarray,
        *,
        warmup_steps: int,
        pruned_batches: int = 5,
        full_batches: int = 1,
        drop_last: bool = False,
    ) -> None:
        self.sampler, self.batch_size, self.remap = sampler, batch_size, remap
        self.warmup, self.pruned, self.full = warmup_steps, pruned_batches, full_batches
        self.drop_last = drop_last
        self.batches = 0

    def is_pruned(self, n: int) -> bool:
        after = n - self.warmup
        return after >= 0 and after % (self.pruned + self.full) < self.pruned

    def _emit(self, batch: list[int]) -> list[int]:
        pruned = self.is_pruned(self.batches)
        self.batches += 1
        return [int(self.remap[i]) for i in batch] if pruned else batch

    def __iter__(self) -> Iterator[list[int]]:
        batch: list[int] = []
        for i in self.sampler:
            batch.append(int(i))
            if len(batch) == self.batch_size:
                yield self._emit(batch)
                batch = []
        if batch and not self.drop_last:
            yield self._emit(batch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", help="a dataset written by `frameskip export`")
    parser.add_argument("--ratio", type=float, default=0.2)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--warmup-steps", type=int, default=2)
    parser.add_argument("--steps", type=int, default=12)
    args = parser.parse_args()
    episodes, keep = read_keep(args.dataset, args.ratio)
    remap = remap_table(episodes, keep)
    sampler = torch.utils.data.RandomSampler(
        range(keep.size), generator=torch.Generator().manual_seed(0)
    )
    batches = ColumnBatchSampler(sampler, args.batch_size, remap, warmup_steps=args.warmup_steps)
    for step, batch in zip(range(args.steps), batches):
        kind = "pruned" if batches.is_pruned(step) else "full  "
        print(f"step {step:3d} {kind} distinct kept frames {len(set(batch)):3d}: {batch[:6]} ...")
    # with a LeRobotDataset: DataLoader(dataset, batch_sampler=ColumnBatchSampler(...))


if __name__ == "__main__":
    main()
