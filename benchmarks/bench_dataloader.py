"""Overhead of ``FrameSkipDataset`` on a real ``LeRobotDataset``, against the unwrapped base.

Builds two LeRobot v3.0 datasets in a temporary directory, each with a cache at ratios 0.2
and 1.0:

- ``video+delta``: made by the real ``lerobot`` (``make_lerobot_demo_dataset``, 8 episodes,
  AV1 video, 64 px), opened with ``delta_timestamps`` of 8 actions and 2 camera frames;
- ``novideo+delta``: a larger pyarrow-written dataset (200 synthetic episodes of 100..300
  frames), opened with ``delta_timestamps`` of 8 actions.

On one fixed, seeded random index sequence per dataset it times, in items/s:

- ``unwrapped (same indices)``: ``base[i]``, the reference;
- ``unwrapped (remapped indices)``: ``base[j]`` with ``j = ds.remap_index(i, 0.2)``
  precomputed: the frames the wrapper loads at r = 0.2, whose cost may differ from frame
  i's (video seeks, fewer distinct frames);
- ``wrapped r=0.2`` and ``wrapped r=1.0``: ``ds[(i, r)]``.

The paths are interleaved: each repeat walks the sequence in blocks of ``--block`` indices
and runs every path on the block, in a fresh random order per block, so that the machine's
drift hits all paths alike. items/s is the median over repeats; a ratio is the median over
all blocks of the paired per-block speed ratio (robust to bursts of load from other
processes), and "vs same frames" (r = 0.2 against the remapped sequence, r = 1.0 against
the plain one) is the wrapper's own overhead, also given as extra microseconds per item.
Targets: >= 0.98 of unwrapped with video, >= 0.90 without.

The same comparison runs through a real ``torch.utils.data.DataLoader`` (2 persistent
workers, batch size 16, whole epochs interleaved in a random order per round, ratios the
median of the per-round paired ratios), where the wrapper's batched ``__getitems__`` is
what the workers call: the wrapper at r = 1.0 against a plain loader over the same
indices, and the wrapper at r = 0.2 against a plain loader over the frames it loads (the
remapped indices, batch by batch), both without metadata (the default), and once more at
r = 0.2 with the one-tensor metadata on. Target: >= 0.98 of the plain loader for both
datasets, at both ratios. Beside items/s it gives the ratio of items per CPU-second (this
process and its workers, all threads), which other processes' load disturbs far less.

Finally the cost of ``remap_index`` alone (scalar, and vectorised over 1M indices) and of
the wrapper's ``__getitem__`` around a base that does nothing, also on in-memory caches of
larger datasets (``--scaling-episodes``), since the scalar remap's cost may grow with the
number of retained frames.

    python benchmarks/bench_dataloader.py [--items 2000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

PRUNED = 0.2
RATIOS = (PRUNED, 1.0)
CAMERA = "observation.images.front"
BATCH = 16
WORKERS = 2
SCHEDULE = {"warmup_steps": 0, "pruned_ratio": PRUNED, "pruned_batches": 5, "full_batches": 1}
TARGETS = {"video+delta": 0.98, "novideo+delta": 0.90}
SAME, REMAPPED = "unwrapped (same indices)", "unwrapped (remapped indices)"
WRAPPED, WRAPPED_FULL = f"wrapped r={PRUNED}", "wrapped r=1.0"
L_SAME, L_LOADED = "unwrapped (same indices)", f"unwrapped (frames loaded at r={PRUNED})"
L_FULL, L_PRUNED, L_META = "wrapped r=1.0", f"wrapped r={PRUNED}", f"wrapped r={PRUNED} + metadata"
LOADER_TARGET = 0.98


def offline_environment(base: Path) -> None:
    """Keep every Hugging Face / LeRobot cache under ``base``, offline (before imports)."""
    from frameskip.testing.environment import offline_hub_env

    os.environ.update(offline_hub_env(base))


@contextlib.contextmanager
def quiet_stderr() -> Iterator[None]:
    """Send file descriptor 2 (ffmpeg / lerobot chatter) to /dev/null for the block."""
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(devnull)
        os.close(saved)


def drop_parent_decoders() -> None:
    """Close the video decoders this process opened, before DataLoader workers fork.

    lerobot keeps torchcodec decoders in a module-level cache; a forked worker inheriting
    an open one shares its file offset with the parent and its siblings and reads corrupt
    packets. A training script does not decode in the parent; the direct timings here do.
    """
    from lerobot.datasets import video_utils

    cache = getattr(video_utils, "_default_decoder_cache", None)
    if cache is not None:
        cache.clear()


class NullBase:
    """A base dataset returning an empty dict: isolates the wrapper's own cost."""

    def __init__(self, length: int) -> None:
        self.length = length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        return {}


