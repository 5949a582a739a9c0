"""Samples/s of LeRobot's video loader against FrameSkip with retained-frame stores.

Footage (``--footage``): ``metaworld`` (default) renders scripted Meta-World
demonstrations with MuJoCo through the harness (``frameskip_metaworld.collect``, one
``corner2`` camera of ``--size`` px, ``--episodes`` episodes over three tasks) into
``--footage-dir`` once and reuses it on later runs (rendering is CPU-heavy);
``synthetic`` makes a flat-rendered two-camera LeRobot dataset in a temporary folder. Then
a cache at r = 0.2 and 1.0 and one store per codec of ``--codecs`` (``raw``, ``png``,
``jpeg`` at ``--quality``) holding the retained frames and the frames the cameras'
``delta_timestamps`` reach (``--camera-offsets``, in frames: 0 as ACT reads the current
frame only, "-1,0" for two observation steps); actions are read with 8 steps of
``delta_timestamps``. Each loader is a real ``DataLoader`` with ``--workers`` (default 2)
persistent workers and batch size 16, over the same seeded index batches:

- ``lerobot``: the bare ``LeRobotDataset``, decoding every requested frame (the reference);
- ``frameskip`` (with ``--plain``): ``FrameSkipDataset`` without a store;
- ``store <codec>``: ``FrameSkipDataset(..., frames=STORE)``;
- ``transport only``: ready-made items of the same layout, so only collation and the
  worker-to-main transfer cost anything: the ceiling for any loader on this machine.

Two phases, each a whole epoch of ``--batches`` batches: the pruned phase (every batch at
r = 0.2) and the 5:1 cycle after warmup (5 batches at 0.2, then 1 at 1.0, repeated). The
loaders run in a fresh random order every round; samples/s is the median over rounds and a
speed-up the median of the per-round paired ratios. Targets: the JPEG store <= 1/5 of the
raw store's size, >= 2.5x the lerobot loader over the pruned phase and >= 2x over the
cycle; the raw store's pruned batches >= 80% of ``transport only``. Beside samples/s it
prints samples per CPU-second (this process and its workers, all threads): on a machine
shared with other jobs, wall time depends on how much CPU each loader manages to take, CPU
time much less. Before the pruned phase it prints, per store, what checking every frame
read against its checksum costs a pruned item: the time spent in the check against the
whole item, in this process with one thread, measured in the same rounds. ``--profile``
also times, in this process, where a pruned batch's time goes (item assembly, the store
read, the float conversion, collation).

    python benchmarks/bench_framestore.py [--footage metaworld|synthetic] [--size 224]
        [--codecs raw,jpeg] [--quality 90] [--uint8] [--rounds 3] [--camera-offsets -1,0]
        [--out-of-order] [--workers N] [--profile]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_dataloader import offline_environment, quiet_stderr  # noqa: E402

PRUNED = 0.2
BATCH = 16
WORKERS = 2
FRONT, WRIST = "observation.images.front", "observation.images.wrist"
METAWORLD_TASKS = ("pick-place-v3", "assembly-v3", "shelf-place-v3")
TARGET_JPEG_PRUNED, TARGET_JPEG_CYCLE, TARGET_JPEG_SIZE = 2.5, 2.0, 1 / 5
TARGET_RAW_OF_CEILING, TARGET_SHARE = 0.8, 1.3


def footage(tmp: Path, args) -> tuple[Path, str]:
    """(dataset root, description): the rendered Meta-World collection (made once under
    ``--footage-dir``, then reused) or a synthetic dataset under ``tmp``."""
    t0 = time.perf_counter()
    if args.footage == "synthetic":
        from frameskip.testing import make_lerobot_demo_dataset

        with quiet_stderr():
            root = make_lerobot_demo_dataset(
                tmp / "data",
                n_episodes=args.episodes,
                seed=args.seed,
                image_size=args.size,
                extra_cameras=[WRIST],
            )
        return (
            root,
            f"synthetic flat renders, 2 AV1 cameras (made in {time.perf_counter() - t0:.0f} s)",
        )
    os.environ.setdefault("MUJOCO_GL", "egl")
    from frameskip_metaworld.collect import collect
    from frameskip_metaworld.config import CollectSpec

    per_task = max(1, -(-args.episodes // len(METAWORLD_TASKS)))
    spec = CollectSpec(
        tasks=METAWORLD_TASKS, demos_per_task=per_task, seed=args.seed, image_size=args.size
    )
    folder = Path(
        args.footage_dir or f"/tmp/frameskip-bench-footage/metaworld-{args.size}px-{per_task}"
    )
    with quiet_stderr():
        collection = collect(spec, folder, workers=1)
    made = time.perf_counter() - t0
    how = "reused" if made < 30 else f"rendered in {made:.0f} s"
    return collection.dataset, (
        f"Meta-World scripted demonstrations rendered by MuJoCo ({', '.join(METAWORLD_TASKS)}), "
        f"1 AV1 camera, {how}, in {folder}"
    )


def build(tmp: Path, args):
    """The dataset, its cache and one store per codec; prints what they cost."""
    from frameskip import Cache
    from frameskip.framestore import build_store
    from frameskip.framestore.codec import describe_error

    root, what = footage(tmp, args)
    cache = Cache.build(root, ratios=[PRUNED, 1.0], out=tmp / "cache")
    with quiet_stderr():
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        cameras = list(LeRobotDataset("bench/cams", root=root).meta.video_keys)
    videos = sum(f.stat().st_size for f in (Path(root) / "videos").rglob("*.mp4"))
    kept = sum(cache.retained(int(e), PRUNED).size for e in cache.episodes)
    print(
        f"camera offsets {args.camera_offsets}, {'uint8' if args.uint8 else 'float32'} frames; "
        f"footage: {what}; {cache.num_episodes} episodes, {cache.num_frames} frames, "
        f"{len(cameras)} camera(s) of {args.size} px; {kept} frames retained at r={PRUNED} "
        f"({kept / cache.num_frames:.1%}); videos {videos / 2**20:.1f} MiB"
    )
    reports = {}
    for codec in args.codecs:
        quality = args.quality if codec == "jpeg" else None
        with quiet_stderr():
            report = build_store(
                cache,
                PRUNED,
                delta_indices=args.camera_offsets,
                codec=codec,
                quality=quality,
                out=tmp / f"store-{codec}",
            )
        share = report.frames / report.total_frames
        errors = "; ".join(f"{describe_error(e)}" for e in report.errors.values())
        print(
            f"store {report.codec}: {report.frames} of {report.total_frames} frames ({share:.1%}"
            f" = {share / PRUNED:.2f} r) built in {report.seconds:.1f} s "
            f"({report.frames * len(cameras) / report.seconds:.0f} camera frames/s); "
            f"{report.bytes / 2**20:.2f} MiB = {report.bytes / videos:.2f}x the videos, "
            f"{report.bytes / report.full_bytes:.1%} of every frame decoded "
            f"({report.full_bytes / 2**20:.1f} MiB)"
            + (f"; vs the video: {errors}" if errors else "")
        )
        reports[codec] = report
    return root, cache, reports, cameras


def loaders(root, cache, reports, batches, schedule, args):
    """The DataLoaders of one phase (same index batches)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frameskip.training import FrameSkipDataset

    with quiet_stderr():
        meta = LeRobotDataset("bench/cams", root=root)
        fps, cameras = meta.fps, list(meta.meta.video_keys)
        delta = {"action": [k / fps for k in range(8)]}
        if args.camera_offsets != [0]:
            delta.update({key: [d / fps for d in args.camera_offsets] for key in cameras})
        base = LeRobotDataset(
            "bench/cams", root=root, delta_timestamps=delta, return_uint8=args.uint8
        )
    pairs = [[(i, float(schedule(n))) for i in b] for n, b in enumerate(batches)]
    common = {
        "num_workers": args.workers,
        "persistent_workers": True,
        "prefetch_factor": 4,
        "in_order": not args.out_of_order,
    }
    make = torch.utils.data.DataLoader
    out = {"lerobot": make(base, batch_sampler=batches, **common)}
    if args.plain:
        plain = FrameSkipDataset(base, cache, verify=False)
        out["frameskip"] = make(plain, batch_sampler=pairs, **common)
    stored = {}
    for codec, report in reports.items():
        stored[codec] = FrameSkipDataset(base, cache, verify=False, frames=report.path)
        out[f"store {report.codec}"] = make(stored[codec], batch_sampler=pairs, **common)
    first = next(iter(stored.values()))
    out["transport only"] = make(TransportOnly(first), batch_sampler=batches, **common)
    return out, stored


