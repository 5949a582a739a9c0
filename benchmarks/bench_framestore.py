"""Samples/s of LeRobot's video loader against FrameSkip with a retained-frame store.

Builds, in a temporary directory, a LeRobot v3.0 dataset with the real ``lerobot``
(``--episodes`` episodes, two AV1 cameras of ``--size`` px), a cache at r = 0.2 and 1.0 and
a store at r = 0.2 holding the retained frames and the frames the cameras'
``delta_timestamps`` reach (``--camera-offsets``, in frames: 0 as ACT reads the current
frame only, "-1,0" for two observation steps as Diffusion Policy does); actions are read
with 8 steps of ``delta_timestamps``. Then it times
the loaders below, each a real ``DataLoader`` with ``--workers`` (default 2) persistent
workers and batch size 16, over the same seeded index batches:

- ``lerobot``: the bare ``LeRobotDataset``, decoding every requested frame (the reference);
- ``frameskip``: ``FrameSkipDataset`` without a store (pruned batches decode the retained
  frames they are remapped to);
- ``frameskip+store``: ``FrameSkipDataset(..., frames=STORE)``;
- ``transport only``: ready-made items of the same layout, so only collation and the
  worker-to-main transfer cost anything: the ceiling for any loader on this machine.

Two phases, each a whole epoch of ``--batches`` batches: the pruned phase (every batch at
r = 0.2) and the 5:1 cycle after warmup (5 batches at 0.2, then 1 at 1.0, repeated). The
loaders run in a fresh random order every round; samples/s is the median over rounds and a
speed-up the median of the per-round paired ratios. Targets: >= 3x the lerobot loader over
the pruned phase, >= 2.5x over the cycle; the store must hold <= ~1.3 r of the frames.
Beside samples/s it prints samples per CPU-second (this process and its workers, all
threads): on a machine shared with other jobs, wall time depends on how much CPU each
loader manages to take, CPU time much less.

    python benchmarks/bench_framestore.py [--episodes 12] [--size 128] [--rounds 3]
        [--camera-offsets -1,0] [--uint8] [--out-of-order] [--workers N]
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
TARGET_PRUNED, TARGET_CYCLE, TARGET_SHARE = 3.0, 2.5, 1.3


def build(tmp: Path, args):
    """The dataset, its cache and the store; prints what they cost."""
    from frameskip import Cache
    from frameskip.framestore import build_store
    from frameskip.testing import make_lerobot_demo_dataset

    t0 = time.perf_counter()
    with quiet_stderr():
        root = make_lerobot_demo_dataset(
            tmp / "data",
            n_episodes=args.episodes,
            seed=args.seed,
            image_size=args.size,
            extra_cameras=[WRIST],
        )
    made = time.perf_counter() - t0
    cache = Cache.build(root, ratios=[PRUNED, 1.0], out=tmp / "cache")
    with quiet_stderr():
        report = build_store(cache, PRUNED, delta_indices=args.camera_offsets)
    videos = sum(f.stat().st_size for f in (root / "videos").rglob("*.mp4"))
    kept = sum(cache.retained(int(e), PRUNED).size for e in cache.episodes)
    print(
        f"camera offsets {args.camera_offsets}, {'uint8' if args.uint8 else 'float32'} frames; "
        f"dataset: {args.episodes} episodes, "
        f"{cache.num_frames} frames, 2 AV1 cameras of "
        f"{args.size} px (made in {made:.0f} s); {kept} frames retained at r={PRUNED} "
        f"({kept / cache.num_frames:.1%})"
    )
    share = report.frames / report.total_frames
    print(
        f"store: {report.frames} of {report.total_frames} frames ({share:.1%} = "
        f"{share / PRUNED:.2f} r) built in {report.seconds:.1f} s "
        f"({report.frames * 2 / report.seconds:.0f} camera frames/s); "
        f"{report.bytes / 2**20:.1f} MiB = {report.bytes / videos:.1f}x the videos "
        f"({videos / 2**20:.1f} MiB) and {report.bytes / report.full_bytes:.1%} of every frame "
        f"decoded ({report.full_bytes / 2**20:.1f} MiB)"
    )
    return root, cache, report, share


def loaders(
    root, cache, store_path, batches, schedule, offsets, uint8=False, in_order=True, workers=2
):
    """The three DataLoaders of one phase (same index batches)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frameskip.training import FrameSkipDataset

    with quiet_stderr():
        fps = LeRobotDataset("bench/cams", root=root).fps
        delta = {"action": [k / fps for k in range(8)]}
        if offsets != [0]:
            delta.update({key: [d / fps for d in offsets] for key in (FRONT, WRIST)})
        base = LeRobotDataset("bench/cams", root=root, delta_timestamps=delta, return_uint8=uint8)
    plain = FrameSkipDataset(base, cache, verify=False)
    stored = FrameSkipDataset(base, cache, verify=False, frames=store_path)
    pairs = [[(i, float(schedule(n))) for i in b] for n, b in enumerate(batches)]
    common = {
        "num_workers": workers,
        "persistent_workers": True,
        "prefetch_factor": 4,
        "in_order": in_order,
    }
    make = torch.utils.data.DataLoader
    return {
        "lerobot": make(base, batch_sampler=batches, **common),
        "frameskip": make(plain, batch_sampler=pairs, **common),
        "frameskip+store": make(stored, batch_sampler=pairs, **common),
        "transport only": make(TransportOnly(stored), batch_sampler=batches, **common),
    }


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