# -- timing helpers ---------------------------------------------------------------------------


def interleaved_blocks(
    paths: dict[str, tuple[Callable, list]], repeats: int, block: int, seed: int
) -> tuple[dict[str, list[float]], dict[str, np.ndarray]]:
    """Run all paths on each block of indices, in a random order per block.

    Returns items/s of every path per repeat and its seconds per item in every block (the
    blocks of all repeats, aligned across paths).
    """
    rng = np.random.default_rng(seed)
    names = list(paths)
    n = min(len(idx) for _, idx in paths.values())
    rates: dict[str, list[float]] = {name: [] for name in names}
    blocks: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        elapsed = dict.fromkeys(names, 0.0)
        for lo in range(0, n, block):
            for p in rng.permutation(len(names)):
                fetch, indices = paths[names[p]]
                chunk = indices[lo : lo + block]
                start = time.perf_counter()
                for i in chunk:
                    fetch(i)
                took = time.perf_counter() - start
                elapsed[names[p]] += took
                blocks[names[p]].append(took / len(chunk))
        for name in names:
            rates[name].append(n / elapsed[name])
    return rates, {name: np.asarray(v) for name, v in blocks.items()}


def block_ratio(path: np.ndarray, ref: np.ndarray) -> float:
    """Median over blocks of the speed of ``path`` relative to ``ref`` on the same block."""
    return float(np.median(ref / path))


def block_extra_us(path: np.ndarray, ref: np.ndarray) -> float:
    """Median over blocks of the extra time per item of ``path`` over ``ref``."""
    return float(np.median(path - ref)) * 1e6


def loader_items_per_second(loader) -> float:
    start = time.perf_counter()
    n = 0
    for batch in loader:
        n += len(batch["index"])
    return n / (time.perf_counter() - start)