class TransportOnly:
    """Items shaped like the base's (same keys, shapes, dtypes) at no cost to make: what the
    DataLoader's collation and worker-to-main transport alone allow, a ceiling for any
    loader of this item layout on this machine."""

    def __init__(self, stored) -> None:
        # A pruned item, served from the store: the same layout as the base's items, and
        # nothing is decoded in this process (a decoder opened before the workers fork
        # breaks in them).
        self.template = stored[(0, PRUNED)]
        self.n = len(stored)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> dict:
        return dict(self.template)

    def __getitems__(self, indices) -> list:
        return [dict(self.template) for _ in indices]


def cpu_seconds(loader) -> float:
    """CPU time (user + system, all threads) used so far by this process and the loader's
    workers: unlike wall time, it hardly depends on what other processes run."""
    ticks = os.sysconf("SC_CLK_TCK")
    total = sum(os.times()[:2])
    iterator = getattr(loader, "_iterator", None)
    for worker in getattr(iterator, "_workers", []):
        with open(f"/proc/{worker.pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / ticks
    return total


def epoch(loader) -> tuple[float, float]:
    """(samples/s, samples per CPU-second) of one epoch."""
    cpu, start = cpu_seconds(loader), time.perf_counter()
    n = sum(len(batch["index"]) for batch in loader)
    wall = time.perf_counter() - start
    return n / wall, n / max(cpu_seconds(loader) - cpu, 1e-9)


def profile(dataset, batches, rounds: int = 3) -> None:
    """Where a pruned batch's time goes, in this process with one thread (as in a worker):
    the whole ``__getitems__`` and collation, against the store read and float conversion
    alone and the collation of ready-made items (``transport only``'s work in a worker)."""
    import torch

    torch.set_num_threads(1)
    server = dataset.store
    store = server.store
    key = store.cameras[0]
    picks = [[(i, PRUNED) for i in b] for b in batches]
    times: dict[str, list[float]] = {}

    def timed(name, fn):
        t0 = time.perf_counter()
        for b in picks:
            fn(b)
        times.setdefault(name, []).append((time.perf_counter() - t0) / (len(picks) * BATCH))

    collate = torch.utils.data.default_collate
    template = dataset[(0, PRUNED)]
    slots = [
        np.searchsorted(store.positions, dataset.remap_index([i for i, _ in b], PRUNED))
        for b in picks
    ]
    per_batch = iter(())

    def read(b):
        nonlocal per_batch
        frames = store.frames(key, next(per_batch))
        if not server.return_uint8:
            torch.from_numpy(frames).to(torch.float32).div_(255.0)

    for _ in range(rounds):
        timed("items (__getitems__)", dataset.__getitems__)
        timed("items + collate", lambda b: collate(dataset.__getitems__(b)))
        per_batch = iter(slots)
        timed(f"store read{'' if server.return_uint8 else ' + float32 conversion'} ({key})", read)
        timed("collate ready-made items", lambda b: collate([dict(template) for _ in b]))
    print()
    print("per item, this process, 1 thread (median of rounds):")
    for name, values in times.items():
        print(f"  {name:<48}{statistics.median(values) * 1e6:>9.0f} us")


def checksum_cost(stored: dict, batches, rounds: int = 3) -> None:
    """What checking every frame read against its checksum costs a pruned item, per store:
    the time spent in the check (``FrameStore._check_sums``, timed inside the real item
    path) against the whole item (``__getitems__``), in this process with one thread, in
    the same rounds; medians of the rounds."""
    import torch

    from frameskip.framestore.format import FrameStore

    torch.set_num_threads(1)
    original = FrameStore._check_sums
    spent = [0.0]

    def timed(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    picks = [[(i, PRUNED) for i in b] for b in batches]
    items = sum(len(b) for b in picks)
    print()
    print("checksum of every frame read, per pruned item (this process, 1 thread, medians):")
    FrameStore._check_sums = timed  # type: ignore[method-assign]
    try:
        for codec, dataset in stored.items():
            dataset.__getitems__(picks[0])  # warm: buffers, columns, page cache
            item, check = [], []
            for _ in range(rounds):
                spent[0] = 0.0
                t0 = time.perf_counter()
                for b in picks:
                    dataset.__getitems__(b)
                item.append((time.perf_counter() - t0) / items)
                check.append(spent[0] / items)
            share = statistics.median(c / i for c, i in zip(check, item))
            print(
                f"  store {codec:<6} item {statistics.median(item) * 1e6:>7.0f} us, checksum "
                f"{statistics.median(check) * 1e6:>6.1f} us ({share:.1%} of the item)"
            )
    finally:
        FrameStore._check_sums = original  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--footage", choices=["metaworld", "synthetic"], default="metaworld")
    parser.add_argument(
        "--footage-dir",
        help="where the Meta-World footage is rendered once and reused "
        "(default /tmp/frameskip-bench-footage/metaworld-<size>px-<demos per task>)",
    )
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--size", type=int, default=224, help="camera size, px (64-256)")
    parser.add_argument(
        "--codecs",
        type=lambda text: [c.strip() for c in text.split(",") if c.strip()],
        default=["raw", "jpeg"],
        help="stores to build and time: raw, png, jpeg (default raw,jpeg)",
    )
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality (default 90)")
    parser.add_argument("--batches", type=int, default=48, help="batches per phase epoch")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--camera-offsets",
        type=lambda text: sorted({int(x) for x in text.split(",")}),
        default=[0],
        help="frames the cameras' delta_timestamps reach, e.g. -1,0 (default 0)",
    )
    parser.add_argument(
        "--uint8",
        action="store_true",
        help="open the dataset with return_uint8=True (uint8 frames, LeRobot's fast transport)",
    )
    parser.add_argument(
        "--out-of-order",
        action="store_true",
        help="DataLoader(in_order=False): batches as workers finish them (the ratio travels "
        "with each batch), so the full-frame batch, which round-robin dispatch hands to the "
        "same worker every 6-batch cycle, does not stall the other worker",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=WORKERS,
        help="DataLoader workers (default 2; a count that shares no factor with the 6-batch "
        "cycle, e.g. 5, spreads the full-frame batches over the workers)",
    )
    parser.add_argument("--plain", action="store_true", help="also FrameSkip without a store")
    parser.add_argument("--phases", default="pruned,cycle", help="pruned, cycle or both")
    parser.add_argument("--profile", action="store_true", help="time a pruned batch's parts")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_framestore_") as name:
        tmp = Path(name)
        offline_environment(tmp)
        import datasets

        from frameskip.training import RatioSchedule

        datasets.disable_progress_bars()
        root, cache, reports, _cameras = build(tmp, args)
        rng = np.random.default_rng(args.seed)
        n = args.batches * BATCH
        batches = [b.tolist() for b in rng.integers(0, cache.num_frames, n).reshape(-1, BATCH)]
        cycle = RatioSchedule(warmup_steps=0, pruned_ratio=PRUNED, pruned_batches=5, full_batches=1)
        every = {
            "pruned": ("pruned phase (all r=0.2)", lambda step: PRUNED),
            "cycle": ("5:1 cycle", cycle.ratio),
        }
        phases = dict(every[name] for name in args.phases.split(",") if name in every)
        results: dict[str, dict[str, list[tuple[float, float]]]] = {}
        for phase, schedule in phases.items():
            group, stored = loaders(root, cache, reports, batches, schedule, args)
            if phase.startswith("pruned"):
                checksum_cost(stored, batches[:16])
                if args.profile:
                    profile(next(iter(stored.values())), batches[:16])
            for loader in group.values():  # start and warm the workers
                epoch(loader)
            rates: dict[str, list[tuple[float, float]]] = {k: [] for k in group}
            for _ in range(args.rounds):
                for k in rng.permutation(len(group)):
                    key = list(group)[k]
                    rates[key].append(epoch(group[key]))
            results[phase] = rates
            for loader in group.values():
                it = getattr(loader, "_iterator", None)
                if it is not None:
                    it._shutdown_workers()
        report_results(results, reports, args, load_start, t_start)


def report_results(results, reports, args, load_start: float, t_start: float) -> None:
    print()
    print(
        f"{'phase':<26}{'loader':<17}{'samples/s':>10}{'spread':>8}   vs lerobot"
        f"{'samples/CPU-s':>16}   vs lerobot   of ceiling"
    )
    verdicts = []
    for phase, rates in results.items():
        ref, ceiling = rates["lerobot"], rates["transport only"]
        for key, pairs in rates.items():
            values, per_cpu = [p[0] for p in pairs], [p[1] for p in pairs]
            ratio = statistics.median(v[0] / r[0] for v, r in zip(pairs, ref))
            cpu_ratio = statistics.median(v[1] / r[1] for v, r in zip(pairs, ref))
            of_ceiling = statistics.median(v[0] / c[0] for v, c in zip(pairs, ceiling))
            spread = (max(values) - min(values)) / statistics.median(values)
            print(
                f"{phase:<26}{key:<17}{statistics.median(values):>10.0f}{spread:>7.0%}"
                f"   {ratio:>9.2f}x{statistics.median(per_cpu):>16.0f}   {cpu_ratio:>9.2f}x"
                f"   {of_ceiling:>9.0%}"
            )
            if key.startswith("store jpeg"):
                pruned = phase.startswith("pruned")
                target = TARGET_JPEG_PRUNED if pruned else TARGET_JPEG_CYCLE
                met = "met" if ratio >= target else "MISSED"
                verdicts.append(
                    f"target {key} {phase:<26} >= {target}x lerobot: {met} ({ratio:.2f}x)"
                )
            if key == "store raw" and phase.startswith("pruned"):
                met = "met" if of_ceiling >= TARGET_RAW_OF_CEILING else "MISSED"
                verdicts.append(
                    f"target store raw {phase} >= {TARGET_RAW_OF_CEILING:.0%} of transport only: "
                    f"{met} ({of_ceiling:.0%})"
                )
    if "raw" in reports and "jpeg" in reports:
        size = reports["jpeg"].bytes / reports["raw"].bytes
        met = "met" if size <= TARGET_JPEG_SIZE else "MISSED"
        verdicts.append(
            f"target jpeg store size <= 1/5 of raw: {met} (1/{1 / size:.1f}: "
            f"{reports['jpeg'].bytes / 2**20:.2f} vs {reports['raw'].bytes / 2**20:.2f} MiB)"
        )
    share = next(iter(reports.values())).frames / next(iter(reports.values())).total_frames
    met = "met" if share <= TARGET_SHARE * PRUNED else "MISSED"
    verdicts.append(f"target store share <= {TARGET_SHARE} r: {met} ({share / PRUNED:.2f} r)")
    print()
    print("\n".join(verdicts))
    print(
        f"{args.batches} batches of {BATCH} per phase epoch, {args.workers} persistent workers, "
        f"{'out of order' if args.out_of_order else 'in order'}, "
        f"{args.rounds} interleaved rounds; total {time.perf_counter() - t_start:.0f} s; "
        f"1-min load average {load_start:.1f} at start, {os.getloadavg()[0]:.1f} at end, on "
        f"{os.cpu_count()} cores (a shared machine: other processes' load adds noise)"
    )


if __name__ == "__main__":
    main()