def samples_per_second(loader) -> float:
    return epoch(loader)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--size", type=int, default=128, help="camera size, px (96-224)")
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
        root, cache, report, share = build(tmp, args)
        rng = np.random.default_rng(args.seed)
        n = args.batches * BATCH
        batches = [b.tolist() for b in rng.integers(0, cache.num_frames, n).reshape(-1, BATCH)]
        cycle = RatioSchedule(warmup_steps=0, pruned_ratio=PRUNED, pruned_batches=5, full_batches=1)
        phases = {
            "pruned phase (all r=0.2)": lambda step: PRUNED,
            "5:1 cycle": cycle.ratio,
        }
        results: dict[str, dict[str, list[float]]] = {}
        for phase, schedule in phases.items():
            group = loaders(
                root,
                cache,
                report.path,
                batches,
                schedule,
                args.camera_offsets,
                args.uint8,
                in_order=not args.out_of_order,
                workers=args.workers,
            )
            for loader in group.values():  # start and warm the workers
                samples_per_second(loader)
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

    print()
    print(
        f"{'phase':<26}{'loader':<17}{'samples/s':>10}{'spread':>8}   vs lerobot"
        f"{'samples/CPU-s':>16}   vs lerobot"
    )
    verdicts = []
    for phase, rates in results.items():
        ref = rates["lerobot"]
        for key, pairs in rates.items():
            values, per_cpu = [p[0] for p in pairs], [p[1] for p in pairs]
            ratio = statistics.median(v[0] / r[0] for v, r in zip(pairs, ref))
            cpu_ratio = statistics.median(v[1] / r[1] for v, r in zip(pairs, ref))
            spread = (max(values) - min(values)) / statistics.median(values)
            print(
                f"{phase:<26}{key:<17}{statistics.median(values):>10.0f}{spread:>7.0%}"
                f"   {ratio:>9.2f}x{statistics.median(per_cpu):>16.0f}   {cpu_ratio:>9.2f}x"
            )
            if key == "frameskip+store":
                target = TARGET_PRUNED if phase.startswith("pruned") else TARGET_CYCLE
                met = "met" if ratio >= target else "MISSED"
                verdicts.append(f"target {phase:<26} >= {target}x: {met} ({ratio:.2f}x)")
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