def cpu_seconds(loader) -> float:
    """CPU time (user + system, all threads) used so far by this process and the loader's
    workers; it depends far less than wall time on what other processes run."""
    ticks = os.sysconf("SC_CLK_TCK")
    total = sum(os.times()[:2])
    for worker in getattr(getattr(loader, "_iterator", None), "_workers", []):
        with open(f"/proc/{worker.pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / ticks
    return total


def interleaved_rounds(loaders: dict, repeats: int, seed: int) -> tuple[dict, dict]:
    """items/s and items per CPU-second of one epoch of every loader per round, in a random
    order per round."""
    rng = np.random.default_rng(seed)
    names = list(loaders)
    results: dict[str, list[float]] = {name: [] for name in names}
    per_cpu: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        for p in rng.permutation(len(names)):
            loader = loaders[names[p]]
            cpu = cpu_seconds(loader)
            results[names[p]].append(loader_items_per_second(loader))
            items = loader_epoch_items(loader)
            per_cpu[names[p]].append(items / max(cpu_seconds(loader) - cpu, 1e-9))
    return results, per_cpu


def loader_epoch_items(loader) -> int:
    return sum(len(b) for b in loader.batch_sampler)


def paired_ratio(a: list[float], b: list[float]) -> float:
    return statistics.median(x / y for x, y in zip(a, b))


def extra_us(a: list[float], b: list[float]) -> float:
    """Median extra time per item of path a over path b, from paired items/s."""
    return statistics.median((1 / x - 1 / y) * 1e6 for x, y in zip(a, b))


def spread(values: list[float]) -> float:
    return (max(values) - min(values)) / statistics.median(values)


def median_block_us(call: Callable[[int], object], indices: np.ndarray, block: int = 100) -> float:
    """Median over blocks of ``block`` back-to-back calls of the time per call, in us."""
    values = indices.tolist()
    times = []
    for lo in range(0, len(values) - block + 1, block):
        chunk = values[lo : lo + block]
        start = time.perf_counter()
        for i in chunk:
            call(i)
        times.append((time.perf_counter() - start) / block)
    return statistics.median(times) * 1e6


def loader_epoch(args) -> int:
    """Indices per DataLoader epoch: whole schedule cycles, so every epoch has the same ratios."""
    cycle = BATCH * (SCHEDULE["pruned_batches"] + SCHEDULE["full_batches"])
    return max(cycle, args.loader_items // cycle * cycle)


# -- the measurements ---------------------------------------------------------------------------


def time_direct(name: str, base, ds, args) -> list[dict]:
    """Direct ``base[i]`` / ``ds[(i, r)]`` paths of one dataset, as table rows."""
    rng = np.random.default_rng(args.seed)
    indices = rng.integers(0, len(base), size=args.items)
    plain = indices.tolist()
    remapped = ds.remap_index(indices, PRUNED).tolist()

    def wrapped(ratio: float) -> Callable:
        return lambda i: ds[(i, ratio)]

    paths = {
        SAME: (base.__getitem__, plain),
        REMAPPED: (base.__getitem__, remapped),
        WRAPPED: (wrapped(PRUNED), plain),
        WRAPPED_FULL: (wrapped(1.0), plain),
    }
    for i in plain[:50]:  # open decoders and files, warm the caches
        base[i]
        ds[(i, PRUNED)]
    rates, blocks = interleaved_blocks(paths, args.repeats, args.block, args.seed)
    ref, same = blocks[SAME], blocks[REMAPPED]
    distinct = f"({len(set(remapped))} distinct of {len(plain)})"
    rows = [
        row(name, SAME, rates[SAME], 1.0),
        row(name, REMAPPED, rates[REMAPPED], block_ratio(same, ref), note=distinct),
    ]
    wr, full = blocks[WRAPPED], blocks[WRAPPED_FULL]
    own, extra = block_ratio(wr, same), block_extra_us(wr, same)
    rows.append(row(name, WRAPPED, rates[WRAPPED], block_ratio(wr, ref), own=own, extra=extra))
    full_extra = block_extra_us(full, ref)  # same frames as the reference
    rows.append(
        row(name, WRAPPED_FULL, rates[WRAPPED_FULL], block_ratio(full, ref), extra=full_extra)
    )
    return rows


def row(name, path, rates, ratio, *, own=None, extra=None, note="") -> dict:
    """One table row: items/s per repeat, ratio to the reference, the wrapper's own ratio
    (against the same frames) and its extra microseconds per item."""
    return {
        "dataset": name,
        "path": path,
        "rates": rates,
        "ratio": ratio,
        "own": own,
        "extra": extra,
        "note": note,
    }


def time_loader(name: str, base, ds, args) -> list[dict]:
    """The same through DataLoaders with persistent workers, as table rows."""
    import torch

    from frameskip.training import FrameSkipDataset

    n = loader_epoch(args)
    indices = np.random.default_rng(args.seed + 2).integers(0, len(base), size=n)
    batches = [indices[b : b + BATCH].tolist() for b in range(0, n, BATCH)]
    loaded = [ds.remap_index(np.asarray(b), PRUNED).tolist() for b in batches]
    with_meta = FrameSkipDataset(base, ds.cache, episodes=ds.layout, verify=False, metadata=True)
    drop_parent_decoders()
    common = {"num_workers": WORKERS, "persistent_workers": True, "prefetch_factor": 4}
    loader = torch.utils.data.DataLoader

    def pairs(ratio: float) -> list[list[tuple[int, float]]]:
        return [[(i, ratio) for i in b] for b in batches]

    loaders = {
        L_SAME: loader(base, batch_sampler=batches, **common),
        L_FULL: loader(ds, batch_sampler=pairs(1.0), **common),
        L_LOADED: loader(base, batch_sampler=loaded, **common),
        L_PRUNED: loader(ds, batch_sampler=pairs(PRUNED), **common),
        L_META: loader(with_meta, batch_sampler=pairs(PRUNED), **common),
    }
    for ld in loaders.values():  # start the workers, warm them up
        loader_items_per_second(ld)
    res, cpu = interleaved_rounds(loaders, args.loader_repeats, args.seed)
    for ld in loaders.values():
        iterator = getattr(ld, "_iterator", None)
        if iterator is not None:
            iterator._shutdown_workers()
    ref, full, same = res[L_SAME], res[L_FULL], res[L_LOADED]

    def per_cpu(path: str, reference: str) -> str:
        return f"per CPU-s {paired_ratio(cpu[path], cpu[reference]):.3f}x"

    rows = [
        row(name, f"loader {L_SAME}", ref, 1.0),
        row(name, f"loader {L_FULL}", full, paired_ratio(full, ref), extra=extra_us(full, ref)),
        row(name, f"loader {L_LOADED}", same, paired_ratio(same, ref)),
        *(
            row(
                name,
                f"loader {path}",
                res[path],
                paired_ratio(res[path], ref),
                own=paired_ratio(res[path], same),
                extra=extra_us(res[path], same),
            )
            for path in (L_PRUNED, L_META)
        ),
    ]
    rows[1]["note"] = per_cpu(L_FULL, L_SAME)
    rows[1]["cpu"] = paired_ratio(cpu[L_FULL], cpu[L_SAME])
    for r, path in zip(rows[3:], (L_PRUNED, L_META)):
        r["note"] = per_cpu(path, L_LOADED) + " vs same frames"
        r["cpu"] = paired_ratio(cpu[path], cpu[L_LOADED])
    return rows


def wrapper_costs(ds, args) -> dict[str, float]:
    """Back-to-back cost of the remap and of ``__getitem__`` on a no-op base (hot loop)."""
    from frameskip.training import FrameSkipDataset

    rng = np.random.default_rng(args.seed + 1)
    scalar = rng.integers(0, len(ds), size=args.remap_calls)
    big = rng.integers(0, len(ds), size=args.remap_vector)
    out = {
        "scalar": median_block_us(lambda i: ds.remap_index(i, PRUNED), scalar),
        "scalar_full": median_block_us(lambda i: ds.remap_index(i, 1.0), scalar),
    }
    ds.remap_index(big[:1000], PRUNED)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        ds.remap_index(big, PRUNED)
        times.append(time.perf_counter() - start)
    out["vector_ns"] = statistics.median(times) / big.size * 1e9
    null = FrameSkipDataset(NullBase(len(ds)), ds.cache, episodes=ds.layout)
    out["getitem"] = median_block_us(lambda i: null[(i, PRUNED)], scalar)
    out["getitem_full"] = median_block_us(lambda i: null[(i, 1.0)], scalar)
    for key, ratio in (("getitems", PRUNED), ("getitems_full", 1.0)):
        batches = [[(int(i), ratio) for i in scalar[b : b + BATCH]] for b in range(0, 4000, BATCH)]
        out[key] = (
            median_block_us(
                lambda b, bs=batches: null.__getitems__(bs[b]), np.arange(len(batches)), 25
            )
            / BATCH
        )
    out["frames"] = len(ds)
    out["retained"] = retained_count(ds)
    return out


def retained_count(ds) -> int:
    """Frames retained at the pruned ratio (the distinct targets of the remap)."""
    return int(np.unique(ds.remap_index(np.arange(len(ds)), PRUNED)).size)


def scaling_costs(tmp: Path, n_episodes: int, args) -> dict[str, float]:
    """``wrapper_costs`` on an in-memory cache of ``n_episodes`` synthetic episodes."""
    from frameskip import Cache
    from frameskip.sources.memory import MemorySource
    from frameskip.testing import make_set
    from frameskip.training import FrameSkipDataset

    data = make_set(n_episodes, min_len=100, max_len=300, seed=args.seed)
    source = MemorySource([data.trajectory(i) for i in range(n_episodes)], gripper_dims=[6])
    cache = Cache.build(source, ratios=RATIOS, out=tmp / f"cache_memory_{n_episodes}")
    layout = (cache.episodes, cache.global_from, cache.lengths)
    ds = FrameSkipDataset(NullBase(int(cache.lengths.sum())), cache, episodes=layout)
    return wrapper_costs(ds, args)


# -- output -----------------------------------------------------------------------------------


def print_table(groups: Sequence[list[dict]]) -> None:
    header = f"{'dataset':<15}{'path':<38}{'items/s':>8}{'spread':>8}   vs unwrapped"
    print(header)
    print("-" * 100)
    for rows in groups:
        for r in rows:
            med = statistics.median(r["rates"])
            text = f"{r['ratio']:.3f}" + ("x" if r["extra"] is not None else "")
            if r["own"] is not None:
                text += f" ({r['own']:.3f}x vs same frames, {r['extra']:+.0f} us/item)"
            elif r["extra"] is not None:
                text += f" ({r['extra']:+.0f} us/item)"
            text += f"  {r['note']}" if r["note"] else ""
            print(
                f"{r['dataset']:<15}{r['path']:<38}{med:>8.0f}{spread(r['rates']):>7.0%}   {text}"
            )
        print()


def verdicts(groups: Sequence[list[dict]]) -> list[str]:
    """The wrapper's ratios (direct at r = 0.2; loader at 1.0 and 0.2) against the targets."""
    lines = []
    for rows in groups:
        for r in rows:
            if r["path"] == WRAPPED:
                target, value, where = TARGETS[r["dataset"]], min(r["ratio"], r["own"]), "direct"
                text = f"{r['ratio']:.3f}x vs unwrapped, {r['own']:.3f}x vs same frames"
            elif r["path"] == f"loader {L_FULL}":
                target, value, where = LOADER_TARGET, r["ratio"], "loader r=1.0"
                text = f"{r['ratio']:.3f}x vs unwrapped, same frames; per CPU-s {r['cpu']:.3f}x"
            elif r["path"] == f"loader {L_PRUNED}":
                target, value, where = LOADER_TARGET, r["own"], f"loader r={PRUNED}"
                text = f"{r['own']:.3f}x vs unwrapped on the same frames; per CPU-s {r['cpu']:.3f}x"
            else:
                continue
            met = "met" if value >= target else "MISSED"
            lines.append(
                f"target {r['dataset']:<14} {where:<13} >= {target:.2f}: {met:<6} ({text})"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, default=2000, help="indices per direct pass")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved direct repeats")
    parser.add_argument("--block", type=int, default=100, help="indices per interleaved block")
    parser.add_argument("--loader-items", type=int, default=480, help="indices per epoch")
    parser.add_argument("--loader-repeats", type=int, default=21, help="interleaved epochs")
    parser.add_argument(
        "--video-loader",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time the DataLoader on the video dataset",
    )
    parser.add_argument("--video-episodes", type=int, default=8)
    parser.add_argument("--episodes", type=int, default=200, help="no-video dataset episodes")
    parser.add_argument("--remap-calls", type=int, default=20_000)
    parser.add_argument("--remap-vector", type=int, default=1_000_000)
    parser.add_argument(
        "--scaling-episodes",
        type=int,
        nargs="*",
        default=[2000, 10000],
        help="episode counts of the in-memory caches for the remap cost (empty: skip)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_dataloader_") as tmp_name:
        tmp = Path(tmp_name)
        offline_environment(tmp)
        import datasets
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from frameskip import Cache
        from frameskip.testing import make_lerobot_demo_dataset, make_set, write_lerobot_v30_dataset
        from frameskip.training import FrameSkipDataset

        datasets.disable_progress_bars()
        t0 = time.perf_counter()
        with quiet_stderr():
            video_root = make_lerobot_demo_dataset(
                tmp / "video", n_episodes=args.video_episodes, seed=args.seed, image_size=64
            )
        data = make_set(args.episodes, min_len=100, max_len=300, seed=args.seed)
        novideo_root = write_lerobot_v30_dataset(
            tmp / "novideo", [data.trajectory(i) for i in range(args.episodes)]
        )
        caches = {
            root: Cache.build(root, ratios=RATIOS, out=tmp / f"cache_{root.name}")
            for root in (video_root, novideo_root)
        }
        print(f"datasets and caches built in {time.perf_counter() - t0:.0f}s", flush=True)

        direct, loaders, costs = [], [], {}
        specs = [
            ("video+delta", video_root, True, args.video_loader),
            ("novideo+delta", novideo_root, False, True),
        ]
        for name, root, video, with_loader in specs:
            t1 = time.perf_counter()
            with quiet_stderr():
                fps = LeRobotDataset(f"bench/{root.name}", root=root).fps
                delta = {"action": [k / fps for k in range(8)]}
                if video:
                    delta[CAMERA] = [-1 / fps, 0.0]
                base = LeRobotDataset(f"bench/{root.name}", root=root, delta_timestamps=delta)
            ds = FrameSkipDataset(base, caches[root])
            direct.append(time_direct(name, base, ds, args))
            if with_loader:
                loaders.append(time_loader(name, base, ds, args))
            if not video:
                costs[args.episodes] = wrapper_costs(ds, args)
            print(
                f"{name}: {base.num_episodes} episodes, {len(base)} frames, fps {fps}, "
                f"{retained_count(ds)} retained at r={PRUNED}; timed in "
                f"{time.perf_counter() - t1:.0f}s",
                flush=True,
            )
        for n_episodes in args.scaling_episodes:
            costs[n_episodes] = scaling_costs(tmp, n_episodes, args)

    print()
    print(
        f"direct: {args.items} indices, {args.repeats} repeats, blocks of {args.block} in random "
        f"path order; DataLoader: {loader_epoch(args)} indices per epoch, batch "
        f"{BATCH}, {WORKERS} persistent workers, {args.loader_repeats} interleaved epochs"
    )
    print(
        "items/s: median over repeats; spread: (max - min) / median; ratios: median of paired "
        "ratios per block (direct) or per epoch (loader)"
    )
    print()
    print_table(direct + loaders)
    base_us = 1e6 / statistics.median(direct[-1][0]["rates"])
    print(
        "wrapper cost per item, hot loop (median of blocks of 100 back-to-back calls; batched: "
        f"__getitems__ of {BATCH}; vectorised: "
        f"{args.remap_vector:,} indices); % of one unwrapped novideo item ({base_us:.0f} us)"
    )
    print(
        f"{'frames':>10}{'retained':>10}{'remap r=0.2':>13}{'r=1.0':>9}{'vectorised':>13}"
        f"{'getitem r=0.2':>15}{'':>8}{'r=1.0':>9}{'batched r=0.2':>15}{'r=1.0':>9}"
    )
    for _, c in sorted(costs.items()):
        g, g_full = c["getitem"], c["getitem_full"]
        print(
            f"{c['frames']:>10,}{c['retained']:>10,}"
            f"{c['scalar']:>10.1f} us{c['scalar_full']:>6.1f} us"
            f"{c['vector_ns']:>7.0f} ns/idx{g:>12.1f} us{g / base_us:>7.1%} {g_full:>6.1f} us"
            f"{c['getitems']:>12.1f} us{c['getitems_full']:>6.1f} us"
        )
    print()
    for line in verdicts(direct + loaders):
        print(line)
    print(
        f"total runtime {time.perf_counter() - t_start:.0f}s; 1-min load average "
        f"{load_start:.1f} at start, {os.getloadavg()[0]:.1f} at end, on {os.cpu_count()} cores "
        "(other processes' load makes every number noisier)"
    )


if __name__ == "__main__":
    main()
