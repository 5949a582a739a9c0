"""End-to-end cache build on a synthetic LeRobot v3.0 dataset, load time, worker memory.

Writes a LeRobot v3.0 dataset (pyarrow, no video) of about 2 million frames, then measures
in one run:

- the raw reference: ``pyarrow.parquet.read_table`` of the action column plus numpy;
- ``Cache.build`` end to end (read + fingerprint + score + prune 7 ratios + write), with
  the share of time spent reading, scoring and writing (median of repeats);
- ``Cache.load`` time (memory-mapped);
- the anonymous (heap) memory each extra worker process adds when it opens the cache and
  touches every array, against workers that copy the same arrays into their heap.

    python benchmarks/bench_cache.py [--frames 2000000] [--workers 4]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from frameskip.cache import Cache
from frameskip.testing import make_set, write_lerobot_v30_dataset

RATIOS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)


def anonymous_kib() -> int:
    """Anonymous resident memory of this process (heap, not file pages), KiB.

    Memory-mapped cache files live in the shared page cache; what a worker really adds is
    the anonymous memory it allocates.
    """
    for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
        if line.startswith("Anonymous:"):
            return int(line.split()[1])
    raise RuntimeError("no Anonymous line in /proc/self/smaps_rollup")


def _worker(path: str, copy: bool, queue) -> None:
    before = anonymous_kib()
    cache = Cache.load(path)
    arrays = [*cache.all_scores().values(), *(cache._frames[r] for r in cache.ratios)]
    if copy:
        arrays = [np.array(a) for a in arrays]
    checksum = sum(float(np.asarray(a[::512], dtype=np.float64).sum()) for a in arrays)
    for a in arrays:  # touch every page
        np.asarray(a).view(np.uint8)[::4096].sum()
    queue.put((anonymous_kib() - before, checksum))


def worker_memory(path: Path, workers: int, copy: bool) -> list[int]:
    ctx = mp.get_context("spawn")  # fresh processes: no inherited heap to reuse
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(str(path), copy, queue)) for _ in range(workers)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=300) for _ in procs]
    for p in procs:
        p.join()
    return [kib for kib, _ in results]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2_000_000)
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    n_traj = max(1, round(args.frames / 230))
    data = make_set(n_traj, min_len=60, max_len=400, seed=0)
    trajectories = [data.trajectory(i) for i in range(n_traj)]
    with tempfile.TemporaryDirectory() as tmp:
        root = write_lerobot_v30_dataset(Path(tmp) / "ds", trajectories, episodes_per_file=1000)
        n_frames = int(data.lengths.sum())
        files = sorted((root / "data").rglob("*.parquet"))
        size_mb = sum(f.stat().st_size for f in files) / 1e6

        raw = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            table = pq.read_table(files, columns=["action", "episode_index"])
            col = table.column("action").combine_chunks()
            np.asarray(col.values).reshape(len(col), -1).astype(np.float64)
            raw.append(time.perf_counter() - start)

        builds = []
        for i in range(args.repeats):
            start = time.perf_counter()
            cache = Cache.build(root, ratios=RATIOS, out=Path(tmp) / "cache", force=i > 0)
            total = time.perf_counter() - start
            builds.append((total, cache.timings))
        total = statistics.median(b[0] for b in builds)
        med = lambda name: statistics.median(getattr(b[1], name) for b in builds)  # noqa: E731
        read, score, write = med("read"), med("score"), med("write")
        loads = []
        for _ in range(5):
            start = time.perf_counter()
            Cache.load(Path(tmp) / "cache")
            loads.append(time.perf_counter() - start)
        mapped = worker_memory(Path(tmp) / "cache", args.workers, copy=False)
        copied = worker_memory(Path(tmp) / "cache", args.workers, copy=True)
        cache_mb = sum(f.stat().st_size for f in (Path(tmp) / "cache").rglob("*.npy")) / 1e6

    print(
        f"dataset   : {n_traj} episodes, {n_frames:,} frames, {len(files)} parquet files "
        f"({size_mb:.0f} MB); cache {cache_mb:.0f} MB"
    )
    print(f"raw read  : {statistics.median(raw) * 1000:8.1f} ms  (pyarrow action column -> numpy)")
    print(
        f"build     : {total * 1000:8.1f} ms  {n_frames / total / 1e6:6.2f} M frames/s "
        f"end to end (target >= 2 M frames/s: {n_frames / total / 2e6:.2f}x)"
    )
    extra = {
        k: statistics.median(b[1].extra.get(k, 0.0) for b in builds) for k in ("prepare", "load")
    }
    other = max(total - read - score - write - sum(extra.values()), 0.0)
    for name, t in (
        ("read+fingerprint", read),
        ("prepare", extra["prepare"]),
        ("score+prune", score),
        ("write", write),
        ("load", extra["load"]),
        ("other", other),
    ):
        print(f"  {name:16s}: {t * 1000:8.1f} ms  {t / total:6.1%}")
    print(f"read vs raw pyarrow: {read / statistics.median(raw):.2f}x (includes the fingerprint)")
    print(f"load      : {statistics.median(loads) * 1000:8.2f} ms median of 5 (target < 200 ms)")
    print(
        f"worker extra heap, memory-mapped: {statistics.median(mapped) / 1024:7.1f} MiB each "
        f"(copied arrays: {statistics.median(copied) / 1024:7.1f} MiB each)"
    )


if __name__ == "__main__":
    main()
